"""`cict train --preset tiny|small|drive|paper --workdir DIR [--steps N] [--batch-size B]
[--set key=value ...] [--data-dir D]`."""

from __future__ import annotations

import argparse
import json

from cict_jax.commands import arguments


def add_training_arguments(p: argparse.ArgumentParser, presets: dict, default: str) -> None:
    """The arguments both trainers share (``presets``: the trainer's named configurations)."""
    names = ", ".join(presets)
    p.add_argument("--preset", default=default, type=arguments.preset_of(presets),
                   help=f"named configuration: {names} (`cict config show NAME` lists its keys)")
    p.add_argument("--workdir", required=True, type=arguments.output_dir,
                   help="checkpoints, logs and samples go here")
    p.add_argument("--data-dir", default=None, type=arguments.data_dir,
                   help="tfds data dir (built if missing)")
    p.add_argument("--steps", type=arguments.positive_int, default=None,
                   help="total training steps (num_steps)")
    p.add_argument("--batch-size", type=arguments.positive_int, default=None,
                   help="global batch (batch_size)")
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE",
        help="config override, checked against the key's type, e.g. --set num_steps=200 "
        "(`cict config show NAME` lists the keys)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def overrides_from(args: argparse.Namespace, **extra: str) -> dict:
    """The config overrides of the shared arguments: ``extra`` first, then --steps,
    --batch-size, then every --set (the last word)."""
    from cict_jax import config as config_lib

    overrides: dict = dict(extra)
    if args.steps is not None:
        overrides["num_steps"] = args.steps
    if args.batch_size is not None:
        overrides["batch_size"] = args.batch_size
    overrides.update(config_lib.parse_overrides(args.set))
    return overrides


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "train",
        help="train the hierarchical model (intention GAN + trajectory model)",
        description=(
            "Train G, D and the trajectory model with one combined step (L = L_intadv + L_int + "
            "L_T). Builds a missing synthetic dataset first. Resumes from the newest checkpoint "
            "in --workdir. Logs JSON lines (workdir/metrics.jsonl) and TensorBoard events "
            "(workdir/tensorboard); sample panels go to workdir/samples/ and to TensorBoard "
            "(image samples/panel of the validation run)."
        ),
    )
    from cict_jax import config as config_lib

    add_training_arguments(p, config_lib.PRESETS, "small")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cict_jax import config as config_lib
    from cict_jax.train import loop

    config = config_lib.replace(config_lib.preset(args.preset), overrides_from(args), "--set")
    summary = loop.train_and_evaluate(
        config, args.workdir, data_dir=args.data_dir, progress=not args.no_progress
    )
    print(json.dumps(summary, indent=2))
    return 0
