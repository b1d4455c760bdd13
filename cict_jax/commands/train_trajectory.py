"""`cict train-trajectory --dataset NAME/CONFIG --workdir DIR --steps N [--set key=value ...]`."""

from __future__ import annotations

import argparse
import json


def parse_overrides(pairs: list[str]) -> dict:
    """``["model.activation=relu", "batch_size=8"]`` -> dict with JSON-parsed values."""
    out = {}
    for pair in pairs or []:
        key, sep, value = pair.partition("=")
        if not sep:
            raise ValueError(f"--set {pair!r}: expected key=value")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "train-trajectory",
        help="train the trajectory model (CNN + GRU + neural trajectory) with HOS",
        description=(
            "Train the trajectory generation model on potential maps with high-order "
            "supervision. Resumes from the newest checkpoint in --workdir. Logs JSON lines "
            "(workdir/metrics.jsonl) and TensorBoard events (workdir/tensorboard)."
        ),
    )
    p.add_argument("--dataset", default="toy_trajectories/small", help="NAME/CONFIG")
    p.add_argument("--workdir", required=True, help="checkpoints and logs go here")
    p.add_argument("--steps", type=int, default=None, help="total training steps")
    p.add_argument("--batch-size", type=int, default=None, help="default 32 (paper)")
    p.add_argument("--data-dir", default=None, help="tfds data dir (built if missing)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override, e.g. --set model.activation=relu --set loss.lambda_velocity=1.0",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cict_jax import config as config_lib
    from cict_jax.train import loop

    overrides = {"dataset": args.dataset, **parse_overrides(args.set)}
    if args.steps is not None:
        overrides["num_steps"] = args.steps
    if args.batch_size is not None:
        overrides["batch_size"] = args.batch_size
    config = config_lib.replace(config_lib.TrajectoryTrainConfig(), overrides)
    summary = loop.train_and_evaluate(
        config, args.workdir, data_dir=args.data_dir, progress=not args.no_progress
    )
    print(json.dumps(summary, indent=2))
    return 0
