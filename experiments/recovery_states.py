"""Does the recovery data hold the states a policy fails in? Where the training examples of
``synthetic_driving`` configs lie in lane offset and heading error, beside the states a
closed-loop run reached (its ``cict drive --traces``).

    python -m experiments.recovery_states --configs drive_recovery,drive_drift \
        [--towns 20] [--traces runs/nocrash_train] [--out DIR]

Each config's training drives are recorded again as the build records them (same towns,
routes, traffic, noise; nothing is rendered), and every frame that the build makes an example is
placed by its true pose against the route's lane centre. A trace directory adds a row for the
states of the planning steps of that run. "Drifting outwards" is
``cict_jax.closed_loop.trace.drifting_outwards``: at least 3 m/s, heading 4-15 degrees off the
lane's heading, with the straight-ahead offset in 3 s at least 1 m off and farther out than
the car is. Prints a markdown table; ``--out`` also writes ``recovery_states.json`` and
``recovery_states.md``.
"""

from __future__ import annotations

import argparse
import glob
import json
from pathlib import Path

import numpy as np

OFFSET_BINS = ((0.0, 0.5), (0.5, 1.0), (1.0, 2.0), (2.0, np.inf))  # |lane offset|, m


def example_states(config_name: str, num_towns: int | None = None) -> dict[str, np.ndarray]:
    """(offset m, heading error deg, speed m/s) of every training example of a
    ``synthetic_driving`` config, from ``num_towns`` of its training towns (None: all)."""
    from cict_jax.closed_loop import trace
    from cict_jax.sim import routing
    from data_pipelines.synthetic_driving import synthetic_driving_dataset_builder as sd

    configs = {c.name: c for c in sd.Builder.BUILDER_CONFIGS}
    if config_name not in configs:
        raise ValueError(
            f"--configs: unknown synthetic_driving config {config_name!r}; expected one of "
            f"{sorted(configs)}"
        )
    cfg = configs[config_name]
    towns = dict(cfg.towns)["train"]
    if num_towns is not None:
        if num_towns < 1:
            raise ValueError(f"--towns: expected >= 1, got {num_towns}")
        towns = min(towns, num_towns)
    rows = []
    for town_seed in sd.split_town_seeds("train", towns):
        for drive_index in range(cfg.drives_per_town):
            log, _ = sd.record_task_drive(sd.DriveTask("train", town_seed, drive_index, cfg))
            is_example, _ = sd.example_frames(log.perturbed, cfg.num_frames)
            route = log.route
            for i in np.flatnonzero(is_example):
                pose = log.poses[i]
                _, offset, heading, _ = routing.project(
                    route.points, route.heading, route.s, pose[:2], s_hint=log.route_s[i]
                )
                rows.append((offset, trace.wrap_degrees(pose[2] - heading), log.speeds[i]))
    table = np.array(rows, np.float64).reshape(-1, 3)
    return {"offset": table[:, 0], "heading_error_deg": table[:, 1], "speed": table[:, 2]}


def trace_states(trace_dir: str | Path) -> dict[str, np.ndarray]:
    """The same three columns for every planning step of a ``cict drive --traces`` run
    (``trace_dir`` is its OUT or OUT/traces)."""
    trace_dir = Path(trace_dir)
    if (trace_dir / "traces").is_dir():
        trace_dir = trace_dir / "traces"
    paths = sorted(glob.glob(str(trace_dir / "*.jsonl")))
    if not paths:
        raise FileNotFoundError(
            f"--traces: no trace files (*.jsonl) in {trace_dir}; write them with "
            "`cict drive --traces`"
        )
    rows = []
    for path in paths:
        with open(path) as f:
            for line in f:
                r = json.loads(line)
                if r.get("plan_lane_offset_m") is not None:
                    rows.append((r["lane_offset_m"], r["heading_error_deg"], r["speed"]))
    table = np.array(rows, np.float64).reshape(-1, 3)
    return {"offset": table[:, 0], "heading_error_deg": table[:, 1], "speed": table[:, 2]}


def summarize(states: dict[str, np.ndarray]) -> dict:
    """Counts and shares of a set of states: how many, the share beyond 1 m, and how many
    drift outwards, by |lane offset| bin."""
    from cict_jax.closed_loop import trace

    offset = states["offset"]
    outward = trace.drifting_outwards(offset, states["heading_error_deg"], states["speed"])
    n = len(offset)
    by_bin = {
        f"{lo:g}-{hi:g} m": int(np.sum(outward & (np.abs(offset) >= lo) & (np.abs(offset) < hi)))
        for lo, hi in OFFSET_BINS
    }
    return {
        "states": n,
        "share_offset_over_1m": float(np.mean(np.abs(offset) > 1.0)) if n else 0.0,
        "drifting_outwards": int(outward.sum()),
        "share_drifting_outwards": float(outward.mean()) if n else 0.0,
        "drifting_outwards_by_offset": by_bin,
    }


def markdown(rows: dict[str, dict]) -> str:
    bins = [f"{lo:g}-{hi:g} m" for lo, hi in OFFSET_BINS]
    head = ["states of", "count", "beyond 1 m", "drifting outwards"] + [
        f"of them at {b}" for b in bins
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for name, s in rows.items():
        cells = [name, str(s["states"]), f"{100 * s['share_offset_over_1m']:.1f} %",
                 f"{s['drifting_outwards']} ({100 * s['share_drifting_outwards']:.1f} %)"]
        cells += [str(s["drifting_outwards_by_offset"][b]) for b in bins]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--configs", default="drive_recovery,drive_drift",
                   help="comma-separated synthetic_driving configs")
    p.add_argument("--towns", type=int, default=None, help="training towns per config (all)")
    p.add_argument("--traces", action="append", default=[],
                   help="a `cict drive --traces` OUT directory (repeatable)")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    from cict_jax.io import files

    rows = {}
    for name in [c for c in args.configs.split(",") if c]:
        rows[f"examples of {name}"] = summarize(example_states(name, args.towns))
    for trace_dir in args.traces:
        rows[f"planning steps of {trace_dir}"] = summarize(trace_states(trace_dir))
    table = markdown(rows)
    print(table, end="")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        files.write_json(out / "recovery_states.json", rows)
        files.write_text(out / "recovery_states.md", table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
