"""`cict export-torch --workdir DIR --out OUT [--step N]`: a checkpoint as the original
release's PyTorch state dicts."""

from __future__ import annotations

import argparse
import json

from cict_jax.commands import arguments


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "export-torch",
        help="export a checkpoint as the original PyTorch release's .pth files",
        description=(
            "Write the checkpoint in --workdir as state dicts of the original release's modules "
            "in --out: g_<step>.pth and d_<step>.pth (hierarchical models) and "
            "model_<step>.pth (the trajectory model, in the original's units: t / 3 s, v0 in "
            "raw m/s, position / 25 m; its unused cnn.bn* entries at PyTorch's initial "
            "values). Trajectory models with an anchor, the relu basis or without v0 have no "
            "counterpart in the original and are refused. Needs PyTorch "
            "(pip install -e '.[torch]')."
        ),
    )
    p.add_argument("--workdir", required=True, type=arguments.existing_dir,
                   help="the checkpoint to export")
    p.add_argument("--out", required=True, type=arguments.output_dir,
                   help="directory for the .pth files")
    p.add_argument("--step", type=arguments.non_negative_int, default=None,
                   help="default: the newest checkpoint")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cict_jax.train.torch_checkpoints import export_torch

    paths = export_torch(args.workdir, args.out, args.step)
    print(json.dumps({part: str(path) for part, path in paths.items()}, indent=2))
    return 0
