"""`cict collect-takeovers`: a trained model drives the training towns while the expert takes
over when it drifts or fails to brake, and every episode is saved as a takeover log; building
``synthetic_driving/drive_takeover`` with ``--manual-dir DIR/logs`` aggregates them with the
expert recordings (DAgger). With ``--relabel`` the model drives throughout and every 10 Hz
frame is labelled by the expert taking over from it (``synthetic_driving/drive_relabel``)."""

from __future__ import annotations

import argparse
import json

from cict_jax.commands import arguments
from cict_jax.commands import drive as drive_command

_positive = arguments.bounded(arguments.finite_float, lambda v: v > 0, "expected > 0")
_hold = arguments.bounded(arguments.finite_float, lambda v: v >= 3.0,
                          "expected >= 3 s (the label horizon): a shorter takeover gives no "
                          "frame whose label the expert drove")
_TAKEOVER_DEFAULTS = {"max_offset": 0.6, "hold_s": 5.0, "random_gap": (2.0, 6.0)}
_seed = arguments.bounded(arguments.integer, lambda v: v >= 1,
                          "expected >= 1: seed 0 draws the episodes `cict drive` evaluates on, "
                          "which must not become training data")


def _random_gap(text: str):
    if text == "none":
        return None
    parts = text.split(",")
    try:
        lo, hi = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected MIN,MAX seconds (e.g. 2,6) or none, got {text!r}"
        ) from None
    if not 0 < lo <= hi:
        raise argparse.ArgumentTypeError(f"expected 0 < MIN <= MAX seconds, got {text!r}")
    return (lo, hi)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "collect-takeovers",
        help="record on-policy drives with expert takeovers (DAgger data)",
        description=(
            "Drive NoCrash-style episodes in the training towns with a trained model while the "
            "expert takes control when the car leaves the lane centre by more than "
            "--max-offset, when the model does not brake where the expert brakes hard, and at "
            "random times; it then drives --hold-s seconds. Writes DIR/logs/*.npz (one per "
            "episode), DIR/takeovers.jsonl and DIR/run.json; resumable. Build "
            "synthetic_driving/drive_takeover with --manual-dir DIR/logs to train on them. "
            "With --relabel the expert never takes control: the model drives every step, and "
            "every 10 Hz frame is labelled by the expert driving on from that state for 3 s "
            "in a fork of the world (DAgger's relabelling; build "
            "synthetic_driving/drive_relabel from those logs)."
        ),
    )
    p.add_argument("--workdir", required=True, type=arguments.existing_dir,
                   help="a `cict train` workdir (its newest checkpoint drives)")
    p.add_argument("--episodes", type=drive_command._episodes, default=8,
                   help="episodes per NoCrash task (default 8)")
    p.add_argument("--tasks", default=None, help="comma-separated NoCrash tasks (default all)")
    p.add_argument("--seed", type=_seed, default=1,
                   help="episode seed offset, >= 1 (0 draws the benchmark's own episodes)")
    p.add_argument("--route-length", type=drive_command._route_length, default=None,
                   help="metres of every route (default: the tasks')")
    p.add_argument("--relabel", action="store_true",
                   help="no takeovers: label every frame by an expert rollout from it")
    p.add_argument("--max-offset", type=_positive, default=None,
                   help="metres off the lane centre that make the expert take over "
                        "(default 0.6)")
    p.add_argument("--hold-s", type=_hold, default=None,
                   help="seconds the expert keeps control (>= 3, the label horizon; default 5)")
    p.add_argument("--random-gap", type=_random_gap, default=None,
                   help="MIN,MAX seconds of model driving before a random takeover, or none "
                        "(default 2,6)")
    p.add_argument("--batch-size", type=arguments.positive_int, default=8,
                   help="cars driven in lockstep")
    p.add_argument("--precision", default="auto", choices=arguments.PRECISIONS,
                   help="G's compute dtype (as `cict drive --precision`)")
    p.add_argument("--out", required=True, type=arguments.output_dir, help="output directory")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    print(json.dumps(collect(args)))
    return 0


def collect(args: argparse.Namespace) -> dict:
    """Runs (or resumes) the collection of ``args`` (this command's arguments); returns its
    :func:`collection_summary`."""
    from cict_jax.closed_loop import episodes, takeover
    from cict_jax.sim import suites

    given = [f"--{name.replace('_', '-')}" for name in _TAKEOVER_DEFAULTS
             if getattr(args, name) is not None]
    if args.relabel and given:
        raise ValueError(f"{', '.join(given)}: takeover settings; --relabel makes no takeover "
                         "(the model drives every step)")
    tasks = tuple(args.tasks.split(",")) if args.tasks else None
    known = {task.name for task in suites.check_suite("nocrash")}
    if tasks is not None and not set(tasks) <= known:
        raise ValueError(f"--tasks {args.tasks}: {sorted(set(tasks) - known)} not NoCrash "
                         f"tasks; expected some of {sorted(known)}")
    args.policy, args.intention = "cict", "generator"
    policy, policy_settings, dataset = drive_command.make_policy(args)
    train_towns, _, town_config = drive_command.dataset_towns(dataset)
    specs = suites.episode_specs("nocrash", "train", args.episodes, train_towns, seed=args.seed,
                                 tasks=tasks, route_length=args.route_length)
    if args.relabel:
        config = None
        recording = {"relabel": {"horizon": takeover.LABEL_HORIZON}}
    else:
        values = {name: default if getattr(args, name) is None else getattr(args, name)
                  for name, default in _TAKEOVER_DEFAULTS.items()}
        config = takeover.TakeoverConfig(**values)
        recording = {"takeover": {
            "max_offset": config.max_offset, "hold_s": config.hold_s,
            "random_gap": config.random_gap, "brake_trigger": config.brake_trigger,
            "brake_margin": config.brake_margin, "min_speed": config.min_speed}}
    settings = {
        "kind": "relabelled" if args.relabel else "takeovers", "dataset": dataset,
        "seed": args.seed, "tasks": tasks, "episodes_per_task": args.episodes,
        "route_length": args.route_length, **recording, **policy_settings,
    }
    infos = takeover.collect_takeovers(
        args.out, specs, policy, json.loads(json.dumps(settings)), town_config=town_config,
        clock=episodes.ClockConfig(), batch_size=args.batch_size, config=config,
        progress=not args.no_progress,
    )
    return collection_summary(infos, relabel=args.relabel)


def collection_summary(infos: list[dict], *, relabel: bool) -> dict:
    """The printed summary of a collection from its episodes' infos
    (``closed_loop.takeover.collect_takeovers``): frames, the model's share of the steps, the
    complete rollouts (``relabel``) or the takeovers by cause, the percentages of frames more
    than 1 m left and right of the lane centre, and the success rate."""
    frames = sum(i["frames"] for i in infos)
    learner = sum(i["learner_share"] * i["frames"] for i in infos) / max(frames, 1)
    summary = {"episodes": len(infos), "frames": frames, "learner_share": learner}
    if relabel:
        summary["complete_rollouts"] = sum(i["complete_rollouts"] for i in infos)
    else:
        summary["takeovers"] = {k: sum(i["takeovers"][k] for i in infos)
                                for k in ("offset", "brake", "random")}
    # Episodes recorded before the side counts existed (a resumed run) are left out of them.
    sided = [i for i in infos if "frames_left_1m" in i]
    sided_frames = max(sum(i["frames"] for i in sided), 1)
    for side in ("left", "right"):
        count = sum(i[f"frames_{side}_1m"] for i in sided)
        summary[f"frames_{side}_1m_pct"] = 100.0 * count / sided_frames
    summary["success_rate"] = 100.0 * sum(bool(i["success"]) for i in infos) / len(infos)
    return summary
