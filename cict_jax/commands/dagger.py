"""`cict dagger --workdir BASE --out DIR --iterations N --steps K --episodes E`: DAgger
iterations from a trained model, each the documented sequence of commands run for you.

Iteration i (1..N), with model 0 = BASE:

1. model i-1 drives the NoCrash training-town episodes with every frame relabelled by the
   expert (``cict collect-takeovers --relabel``) into ``DIR/collections/iter<i>``;
2. ``synthetic_driving/<--dataset-config>`` (default ``drive_relabel``: the recovery drives
   plus every collection so far) is built into ``DIR/data/iter<i>`` with
   ``--manual-dir DIR/collections``;
3. model i = a copy of model i-1 (``DIR/models/iter<i>``), trained K more steps on it (with
   ``--lr-decay cosine`` the learning rate falls from its full value to 0 over those K steps,
   so every iteration ends on a settled model: at a constant rate the lateral offset of the
   plans wanders by tenths of a metre from one checkpoint to the next). With ``--retrain
   trajectory`` instead, a new trajectory model is trained alone, from scratch, K steps on
   the build's I_gt maps (``DIR/trajectories/iter<i>``; the base's trajectory architecture,
   loss, optimizer, batch size and seed; about ten times faster per step than the
   hierarchical model) and model i is BASE's G and D with it (``cict compose``);
4. with ``--drive-episodes M``, model i drives the NoCrash benchmark (M episodes a task,
   training towns; ``DIR/drives/iter<i>``; BASE too, as ``DIR/drives/base``).

Each stage's result goes into ``DIR/dagger.json`` as it finishes, and ``DIR/dagger.md`` holds
one row per model. A killed run resumes at the stage it was in (the collection, the build and
the training resume themselves); a finished run given more ``--iterations`` goes on. The
build of iteration i-1 is deleted once model i is trained (``--keep-datasets`` keeps it).
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path
from typing import Any

from cict_jax.commands import arguments
from cict_jax.commands import drive as drive_command

STATE_FILE = "dagger.json"
TABLE_FILE = "dagger.md"
# Settings a resumed run must share with the run in its directory.
_RUN_KEYS = ("base", "steps", "episodes", "tasks", "seed", "route_length", "dataset_config",
             "precision", "batch_size", "drive_episodes", "lr_decay", "retrain", "stopped_cars")
# What a run directory written before a setting existed had.
_SETTING_HISTORY = {"lr_decay": "constant", "retrain": "chain", "stopped_cars": 0.0}
LR_DECAYS = ("constant", "cosine")
RETRAINS = ("chain", "trajectory")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "dagger",
        help="DAgger iterations: collect relabelled drives, rebuild, train, evaluate",
        description=__doc__.split("\n\n", 1)[1].strip(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--workdir", required=True, type=arguments.existing_dir,
                   help="the base model: a `cict train` workdir (it is copied, not changed)")
    p.add_argument("--out", required=True, type=arguments.output_dir, help="output directory")
    p.add_argument("--iterations", type=arguments.positive_int, default=2,
                   help="DAgger iterations (default 2)")
    p.add_argument("--steps", type=arguments.positive_int, default=500,
                   help="training steps added by each iteration (default 500)")
    p.add_argument("--episodes", type=arguments.positive_int, default=5,
                   help="collected episodes per NoCrash task and iteration (default 5)")
    p.add_argument("--tasks", default=None,
                   help="comma-separated NoCrash tasks to collect (default all)")
    p.add_argument("--seed", type=arguments.positive_int, default=1,
                   help="episode seed of the collections, >= 1 (default 1: every iteration "
                        "drives the same episodes)")
    p.add_argument("--route-length", type=drive_command._route_length, default=None,
                   help="metres of every collected route (default: the tasks')")
    p.add_argument("--dataset-config", default="drive_relabel",
                   help="the synthetic_driving config built from the collections (default "
                        "drive_relabel; tiny_relabel for a tiny model)")
    p.add_argument("--drive-episodes", type=arguments.non_negative_int, default=0,
                   help="NoCrash episodes per task each model drives after training, training "
                        "towns (default 0: none)")
    p.add_argument("--batch-size", type=arguments.positive_int, default=8,
                   help="cars driven in lockstep")
    p.add_argument("--precision", default="auto", choices=arguments.PRECISIONS,
                   help="G's compute dtype while driving (as `cict drive --precision`)")
    p.add_argument("--lr-decay", default="constant", choices=LR_DECAYS,
                   help="learning rate within each iteration's steps: constant (default; "
                        "the chain keeps the base model's schedule) or cosine (from the full "
                        "rate to 0)")
    p.add_argument("--retrain", default="chain", choices=RETRAINS,
                   help="chain (default): model i is model i-1 trained --steps more steps; "
                        "trajectory: the base's G with a trajectory model trained alone, "
                        "from scratch, --steps steps on the build")
    p.add_argument("--stopped-cars", default=0.0, type=arguments.fraction,
                   help="--retrain trajectory: the fraction of training examples given a car "
                        "standing on the path ahead, the label braking for it "
                        "(TrajectoryTrainConfig.stopped_cars; default 0: none)")
    p.add_argument("--keep-datasets", action="store_true",
                   help="keep every iteration's build (each is several GB at drive_relabel)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    state = run_dagger(
        args.workdir, args.out, iterations=args.iterations, steps=args.steps,
        episodes=args.episodes, tasks=args.tasks, seed=args.seed, route_length=args.route_length,
        dataset_config=args.dataset_config, drive_episodes=args.drive_episodes,
        batch_size=args.batch_size, precision=args.precision, lr_decay=args.lr_decay,
        retrain=args.retrain, stopped_cars=args.stopped_cars,
        keep_datasets=args.keep_datasets,
        progress=not args.no_progress,
    )
    print(table_markdown(state))
    return 0


def run_dagger(
    base: str | Path,
    out: str | Path,
    *,
    iterations: int,
    steps: int,
    episodes: int,
    tasks: str | None = None,
    seed: int = 1,
    route_length: float | None = None,
    dataset_config: str = "drive_relabel",
    drive_episodes: int = 0,
    batch_size: int = 8,
    precision: str = "auto",
    lr_decay: str = "constant",
    retrain: str = "chain",
    stopped_cars: float = 0.0,
    keep_datasets: bool = False,
    progress: bool = True,
) -> dict:
    """Runs (or resumes) ``iterations`` DAgger iterations from the model in ``base`` (see the
    module's description); returns the state written to ``out/dagger.json``: ``settings``,
    ``base`` (its step and drive summary) and ``iterations``, one dict per iteration with
    ``collection`` (``collect_takeovers.collection_summary``), ``dataset`` (training
    examples, build seconds), ``model`` (workdir, step, training seconds, last validation
    metrics) and ``drive`` (the benchmark's overall and per-task scores)."""
    from cict_jax.io import checkpoints, files, locks
    from cict_jax.pipeline import checkpoint
    from cict_jax.sim import suites

    base, out = Path(base), Path(out)
    known = {task.name for task in suites.check_suite("nocrash")}
    if tasks is not None and not set(tasks.split(",")) <= known:
        raise ValueError(f"--tasks {tasks}: {sorted(set(tasks.split(',')) - known)} not NoCrash "
                         f"tasks; expected some of {sorted(known)}")
    if lr_decay not in LR_DECAYS:
        raise ValueError(f"--lr-decay {lr_decay}: expected one of {', '.join(LR_DECAYS)}")
    if retrain not in RETRAINS:
        raise ValueError(f"--retrain {retrain}: expected one of {', '.join(RETRAINS)}")
    if stopped_cars and retrain != "trajectory":
        raise ValueError(f"--stopped-cars {stopped_cars}: augments the training of a trajectory "
                         "model trained alone; it needs --retrain trajectory")
    relabel_configs = _relabel_configs()
    if dataset_config not in relabel_configs:
        raise ValueError(f"--dataset-config {dataset_config}: expected a synthetic_driving "
                         f"config of relabelled logs, one of {sorted(relabel_configs)}")
    if checkpoint.checkpoint_kind(base) != checkpoint.CICT_MODEL_KIND:
        raise ValueError(f"--workdir {base}: expected a `cict train` workdir with a "
                         "checkpoint of the hierarchical model")
    _, saved, _ = checkpoints.read_json_items(base)
    dataset = f"synthetic_driving/{dataset_config}"
    _check_dataset_config(dataset_config, saved["dataset"], relabel_configs)
    settings = {"base": str(base.resolve()), "steps": steps, "episodes": episodes,
                "tasks": tasks, "seed": seed, "route_length": route_length,
                "dataset_config": dataset_config, "precision": precision,
                "batch_size": batch_size, "drive_episodes": drive_episodes,
                "lr_decay": lr_decay, "retrain": retrain, "stopped_cars": stopped_cars}
    with locks.exclusive(out, "DAgger run directory"):
        state = _read_state(out, settings)
        state["settings"]["iterations"] = max(iterations, state["settings"].get("iterations", 0))

        def save() -> None:
            files.write_json(out / STATE_FILE, state)
            files.write_text(out / TABLE_FILE, table_markdown(state) + "\n")

        if "step" not in state["base"]:
            state["base"]["step"] = int(checkpoints.latest_step(base))
            save()
        if drive_episodes and "drive" not in state["base"]:
            state["base"]["drive"] = _drive(base, out / "drives" / "base", settings, progress)
            save()
        models = [base] + [out / "models" / f"iter{i}" for i in range(1, iterations + 1)]
        while len(state["iterations"]) < iterations:
            state["iterations"].append({})
        for i in range(1, iterations + 1):
            record = state["iterations"][i - 1]
            if "collection" not in record:
                record["collection"] = _collect(models[i - 1], out / "collections" / f"iter{i}",
                                                settings, progress)
                save()
            data_dir = out / "data" / f"iter{i}"
            if "dataset" not in record:
                start = time.perf_counter()
                builder = _build(dataset, data_dir, out / "collections")
                record["dataset"] = {
                    "data_dir": str(data_dir),
                    "train_examples": int(builder.info.splits["train"].num_examples),
                    "build_s": time.perf_counter() - start,
                }
                save()
            if "model" not in record and retrain == "trajectory":
                record["model"] = _retrain_trajectory(
                    base, models[i], out / "trajectories" / f"iter{i}", dataset, data_dir,
                    steps, progress, lr_decay, stopped_cars)
                save()
            elif "model" not in record:
                record["model"] = _train(models[i - 1], models[i], dataset, data_dir, steps,
                                         progress, lr_decay)
                save()
            if not keep_datasets and i > 1:
                shutil.rmtree(out / "data" / f"iter{i - 1}", ignore_errors=True)
            if drive_episodes and "drive" not in record:
                record["drive"] = _drive(models[i], out / "drives" / f"iter{i}", settings,
                                         progress)
                save()
        save()
        return state


def _relabel_configs() -> list[str]:
    from data_pipelines.synthetic_driving import synthetic_driving_dataset_builder as sd

    return [c.name for c in sd.Builder.BUILDER_CONFIGS if c.relabelled_logs]


def _check_dataset_config(dataset_config: str, base_dataset: str,
                          relabel_configs: list[str]) -> None:
    """The built config must drive the base model's training towns (the collections are
    driven there)."""
    relabel = sorted(relabel_configs)
    base_towns = drive_command.dataset_towns(base_dataset)
    towns = drive_command.dataset_towns(f"synthetic_driving/{dataset_config}")
    if (base_towns[0], base_towns[2]) != (towns[0], towns[2]):
        raise ValueError(
            f"--dataset-config {dataset_config}: its training towns are not those of the base "
            f"model's dataset {base_dataset}, where the collections are driven; use the "
            f"relabel config of that dataset's size (one of {relabel})"
        )


def _read_state(out: Path, settings: dict) -> dict:
    from cict_jax.closed_loop import runner

    path = out / STATE_FILE
    if not path.exists():
        return {"settings": dict(settings), "base": {}, "iterations": []}
    state = json.loads(path.read_text())
    found = {k: state["settings"].get(k, _SETTING_HISTORY.get(k)) for k in _RUN_KEYS}
    if found != settings:
        differences = "; ".join(f"{k}: {found[k]!r} there, {settings[k]!r} now"
                                for k in _RUN_KEYS if found[k] != settings[k])
        raise runner.RunMismatchError(
            f"--out {out}: holds a DAgger run with other settings ({differences}); resume it "
            "with the same settings or use another directory")
    return state


def _parse(argv: list[str]) -> argparse.Namespace:
    from cict_jax import cli

    return cli.make_parser().parse_args(argv)


def _driving_flags(settings: dict, progress: bool) -> list[str]:
    """The flags `cict collect-takeovers` and `cict drive` share in a DAgger run."""
    flags = ["--batch-size", str(settings["batch_size"]), "--precision", settings["precision"]]
    if settings["route_length"] is not None:
        flags += ["--route-length", str(settings["route_length"])]
    if not progress:
        flags.append("--no-progress")
    return flags


def _collect(model: Path, out: Path, settings: dict, progress: bool) -> dict:
    import jax

    from cict_jax.commands import collect_takeovers

    argv = ["collect-takeovers", "--workdir", str(model), "--relabel", "--out", str(out),
            "--episodes", str(settings["episodes"]), "--seed", str(settings["seed"])]
    if settings["tasks"]:
        argv += ["--tasks", settings["tasks"]]
    summary = collect_takeovers.collect(_parse(argv + _driving_flags(settings, progress)))
    jax.clear_caches()
    return summary


def _build(dataset: str, data_dir: Path, manual_dir: Path):
    from data_pipelines import build

    return build.build(dataset, data_dir, manual_dir)


def _saved_config(workdir: Path) -> tuple[int, Any]:
    """(newest step, its ``CICTTrainConfig``) of a `cict train` workdir."""
    from cict_jax import config as config_lib
    from cict_jax.config import CICTTrainConfig
    from cict_jax.io import checkpoints

    step, saved, _ = checkpoints.read_json_items(workdir)
    return step, config_lib.from_dict(CICTTrainConfig, saved, f"{workdir} config")


def iteration_config(config: Any, step: int, steps: int, dataset: str,
                     lr_decay: str = "constant") -> Any:
    """The training config of an iteration that trains the model of ``config``, saved at
    ``step``, ``steps`` more steps on ``dataset``; with ``lr_decay="cosine"`` its
    learning-rate factor is 1 up to ``step`` and falls by a cosine to 0 at ``step + steps``."""
    from cict_jax import config as config_lib

    changes: dict[str, Any] = {"num_steps": step + steps, "dataset": dataset}
    if lr_decay == "cosine":
        changes.update({"lr_schedule.kind": "cosine", "lr_schedule.decay_start": step,
                        "lr_schedule.decay_end": step + steps, "lr_schedule.final_scale": 0.0})
    return config_lib.replace(config, changes)


def trajectory_config(cict: Any, steps: int, dataset: str,
                      lr_decay: str = "constant", stopped_cars: float = 0.0) -> Any:
    """The ``TrajectoryTrainConfig`` of a trajectory model trained alone, from scratch,
    ``steps`` steps on ``dataset``: the hierarchical config ``cict``'s trajectory model, loss,
    optimizer, batch size, seed and logging; the rate is constant, or with
    ``lr_decay="cosine"`` falls by a cosine from its full value to 0 at the last step; the
    fraction ``stopped_cars`` of the examples gets a standing car (``StoppedCarConfig``)."""
    from cict_jax.config import LRScheduleConfig, StoppedCarConfig, TrajectoryTrainConfig

    # Not the base's schedule: that one was laid out over the base's own steps.
    schedule = LRScheduleConfig(kind="cosine" if lr_decay == "cosine" else "constant")
    return TrajectoryTrainConfig(
        model=cict.trajectory, loss=cict.loss, optimizer=cict.optimizer, lr_schedule=schedule,
        dataset=dataset, batch_size=cict.batch_size, num_steps=steps,
        queries_per_sample=cict.queries_per_sample, eval_every=cict.eval_every,
        eval_limit=cict.eval_limit, checkpoint_every=cict.checkpoint_every,
        max_to_keep=cict.max_to_keep, log_every=cict.log_every, seed=cict.seed,
        stopped_cars=StoppedCarConfig(probability=stopped_cars))


def _retrain_trajectory(base: Path, workdir: Path, trajectory_dir: Path, dataset: str,
                        data_dir: Path, steps: int, progress: bool, lr_decay: str,
                        stopped_cars: float = 0.0) -> dict:
    """Model i of ``--retrain trajectory``: a trajectory model trained alone (resuming in
    ``trajectory_dir``), composed with ``base``'s G and D into ``workdir``."""
    import jax

    from cict_jax.train import compose, loop

    config = trajectory_config(_saved_config(base)[1], steps, dataset, lr_decay, stopped_cars)
    start = time.perf_counter()
    summary = loop.train_and_evaluate(config, trajectory_dir, data_dir=data_dir,
                                      progress=progress)
    jax.clear_caches()
    if not workdir.exists():
        compose.compose_checkpoint(base, trajectory_dir, workdir)
    return {"workdir": str(workdir), "trajectory_workdir": str(trajectory_dir),
            "step": int(summary["step"]), "train_s": time.perf_counter() - start,
            "validation": summary["validation"]}


def _train(previous: Path, workdir: Path, dataset: str, data_dir: Path, steps: int,
           progress: bool, lr_decay: str = "constant") -> dict:
    """Model i: a copy of ``previous`` (made once, atomically) trained ``steps`` more steps on
    ``dataset``, the rest of its config unchanged but for the learning-rate schedule with
    ``lr_decay="cosine"``: full until the copied step, then cosine to 0 at the last step."""
    import jax

    from cict_jax.io import files, locks
    from cict_jax.train import loop

    step, config = _saved_config(previous)
    config = iteration_config(config, step, steps, dataset, lr_decay)
    if not workdir.exists():
        files.write_dir_atomically(
            workdir,
            lambda tmp: shutil.copytree(previous, tmp, dirs_exist_ok=True,
                                        ignore=shutil.ignore_patterns(locks.LOCK_NAME)),
            "--out", "copy the model")
    start = time.perf_counter()
    summary = loop.train_and_evaluate(config, workdir, data_dir=data_dir, progress=progress)
    jax.clear_caches()
    return {"workdir": str(workdir), "step": int(summary["step"]),
            "train_s": time.perf_counter() - start, "validation": summary["validation"]}


def _drive(model: Path, out: Path, settings: dict, progress: bool) -> dict:
    import jax

    argv = ["drive", "--workdir", str(model), "--episodes", str(settings["drive_episodes"]),
            "--videos", "0", "--failed-videos", "0", "--out", str(out)]
    summary = drive_command.benchmark(_parse(argv + _driving_flags(settings, progress)))
    jax.clear_caches()
    keys = ("success_rate", "route_completion", "driving_score")
    return {"out": str(out), "overall": {k: summary["overall"][k] for k in keys},
            "tasks": {task: {k: row[k] for k in keys} for task, row in summary["tasks"].items()}}


def table_markdown(state: dict) -> str:
    """One row per model: its step, the data it trained on, its NoCrash scores (when driven)
    and the collection it drove (frames, shares more than 1 m left / right of the lane
    centre, its success rate)."""
    header = ("| model | step | training examples | NoCrash success / Route Completion / "
              "Driving Score | collected frames | frames > 1 m left / right | collection "
              "success |\n| --- | --- | --- | --- | --- | --- | --- |")
    rows = []
    records = state["iterations"]
    models: list[tuple[str, dict[str, Any], dict[str, Any]]] = [("base", state["base"], {})]
    models += [(f"iter{i + 1}", r.get("model", {}), r) for i, r in enumerate(records)]
    for m, (name, model, record) in enumerate(models):
        drive = (state["base"] if m == 0 else record).get("drive")
        collected = records[m].get("collection") if m < len(records) else None
        cells = [
            name,
            str(model.get("step", "")),
            str(record.get("dataset", {}).get("train_examples", "")),
            _scores(drive["overall"]) if drive else "",
            str(collected["frames"]) if collected else "",
            (f"{collected['frames_left_1m_pct']:.1f} % / {collected['frames_right_1m_pct']:.1f} %"
             if collected else ""),
            f"{collected['success_rate']:.0f} %" if collected else "",
        ]
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join([header, *rows])


def _scores(overall: dict) -> str:
    return (f"{overall['success_rate']:.0f} % / {overall['route_completion']:.1f} % / "
            f"{overall['driving_score']:.1f}")
