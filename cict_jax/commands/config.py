"""`cict config show NAME [--trainer train|train-trajectory]`: every key of a preset with its
type, value, default and help (the keys that ``--set key=value`` accepts)."""

from __future__ import annotations

import argparse


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "config",
        help="show a training preset: every key with its type, value, default and help",
        description=(
            "Print every key of the named preset of `cict train` (or, with --trainer "
            "train-trajectory, of `cict train-trajectory`) with its type, its value in the "
            "preset, the default and what it means. These are the keys `--set key=value` "
            "accepts; values are checked against the types shown."
        ),
    )
    actions = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    show = actions.add_parser("show", help="print the keys of a preset",
                              description="Print the keys of a preset.")
    show.add_argument("name", help="preset name, e.g. tiny, small or paper")
    show.add_argument("--trainer", choices=("train", "train-trajectory"), default="train",
                      help="whose preset (default: train, the hierarchical model)")
    p.set_defaults(func=run)


def format_rows(rows) -> str:
    """(key, type, value, default, help) rows as an aligned text table."""
    table = [("key", "type", "value", "default", "help")]
    table += [(k, t, repr(v), repr(d), h) for k, t, v, d, h in rows]
    widths = [max(len(row[i]) for row in table) for i in range(4)]
    lines = []
    for row in table:
        cells = [row[i].ljust(widths[i]) for i in range(4)]
        lines.append("  ".join(cells) + "  " + row[4])
    return "\n".join(line.rstrip() for line in lines)


def run(args: argparse.Namespace) -> int:
    from cict_jax import config as config_lib

    make = config_lib.preset if args.trainer == "train" else config_lib.trajectory_preset
    print(format_rows(config_lib.describe(make(args.name))))
    return 0
