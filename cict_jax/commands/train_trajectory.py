"""`cict train-trajectory [--preset tiny|small|drive] [--dataset NAME/CONFIG] --workdir DIR
[--steps N] [--batch-size B] [--set key=value ...]`."""

from __future__ import annotations

import argparse
import json

from cict_jax.commands import arguments
from cict_jax.commands.train import add_training_arguments, overrides_from


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "train-trajectory",
        help="train the trajectory model (CNN + GRU + neural trajectory) with HOS",
        description=(
            "Train the trajectory generation model on potential maps with high-order "
            "supervision. Resumes from the newest checkpoint in --workdir. Logs JSON lines "
            "(workdir/metrics.jsonl) and TensorBoard events (workdir/tensorboard); at every "
            "evaluation and at the end, a sample panel (the trajectory on its potential map) "
            "goes to workdir/samples/ and to TensorBoard."
        ),
    )
    from cict_jax import config as config_lib

    add_training_arguments(p, config_lib.TRAJECTORY_PRESETS, "small")
    p.add_argument("--dataset", default=None, type=arguments.dataset_name,
                   help="NAME/CONFIG (default: the preset's)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cict_jax import config as config_lib
    from cict_jax.train import loop

    extra = {} if args.dataset is None else {"dataset": args.dataset}
    config = config_lib.replace(config_lib.trajectory_preset(args.preset),
                                overrides_from(args, **extra), "--set")
    summary = loop.train_and_evaluate(
        config, args.workdir, data_dir=args.data_dir, progress=not args.no_progress
    )
    print(json.dumps(summary, indent=2))
    return 0
