"""Where a trajectory model puts its plans sideways, open loop, on a dataset split.

Four measurements, each at the probe times ``--times`` (default 1, 2, 3 s into the plan), on
the dataset's potential maps (for a hierarchical ``cict train`` model: its trajectory model on
the I_gt maps):

- bias: the mean signed lateral error of the plan against the label (m; > 0: left of it), and
  the mean size of the error. A steady offset of a few tenths of a metre, which E_y cannot tell
  from scatter, is enough to clip parked cars closed loop.
- follow slope: the least-squares slope of the plan's lateral position on the label's. 1: the
  plan goes as far sideways as the expert did; below 1 it pulls back towards straight ahead
  (on states off the expert's path, the recovery is then too weak).
- turns: over the examples whose label ends more than ``--turn-offset`` metres sideways (2 m
  by default: a junction turn or a lane change), the same error signed along the label's turn
  (> 0: the plan is further into the turn than the label, it turns early or cuts the corner;
  < 0: it turns late or wide). Tracked with a preview, a plan that turns early cuts the
  corner closed loop, on the side where the parked cars are for a right turn.
- shift response: every map of an example moved sideways by ``--shifts`` metres (the
  intention and the obstacles move, the car does not; the uncovered strip is 0, no-go). The
  median movement of the plan's lateral position, per shift, and its least-squares slope on the
  shift, the gain (1: the plan moves with the maps; near 0: the model does not see where its
  lane lies).

    python -m experiments.lateral_response --workdir W [--split validation] [--limit 1024] \
        [--data-dir D] [--out DIR]

Prints a markdown table; ``--out`` writes ``summary.json`` and ``summary.md``. Examples whose
labels do not reach the last probe time are left out. The test split is for final tables:
the default is validation.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np

PROBE_TIMES = (1.0, 2.0, 3.0)
SHIFTS_M = (-1.0, -0.5, -0.25, 0.25, 0.5, 1.0)
TURN_OFFSET_M = 2.0  # a label ending further sideways than this is a turn


def shift_cells(metres: float) -> int:
    """A sideways shift in whole map cells (``potential_map.RESOLUTION``); anything else is
    refused."""
    from cict_jax import potential_map as pm

    cells = metres / pm.RESOLUTION
    if abs(cells - round(cells)) > 1e-6:
        raise ValueError(f"--shifts: {metres} m is not a multiple of the map's "
                         f"{pm.RESOLUTION} m cells")
    return int(round(cells))


def shift_maps_sideways(maps: np.ndarray, metres: float) -> np.ndarray:
    """``maps`` (..., H, W) potential maps moved ``metres`` to the left (ego +y; negative: to
    the right), whole cells of ``potential_map.RESOLUTION``; the strip uncovered is 0."""
    from cict_jax import potential_map as pm

    cells = shift_cells(metres)
    if maps.shape[-1] != pm.MAP_WIDTH:
        raise ValueError(f"maps: expected (..., {pm.MAP_HEIGHT}, {pm.MAP_WIDTH}), got "
                         f"{maps.shape}")
    out = np.zeros_like(maps)
    width = maps.shape[-1]
    if abs(cells) >= width:
        return out
    # The map's column grows with ego y (potential_map.ego_to_pixel): left is +columns.
    if cells >= 0:
        out[..., cells:] = maps[..., :width - cells]
    else:
        out[..., :width + cells] = maps[..., -cells:]
    return out


def _slope(x: np.ndarray, y: np.ndarray) -> float:
    """Least-squares slope of y on x (with an intercept); NaN when x does not vary."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    dx = x - x.mean()
    denom = float(np.sum(dx * dx))
    return float(np.sum(dx * (y - y.mean())) / denom) if denom > 0 else float("nan")


def lateral_statistics(plan_y: np.ndarray, label_y: np.ndarray,
                       times: Sequence[float] = PROBE_TIMES) -> dict[str, dict[str, float]]:
    """Per probe time: ``bias`` (mean of plan - label), ``abs_error`` (mean |plan - label|) and
    ``follow_slope`` (slope of plan on label) of lateral positions (N, len(times)), metres."""
    plan_y = np.asarray(plan_y, np.float64)
    label_y = np.asarray(label_y, np.float64)
    if plan_y.shape != label_y.shape or plan_y.shape[-1:] != (len(times),):
        raise ValueError(f"plan_y {plan_y.shape} and label_y {label_y.shape}: expected both "
                         f"(N, {len(times)})")
    error = plan_y - label_y
    return {f"{t:g}": {"bias": float(error[:, j].mean()),
                       "abs_error": float(np.abs(error[:, j]).mean()),
                       "follow_slope": _slope(label_y[:, j], plan_y[:, j])}
            for j, t in enumerate(times)}


def turn_statistics(plan_y: np.ndarray, label_y: np.ndarray, times: Sequence[float],
                    min_offset: float) -> dict:
    """Over the examples whose label at the last probe time lies more than ``min_offset`` m
    sideways, per probe time: the mean lateral positions of the label and of the plan, and of
    their difference, each signed along the label's turn (> 0: into the turn); ``examples``
    counts them (the entries are NaN when there are none)."""
    plan_y = np.asarray(plan_y, np.float64)
    label_y = np.asarray(label_y, np.float64)
    turning = np.abs(label_y[:, -1]) > min_offset
    side = np.sign(label_y[turning, -1])[:, None]
    label, plan = side * label_y[turning], side * plan_y[turning]

    def mean(values, j):
        return float(values[:, j].mean()) if len(values) else float("nan")

    return {"examples": int(turning.sum()), "min_offset": float(min_offset),
            **{f"{t:g}": {"label": mean(label, j), "plan": mean(plan, j),
                          "into_turn": mean(plan - label, j)} for j, t in enumerate(times)}}


def shift_response(moved: dict[float, np.ndarray],
                   times: Sequence[float] = PROBE_TIMES) -> dict[str, dict]:
    """From the plans' lateral movement (N, len(times)) for each map shift (m): per probe
    time, the median movement at each shift and ``gain``, the least-squares slope through 0
    of the movements of every example on the shift."""
    shifts = sorted(moved)
    if not shifts or any(s == 0 for s in shifts):
        raise ValueError(f"shifts: expected non-zero shifts, got {shifts}")
    out = {}
    for j, t in enumerate(times):
        x = np.concatenate([np.full(len(moved[s]), s, np.float64) for s in shifts])
        y = np.concatenate([np.asarray(moved[s], np.float64)[:, j] for s in shifts])
        out[f"{t:g}"] = {"median": {f"{s:g}": float(np.median(moved[s][:, j])) for s in shifts},
                         "gain": float(np.sum(x * y) / np.sum(x * x))}
    return out


def label_lateral(batch: dict, times: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """The labels' lateral positions at ``times`` (B, len(times)), linearly interpolated
    between recorded times, and which rows have valid labels up to the last of them (B,)."""
    label_t = np.asarray(batch["times"], np.float64)
    positions = np.asarray(batch["positions"], np.float64)
    valid = np.asarray(batch["valid"], bool)
    rows = label_t.shape[0]
    y = np.zeros((rows, len(times)))
    keep = np.zeros(rows, bool)
    for b in range(rows):
        t_b = label_t[b][valid[b]]
        if t_b.size < 2 or t_b[0] > 1e-6 or t_b[-1] < max(times) - 1e-6:
            continue
        keep[b] = True
        y[b] = np.interp(times, t_b, positions[b][valid[b], 1])
    return y, keep


def measure(plan_y: Callable[[dict], np.ndarray], batches: Iterable[dict],
            times: Sequence[float] = PROBE_TIMES,
            shifts: Sequence[float] = SHIFTS_M, turn_offset: float = TURN_OFFSET_M) -> dict:
    """The three measurements over ``batches`` (host batches with ``maps``, ``times``,
    ``positions``, ``valid``). ``plan_y(batch)`` is the plans' lateral positions at ``times``
    (B, len(times)) for a host batch."""
    plans, labels, moved = [], [], {float(s): [] for s in shifts}
    for batch in batches:
        label_y, keep = label_lateral(batch, times)
        if not keep.any():
            continue
        base = np.asarray(plan_y(batch), np.float64)
        plans.append(base[keep])
        labels.append(label_y[keep])
        for s in moved:
            shifted = {**batch, "maps": shift_maps_sideways(np.asarray(batch["maps"]), s)}
            moved[s].append(np.asarray(plan_y(shifted), np.float64)[keep] - base[keep])
    if not plans:
        raise ValueError("no example has labels up to the last probe time "
                         f"{max(times)} s")
    plans, labels = np.concatenate(plans), np.concatenate(labels)
    out = {"examples": int(len(plans)), "times": [float(t) for t in times],
           "lateral": lateral_statistics(plans, labels, times),
           "turns": turn_statistics(plans, labels, times, turn_offset)}
    if moved:
        out["shift"] = shift_response({s: np.concatenate(v) for s, v in moved.items()}, times)
    return out


def trajectory_position_fn(model_config, params,
                           times: Sequence[float]) -> Callable[[dict], np.ndarray]:
    """``positions(batch)`` of a trajectory model: its plans' positions at ``times``
    (B, len(times), 2), metres in the ego frame (jit-compiled; one trace per batch size)."""
    import jax
    import jax.numpy as jnp

    from cict_jax.models import trajectory_api as traj
    from cict_jax.models.inputs import batch_command
    from cict_jax.pipeline.predict import batch_from_host

    probe = np.asarray(times, np.float32)

    @jax.jit
    def position(p, host_batch):
        batch = batch_from_host(host_batch)
        conditions = traj.encode_batch(p, batch, model_config)
        query = jnp.broadcast_to(jnp.asarray(probe), (conditions.shape[0], probe.size))
        kin = traj.batch_kinematics(p, conditions, query, model_config, order=1,
                                    command=batch_command(batch, model_config))
        return kin.position

    def positions(batch: dict) -> np.ndarray:
        return np.asarray(position(params, jax.tree.map(jnp.asarray, batch)))

    return positions


def trajectory_plan_fn(model_config, params,
                       times: Sequence[float]) -> Callable[[dict], np.ndarray]:
    """``plan_y(batch)`` of a trajectory model: the lateral positions of its plans at
    ``times`` (B, len(times))."""
    positions = trajectory_position_fn(model_config, params, times)
    return lambda batch: positions(batch)[..., 1]


def load_trajectory_model(workdir: str):
    """(trajectory model config, its params, step, dataset) of a `cict train-trajectory`
    workdir, or of the trajectory model of a `cict train` one."""
    from cict_jax import pipeline

    if pipeline.checkpoint_kind(workdir) == pipeline.CICT_MODEL_KIND:
        config, params, step = pipeline.load_cict_checkpoint(workdir)
        return config.trajectory, params.trajectory, step, config.dataset
    config, params, step = pipeline.load_trajectory_checkpoint(workdir)
    return config.model, params, step, config.dataset


def markdown(summary: dict) -> str:
    times = [f"{t:g}" for t in summary["times"]]
    lines = [f"{summary['examples']} examples; lateral positions in metres, > 0 left", "",
             "| t (s) | bias | abs error | follow slope | shift gain |",
             "|---:|---:|---:|---:|---:|"]
    for t in times:
        row = summary["lateral"][t]
        gain = summary["shift"][t]["gain"] if "shift" in summary else float("nan")
        lines.append(f"| {t} | {row['bias']:+.3f} | {row['abs_error']:.3f} | "
                     f"{row['follow_slope']:.2f} | {gain:.2f} |")
    turns = summary["turns"]
    lines += ["", f"{turns['examples']} turning examples (label ending more than "
              f"{turns['min_offset']:g} m sideways), signed along the turn (> 0: into it):", "",
              "| t (s) | label | plan | plan - label |", "|---:|---:|---:|---:|"]
    for t in times:
        row = turns[t]
        lines.append(f"| {t} | {row['label']:+.3f} | {row['plan']:+.3f} | "
                     f"{row['into_turn']:+.3f} |")
    if "shift" in summary:
        shifts = list(summary["shift"][times[0]]["median"])
        lines += ["", "median movement of the plan (m) per map shift (m):", "",
                  "| t (s) | " + " | ".join(f"{float(s):+g}" for s in shifts) + " |",
                  "|---:|" + "---:|" * len(shifts)]
        for t in times:
            med = summary["shift"][t]["median"]
            lines.append(f"| {t} | " + " | ".join(f"{med[s]:+.3f}" for s in shifts) + " |")
    return "\n".join(lines)


def float_list(text: str, name: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{name}: expected comma-separated numbers, got {text!r}") from None
    if not values:
        raise argparse.ArgumentTypeError(f"{name}: expected at least one number")
    return values


def probe_parser(description: str, limit: int) -> argparse.ArgumentParser:
    """The arguments every open-loop probe of a trajectory model takes: ``--workdir``,
    ``--split``, ``--dataset``, ``--data-dir``, ``--limit`` (default ``limit``),
    ``--batch-size`` and ``--out``."""
    from cict_jax.commands import arguments

    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--workdir", required=True, type=arguments.existing_dir,
                        help="a `cict train` or `cict train-trajectory` workdir")
    parser.add_argument("--split", default="validation", choices=arguments.SPLITS)
    parser.add_argument("--dataset", default=None, type=arguments.dataset_name,
                        help="default: the one the model trained on")
    parser.add_argument("--data-dir", default=None, type=arguments.data_dir)
    parser.add_argument("--limit", type=arguments.positive_int, default=limit,
                        help=f"the first N examples of the split (default {limit})")
    parser.add_argument("--batch-size", type=arguments.positive_int, default=32)
    parser.add_argument("--out", default=None, type=arguments.output_dir)
    return parser


def report(args: argparse.Namespace, step: int, dataset: str, summary: dict,
           table: str) -> dict:
    """Prints a probe's ``table`` and, with ``--out``, writes ``summary.json`` (``summary``
    with the run's workdir, step, dataset and split) and ``summary.md``; returns the JSON."""
    from cict_jax.io import files

    summary = {"workdir": str(args.workdir), "step": int(step), "dataset": dataset,
               "split": args.split, **summary}
    print(f"{dataset} {args.split}, step {step}\n\n{table}")
    if args.out:
        out = Path(args.out)
        files.write_json(out / "summary.json", summary)
        files.write_text(out / "summary.md", table + "\n")
    return summary


def main(argv: list[str] | None = None) -> int:
    from cict_jax.commands import arguments

    parser = probe_parser(__doc__.splitlines()[0], limit=1024)
    parser.add_argument("--times", default=",".join(f"{t:g}" for t in PROBE_TIMES),
                        type=lambda s: float_list(s, "--times"),
                        help="probe times into each plan, s (default 1,2,3)")
    parser.add_argument("--shifts", default=",".join(f"{s:g}" for s in SHIFTS_M),
                        type=lambda s: float_list(s, "--shifts"),
                        help="sideways map shifts, m, multiples of 0.125, non-zero; write "
                             "--shifts=-1,1 when the first is negative "
                             "(default -1,-0.5,-0.25,0.25,0.5,1)")
    parser.add_argument("--turn-offset", default=TURN_OFFSET_M,
                        type=arguments.positive_float,
                        help="a label ending further sideways (m) is a turn (default 2)")
    args = parser.parse_args(argv)
    if any(s == 0 for s in args.shifts):
        parser.error("--shifts: 0 is the unshifted plan; give non-zero shifts")
    if any(not t > 0 for t in args.times):
        parser.error(f"--times: expected times > 0 s, got {args.times}")

    from cict_jax.io import input_pipeline
    from data_pipelines import build

    model_config, params, step, trained_on = load_trajectory_model(args.workdir)
    if model_config.inputs == "camera":
        parser.error("--workdir: the model reads camera frames, not potential maps; the "
                     "shift response needs a model of the maps")
    for s in args.shifts:  # refuse a shift off the map's cells before reading any data
        try:
            shift_cells(s)
        except ValueError as error:
            parser.error(str(error))
    dataset = args.dataset or trained_on
    source = build.data_source(dataset, args.split, args.data_dir, build_missing=False)
    batches = input_pipeline.eval_batches(source, args.batch_size, limit=args.limit,
                                          model=model_config)
    summary = measure(trajectory_plan_fn(model_config, params, args.times), batches,
                      times=args.times, shifts=args.shifts, turn_offset=args.turn_offset)
    report(args, step, dataset, summary, markdown(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

