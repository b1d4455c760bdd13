"""The training loop of every model (impure: data, files, clocks, progress bar).

    from cict_jax.train import loop
    summary = loop.train_and_evaluate(config, workdir)      # importable from a notebook

``config`` is a ``TrajectoryTrainConfig`` (the trajectory model alone, `cict train-trajectory`)
or a ``CICTTrainConfig`` (the hierarchical model, `cict train`); the model-specific parts are a
:class:`cict_jax.train.tasks.TrainTask`, the schedule, checkpointing, logging, evaluation,
resuming and progress are here once.

Resumes from the newest checkpoint in ``workdir``: the state is restored and the data stream
continues at the restored step (batch ``i`` is a pure function of the seed and ``i``, and the
checkpoint records the step as ``meta["data_position"]``), so a run killed and restarted
continues exactly like one that never stopped.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from pathlib import Path
from typing import Any

import jax
import numpy as np
from tqdm.auto import tqdm

from cict_jax import config as config_lib
from cict_jax.config import CICTTrainConfig, TrajectoryTrainConfig
from cict_jax.io import checkpoints, files, input_pipeline, locks, writers
from cict_jax.pipeline.checkpoint import check_model_kind
from cict_jax.train.tasks import TrainConfig, TrainTask, cict_task, trajectory_task

# The bar shows the measured rates (steps/s, samples/s between two logs, after the device has
# finished the steps), not tqdm's own rate, which counts asynchronous dispatches.
BAR_FORMAT = "{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} [{elapsed}{postfix}]"


# TensorBoard tag (under the validation run) of the sample figures that the loop also writes
# to workdir/samples/step_NNNNNN.png.
SAMPLE_IMAGE_TAG = "samples/panel"


def checkpoint_meta(task: TrainTask, step: int) -> dict[str, Any]:
    """The metadata saved with a checkpoint: model kind, dataset, seed and data position."""
    config = task.config
    return {"model": task.model_kind, "dataset": config.dataset, "seed": config.seed,
            "data_position": int(step)}


def restore_or_create(task: TrainTask, workdir: str | Path) -> tuple[Any, int]:
    """(state, start_step): the newest intact checkpoint of ``workdir`` if any, else a fresh
    state. A checkpoint of another model kind or model config is a CheckpointError. A corrupt
    checkpoint (unreadable JSON items, or a state that does not restore although its config
    matches) is moved to ``workdir/corrupt_checkpoints/`` with a warning naming it, and the
    next older one is tried; when every checkpoint is corrupt, a CheckpointError names them."""
    steps = checkpoints.all_steps(workdir)
    if not steps:
        return task.create_state(), 0
    wanted = task.model_sections(config_lib.to_dict(task.config))
    moved = []
    for step in steps:
        try:
            _, saved, meta = checkpoints.read_json_items(workdir, step)
        except checkpoints.CheckpointError as err:
            moved.append(_set_aside(workdir, step, err))
            continue
        check_model_kind(workdir, meta, task.model_kind)
        if task.model_sections(saved) != wanted:
            differences = "; ".join(
                f"{key}: {found!r} in the checkpoint, {asked!r} requested"
                for key, found, asked in config_lib.differences(task.model_sections(saved),
                                                                wanted))
            raise checkpoints.CheckpointError(
                f"{workdir}: checkpoint model config differs from the requested one "
                f"({differences}); a checkpoint restores only into the architecture it was "
                f"trained with: use another workdir"
            )
        try:
            step, state = checkpoints.restore(workdir, task.abstract_state(), step)
        except checkpoints.CheckpointError as err:  # its config matches: the files are damaged
            moved.append(_set_aside(workdir, step, err))
            continue
        return state, step
    raise checkpoints.CheckpointError(
        f"{workdir}: every checkpoint is corrupt; moved them to "
        f"{', '.join(map(str, moved))} (a new run in this workdir starts from scratch)"
    )


def _set_aside(workdir: str | Path, step: int, err: Exception) -> Path:
    bad = checkpoints.checkpoint_dir(workdir) / str(step)
    target = checkpoints.quarantine(workdir, step)
    warnings.warn(f"checkpoint {bad} is corrupt ({err}); moved it to {target} and trying "
                  "an older checkpoint", stacklevel=3)
    return target


def _every(period: int, step: int) -> bool:
    return period > 0 and step % period == 0


def run(
    task: TrainTask, workdir: str | Path, *, progress: bool = True, stop_after: int | None = None
) -> dict[str, Any]:
    """Trains ``task`` for ``config.num_steps`` steps (resuming from the newest checkpoint;
    the metrics of steps after it, logged by a killed run, are dropped and logged again),
    logging every ``log_every`` steps (JSONL flushed at every log, and TensorBoard), evaluating
    on the validation split every ``eval_every`` steps and at the end (<= 0: never), writing a
    sample figure to ``workdir/samples/step_NNNNNN.png`` and as the TensorBoard image
    ``SAMPLE_IMAGE_TAG`` of the validation run every ``task.sample_every`` steps, at every
    evaluation and at the end, and checkpointing every ``checkpoint_every`` and at the
    end.

    Args:
      stop_after: stop after this many steps of this call (tests of kill / resume).
    Returns:
      summary: ``start_step``, ``step``, last ``train`` metrics (with ``steps_per_s``,
      ``samples_per_s``), last ``validation`` metrics, ``params_finite``.
    """
    with locks.exclusive(workdir, "training workdir"):
        return _run_locked(task, Path(workdir), progress=progress, stop_after=stop_after)


def _run_locked(task: TrainTask, workdir: Path, *, progress: bool, stop_after: int | None):
    config = task.config
    state, start = restore_or_create(task, workdir)
    files.write_json(workdir / "config.json", config_lib.to_dict(config))
    state = task.place_state(state)
    batches = task.batches(start)
    end = config.num_steps if stop_after is None else min(config.num_steps, start + stop_after)
    # Steps after the restored checkpoint were logged by a killed run and are logged again.
    writers.drop_records_after(workdir / "metrics.jsonl", start)
    log = writers.create_writers(workdir, "train", purge_step=start + 1)
    val_log = writers.create_writers(workdir, "validation", purge_step=start + 1)
    manager = checkpoints.create_manager(workdir, config.max_to_keep)
    last_train: dict[str, float] = {}
    last_val: dict[str, float] = {}
    bar = tqdm(total=end - start, disable=not progress, desc=f"train {task.model_kind}",
               unit="step", bar_format=BAR_FORMAT)
    tick, tick_step = time.perf_counter(), start
    step = start
    try:
        for step in range(start + 1, end + 1):
            state, metrics = task.train_step(state, task.place_batch(next(batches)))
            if _every(config.log_every, step) or step == end:
                # device_get waits for this step: the rate is of finished steps.
                last_train = {k: float(v) for k, v in jax.device_get(metrics).items()}
                now = time.perf_counter()
                rate = (step - tick_step) / max(now - tick, 1e-9)
                tick, tick_step = now, step
                last_train.update(steps_per_s=rate, samples_per_s=rate * config.batch_size)
                log.write_scalars(step, last_train)
                log.flush()  # so that the JSONL can be followed while training runs
                bar.update(step - start - bar.n)
                bar.set_postfix(**task.progress(last_train), steps_s=f"{rate:.2f}",
                                samples_s=f"{rate * config.batch_size:.1f}")
            evaluating = _every(config.eval_every, step) or (config.eval_every > 0
                                                             and step == end)
            if evaluating:
                last_val = task.evaluate(state)
                val_log.write_scalars(step, last_val)
            if task.sample_panel is not None and (evaluating or step == end
                                                  or _every(task.sample_every, step)):
                panel = task.sample_panel(state)
                files.write_png(workdir / "samples" / f"step_{step:06d}.png", panel)
                val_log.write_images(step, {SAMPLE_IMAGE_TAG: panel})
            val_log.flush()
            if _every(config.checkpoint_every, step) or step == end:
                checkpoints.save(manager, step, jax.device_get(state),
                                 config_lib.to_dict(config), checkpoint_meta(task, step))
        bar.update(end - start - bar.n)
    finally:
        bar.close()
        log.close()
        val_log.close()
        manager.close()
    leaves = jax.tree.leaves(task.params(state))
    return {
        "start_step": start,
        "step": step,
        "train": last_train,
        "validation": last_val,
        "params_finite": bool(all(np.all(np.isfinite(np.asarray(x))) for x in leaves)),
    }


def make_task(config: TrainConfig, data_dir: str | Path | None = None) -> TrainTask:
    """The task of ``config``'s type on its dataset's train and validation splits (the train
    split is built when missing). A hierarchical model takes the camera the dataset records
    (``data_pipelines.build.dataset_camera``) in place of ``config.camera``. A dataset without
    the features that the model or its variant reads (camera frames, route command) is
    refused, naming them."""
    from data_pipelines import build

    if not isinstance(config, TrajectoryTrainConfig | CICTTrainConfig):
        raise TypeError(
            f"config: expected a TrajectoryTrainConfig or a CICTTrainConfig, got {type(config)}"
        )
    if isinstance(config, CICTTrainConfig):
        # Checked on the builder's declared features, before a missing dataset is built.
        declared = set(build.get_builder(config.dataset, data_dir).info.features.keys())
        missing = sorted(set(CICT_FEATURES) - declared)
        if missing:
            raise ValueError(
                f"dataset {config.dataset!r} has no {', '.join(map(repr, missing))} feature: the "
                f"hierarchical model trains on {', '.join(CICT_FEATURES)} (it has "
                f"{sorted(declared)})"
            )
    model = config.model if isinstance(config, TrajectoryTrainConfig) else config.trajectory
    if input_pipeline.model_features(model):
        # Checked on the builder's declared features, before a missing dataset is built.
        input_pipeline.check_dataset_features(
            config.dataset, build.get_builder(config.dataset, data_dir).info.features.keys(),
            model)
    train_src = build.data_source(config.dataset, "train", data_dir, build_missing=True)
    val_src = build.data_source(config.dataset, "validation", data_dir)
    if isinstance(config, CICTTrainConfig):
        # The camera travels with the data: the dataset's, when it records one, is the one
        # the model is trained (and saved) for.
        camera = build.dataset_camera(config.dataset, data_dir)
        if camera is None:
            raise ValueError(
                f"dataset {config.dataset!r} records no camera (builder metadata 'camera'): a "
                "hierarchical model must know the camera of its images to project its "
                "intention; rebuild the dataset with a builder that records it"
            )
        if camera != config.camera:
            config = dataclasses.replace(config, camera=camera)
        return cict_task(config, train_src, val_src)
    return trajectory_task(config, train_src, val_src)


# The features of a dataset that `cict train` reads besides the trajectory labels
# (``cict_jax.io.input_pipeline.decode_cict_example``).
CICT_FEATURES = ("image", "route_map", "intention")


def train_and_evaluate(
    config: TrainConfig,
    workdir: str | Path,
    *,
    data_dir: str | Path | None = None,
    progress: bool = True,
    stop_after: int | None = None,
) -> dict[str, Any]:
    """:func:`run` of :func:`make_task` (the model that ``config``'s type names). The workdir
    is checked first, so that a file in its place or a read-only one fails before the dataset
    is built."""
    files.check_output_dir(workdir, "training workdir")
    files.check_output_dir(checkpoints.checkpoint_dir(workdir), "checkpoint directory")
    return run(make_task(config, data_dir), workdir, progress=progress, stop_after=stop_after)
