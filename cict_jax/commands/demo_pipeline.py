"""`cict demo-pipeline --workdir DIR`: the hierarchical model's main job end to end."""

from __future__ import annotations

import argparse

from cict_jax.commands import arguments


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "demo-pipeline",
        help="main job of the full pipeline: build synthetic_driving/small, train, evaluate",
        description=(
            "Build synthetic_driving/small if missing, train the `small` configuration of the "
            "hierarchical model, evaluate it on the test towns next to the kinematic baselines "
            "(constant velocity, constant acceleration, CTRV, CTRA), print the table and write "
            "figures "
            "(workdir/plans, workdir/samples), then drive a few closed-loop episodes with it "
            "(workdir/drive: report.html, a video, the table)."
        ),
    )
    p.add_argument("--workdir", default="runs/cict_small", type=arguments.output_dir)
    p.add_argument("--data-dir", default=None, type=arguments.data_dir)
    p.add_argument("--steps", type=arguments.positive_int, default=None,
                   help="default: the small preset's")
    p.add_argument("--mode", default="staged", choices=("staged", "end_to_end"))
    p.add_argument("--eval-limit", type=arguments.positive_int, default=None,
                   help="test examples (default all)")
    p.add_argument("--drive-episodes", type=arguments.non_negative_int, default=2,
                   help="closed-loop episodes per NoCrash task (empty, regular) at the end "
                        "(default 2; 0: none)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from experiments import cict_pipeline

    cict_pipeline.main(args.workdir, data_dir=args.data_dir, steps=args.steps, mode=args.mode,
                       eval_limit=args.eval_limit, drive_episodes=args.drive_episodes)
    return 0
