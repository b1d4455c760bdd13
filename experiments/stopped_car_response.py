"""Whether a trajectory model's plans stop for a car standing in the lane, open loop.

Each example of the split gets a car standing on its path ahead, ``gap`` metres from the ego's
front bumper to the car's rear, for each of ``--gaps`` (``data_pipelines.stopped_cars``: the car's
LiDAR returns drawn into every past map, the label re-timed to the expert's braking for it;
a 4.5 x 1.8 x 1.5 m car on the path's centre). For each gap, over the examples moving faster
than ``--min-speed``:

- into car: the fraction of plans whose distance travelled along the path within the 3 s
  horizon exceeds the gap (the plan drives into the car; the expert's never does);
- travelled: the mean distance along the path at the horizon of the plans with the car, of
  the same plans without it, and of the expert's braking label (m);
- speed at 1 s: the same three means of the speed along the path one second in (m/s).

A model that sees the car plans like the expert; one that does not plans as without it.
Examples whose path already holds an obstacle before the car, or that are too fast to stop
within the gap even with the emergency brake, are left out for that gap.

    python -m experiments.stopped_car_response --workdir W [--split validation] \
        [--limit 512] [--gaps 3,6,10,15,20] [--data-dir D] [--out DIR]

Prints a markdown table; ``--out`` writes ``summary.json`` and ``summary.md``. The test split is
for final tables: the default is validation.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

GAPS_M = (3.0, 6.0, 10.0, 15.0, 20.0)
HORIZON_S = 3.0
QUERY_DT = 0.1
MIN_SPEED = 2.0  # m/s


def travelled(positions: np.ndarray) -> np.ndarray:
    """(..., T) distance along a polyline of positions (..., T, 2) from its first point."""
    step = np.hypot(*np.moveaxis(np.diff(positions, axis=-2), -1, 0))
    return np.concatenate([np.zeros(step.shape[:-1] + (1,)), np.cumsum(step, -1)], -1)


def fixed_car(gap: float):
    """The augmentation's config for one car standing ``gap`` metres ahead."""
    from cict_jax.config import StoppedCarConfig

    return StoppedCarConfig(probability=1.0, gap=(gap, gap), lateral=0.0, length=(4.5, 4.5),
                            width=(1.8, 1.8), height=(1.5, 1.5))


def measure(positions_fn: Callable[[dict], np.ndarray], examples: Sequence[dict],
            gaps: Sequence[float] = GAPS_M, frame_interval: float = 0.1,
            min_speed: float = MIN_SPEED, batch_size: int = 32, seed: int = 0) -> dict:
    """The measurements over host ``examples`` (with ``motion_history``);
    ``positions_fn(batch)`` is the plans' positions (B, T, 2) at QUERY_DT, ..., HORIZON_S."""
    from data_pipelines import stopped_cars as augment

    keys = [k for k in examples[0] if k != "motion_history"]
    n_query = int(round(HORIZON_S / QUERY_DT))
    one_s = int(round(1.0 / QUERY_DT)) - 1

    def plans(rows: list[dict]) -> np.ndarray:
        out = []
        for start in range(0, len(rows), batch_size):
            chunk = rows[start:start + batch_size]
            pad = batch_size - len(chunk)
            chunk = chunk + [chunk[-1]] * pad
            batch = {k: np.stack([r[k] for r in chunk]) for k in keys}
            out.append(positions_fn(batch)[:batch_size - pad])
        return np.concatenate(out)

    moving = [ex for ex in examples if float(ex["v0"]) > min_speed]
    if not moving:
        raise ValueError(f"no example moves faster than {min_speed} m/s")
    base = plans(moving)
    zero = np.zeros((len(base), 1, 2))
    base_s = travelled(np.concatenate([zero, base], 1))
    out = {"examples": len(moving), "horizon_s": HORIZON_S, "gaps": {}}
    for gap in gaps:
        config = fixed_car(float(gap))
        rng = np.random.default_rng(seed)
        kept, rows, label_end, label_1s = [], [], [], []
        for i, ex in enumerate(moving):
            aug = augment.add_stopped_car(ex, rng, config, frame_interval)
            if aug is ex:
                continue
            kept.append(i)
            rows.append(aug)
            # the expert's braking: distance along its path at the horizon, exact speed at 1 s
            valid = np.asarray(aug["valid"], bool)
            t = np.asarray(aug["times"], np.float64)[valid]
            along = travelled(np.asarray(aug["positions"], np.float64)[valid])
            label_end.append(np.interp(HORIZON_S, t, along))
            label_1s.append(np.interp(1.0, t, np.hypot(*np.asarray(aug["velocities"])[valid].T)))
        if not rows:
            out["gaps"][f"{gap:g}"] = {"examples": 0}
            continue
        with_car = plans(rows)
        car_s = travelled(np.concatenate([np.zeros((len(rows), 1, 2)), with_car], 1))
        speed = lambda s: (s[:, one_s + 2] - s[:, one_s]) / (2 * QUERY_DT)  # noqa: E731
        out["gaps"][f"{gap:g}"] = {
            "examples": len(rows),
            "into_car": float(np.mean(car_s[:, n_query] > gap)),
            "travelled": {"with_car": float(car_s[:, n_query].mean()),
                          "without_car": float(base_s[kept, n_query].mean()),
                          "expert": float(np.mean(label_end))},
            "speed_1s": {"with_car": float(speed(car_s).mean()),
                         "without_car": float(speed(base_s[kept]).mean()),
                         "expert": float(np.mean(label_1s))},
        }
    return out


def markdown(summary: dict) -> str:
    lines = [f"{summary['examples']} moving examples; a car standing gap m ahead of the "
             "front bumper", "",
             "| gap (m) | examples | plans into the car | travelled in 3 s: plan / plan "
             "without the car / expert (m) | speed at 1 s: the same (m/s) |",
             "|---:|---:|---:|---:|---:|"]
    for gap, row in summary["gaps"].items():
        if not row["examples"]:
            lines.append(f"| {gap} | 0 | | | |")
            continue
        d, v = row["travelled"], row["speed_1s"]
        lines.append(f"| {gap} | {row['examples']} | {100 * row['into_car']:.0f} % | "
                     f"{d['with_car']:.1f} / {d['without_car']:.1f} / {d['expert']:.1f} | "
                     f"{v['with_car']:.1f} / {v['without_car']:.1f} / {v['expert']:.1f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from cict_jax.commands import arguments
    from experiments.lateral_response import float_list, probe_parser, report

    parser = probe_parser(__doc__.splitlines()[0], limit=512)
    parser.add_argument("--gaps", default=",".join(f"{g:g}" for g in GAPS_M),
                        type=lambda s: float_list(s, "--gaps"),
                        help="metres from the front bumper to the car (default 3,6,10,15,20)")
    parser.add_argument("--min-speed", default=MIN_SPEED, type=arguments.positive_float,
                        help="only examples faster than this, m/s (default 2)")
    args = parser.parse_args(argv)
    if any(not g > 0 for g in args.gaps):
        parser.error(f"--gaps: expected distances > 0 m, got {args.gaps}")

    from cict_jax.io import input_pipeline
    from data_pipelines import build
    from experiments.lateral_response import load_trajectory_model, trajectory_position_fn

    model_config, params, step, trained_on = load_trajectory_model(args.workdir)
    if model_config.inputs == "camera":
        parser.error("--workdir: the model reads camera frames, not potential maps")
    dataset = args.dataset or trained_on
    source = build.data_source(dataset, args.split, args.data_dir, build_missing=False)
    examples = []
    for i in range(min(args.limit, len(source))):
        raw = source[i]
        example = input_pipeline.decode_model_example(raw, model_config)
        example["motion_history"] = input_pipeline.decode_motion_history(
            raw, model_config.num_frames)
        examples.append(example)
    times = np.arange(1, int(round(HORIZON_S / QUERY_DT)) + 1) * QUERY_DT
    summary = measure(trajectory_position_fn(model_config, params, times), examples,
                      gaps=args.gaps, frame_interval=model_config.past_frame_interval,
                      min_speed=args.min_speed, batch_size=args.batch_size)
    report(args, step, dataset, summary, markdown(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
