"""The paper's latency study: closed-loop success rate against planning latency, for the
asynchronous tracker (the trajectory tracked by time, t = t_now - t_start plus the benchmark's
0.3 s preview) and the synchronous point tracker, on NoCrash regular traffic in the training towns.

    python -m experiments.latency_study --workdir runs/cict_drive --episodes 10 \
        --out runs/latency [--latencies 0,100,200,300,400,500] [--suite nocrash --task regular]

Each (tracker, latency) runs as a resumable ``cict drive`` benchmark in ``OUT/<tracker>_<ms>ms``;
the script then writes ``OUT/latency.json`` (success rate, driving score and route completion of
every point) and ``OUT/latency.png`` (success rate and Driving Score vs latency, both curves).
``--policy expert``
is not meaningful here (the expert does not plan); any `cict train` checkpoint is.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

DEFAULT_LATENCIES = (0.0, 100.0, 200.0, 300.0, 400.0, 500.0)


def run_study(
    workdir: str | Path,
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
) -> dict:
    """Runs every (tracker, latency) point; returns ``{tracker: [{latency_ms, success_rate,
    driving_score, route_completion}, ...]}`` and writes the JSON and the figure.

    ``policy``: the planner to study (``closed_loop.policies``, for ``batch_size`` cars);
    default the checkpoint's CICT model, planning in bfloat16. The checkpoint's dataset names
    the training towns either way."""
    from cict_jax.closed_loop import episodes as episodes_lib
    from cict_jax.closed_loop import policies, runner
    from cict_jax.commands.drive import dataset_towns
    from cict_jax.io import checkpoints, files
    from cict_jax.pipeline.checkpoint import check_model_kind, load_cict_checkpoint
    from cict_jax.sim import suites

    out = Path(out)
    policy_settings = {}
    if policy is None:
        config, params, step = load_cict_checkpoint(workdir)
        dataset = config.dataset
        policy = policies.CICTPolicy(config, params, batch_size)  # G's precision: "auto"
        policy_settings = {"precision": policy.precision}
    else:  # the checkpoint names the towns: its config is enough, not its parameters
        step, saved, meta = checkpoints.read_json_items(workdir)
        check_model_kind(workdir, meta, "cict")
        dataset = saved["dataset"]
    if policy.kind != "planner":
        raise ValueError(f"policy: the latency study needs a planner; {policy.name!r} does "
                         "not plan")
    train_towns, every_town, town_config = dataset_towns(dataset)
    specs = suites.episode_specs(suite, "train", episodes, train_towns, seed=seed, tasks=(task,),
                                 route_length=route_length)
    suites.check_new_conditions(specs, every_town)
    curves: dict[str, list[dict]] = {"async": [], "sync": []}
    for tracker in curves:
        for latency in latencies:
            clock = episodes_lib.ClockConfig(latency_ms=float(latency), tracker=tracker)
            settings = runner.run_settings(
                suite, "train", policy.name, clock, tasks=(task,), episodes_per_task=episodes,
                seed=seed, dataset=dataset, route_length=route_length,
                workdir=str(workdir), step=int(step), **policy_settings,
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
    result = {"suite": suite, "task": task, "episodes": episodes, "workdir": str(workdir),
              "step": int(step), "curves": curves}
    files.write_json(out / "latency.json", result)
    write_figure(curves, out / "latency.png", title=f"{suite} {task}, {episodes} episodes")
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
    p.add_argument("--workdir", required=True, help="a `cict train` checkpoint")
    p.add_argument("--out", required=True)
    p.add_argument("--episodes", type=int, default=10, help="episodes per point (default 10)")
    p.add_argument("--latencies", default=",".join(str(int(x)) for x in DEFAULT_LATENCIES))
    p.add_argument("--suite", default="nocrash")
    p.add_argument("--task", default="regular")
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--route-length", type=float, default=None)
    args = p.parse_args(argv)
    try:
        latencies = [float(x) for x in args.latencies.split(",")]
    except ValueError as err:
        p.error(f"--latencies: expected comma-separated milliseconds ({err})")
    result = run_study(args.workdir, args.out, latencies=latencies, episodes=args.episodes,
                       suite=args.suite, task=args.task, batch_size=args.batch_size,
                       seed=args.seed, route_length=args.route_length)
    for tracker, points in result["curves"].items():
        print(tracker, " ".join(f"{p['latency_ms']:.0f}ms:{p['success_rate']:.0f}%"
                                for p in points))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
