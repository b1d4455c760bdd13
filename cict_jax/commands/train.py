"""`cict train --config tiny|small|drive|paper --workdir DIR [--set key=value ...]
[--data-dir D]`."""

from __future__ import annotations

import argparse
import json


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "train",
        help="train the hierarchical model (intention GAN + trajectory model)",
        description=(
            "Train G, D and the trajectory model with one combined step (L = L_intadv + L_int + "
            "L_T). Builds a missing synthetic dataset first. Resumes from the newest checkpoint "
            "in --workdir. Logs JSON lines (workdir/metrics.jsonl) and TensorBoard events "
            "(workdir/tensorboard); sample panels go to workdir/samples/."
        ),
    )
    p.add_argument("--config", default="small", help="preset: tiny, small, drive or paper")
    p.add_argument("--workdir", required=True, help="checkpoints, logs and samples go here")
    p.add_argument("--data-dir", default=None, help="tfds data dir (built if missing)")
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE",
        help="config override, e.g. --set mode=end_to_end --set num_steps=200",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cict_jax import config as config_lib
    from cict_jax.cict_config import preset
    from cict_jax.commands.train_trajectory import parse_overrides
    from cict_jax.train import cict_loop

    config = config_lib.replace(preset(args.config), parse_overrides(args.set))
    summary = cict_loop.train_and_evaluate(
        config, args.workdir, data_dir=args.data_dir, progress=not args.no_progress
    )
    print(json.dumps(summary, indent=2))
    return 0
