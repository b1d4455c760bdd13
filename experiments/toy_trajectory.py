"""The main job on built-in data: build ``toy_trajectories/small`` if missing, train the
trajectory model, evaluate it on the test split against the kinematic baselines, print
the metrics table (docs/conventions.md, "Metrics") and write a figure.

    cict demo --workdir runs/demo            # or: python -m experiments.toy_trajectory runs/demo

Expect on a 2-core CPU: about 1 minute to build the dataset and ~2.1 s per step at B = 32 (300
steps: ~11 minutes), then the table on stdout, the figure at ``runs/demo/trajectories.png`` and
the metrics in ``runs/demo/eval_test.json``. After 200 steps the model's test ADE was 1.76 m
against 2.02 m for constant velocity (FDE 4.09 vs 5.75 m).
"""

from __future__ import annotations

import sys
from pathlib import Path

from cict_jax import config as config_lib
from cict_jax import metrics, plots
from cict_jax.evaluate import evaluate
from cict_jax.io import files
from cict_jax.pipeline import load_trajectory_checkpoint
from cict_jax.train import loop
from data_pipelines import build

DATASET = "toy_trajectories/small"


def main(workdir: str | Path, *, steps: int = 300, batch_size: int = 32, data_dir=None) -> dict:
    workdir = Path(workdir)
    if not build.is_built(DATASET, data_dir):
        print(f"building {DATASET} ...", flush=True)
        build.build(DATASET, data_dir)
    config = config_lib.replace(
        config_lib.TrajectoryTrainConfig(),
        {
            "dataset": DATASET,
            "num_steps": steps,
            "batch_size": batch_size,
            "eval_every": max(steps // 3, 1),
            "checkpoint_every": max(steps // 3, 1),
        },
    )
    loop.train_and_evaluate(config, workdir, data_dir=data_dir)
    _, params, step = load_trajectory_checkpoint(workdir)
    test = build.data_source(DATASET, "test", data_dir)
    rows = evaluate(params, config, test, batch_size=batch_size, progress=True)
    table = metrics.markdown_table(rows)
    print(f"\n{DATASET} test split, step {step} (S: exact jerk of the neural trajectory)\n")
    print(table)
    files.write_json(workdir / "eval_test.json", {"step": step, "metrics": rows})
    figure = workdir / "trajectories.png"
    plots.trajectory_figure(params, config.model, test, figure)
    print(f"\nfigure: {figure}")
    return rows


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "runs/demo")
