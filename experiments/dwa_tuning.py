"""The score weights of CI+DWA (``cict_jax.baselines.dwa``) chosen on a validation split: a
small grid, every point evaluated on the same examples, beside the kinematic rows.

    python -m experiments.dwa_tuning --out runs/dwa_tuning [--dataset synthetic_driving/small] \
        [--split validation] [--data-dir D] [--limit 512] [--grid small|weights] \
        [--points '[{"window_s": 0.1, "w_progress": 0.25}, ...]']

Writes ``OUT/results.json`` (every grid point: its config fields and metrics; the kinematic
rows, constant velocity, constant acceleration, CTRV and CTRA; the dataset, split, limit and
machine) and ``OUT/table.md`` (the grid sorted by ADE, then the kinematic rows). The examples
are decoded once and only their map of t0 is kept, so a grid point costs one planner
compilation plus the planning itself.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json

from cict_jax import metrics as metrics_lib

COLUMNS = ("ADE", "FDE", "E_x", "E_y", "E_v", "S")

# The grid. "small": each weight, and the window, alone around the default (one at a time);
# "weights": the full product of the four weight axes (54 points) at the default window.
WEIGHT_AXES = {
    "w_intention": (0.5, 1.0, 2.0),
    "w_clearance": (0.0, 0.2, 0.5),
    "w_progress": (0.25, 0.5, 1.0),
    "w_smoothness": (0.1, 0.5),
}
WINDOWS_S = (0.1, 0.25, 0.5, 1.0)


def grid(name: str) -> list[dict]:
    """The overrides of ``DWAConfig()`` to try (the default first)."""
    if name == "weights":
        keys = list(WEIGHT_AXES)
        return [dict(zip(keys, values, strict=True))
                for values in itertools.product(*WEIGHT_AXES.values())]
    if name == "small":
        points: list[dict] = [{}]
        for key, values in WEIGHT_AXES.items():
            points += [{key: v} for v in values]
        points += [{"window_s": w} for w in WINDOWS_S]
        unique, seen = [], set()
        for p in points:
            tag = tuple(sorted(dataclasses.asdict(_config(p)).items()))
            if tag not in seen:
                seen.add(tag)
                unique.append(p)
        return unique
    raise ValueError(f"--grid: expected 'small' or 'weights', got {name!r}")


def _config(overrides: dict):
    from cict_jax.baselines.dwa import DWAConfig

    return dataclasses.replace(DWAConfig(), **overrides)


def points_argument(text: str) -> list[dict]:
    """``--points``: a JSON list of objects, each a valid set of DWAConfig overrides."""
    try:
        points = json.loads(text)
    except json.JSONDecodeError as err:
        raise argparse.ArgumentTypeError(f"not JSON ({err})") from None
    if not isinstance(points, list) or not all(isinstance(p, dict) for p in points):
        raise argparse.ArgumentTypeError("expected a JSON list of objects of DWAConfig fields")
    for p in points:
        try:
            _config(p)
        except (TypeError, ValueError) as err:
            raise argparse.ArgumentTypeError(f"{p}: {err}") from None
    return points


def load_batches(source, batch_size: int, limit: int | None) -> list[dict]:
    """The eval batches with only the map of t0 kept (``maps`` (B, 1, H, W))."""
    from cict_jax.io import input_pipeline

    out = []
    for batch in input_pipeline.eval_batches(source, batch_size, limit=limit):
        batch["maps"] = batch["maps"][:, -1:].copy()
        out.append(batch)
    return out


def evaluate_grid(batches: list[dict], points: list[dict], progress: bool = True) -> list[dict]:
    """Each grid point's config and aggregated metrics over ``batches``."""
    from cict_jax.baselines import dwa

    results = []
    for i, overrides in enumerate(points):
        config = _config(overrides)
        rows = [dwa.dwa_metrics(b, config) for b in batches]
        metrics = metrics_lib.aggregate(rows)
        results.append({"overrides": overrides, "config": dataclasses.asdict(config),
                         "metrics": metrics})
        if progress:
            print(f"[{i + 1}/{len(points)}] {overrides or 'default'}: ADE {metrics['ADE']:.3f} "
                  f"FDE {metrics['FDE']:.3f} E_v {metrics['E_v']:.3f}", flush=True)
    return results


def kinematic_rows(batches: list[dict]) -> dict[str, dict[str, float]]:
    """The kinematic baselines' rows on the same examples (constant velocity, ..., CTRA)."""
    from cict_jax.baselines import kinematic

    per_batch = [kinematic.kinematic_metrics(b) for b in batches]
    return {name: metrics_lib.aggregate([b[name] for b in per_batch])
            for name in kinematic.BASELINES}


def markdown(results: list[dict], baselines: dict[str, dict[str, float]]) -> str:
    lines = ["| overrides of DWAConfig() | " + " | ".join(COLUMNS) + " |",
             "|---" * (len(COLUMNS) + 1) + "|"]
    for r in sorted(results, key=lambda r: r["metrics"]["ADE"]):
        name = ", ".join(f"{k}={v}" for k, v in r["overrides"].items()) or "default"
        lines.append(f"| {name} | " + " | ".join(f"{r['metrics'][c]:.3f}" for c in COLUMNS)
                     + " |")
    for name, row in baselines.items():
        lines.append(f"| {name} | " + " | ".join(f"{row[c]:.3f}" for c in COLUMNS) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--dataset", default="synthetic_driving/small")
    parser.add_argument("--split", default="validation")
    parser.add_argument("--data-dir", default=None)
    parser.add_argument("--limit", type=int, default=512)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--grid", default="small", choices=("small", "weights"))
    parser.add_argument("--points", default=None, type=points_argument,
                        help="a JSON list of DWAConfig overrides to try instead of --grid")
    args = parser.parse_args(argv)
    if args.split == "test":
        parser.error("--split: tune on a validation split, not on the test split")

    from cict_jax.benchmarks.common import machine
    from cict_jax.io import files
    from data_pipelines import build

    out = files.check_output_dir(args.out, "--out")
    source = build.data_source(args.dataset, args.split, args.data_dir)
    batches = load_batches(source, args.batch_size, args.limit)
    results = evaluate_grid(batches, args.points if args.points is not None else grid(args.grid))
    baselines = kinematic_rows(batches)
    files.write_json(out / "results.json", {
        "dataset": args.dataset, "split": args.split, "limit": args.limit,
        "grid": args.grid if args.points is None else "points", "machine": machine(),
        "kinematic": baselines, "points": results,
    })
    table = markdown(results, baselines)
    files.write_text(out / "table.md", table)
    print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
