"""`cict eval --workdir DIR [--split test] [--figure PNG]`: the open-loop metrics table."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from cict_jax.commands import arguments

if TYPE_CHECKING:
    from cict_jax.config import TrajectoryConfig


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "eval",
        help="evaluate a trained model: ADE, FDE, E_x, E_y, E_v, S, B_y",
        description=(
            "Evaluate the checkpoint in --workdir on a dataset split. Prints a markdown table (the"
            " model and the kinematic baselines: constant velocity, constant acceleration, CTRV, "
            "CTRA; B_y is the signed mean lateral error, > 0 left of the labels) "
            "and writes it as JSON to workdir/eval_<split>.json; --figure writes predicted vs. "
            "ground-truth trajectories drawn on their potential maps (for a hierarchical model: on"
            " the maps made from G's intention)."
        ),
    )
    p.add_argument("--workdir", required=True, type=arguments.existing_dir)
    p.add_argument("--split", default="test", choices=arguments.SPLITS)
    p.add_argument("--dataset", default=None, type=arguments.dataset_name,
                   help="default: the dataset the model trained on")
    p.add_argument("--data-dir", default=None, type=arguments.data_dir)
    p.add_argument("--batch-size", type=arguments.positive_int, default=32)
    p.add_argument("--limit", type=arguments.positive_int, default=None,
                   help="evaluate the first N examples only")
    p.add_argument("--step", type=arguments.non_negative_int, default=None,
                   help="evaluate this checkpoint step (default: the newest); the table goes "
                   "to workdir/eval_<split>_step<N>.json")
    p.add_argument("--figure", default=None, type=arguments.output_file,
                   help="PNG path for a figure of a few samples")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar (it shows the rate in samples/s on stderr)")
    p.set_defaults(func=run)


def jerk_kind(model: TrajectoryConfig) -> str:
    """How the model row's S is computed, for the table's header."""
    return {"neural": "exact", "polynomial": "analytic (polynomial head)",
            "discrete": "third finite differences (discrete head)"}[model.head]


def table_path(args: argparse.Namespace) -> Path:
    """Where the table is written: workdir/eval_SPLIT.json, or eval_SPLIT_stepN.json for an
    explicit ``--step`` (so that the newest checkpoint's table is not overwritten)."""
    suffix = "" if args.step is None else f"_step{args.step}"
    return Path(args.workdir) / f"eval_{args.split}{suffix}.json"


def run_hierarchical(args: argparse.Namespace) -> int:
    """The hierarchical model (``cict train``): CI+CT, CT on I_gt maps, the kinematic rows,
    plus the intention-mask IoU of G; markdown printed, JSON (and a .md copy) written."""
    from cict_jax import metrics, plots
    from cict_jax.evaluate import evaluate_cict
    from cict_jax.io import files
    from cict_jax.pipeline import load_cict_checkpoint
    from data_pipelines import build

    config, params, step = load_cict_checkpoint(args.workdir, args.step)
    dataset = args.dataset or config.dataset
    source = build.data_source(dataset, args.split, args.data_dir, build_missing=True)
    rows = evaluate_cict(params, config, source, batch_size=args.batch_size, limit=args.limit,
                         progress=not args.no_progress)
    table = metrics.markdown_table(
        rows, names=(*metrics.METRIC_NAMES, *metrics.BIAS_NAMES, "IoU"))
    header = (
        f"{dataset} {args.split}, step {step}, mode {config.mode}; S = mean |jerk| "
        f"({jerk_kind(config.trajectory)} for CICT, analytic for the kinematic rows); B_y = "
        "signed lateral error (> 0: left of the labels); IoU = intention mask of G vs I_gt"
    )
    print(header + "\n")
    print(table)
    result = {
        "dataset": dataset,
        "split": args.split,
        "step": step,
        "mode": config.mode,
        "metrics": rows,
    }
    out = table_path(args)
    files.write_json(out, result)
    files.write_text(out.with_suffix(".md"), header + "\n\n" + table + "\n")
    if args.figure:
        plots.cict_trajectory_figure(params, config, source, args.figure)
        print(f"figure: {args.figure}")
    return 0


def run(args: argparse.Namespace) -> int:
    from cict_jax import pipeline
    from cict_jax.io import files

    # The table goes to workdir/eval_SPLIT.json: a read-only workdir fails now, not after
    # the evaluation.
    files.check_output_dir(args.workdir, "--workdir (eval writes its table there)")

    if pipeline.checkpoint_kind(args.workdir) == pipeline.CICT_MODEL_KIND:
        return run_hierarchical(args)
    from cict_jax import metrics, plots
    from cict_jax.evaluate import evaluate
    from cict_jax.io import files, input_pipeline
    from data_pipelines import build

    config, params, step = pipeline.load_trajectory_checkpoint(args.workdir, args.step)
    dataset = args.dataset or config.dataset
    if input_pipeline.model_features(config.model):  # camera frames, route command
        input_pipeline.check_dataset_features(
            dataset, build.get_builder(dataset, args.data_dir).info.features.keys(),
            config.model)
    source = build.data_source(dataset, args.split, args.data_dir, build_missing=True)
    rows = evaluate(params, config, source, batch_size=args.batch_size, limit=args.limit,
                    progress=not args.no_progress)
    table = metrics.markdown_table(rows, names=(*metrics.METRIC_NAMES, *metrics.BIAS_NAMES))
    print(f"{dataset} {args.split}, step {step}; S = mean |jerk| ({jerk_kind(config.model)} "
          "for CICT, analytic for the kinematic rows); B_y = signed lateral error (> 0: left "
          "of the labels)\n")
    print(table)
    result = {"dataset": dataset, "split": args.split, "step": step, "metrics": rows}
    files.write_json(table_path(args), result)
    if args.figure:
        plots.trajectory_figure(params, config.model, source, args.figure)
        print(f"figure: {args.figure}")
    return 0
