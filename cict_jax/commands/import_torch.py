"""`cict import-torch [--generator G.pth] [--trajectory MODEL.pth] [--discriminator D.pth]
--workdir DIR [--config paper] [--set key=value ...]`: the original release's PyTorch weights
as a checkpoint that every command loads."""

from __future__ import annotations

import argparse
import json

from cict_jax import config as config_lib
from cict_jax.commands import arguments


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "import-torch",
        help="import the original PyTorch release's g_*.pth / model_*.pth weights",
        description=(
            "Write the original release's weights (torch.save(model.state_dict()) files: the "
            "generator g_*.pth, the trajectory model model_*.pth, optionally the "
            "discriminator d_*.pth) as a checkpoint at step 0 in the new directory --workdir, "
            "with the config beside it, so that `cict eval`, `cict plan`, `cict drive` and "
            "cict_jax.load read it like a trained one (and `cict train` fine-tunes it). A "
            "generator gives a hierarchical checkpoint (a trajectory model without a file "
            "starts from the seed), a trajectory model alone a trajectory checkpoint. Bare "
            "state dicts, {'state_dict': ...} wrappers and DataParallel 'module.' names are "
            "accepted; the original's unused cnn.bn* entries are dropped. Its units (t / 3 s, "
            "v0 in raw m/s, position / 25 m) are folded into the weights, so the imported "
            "model computes the original's trajectory. Needs PyTorch "
            "(pip install -e '.[torch]')."
        ),
    )
    p.add_argument("--generator", default=None, type=arguments.input_file,
                   help="the original's G state dict, g_*.pth")
    p.add_argument("--trajectory", default=None, type=arguments.input_file,
                   help="the original's trajectory model state dict, model_*.pth")
    p.add_argument("--discriminator", default=None, type=arguments.input_file,
                   help="the original's D state dict, d_*.pth (with --generator; default: D "
                   "starts from the seed)")
    p.add_argument("--workdir", required=True, type=arguments.output_dir,
                   help="new (or empty) directory to write")
    p.add_argument("--config", default="paper", type=arguments.preset_of(config_lib.PRESETS),
                   help="`cict train` preset giving the network sizes (default: paper, the "
                   "original's)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override (trajectory.* with a generator, model.* for a "
                   "trajectory model alone), e.g. dataset=synthetic_driving/small")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cict_jax.train.torch_checkpoints import import_torch

    summary = import_torch(
        args.workdir,
        generator=args.generator,
        trajectory=args.trajectory,
        discriminator=args.discriminator,
        preset=args.config,
        overrides=config_lib.parse_overrides(args.set),
        where="--set",
    )
    if summary["dropped"]:
        print(f"note: dropped {len(summary['dropped'])} entries of batch norms that the "
              f"original never applies: {', '.join(summary['dropped'])}")
    for part in summary["initialised"]:
        print(f"note: no file for the {part}; it starts from the config's seed")
    print(json.dumps(summary, indent=2))
    return 0
