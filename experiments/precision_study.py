"""Does bfloat16 training hold the quality of float32? The hierarchical model's ``small``
preset trained with ``compute_dtype`` float32 and bfloat16 (G, D and the trajectory encoder),
several seeds each, every run evaluated on the test towns.

    python -m experiments.precision_study --out runs/precision [--seeds 3] [--steps 400] \
        [--precisions float32,bfloat16] [--preset small] [--data-dir D] [--eval-limit N]

Each run trains in ``OUT/<precision>_seed<N>`` with ``cict train``'s loop (a finished run is
not trained again: the loop resumes from its last checkpoint) and is evaluated by
``cict_jax.evaluate.evaluate_cict``. Writes ``OUT/results.json`` (one entry per run: the
metrics, the training wall time, the overrides, the dataset and its version, the git commit,
the machine) and ``OUT/table.md`` (mean +- standard deviation and the range over seeds per
precision, and whether each bfloat16 mean lies within the float32 seeds' range). On 2 CPU
cores one ``small`` run is about 7 minutes of training and 1.5 minutes of evaluation.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from experiments.provenance import git_commit
from experiments.seed_stats import summarize_over_seeds

COLUMNS = ("ADE", "FDE", "E_x", "E_y", "E_v", "S", "IoU")
PRECISIONS = ("float32", "bfloat16")


def run_one(out: Path, precision: str, seed: int, *, preset_name: str = "small",
            steps: int | None = None, extra: dict | None = None, data_dir=None,
            eval_limit: int | None = None, progress: bool = True) -> dict:
    """Trains (or resumes) one run and evaluates its last checkpoint on the test split."""
    from cict_jax import config as config_lib
    from cict_jax.config import preset
    from cict_jax.evaluate import evaluate_cict
    from cict_jax.pipeline import load_cict_checkpoint
    from cict_jax.train import loop
    from data_pipelines import build

    overrides = {**(extra or {}), "seed": seed, "intention.compute_dtype": precision,
                 "trajectory.compute_dtype": precision}
    if steps is not None:
        overrides["num_steps"] = steps
    config = config_lib.replace(preset(preset_name), overrides)
    workdir = out / f"{precision}_seed{seed}"
    start = time.perf_counter()
    loop.train_and_evaluate(config, workdir, data_dir=data_dir, progress=progress)
    train_s = time.perf_counter() - start
    config, params, step = load_cict_checkpoint(workdir)
    test = build.data_source(config.dataset, "test", data_dir)
    rows = evaluate_cict(params, config, test, batch_size=config.batch_size, limit=eval_limit,
                         progress=progress)
    return {
        "precision": precision,
        "seed": seed,
        "preset": preset_name,
        "step": int(step),
        "workdir": str(workdir),
        "overrides": overrides,
        "dataset": config.dataset,
        "dataset_version": str(build.get_builder(config.dataset, data_dir).version),
        "train_wall_s": train_s,
        "metrics": rows["CICT (CI+CT)"],
    }


def summarize(runs: list[dict]) -> dict[str, dict[str, dict[str, float]]]:
    """``{precision: {metric: {mean, std, min, max, n}}}`` over the seeds (std with ddof 1; 0 for
    one seed)."""
    return summarize_over_seeds(runs, "precision", COLUMNS)


def within_reference(summary: dict, reference: str = "float32") -> dict[str, dict[str, bool]]:
    """For every other precision and metric: is its mean within the reference seeds' range?"""
    ref = summary.get(reference)
    if ref is None:
        return {}
    return {
        precision: {name: ref[name]["min"] <= stats["mean"] <= ref[name]["max"]
                    for name, stats in rows.items()}
        for precision, rows in summary.items() if precision != reference
    }


def markdown(summary: dict, verdict: dict, runs: list[dict]) -> str:
    lines = ["| precision | seeds | " + " | ".join(COLUMNS) + " | train s / run |",
             "|---" * (len(COLUMNS) + 3) + "|"]
    for precision, rows in summary.items():
        wall = np.mean([r["train_wall_s"] for r in runs if r["precision"] == precision])
        cells = [f"{rows[n]['mean']:.3f} ± {rows[n]['std']:.3f}" for n in COLUMNS]
        lines.append(f"| {precision} | {rows[COLUMNS[0]]['n']} | " + " | ".join(cells)
                     + f" | {wall:.0f} |")
    lines += ["", "Range over seeds (min - max):", "",
              "| precision | " + " | ".join(COLUMNS) + " |", "|---" * (len(COLUMNS) + 1) + "|"]
    for precision, rows in summary.items():
        cells = [f"{rows[n]['min']:.3f} - {rows[n]['max']:.3f}" for n in COLUMNS]
        lines.append(f"| {precision} | " + " | ".join(cells) + " |")
    for precision, flags in verdict.items():
        inside = [n for n, ok in flags.items() if ok]
        outside = [n for n, ok in flags.items() if not ok]
        lines += ["", f"{precision} mean within the float32 range: "
                  f"{', '.join(inside) or 'none'}; outside: {', '.join(outside) or 'none'}."]
    return "\n".join(lines) + "\n"


def run_study(out: str | Path, *, seeds: int = 3, precisions=PRECISIONS, preset_name="small",
              steps: int | None = None, extra: dict | None = None, data_dir=None,
              eval_limit: int | None = None, progress: bool = True) -> dict:
    """Trains and evaluates every (precision, seed); ``extra`` are further config overrides
    (``cict train --set`` keys). Returns what ``results.json`` holds."""
    from cict_jax.benchmarks.common import machine
    from cict_jax.io import files

    for precision in precisions:
        if precision not in PRECISIONS:
            raise ValueError(f"--precisions: unknown precision {precision!r}; expected a "
                             f"comma-separated subset of {', '.join(PRECISIONS)}")
    if seeds < 1:
        raise ValueError(f"--seeds: expected an integer >= 1, got {seeds}")
    out = Path(out)
    runs = [run_one(out, precision, seed, preset_name=preset_name, steps=steps, extra=extra,
                    data_dir=data_dir, eval_limit=eval_limit, progress=progress)
            for precision in precisions for seed in range(seeds)]
    summary = summarize(runs)
    verdict = within_reference(summary)
    result = {"runs": runs, "summary": summary, "within_float32_range": verdict,
              "git_commit": git_commit(), "machine": machine()}
    files.write_json(out / "results.json", result)
    files.write_text(out / "table.md", markdown(summary, verdict, runs))
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--preset", default="small", help="the configuration trained (default small)")
    p.add_argument("--steps", type=int, default=None, help="training steps (default: the preset's)")
    p.add_argument("--precisions", default=",".join(PRECISIONS))
    p.add_argument("--data-dir", default=None)
    p.add_argument("--eval-limit", type=int, default=None, help="test examples (default: all)")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    try:
        result = run_study(args.out, seeds=args.seeds, precisions=args.precisions.split(","),
                           preset_name=args.preset, steps=args.steps, data_dir=args.data_dir,
                           eval_limit=args.eval_limit,
                           progress=not args.no_progress)
    except ValueError as err:
        p.error(str(err))
    print(Path(args.out, "table.md").read_text(), end="")
    return 0 if result["runs"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
