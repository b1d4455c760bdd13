"""`cict compose --generator DIR --trajectory DIR --out OUT`: a hierarchical checkpoint of one
run's G and another run's trajectory model (``cict_jax.train.compose``)."""

from __future__ import annotations

import argparse
import json

from cict_jax.commands import arguments


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "compose",
        help="G of a `cict train` run + the trajectory model of a `cict train-trajectory` run",
        description=(
            "Write a hierarchical checkpoint made of the intention module (G and D) of the "
            "newest checkpoint of a `cict train` workdir and the trajectory model of the newest "
            "checkpoint of a `cict train-trajectory` workdir, whose model must read potential "
            "maps of the same size. Its config is the first's with the trajectory model, loss "
            "and optimizer of the second; its step is the trajectory model's. `cict drive`, "
            "`cict eval`, `cict plan` and `cict train` (resuming) read it like any workdir."
        ),
    )
    p.add_argument("--generator", required=True, type=arguments.existing_dir,
                   help="a `cict train` workdir (its G and D are used)")
    p.add_argument("--trajectory", required=True, type=arguments.existing_dir,
                   help="a `cict train-trajectory` workdir (its trajectory model is used)")
    p.add_argument("--out", required=True, type=arguments.output_dir,
                   help="the new workdir (missing or empty)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cict_jax.train.compose import compose_checkpoint

    print(json.dumps(compose_checkpoint(args.generator, args.trajectory, args.out), indent=2))
    return 0
