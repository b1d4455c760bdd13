"""The main job of the hierarchical model: build ``synthetic_driving/small`` if missing, train
the ``small`` configuration (G + D + trajectory model, one combined step), evaluate CI+CT on
the test towns next to the trajectory model on I_gt maps and the kinematic baselines,
write figures and print the metrics table (docs/conventions.md, "Metrics").

    cict demo-pipeline --workdir runs/cict_small [--data-dir D] [--steps N] [--mode staged]

Writes: ``workdir/eval_test.json`` and ``.md`` (the table), ``workdir/samples/`` (training
panels: V, R, I, I_gt, C, trajectory), ``workdir/plans/plan_N.png`` (plans on test samples:
the trajectory on C(t0) and in the camera image), logs and checkpoints.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import jax

from cict_jax import config as config_lib
from cict_jax import metrics
from cict_jax.config import preset
from cict_jax.evaluate import evaluate_cict
from cict_jax.io import files
from cict_jax.io.input_pipeline import decode_past_maps
from cict_jax.pipeline import load_cict_checkpoint, planner
from cict_jax.train import loop
from data_pipelines import build


def main(
    workdir: str | Path,
    *,
    data_dir=None,
    steps: int | None = None,
    mode: str = "staged",
    eval_limit: int | None = None,
    num_plans: int = 4,
    drive_episodes: int = 2,
    drive_route_length: float = 150.0,
) -> dict:
    workdir = Path(workdir)
    start = time.perf_counter()
    overrides = {"mode": mode}
    if steps is not None:
        overrides["num_steps"] = steps
    config = config_lib.replace(preset("small"), overrides)
    if not build.is_built(config.dataset, data_dir):
        print(f"building {config.dataset} ...", flush=True)
        build.build(config.dataset, data_dir)
    built = time.perf_counter()
    loop.train_and_evaluate(config, workdir, data_dir=data_dir)
    trained = time.perf_counter()
    config, params, step = load_cict_checkpoint(workdir)
    test = build.data_source(config.dataset, "test", data_dir)
    rows = evaluate_cict(params, config, test, batch_size=config.batch_size, limit=eval_limit,
                         progress=True)
    table = metrics.markdown_table(rows, names=(*metrics.METRIC_NAMES, "IoU"))
    header = (f"{config.dataset} test towns, step {step}, mode {config.mode} (S: exact jerk of "
              "the neural trajectory, analytic for the kinematic rows; IoU: G's intention mask "
              "vs I_gt)")
    print(f"\n{header}\n\n{table}")
    result = {"dataset": config.dataset, "split": "test", "step": step, "mode": config.mode,
              "metrics": rows}
    files.write_json(workdir / "eval_test.json", result)
    files.write_text(workdir / "eval_test.md", f"{header}\n\n{table}\n")
    plan_fn = jax.jit(planner.make_plan_fn(config))
    stride = max(len(test) // max(num_plans, 1), 1)
    for n in range(num_plans):
        ex = test[n * stride]
        past = decode_past_maps(ex)[:-1]
        out = planner.plan_from_sensors(params, config, ex["image"], ex["route_map"],
                                        ex["lidar"], float(ex["v0"]), past_maps=past,
                                        plan_fn=plan_fn)
        label = ex["trajectory"]["positions"][ex["trajectory"]["valid"].astype(bool)]
        files.write_png(workdir / "plans" / f"plan_{n}.png",
                        planner.plan_panel(ex["image"], out, config, label))
    evaluated = time.perf_counter()
    drive = None
    if drive_episodes > 0:
        drive = drive_demo(workdir, config, params, step, episodes=drive_episodes,
                           route_length=drive_route_length)
    end = time.perf_counter()
    timing = {"build_s": built - start, "train_s": trained - built,
              "eval_s": evaluated - trained, "drive_s": end - evaluated, "total_s": end - start}
    print(f"\nfigures: {workdir / 'plans'}, {workdir / 'samples'}\ntimes: "
          + ", ".join(f"{k} {v:.0f}" for k, v in timing.items()))
    return {"metrics": rows, "drive": drive, "timing": timing}


def drive_demo(workdir: Path, config, params, step: int, *, episodes: int,
               route_length: float) -> dict:
    """A few closed-loop episodes of the trained model (NoCrash empty and regular traffic in
    its training towns, shortened routes), with their report and one video in
    ``workdir/drive``; prints the table."""
    from cict_jax.closed_loop import episodes as episodes_lib
    from cict_jax.closed_loop import policies, report, runner
    from cict_jax.commands.drive import dataset_towns
    from cict_jax.sim import suites

    train_towns, every_town, town_config = dataset_towns(config.dataset)
    tasks = ("empty", "regular")
    specs = suites.episode_specs("nocrash", "train", episodes, train_towns, tasks=tasks,
                                 route_length=route_length)
    suites.check_new_conditions(specs, every_town)
    batch = len(specs)
    policy = policies.CICTPolicy(config, params, batch)  # G's precision: "auto"
    clock = episodes_lib.ClockConfig()
    settings = runner.run_settings(
        "nocrash", "train", policy.name, clock, tasks=tasks, episodes_per_task=episodes, seed=0,
        dataset=config.dataset, route_length=route_length, workdir=str(workdir), step=int(step),
        precision=policy.precision,
    )
    summary = runner.run_benchmark(workdir / "drive", specs, policy, settings,
                                   town_config=town_config, clock=clock, batch_size=batch,
                                   videos=1, max_failed_videos=0)
    print(f"\nclosed loop ({workdir / 'drive' / 'report.html'}):\n\n"
          + report.summary_markdown(summary))
    return summary


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "runs/cict_small")
