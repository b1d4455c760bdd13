"""`cict demo --workdir DIR`: the main job end to end on built-in data."""

from __future__ import annotations

import argparse

from cict_jax.commands import arguments


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "demo",
        help="main job: build the toy dataset, train, evaluate, print the table, write a figure",
        description=(
            "Build toy_trajectories/small if missing, train the trajectory model, evaluate it on "
            "the test split next to the kinematic baselines (constant velocity, constant "
            "acceleration, CTRV, CTRA), print the metrics table and write workdir/trajectories.png."
        ),
    )
    p.add_argument("--workdir", default="runs/demo", type=arguments.output_dir)
    p.add_argument("--steps", type=arguments.positive_int, default=300)
    p.add_argument("--batch-size", type=arguments.positive_int, default=32)
    p.add_argument("--data-dir", default=None, type=arguments.data_dir)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from experiments import toy_trajectory

    toy_trajectory.main(
        args.workdir, steps=args.steps, batch_size=args.batch_size, data_dir=args.data_dir
    )
    return 0
