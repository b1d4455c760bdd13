"""`cict build-dataset NAME[/CONFIG] --data-dir DIR [--manual-dir DIR]`."""

from __future__ import annotations

import argparse
import time

from cict_jax.commands import arguments


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "build-dataset",
        help="build a tfds dataset (array_record files)",
        description=(
            "Build one of the project's tfds datasets into array_record files. Synthetic "
            "datasets are generated; real-data builders read --manual-dir."
        ),
    )
    p.add_argument("dataset", help="dataset name, e.g. toy_trajectories or synthetic_driving")
    p.add_argument("--config", default=None, help="builder config, e.g. tiny, small")
    p.add_argument("--data-dir", default=None, type=arguments.data_dir,
                   help="output directory (default: tfds default)")
    p.add_argument("--manual-dir", default=None, type=arguments.existing_dir,
                   help="folder of manually downloaded data")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from data_pipelines import build

    if args.config is not None:
        name, config = build.split_name(args.dataset)
        configs = [c.name for c in getattr(build.builder_class(name), "BUILDER_CONFIGS", [])]
        if config is not None:
            raise ValueError(f"--config {args.config}: {args.dataset} already names config "
                             f"{config!r}; give one of them")
        if args.config not in configs:
            raise ValueError(f"--config {args.config}: not a config of {name}; expected one of "
                             f"{configs}")
    dataset = args.dataset if args.config is None else f"{args.dataset}/{args.config}"
    start = time.perf_counter()
    builder = build.build(dataset, args.data_dir, args.manual_dir)
    splits = {name: info.num_examples for name, info in builder.info.splits.items()}
    print(
        f"built {dataset} in {time.perf_counter() - start:.1f} s at {builder.data_dir}: "
        + ", ".join(f"{k}={v}" for k, v in sorted(splits.items()))
    )
    return 0
