"""`cict experiment table1|table3|runtime|variance --budget tiny|quick|full --out DIR [--dataset
NAME/CONFIG] [--data-dir D] [--models a,b,...] [--seeds N] [--set key=value ...]`."""

from __future__ import annotations

import argparse
import importlib
from pathlib import Path

from cict_jax.commands import arguments

# Experiment name -> the module of experiments/ that defines its rows (MODELS).
EXPERIMENTS = {
    "table1": "experiments.table1",
    "table3": "experiments.table3",
    "runtime": "experiments.table1",  # times Table I's rows (experiments.runtime)
    "variance": "experiments.variance",
}
BUDGET_NAMES = ("tiny", "quick", "full")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "experiment",
        help="reproduce one of the paper's open-loop tables (comparative study, ablations)",
        description=(
            "Train every model of a table of the paper (table1: the comparative study, "
            "table3: the ablations) with the same data and budget, several seeds each, test "
            "them with the same metrics beside the kinematic baselines and the dynamic window "
            "approach, and write OUT/results.json, OUT/table.md and OUT/predictions.png. "
            "Resumable: finished runs are not trained again. Budgets: tiny (a smoke test on "
            "synthetic_driving/tiny), quick (half-width networks, 300 steps at batch 16), full "
            "(the paper's networks, 1,000 steps at batch 32, 3 seeds). runtime times one plan "
            "of every Table I model at the budget's network size (the paper's appendix "
            "runtime table; no training: --dataset, --seeds and --set do not apply). variance "
            "trains CI+CT and DI+CT and compares the spread of their trajectories with the "
            "data's on the test examples of the left-turn command (OUT/variance.md, .json, "
            ".png; --models does not apply)."
        ),
    )
    p.add_argument("name", choices=sorted(EXPERIMENTS), help="the table")
    p.add_argument("--budget", default="quick", choices=BUDGET_NAMES,
                   help="training budget of every model (default quick)")
    p.add_argument("--out", required=True, type=arguments.output_dir,
                   help="results, tables, figures and the runs' workdirs go here")
    p.add_argument("--dataset", default=None, type=arguments.dataset_name,
                   help="NAME/CONFIG (default: the budget's synthetic_driving config)")
    p.add_argument("--data-dir", default=None, type=arguments.data_dir,
                   help="tfds data dir (a missing synthetic dataset is built)")
    p.add_argument("--models", default=None,
                   help="comma-separated rows to run (default: every row the dataset can feed)")
    p.add_argument("--seeds", type=arguments.positive_int, default=None,
                   help="seeds per learned model (default: 1 for tiny and quick, 3 for full)")
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE",
        help="`cict train-trajectory` config override applied to every learned model after "
        "its own switches (e.g. --set optimizer.learning_rate=1e-3)",
    )
    p.add_argument("--split", default="test", choices=("validation", "test"),
                   help="the split the models are tested on: validation to tune a setting, "
                   "test (the default) for the final table")
    p.add_argument("--command", dest="route_command", default=None,
                   choices=("left", "straight", "right", "follow"),
                   help="variance only: the route command whose examples are compared "
                   "(default left)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cict_jax import config as config_lib
    from experiments import comparative

    table = importlib.import_module(EXPERIMENTS[args.name])
    names = None if args.models is None else [m.strip() for m in args.models.split(",")
                                               if m.strip()]
    if args.route_command is not None and args.name != "variance":
        raise ValueError("--command: only variance compares the examples of one command")
    if args.name == "runtime":
        from experiments import runtime

        given = [flag for flag, value in (("--dataset", args.dataset), ("--seeds", args.seeds),
                                          ("--set", args.set),
                                          ("--split", args.split != "test")) if value]
        if given:
            raise ValueError(f"{', '.join(given)}: runtime trains nothing and reads no data; "
                             "it times fresh networks of the --budget's size")
        runtime.run(table.MODELS, args.out, budget=args.budget, names=names,
                    progress=not args.no_progress)
        print((Path(args.out) / "table.md").read_text(), end="")
        return 0
    if args.name == "variance":
        from experiments import variance

        if names is not None:
            raise ValueError("--models: variance always trains CI+CT and DI+CT")
        variance.run(args.out, budget=args.budget, dataset=args.dataset, data_dir=args.data_dir,
                     seeds=args.seeds, extra=config_lib.parse_overrides(args.set),
                     split=args.split, command=args.route_command or variance.COMMAND,
                     progress=not args.no_progress)
        print((Path(args.out) / "variance.md").read_text(), end="")
        return 0
    comparative.run_table(
        args.name, table.MODELS, args.out, budget=args.budget, dataset=args.dataset,
        data_dir=args.data_dir, names=names, seeds=args.seeds,
        extra=config_lib.parse_overrides(args.set), split=args.split,
        progress=not args.no_progress)
    print((Path(args.out) / "table.md").read_text(), end="")
    return 0
