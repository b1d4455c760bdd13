"""Statistics of a metric over the seeds of an experiment's runs."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def summarize_over_seeds(runs: list[dict], by: str, columns: Sequence[str]
                         ) -> dict[str, dict[str, dict[str, float]]]:
    """``{runs' value of by: {metric: {mean, std, min, max, n}}}`` over the runs sharing that
    value (their seeds), in order of first appearance; each run holds ``metrics``; std with
    ddof 1 (0 for a single run)."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for group in dict.fromkeys(r[by] for r in runs):
        chosen = [r["metrics"] for r in runs if r[by] == group]
        out[group] = {}
        for name in columns:
            values = np.array([m[name] for m in chosen], np.float64)
            out[group][name] = {
                "mean": float(values.mean()),
                "std": float(values.std(ddof=1)) if len(values) > 1 else 0.0,
                "min": float(values.min()),
                "max": float(values.max()),
                "n": len(values),
            }
    return out
