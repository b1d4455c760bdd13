"""The paper's appendix figure "Trajectories Distribution with Left Turn Command"
(``cict experiment variance``): one discrete command stands for many different trajectories,
and a model conditioned on the command (DI+CT) learns a narrower spread than the data has,
while the continuous intention (CI+CT) follows it.

    cict experiment variance --budget quick --out runs/variance [--seeds N] [--command left]

Trains CI+CT and DI+CT with :func:`experiments.comparative.run_table` (``OUT/results.json``
and ``OUT/table.md`` are their table on every test example), then takes the test examples
whose route command is ``left`` and writes:

* ``OUT/variance.png``: their ground-truth trajectories, DI+CT's and CI+CT's (first seed),
  overlaid in the ego frame at t0 (x ahead, y to the left);
* ``OUT/variance.json`` and ``OUT/variance.md``: for each of the three, the mean and standard
  deviation of the end point (x, y at the last labelled time) and of the heading change
  there, the spread sqrt(var x + var y) of the end points, and for the two models the mean
  end-point error against the ground truth on these examples.

Needs a dataset with route commands and camera frames (synthetic_driving).
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

MODELS = {
    "CI+CT": {},
    "DI+CT": {"model.inputs": "camera", "model.branches": "command"},
}
COMMAND = "left"


def end_points(positions: np.ndarray, velocities: np.ndarray, valid: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """(N, S, 2) positions and velocities with (N, S) valid -> the (N, 2) end points at each
    trajectory's last valid time and the (N,) heading there (rad, from the velocity)."""
    last = valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1)
    rows = np.arange(len(last))
    end_v = velocities[rows, last]
    return positions[rows, last], np.arctan2(end_v[:, 1], end_v[:, 0])


def spread_stats(ends: np.ndarray, headings: np.ndarray,
                 truth: np.ndarray | None = None) -> dict[str, float]:
    """Mean and standard deviation (ddof 0) of the end points and headings; the spread
    sqrt(var x + var y); with ``truth`` (N, 2) the mean end-point error."""
    out = {
        "end_x_mean": float(ends[:, 0].mean()), "end_x_std": float(ends[:, 0].std()),
        "end_y_mean": float(ends[:, 1].mean()), "end_y_std": float(ends[:, 1].std()),
        "heading_mean": float(headings.mean()), "heading_std": float(headings.std()),
        "spread": float(np.sqrt(ends[:, 0].var() + ends[:, 1].var())),
        "num_samples": int(len(ends)),
    }
    if truth is not None:
        out["end_error"] = float(np.linalg.norm(ends - truth, axis=-1).mean())
    return out


def command_examples(source, command: str, limit: int | None) -> tuple[list[int], dict]:
    """Indices (among the first ``limit``) of the examples with route ``command``, and their
    ground truth: positions, velocities, valid."""
    from cict_jax.config import ROUTE_COMMANDS
    from cict_jax.io.input_pipeline import decode_trajectory_example

    wanted = ROUTE_COMMANDS.index(command)
    indices, truth = [], {"positions": [], "velocities": [], "valid": []}
    for i in range(len(source) if limit is None else min(limit, len(source))):
        example = source[i]
        if int(np.asarray(example["command"])) != wanted:
            continue
        ex = decode_trajectory_example(example)
        indices.append(i)
        for key in truth:
            truth[key].append(np.asarray(ex[key]))
    return indices, {k: np.stack(v) if v else np.zeros((0,)) for k, v in truth.items()}


def markdown(result: dict) -> str:
    lines = [f"Test examples with the route command `{result['command']}` "
             f"({result['num_samples']} of {result['dataset']}); end point at the last "
             "labelled time, ego frame at t0 (x ahead, y left), mean ± std over the examples.",
             "", "| trajectories | end x (m) | end y (m) | heading (deg) | spread (m) | "
             "end-point error (m) |", "|---|---|---|---|---|---|"]
    for name, s in result["rows"].items():
        error = f"{s['end_error']:.2f}" if "end_error" in s else "-"
        lines.append(
            f"| {name} | {s['end_x_mean']:.2f} ± {s['end_x_std']:.2f} | "
            f"{s['end_y_mean']:.2f} ± {s['end_y_std']:.2f} | "
            f"{np.degrees(s['heading_mean']):.1f} ± {np.degrees(s['heading_std']):.1f} | "
            f"{s['spread']:.2f} | {error} |")
    return "\n".join(lines) + "\n"


def figure(curves: dict[str, dict[str, np.ndarray]], valid: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cict_jax.io import files

    fig, axes = plt.subplots(1, len(curves), figsize=(3.6 * len(curves), 4.2), sharex=True,
                             sharey=True, squeeze=False)
    for ax, (name, curve) in zip(axes[0], curves.items(), strict=True):
        for positions, mask in zip(curve["positions"], valid, strict=True):
            ax.plot(-positions[mask, 1], positions[mask, 0], "-", lw=0.6, alpha=0.35)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("-y (m, right)")
        ax.set_aspect("equal")
    axes[0, 0].set_ylabel("x (m, ahead)")
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90)
    plt.close(fig)
    files.write_bytes(path, buffer.getvalue())


def run(out: str | Path, *, budget: str = "quick", dataset: str | None = None,
        data_dir=None, seeds: int | None = None, extra: dict[str, Any] | None = None,
        split: str = "test", command: str = COMMAND, progress: bool = True) -> dict:
    """Trains CI+CT and DI+CT (resumable), then measures their spread on the examples of
    ``split`` with the route ``command`` (default left); returns what ``variance.json``
    holds."""
    from cict_jax.config import ROUTE_COMMANDS

    if command not in ROUTE_COMMANDS:
        raise ValueError(f"--command: expected one of {', '.join(ROUTE_COMMANDS)}, got "
                         f"{command!r}")
    from cict_jax.io import files
    from data_pipelines import build
    from experiments import comparative

    table = comparative.run_table("variance", MODELS, out, budget=budget, dataset=dataset,
                                  data_dir=data_dir, names=list(MODELS), seeds=seeds,
                                  extra=extra, split=split, figure_samples=0,
                                  progress=progress)
    out = Path(out)
    source = build.data_source(table["dataset"], split, data_dir)
    limit = comparative.BUDGETS[budget].test_limit
    indices, truth = command_examples(source, command, limit)
    if not indices:
        raise ValueError(f"{table['dataset']} {split}: no example with the route command "
                         f"{command!r} among the first {limit or len(source)}")
    valid = truth["valid"].astype(bool)
    true_ends, true_heading = end_points(truth["positions"], truth["velocities"], valid)
    rows = {"dataset": spread_stats(true_ends, true_heading)}
    curves = {"dataset": truth}
    firsts = {}
    for entry in table["runs"]:
        firsts.setdefault(entry["model"], entry)
    for name in ("DI+CT", "CI+CT"):
        predicted = comparative.predict_examples(firsts[name]["workdir"], source, indices)
        ends, heading = end_points(predicted["positions"], predicted["velocities"], valid)
        rows[name] = spread_stats(ends, heading, true_ends)
        curves[name] = predicted
    result = {"command": command, "dataset": table["dataset"], "split": split,
              "num_samples": len(indices), "budget": budget, "rows": rows,
              "git_commit": table["git_commit"], "machine": table["machine"]}
    files.write_json(out / "variance.json", result)
    files.write_text(out / "variance.md", markdown(result))
    figure(curves, valid, out / "variance.png")
    return result
