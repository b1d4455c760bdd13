"""The training loop of the trajectory model (impure: data, files, clocks, progress bar).

    from cict_jax.train import loop
    summary = loop.train_and_evaluate(config, workdir)      # importable from a notebook

Resumes from the newest checkpoint in ``workdir``: the state is restored and the data stream
continues at the restored step (batch ``i`` is a pure function of the seed and ``i``), so a run
killed and restarted continues exactly like one that never stopped.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np
from tqdm.auto import tqdm

from cict_jax import config as config_lib
from cict_jax.config import TrajectoryTrainConfig
from cict_jax.evaluate import evaluate
from cict_jax.io import checkpoints, input_pipeline, writers
from cict_jax.train.state import create_trajectory_state
from cict_jax.train.steps import make_trajectory_eval_step, make_trajectory_train_step

MODEL_KIND = "trajectory"


def checkpoint_meta(config: TrajectoryTrainConfig) -> dict[str, Any]:
    return {"model": MODEL_KIND, "dataset": config.dataset, "seed": config.seed}


def restore_or_create(config: TrajectoryTrainConfig, workdir: str | Path):
    """(state, start_step): the newest checkpoint of ``workdir`` if any, else a fresh state.
    A checkpoint whose model config differs from ``config`` is an error."""
    state = create_trajectory_state(jax.random.key(config.seed), config)
    if checkpoints.latest_step(workdir) is None:
        return state, 0
    step, saved_config, meta = checkpoints.read_json_items(workdir)
    if meta.get("model") != MODEL_KIND:
        raise checkpoints.CheckpointError(
            f"{workdir}: checkpoint holds a {meta.get('model')!r} model, expected {MODEL_KIND!r}"
        )
    wanted = config_lib.architecture(config_lib.to_dict(config.model))
    if config_lib.architecture(saved_config.get("model")) != wanted:
        raise checkpoints.CheckpointError(
            f"{workdir}: checkpoint model config {saved_config.get('model')} differs from the "
            f"requested {config_lib.to_dict(config.model)}; use another workdir"
        )
    step, state = checkpoints.restore(workdir, state, step)
    return state, step


def load_trajectory_checkpoint(workdir: str | Path, step: int | None = None):
    """(config, params, step) of a trained trajectory model, from the workdir alone."""
    step, saved_config, meta = checkpoints.read_json_items(workdir, step)
    if meta.get("model") != MODEL_KIND:
        raise checkpoints.CheckpointError(
            f"{workdir}: checkpoint holds a {meta.get('model')!r} model, expected {MODEL_KIND!r}"
        )
    config = config_lib.from_dict(TrajectoryTrainConfig, saved_config, f"{workdir} config")
    abstract = jax.eval_shape(lambda: create_trajectory_state(jax.random.key(0), config))
    step, state = checkpoints.restore(workdir, abstract, step)
    return config, state.params, step


def train_and_evaluate(
    config: TrajectoryTrainConfig,
    workdir: str | Path,
    *,
    data_dir: str | Path | None = None,
    progress: bool = True,
    stop_after: int | None = None,
    eval_limit: int | None = 512,
) -> dict[str, Any]:
    """Trains for ``config.num_steps`` steps (resuming if possible), evaluating on the
    validation split every ``eval_every`` steps and checkpointing every ``checkpoint_every``.

    Args:
      stop_after: stop after this many steps of this call (for tests of kill / resume).
      eval_limit: number of validation examples per periodic evaluation.
    Returns:
      summary dict: final step, last train metrics, last validation metrics, steps/s.
    """
    from data_pipelines import build

    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    (workdir / "config.json").write_text(json.dumps(config_lib.to_dict(config), indent=2))
    train_src = build.data_source(config.dataset, "train", data_dir, build_missing=True)
    val_src = build.data_source(config.dataset, "validation", data_dir)

    state, start = restore_or_create(config, workdir)
    train_step = jax.jit(make_trajectory_train_step(config), donate_argnums=0)
    eval_step = jax.jit(make_trajectory_eval_step(config))
    batches = input_pipeline.train_iterator(
        train_src, config.batch_size, seed=config.seed, start_step=start
    )
    end = config.num_steps if stop_after is None else min(config.num_steps, start + stop_after)
    log = writers.create_writers(workdir, "train")
    val_log = writers.create_writers(workdir, "validation")
    manager = checkpoints.create_manager(workdir, config.max_to_keep)
    summary: dict[str, Any] = {"start_step": start}
    last_train: dict[str, float] = {}
    last_val: dict[str, float] = {}
    bar = tqdm(total=end - start, initial=0, disable=not progress, desc="train", unit="step")
    tick, tick_step = time.perf_counter(), start
    step = start
    try:
        for step in range(start + 1, end + 1):
            state, metrics = train_step(state, next(batches))
            # Wait for the step so the progress bar and throughput are real, not dispatch rates.
            jax.block_until_ready(metrics["loss"])
            if step % config.log_every == 0 or step == end:
                last_train = {k: float(v) for k, v in jax.device_get(metrics).items()}
                now = time.perf_counter()
                rate = (step - tick_step) / max(now - tick, 1e-9)
                tick, tick_step = now, step
                last_train["steps_per_s"] = rate
                last_train["samples_per_s"] = rate * config.batch_size
                log.write_scalars(step, last_train)
                bar.set_postfix(
                    loss=f"{last_train['loss']:.4f}", sps=f"{rate * config.batch_size:.1f}"
                )
            if config.eval_every > 0 and (step % config.eval_every == 0 or step == end):
                last_val = evaluate(
                    state.params,
                    config,
                    val_src,
                    batch_size=config.batch_size,
                    limit=eval_limit,
                    eval_step=eval_step,
                )["CICT (CT)"]
                val_log.write_scalars(step, last_val)
            if step % config.checkpoint_every == 0 or step == end:
                checkpoints.save(
                    manager, step, state, config_lib.to_dict(config), checkpoint_meta(config)
                )
            bar.update(1)
    finally:
        bar.close()
        log.close()
        val_log.close()
        manager.close()
    summary.update(
        {
            "step": step,
            "train": last_train,
            "validation": last_val,
            "params_finite": bool(
                all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(state.params))
            ),
        }
    )
    return summary
