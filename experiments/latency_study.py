"""The paper's latency study: closed-loop success rate against planning latency, for the
asynchronous tracker (the trajectory tracked by time, t = t_now - t_start plus the benchmark's
0.3 s preview) and the synchronous point tracker, on NoCrash regular traffic in the training towns.

    python -m experiments.latency_study --workdir runs/cict_drive --episodes 10 \
        --out runs/latency [--latencies 0,100,200,300,400,500] [--suite nocrash --task regular]

Each (tracker, latency) runs as a resumable ``cict drive`` benchmark in ``OUT/<tracker>_<ms>ms``;
the script then writes ``OUT/latency.json`` (success rate, driving score and route completion of
every point) and ``OUT/latency.png`` (success rate and Driving Score vs latency, both curves).
``--policy expert_plan`` (no ``--workdir``; ``--dataset`` names the towns) studies the runtime
with an ideal planner, the expert's own future: what the trackers lose to latency when the
plans are perfect. ``--policy expert`` is not meaningful here (the expert does not plan).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

DEFAULT_LATENCIES = (0.0, 100.0, 200.0, 300.0, 400.0, 500.0)


def run_study(
    workdir: str | Path | None,
    out: str | Path,
    *,
    latencies=DEFAULT_LATENCIES,
    episodes: int = 10,
    suite: str = "nocrash",
    task: str = "regular",
    batch_size: int = 8,
    seed: int = 0,
    route_length: float | None = None,
    progress: bool = True,
    policy: Any = None,
    dataset: str | None = None,
    preview_s: float | None = None,
) -> dict:
    """Runs every (tracker, latency) point; returns ``{"curves": {tracker: [{latency_ms,
    success_rate, driving_score, route_completion}, ...]}, ...}`` and writes the JSON and the
    figure.

    Args:
      workdir: a `cict train` checkpoint; None only with a ``policy`` (its towns are then
        ``dataset``'s).
      policy: the planner to study (``closed_loop.policies``, for ``batch_size`` cars);
        default the checkpoint's CICT model (G's precision "auto").
      dataset: the synthetic_driving config whose training towns are driven (default: the
        checkpoint's, or synthetic_driving/small).
      preview_s: the asynchronous tracker's preview (default the benchmark's 0.3 s; 0 is the
        paper's tracking by time exactly). The synchronous tracker reads one look-ahead point
        and has no preview.
    """
    from cict_jax.closed_loop import episodes as episodes_lib
    from cict_jax.closed_loop import policies, runner
    from cict_jax.commands.drive import dataset_towns
    from cict_jax.control import controller as controller_lib
    from cict_jax.io import checkpoints, files
    from cict_jax.pipeline.checkpoint import check_model_kind, load_cict_checkpoint
    from cict_jax.sim import suites

    out = Path(out)
    preview = episodes_lib.DRIVE_PREVIEW_S if preview_s is None else float(preview_s)
    if not preview >= 0:  # NaN too
        raise ValueError(f"preview_s: expected >= 0 seconds, got {preview_s}")
    policy_settings: dict[str, Any] = {}
    step = None
    model_dataset = None
    if policy is None:
        if workdir is None:
            raise ValueError("workdir: a `cict train` checkpoint is needed to study the CICT "
                             "model (or pass another planner as policy)")
        config, params, step = load_cict_checkpoint(workdir)
        model_dataset = config.dataset
        policy = policies.CICTPolicy(config, params, batch_size)  # G's precision: "auto"
        policy_settings = {"precision": policy.precision}
    elif workdir is not None:  # the checkpoint names the towns: its config, not its parameters
        step, saved, meta = checkpoints.read_json_items(workdir)
        check_model_kind(workdir, meta, "cict")
        model_dataset = saved["dataset"]
    if policy.kind != "planner":
        raise ValueError(f"policy: the latency study needs a planner; {policy.name!r} does "
                         "not plan")
    dataset = dataset or model_dataset or "synthetic_driving/small"
    if workdir is not None:
        policy_settings.update(workdir=str(workdir), step=int(step))
    train_towns, every_town, town_config = dataset_towns(dataset)
    specs = suites.episode_specs(suite, "train", episodes, train_towns, seed=seed, tasks=(task,),
                                 route_length=route_length)
    suites.check_new_conditions(specs, every_town)
    curves: dict[str, list[dict]] = {"async": [], "sync": []}
    for tracker in curves:
        for latency in latencies:
            clock = episodes_lib.ClockConfig(
                latency_ms=float(latency), tracker=tracker,
                controller=controller_lib.ControllerConfig(preview=preview),
            )
            settings = runner.run_settings(
                suite, "train", policy.name, clock, tasks=(task,), episodes_per_task=episodes,
                seed=seed, dataset=dataset, route_length=route_length, **policy_settings,
            )
            summary = runner.run_benchmark(
                out / f"{tracker}_{int(latency)}ms", specs, policy, settings,
                town_config=town_config, clock=clock, batch_size=batch_size, videos=0,
                max_failed_videos=0, progress=progress,
            )
            row = summary["tasks"][task]
            curves[tracker].append({
                "latency_ms": float(latency),
                "success_rate": row["success_rate"],
                "driving_score": row["driving_score"],
                "route_completion": row["route_completion"],
            })
    result = {"suite": suite, "task": task, "episodes": episodes, "policy": policy.name,
              "dataset": dataset, "preview_s": preview,
              "workdir": None if workdir is None else str(workdir),
              "step": None if step is None else int(step), "curves": curves}
    files.write_json(out / "latency.json", result)
    write_figure(curves, out / "latency.png",
                 title=f"{suite} {task}, {episodes} episodes, {policy.name}")
    return result


def write_figure(curves: dict, path: Path, title: str = "") -> None:
    """Success rate (%) and Driving Score against latency (ms), one line per tracker (with few
    episodes per point the success rate moves in coarse steps; the Driving Score shows the
    trend between them)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    labels = {"async": "asynchronous (track by time)", "sync": "synchronous (point tracking)"}
    for ax, key, name in zip(axes, ("success_rate", "driving_score"),
                             ("success rate (%)", "Driving Score"), strict=True):
        for tracker, points in curves.items():
            ax.plot([p["latency_ms"] for p in points], [p[key] for p in points], "o-",
                    label=labels.get(tracker, tracker))
        ax.set_xlabel("planning latency (ms)")
        ax.set_ylabel(name)
        ax.set_ylim(-2, 102)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--workdir", default=None, help="a `cict train` checkpoint (policy cict)")
    p.add_argument("--policy", default=None, choices=("cict", "expert_plan", "constant_velocity"),
                   help="the planner (default cict with --workdir; expert_plan: the expert's "
                        "own 3 s future, an ideal planner that isolates the tracker)")
    p.add_argument("--dataset", default=None,
                   help="synthetic_driving config whose training towns are driven (default: "
                        "the checkpoint's, or synthetic_driving/small)")
    p.add_argument("--out", required=True)
    p.add_argument("--episodes", type=int, default=10, help="episodes per point (default 10)")
    p.add_argument("--latencies", default=",".join(str(int(x)) for x in DEFAULT_LATENCIES))
    p.add_argument("--suite", default="nocrash")
    p.add_argument("--task", default="regular")
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--route-length", type=float, default=None)
    p.add_argument("--preview-s", type=float, default=None,
                   help="the async tracker's preview (default 0.3; 0: tracking by time exactly)")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    try:
        latencies = [float(x) for x in args.latencies.split(",")]
    except ValueError as err:
        p.error(f"--latencies: expected comma-separated milliseconds ({err})")
    kind = args.policy or ("cict" if args.workdir else None)
    if kind is None:
        p.error("--policy: required without --workdir (cict, expert_plan, constant_velocity)")
    if kind == "cict" and not args.workdir:
        p.error("--policy cict: needs --workdir with a `cict train` checkpoint")
    from cict_jax.closed_loop import policies

    policy = {
        "cict": lambda: None,
        "expert_plan": lambda: policies.ExpertPlanPolicy(args.batch_size),
        "constant_velocity": lambda: policies.ConstantVelocityPolicy(args.batch_size),
    }[kind]()
    result = run_study(args.workdir, args.out, latencies=latencies, episodes=args.episodes,
                       suite=args.suite, task=args.task, batch_size=args.batch_size,
                       seed=args.seed, route_length=args.route_length, policy=policy,
                       dataset=args.dataset, preview_s=args.preview_s,
                       progress=not args.no_progress)
    for tracker, points in result["curves"].items():
        print(tracker, " ".join(f"{p['latency_ms']:.0f}ms:{p['success_rate']:.0f}%"
                                for p in points))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
