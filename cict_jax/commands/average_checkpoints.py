"""`cict average-checkpoints --workdir DIR (--last N | --steps A,B,...) --out OUT`: the mean of
a run's checkpoints as a new workdir (``cict_jax.train.averaging``)."""

from __future__ import annotations

import argparse
import json

from cict_jax.commands import arguments


def _steps(text: str) -> list[int]:
    try:
        steps = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated checkpoint steps, got {text!r}") from None
    if len(steps) < 2 or min(steps) < 0:
        raise argparse.ArgumentTypeError(
            f"expected at least two comma-separated steps >= 0, got {text!r}")
    return steps


_at_least_two = arguments.bounded(arguments.integer, lambda v: v >= 2, "expected an integer >= 2",
                                  "An integer >= 2 (checkpoints to average).")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "average-checkpoints",
        help="average the weights of a run's last checkpoints into a new workdir",
        description=(
            "Write the mean of the parameters of several checkpoints of one run (G, D and the "
            "trajectory model, or the trajectory model alone) as a new workdir with one "
            "checkpoint at the newest chosen step; the optimizer state is that step's. With a "
            "constant learning rate the average of the last checkpoints is steadier than any "
            "one of them (stochastic weight averaging). Keep enough checkpoints while "
            "training: --set max_to_keep=N. `cict eval`, `cict drive` and `cict plan` read "
            "the output like any workdir."
        ),
    )
    p.add_argument("--workdir", required=True, type=arguments.existing_dir,
                   help="the training workdir whose checkpoints are averaged")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--last", type=_at_least_two, help="average the N newest checkpoints")
    which.add_argument("--steps", type=_steps, help="comma-separated checkpoint steps")
    p.add_argument("--out", required=True, type=arguments.output_dir,
                   help="the new workdir (missing or empty)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cict_jax.train.averaging import average_checkpoints

    summary = average_checkpoints(args.workdir, args.out, steps=args.steps, last=args.last)
    print(json.dumps(summary, indent=2))
    return 0
