"""`cict drive`: the closed-loop benchmark (CARLA-benchmark and NoCrash-style suites in the
built-in world) with a trained model, the expert or a baseline."""

from __future__ import annotations

import argparse
import json

from cict_jax.commands import arguments


def _suite(text: str) -> str:
    from cict_jax.sim import suites

    try:
        suites.check_suite(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None
    return text


def _towns(text: str) -> str:
    from cict_jax.sim import suites

    try:
        return suites.check_condition(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


# Routes must be longer than this (metres) for an episode to be a drive (sim.suites).
MIN_ROUTE_LENGTH = 30.0


_route_length = arguments.bounded(arguments.finite_float, lambda v: v > MIN_ROUTE_LENGTH,
                                  f"expected more than {MIN_ROUTE_LENGTH:g} m")
_latency = arguments.bounded(arguments.finite_float, lambda v: v >= 0,
                             "latency: expected >= 0 ms")
_preview = arguments.bounded(arguments.finite_float, lambda v: 0 <= v < 1,
                             "expected seconds in [0, 1)")
_episodes = arguments.bounded(arguments.integer, lambda v: v >= 1,
                              "episodes: expected >= 1 per task")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "drive",
        help="closed-loop benchmark: drive episodes in the built-in world and score them",
        description=(
            "Drives the episodes of a suite (nocrash: empty / regular / dense traffic; carla: "
            "straight, one_turn, navigation, navigation_dynamic) in the training towns under "
            "training weather (--towns train) or in new towns under new weather (--towns new), "
            "and writes OUT/episodes.jsonl, OUT/summary.json, OUT/summary.md, OUT/videos/ and "
            "OUT/report.html. Resumable: finished episodes are not driven again. "
            "Deterministic given --seed."
        ),
    )
    p.add_argument("--workdir", default=None, type=arguments.existing_dir,
                   help="a `cict train` checkpoint (policy cict)")
    p.add_argument("--policy", default=None,
                   choices=("cict", "expert", "expert_plan", "constant_velocity"),
                   help="default: cict with --workdir, else required (expert_plan: the "
                        "expert's own 3 s future as the plan, tracked like the model's)")
    p.add_argument("--suite", default="nocrash", type=_suite,
                   help="nocrash or carla (default nocrash)")
    p.add_argument("--tasks", default=None,
                   help="comma-separated subset of the suite's tasks (each episode is the one of "
                        "the same id in the whole suite)")
    p.add_argument("--towns", default="train", type=_towns, help="train or new (default train)")
    p.add_argument("--episodes", type=_episodes, default=10,
                   help="episodes per task (default 10)")
    p.add_argument("--route-length", type=_route_length, default=None,
                   help="metres of every route instead of the tasks' (short smoke runs)")
    p.add_argument("--latency-ms", type=_latency, default=0.0,
                   help="planning latency (default 0)")
    p.add_argument("--latency-jitter-ms", type=_latency, default=0.0,
                   help="latency drawn uniformly from latency +- jitter (default 0: fixed)")
    p.add_argument("--tracker", default="async", choices=("async", "sync"),
                   help="async: track the trajectory by time (default); sync: point tracking")
    p.add_argument("--preview-s", type=_preview, default=None,
                   help="seconds the async tracker reads the plan ahead of the present "
                        "(default 0.3; 0: the paper's tracking by time exactly)")
    p.add_argument("--batch-size", type=arguments.positive_int, default=8,
                   help="cars planned together (default 8)")
    p.add_argument("--seed", type=arguments.non_negative_int, default=0,
                   help="episode seed offset (default 0)")
    p.add_argument("--videos", type=arguments.non_negative_int, default=1,
                   help="videos of the first N episodes (default 1), plus failed ones")
    p.add_argument("--failed-videos", type=arguments.non_negative_int, default=3,
                   help="videos of failed episodes")
    p.add_argument("--precision", default="auto", choices=arguments.PRECISIONS,
                   help="G's compute dtype when planning; auto (default): bfloat16 on CPUs "
                        "with AMX / AVX512-BF16 and on an accelerator, else float32")
    p.add_argument("--intention", default="generator", choices=("generator", "oracle"),
                   help="policy cict: G's intention (default) or the oracle, the route's lane "
                        "centre drawn as I_gt in place of G (a privileged ablation that "
                        "separates perception from planning failures)")
    p.add_argument("--gnss-noise-scale", type=arguments.non_negative_float, default=1.0,
                   help="multiplies the GPS / IMU yaw noise the route map is cropped with "
                        "(default 1: the sensors' own; 0: exact; an ablation)")
    p.add_argument("--dataset", default=None, type=arguments.dataset_name,
                   help="the dataset whose towns are the training towns (default: the "
                        "checkpoint's, or synthetic_driving/small)")
    p.add_argument("--out", required=True, type=arguments.output_dir, help="output directory")
    p.add_argument("--traces", action="store_true",
                   help="write OUT/traces/<episode>.jsonl: one row per world step (lane offset, "
                        "heading error, speed, commands, where each plan aims; ground truth "
                        "for diagnosis, not seen by the policy)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def dataset_towns(dataset: str):
    """(train town seeds, every town seed of the dataset, TownConfig) of a synthetic_driving
    config."""
    from data_pipelines import build
    from data_pipelines.synthetic_driving import synthetic_driving_dataset_builder as sd

    name, config = build.split_name(dataset)
    if name != "synthetic_driving":
        raise ValueError(
            f"--dataset {dataset}: closed-loop driving runs in the built-in world; expected a "
            "synthetic_driving config"
        )
    configs = {c.name: c for c in sd.Builder.BUILDER_CONFIGS}
    cfg = configs.get(config or sd.Builder.DEFAULT_BUILDER_CONFIG_NAME)
    if cfg is None:
        raise ValueError(f"--dataset {dataset}: unknown config; expected one of {sorted(configs)}")
    towns = dict(cfg.towns)
    every = {s for split, n in towns.items() for s in sd.split_town_seeds(split, n)}
    return tuple(sd.split_town_seeds("train", towns["train"])), every, cfg.town


def make_policy(args: argparse.Namespace):
    """(policy, its settings entry, dataset name) from the arguments."""
    from cict_jax.closed_loop import policies

    kind = args.policy or ("cict" if args.workdir else None)
    if kind is None:
        raise ValueError("--policy: required without --workdir (cict, expert, expert_plan, "
                         "constant_velocity)")
    if kind == "cict":
        if not args.workdir:
            raise ValueError("--policy cict: needs --workdir with a `cict train` checkpoint")
        from cict_jax.pipeline import checkpoint

        kind_found = checkpoint.checkpoint_kind(args.workdir)
        if kind_found is None:
            raise FileNotFoundError(f"--workdir {args.workdir}: no checkpoint found")
        if kind_found != checkpoint.CICT_MODEL_KIND:
            raise ValueError(
                f"--workdir {args.workdir}: holds a {kind_found!r} model; closed-loop driving "
                "needs a hierarchical model written by `cict train`"
            )
        config, params, step = checkpoint.load_cict_checkpoint(args.workdir)
        policy = policies.CICTPolicy(config, params, args.batch_size, precision=args.precision,
                                     intention=args.intention)
        settings = {"workdir": str(args.workdir), "step": int(step), "precision": policy.precision}
        if args.intention != "generator":
            settings["intention"] = args.intention
        return policy, settings, config.dataset
    if args.workdir:
        raise ValueError(f"--policy {kind}: takes no --workdir")
    if args.intention != "generator":
        raise ValueError(f"--intention {args.intention}: only for --policy cict (a trained "
                         "model with --workdir)")
    if kind == "expert":
        return policies.ExpertPolicy(), {}, None
    if kind == "expert_plan":
        return policies.ExpertPlanPolicy(args.batch_size), {}, None
    return policies.ConstantVelocityPolicy(args.batch_size), {}, None


def run(args: argparse.Namespace) -> int:
    from cict_jax.closed_loop import report

    summary = benchmark(args)
    print(report.summary_markdown(summary))
    print(json.dumps(summary["overall"]))
    return 0


def benchmark(args: argparse.Namespace) -> dict:
    """Runs (or resumes) the benchmark of ``args`` (this command's arguments); returns its
    summary (``closed_loop.runner.run_benchmark``)."""
    from cict_jax.closed_loop import episodes, runner
    from cict_jax.control import controller as controller_lib
    from cict_jax.sim import gnss as gnss_lib
    from cict_jax.sim import suites

    suites.check_condition(args.towns)
    tasks = tuple(args.tasks.split(",")) if args.tasks else None
    known = {task.name for task in suites.check_suite(args.suite)}
    if tasks is not None and not set(tasks) <= known:
        raise ValueError(f"--tasks {args.tasks}: {sorted(set(tasks) - known)} not in suite "
                         f"{args.suite!r}; expected some of {sorted(known)}")
    if args.episodes < 1:
        raise ValueError(f"--episodes: expected >= 1 per task, got {args.episodes}")
    if args.batch_size < 1:
        raise ValueError(f"--batch-size: expected >= 1, got {args.batch_size}")
    preview = episodes.DRIVE_PREVIEW_S if args.preview_s is None else args.preview_s
    clock = episodes.ClockConfig(
        latency_ms=args.latency_ms, latency_jitter_ms=args.latency_jitter_ms,
        tracker=args.tracker, controller=controller_lib.ControllerConfig(preview=preview),
    )
    policy, policy_settings, model_dataset = make_policy(args)
    dataset = args.dataset or model_dataset or "synthetic_driving/small"
    train_towns, every_town, town_config = dataset_towns(dataset)
    specs = suites.episode_specs(args.suite, args.towns, args.episodes, train_towns,
                                 seed=args.seed, tasks=tasks, route_length=args.route_length)
    suites.check_new_conditions(specs, every_town)
    settings = runner.run_settings(
        args.suite, args.towns, policy.name, clock, tasks=tasks, episodes_per_task=args.episodes,
        seed=args.seed, dataset=dataset, route_length=args.route_length, **policy_settings,
    )
    gnss = None
    if args.gnss_noise_scale != 1.0:  # runs with the sensors' own noise keep their run.json
        gnss = gnss_lib.scaled(gnss_lib.GnssConfig(), args.gnss_noise_scale)
        settings["gnss_noise_scale"] = args.gnss_noise_scale
    summary = runner.run_benchmark(
        args.out, specs, policy, settings, town_config=town_config, clock=clock,
        batch_size=args.batch_size, videos=args.videos, max_failed_videos=args.failed_videos,
        progress=not args.no_progress, traces=args.traces, gnss=gnss,
    )
    return summary
