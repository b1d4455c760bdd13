"""What the training loop trains: one :class:`TrainTask` per model (its state, step, data,
evaluation and sample figures), so that ``cict_jax.train.loop`` holds the schedule,
checkpointing, logging, resuming and progress once for every model.

    task = trajectory_task(config, train_source, validation_source)      # `cict train-trajectory`
    task = cict_task(config, train_source, validation_source)            # `cict train`
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import jax
import numpy as np

from cict_jax import config as config_lib
from cict_jax import parallel, viz
from cict_jax import potential_map as pm
from cict_jax.config import CICTTrainConfig, TrajectoryTrainConfig
from cict_jax.evaluate import (
    evaluate,
    evaluate_cict,
    make_cict_eval_step,
    make_trajectory_eval_step,
)
from cict_jax.io import input_pipeline
from cict_jax.models import trajectory_api as traj
from cict_jax.models.inputs import batch_command
from cict_jax.pipeline import predict as predict_lib
from cict_jax.pipeline.checkpoint import CICT_MODEL_KIND, TRAJECTORY_MODEL_KIND
from cict_jax.pipeline.models import CICTParams
from cict_jax.train import combined
from cict_jax.train.state import create_trajectory_state
from cict_jax.train.steps import make_trajectory_train_step

TrainConfig = TrajectoryTrainConfig | CICTTrainConfig


@dataclasses.dataclass(frozen=True)
class TrainTask:
    """One model's training, as the loop needs it.

    Attributes:
      model_kind: written into every checkpoint's metadata (``cict_jax.pipeline.checkpoint``).
      config: the training config (saved as ``config.json`` and beside every checkpoint); the
        loop reads ``num_steps``, ``batch_size``, ``log_every``, ``eval_every``,
        ``checkpoint_every``, ``max_to_keep``, ``dataset``, ``seed`` and ``sample_every``.
      create_state: () -> a fresh state from ``config.seed``.
      abstract_state: () -> the state's structure (``jax.eval_shape``), to restore onto.
      model_sections: saved config dict -> the parts that must equal the requested config's
        for a checkpoint to be resumed.
      train_step: the jitted (state, device batch) -> (state, metrics).
      place_state, place_batch: put a restored state / a host batch where the step wants it.
      batches: start step -> iterator of host batches (batch i a pure function of seed, i).
      evaluate: state -> validation metrics.
      sample_panel: state -> (H, W, 3) uint8 sample figure of a fixed validation example
        (the loop writes it as PNG and to TensorBoard), or None.
      sample_every: the loop also draws the panel every this many steps (besides every
        evaluation and the end; <= 0: only there).
      params: state -> the parameters (for the final finiteness check).
      progress: train metrics -> short progress-bar fields.
    """

    model_kind: str
    config: TrainConfig
    create_state: Callable[[], Any]
    abstract_state: Callable[[], Any]
    model_sections: Callable[[dict], dict]
    train_step: Callable[[Any, Any], tuple[Any, dict]]
    place_state: Callable[[Any], Any]
    place_batch: Callable[[dict], Any]
    batches: Callable[[int], Iterator[dict]]
    evaluate: Callable[[Any], dict[str, float]]
    sample_panel: Callable[[Any], np.ndarray] | None
    sample_every: int
    params: Callable[[Any], Any]
    progress: Callable[[dict[str, float]], dict[str, str]]


def _identity(x: Any) -> Any:
    return x


def _on_default_device(state: Any) -> Any:
    """``state`` committed to the default device with strong dtypes, whether it was just
    created (uncommitted arrays, a weakly typed step) or restored from a checkpoint (committed
    arrays): the train step then sees the same argument types and placements at every step of
    every run, so it compiles once per run and a resumed run finds the program of the first in
    the persistent compilation cache (a step given a Python int, a weakly typed or an
    uncommitted array is another program)."""
    device = jax.devices()[0]

    def put(leaf: Any) -> Any:
        if isinstance(leaf, jax.Array) and jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            data = put(jax.random.key_data(leaf))
            return jax.random.wrap_key_data(data, impl=jax.random.key_impl(leaf))
        if not isinstance(leaf, jax.Array | np.ndarray | np.generic | int | float):
            return leaf
        value = np.asarray(leaf)  # a fresh state's step is the Python int 0
        return jax.device_put(value.astype(jax.dtypes.canonicalize_dtype(value.dtype)), device)

    return jax.tree.map(put, state)


def trajectory_task(
    config: TrajectoryTrainConfig, train_source: Sequence, validation_source: Sequence
) -> TrainTask:
    """The trajectory model alone on potential maps (one device; state donated), its training
    examples augmented by ``config.stopped_cars`` (``data_pipelines.stopped_cars``)."""
    from data_pipelines import stopped_cars

    augment = stopped_cars.augment_for(config.stopped_cars, config.model)
    create = lambda: create_trajectory_state(
        jax.random.key(config.seed), config.model, config.optimizer)
    eval_step = jax.jit(make_trajectory_eval_step(config))
    sample_host = next(input_pipeline.eval_batches(validation_source, 1, limit=1,
                                                   model=config.model))

    def sample_panel(state) -> np.ndarray:
        positions = jax.device_get(_predict_positions(state.params, sample_host, config.model))
        return trajectory_sample_panel(sample_host, positions)

    def run_eval(state) -> dict[str, float]:
        rows = evaluate(state.params, config, validation_source, batch_size=config.batch_size,
                        limit=config.eval_limit, eval_step=eval_step)
        return rows["CICT (CT)"]

    return TrainTask(
        model_kind=TRAJECTORY_MODEL_KIND,
        config=config,
        create_state=create,
        abstract_state=lambda: jax.eval_shape(create),
        model_sections=lambda saved: {"model": config_lib.architecture(saved.get("model"))},
        train_step=jax.jit(make_trajectory_train_step(config), donate_argnums=0),
        place_state=_on_default_device,
        place_batch=_identity,
        batches=lambda start: input_pipeline.train_iterator(
            train_source, config.batch_size, seed=config.seed, start_step=start,
            model=config.model, augment=augment),
        evaluate=run_eval,
        sample_panel=sample_panel,
        sample_every=0,  # TrajectoryTrainConfig has no sample_every: evaluations and the end
        params=lambda state: state.params,
        progress=lambda m: {"loss": f"{m['loss']:.4f}"},
    )


@functools.partial(jax.jit, static_argnums=2)  # module level: one compilation per model config
def _predict_positions(params, host: dict, model_config) -> jax.Array:
    batch = predict_lib.batch_from_host(host)
    conditions = traj.encode_batch(params, batch, model_config)
    return traj.batch_kinematics(params, conditions, batch.labels.times, model_config,
                                 order=0, command=batch_command(batch, model_config)).position


def trajectory_sample_panel(host: dict, positions: np.ndarray, index: int = 0) -> np.ndarray:
    """(rows, cols, 3) uint8 panel of one sample of a trajectory model: its current potential
    map C(t0) with the predicted (red) and ground-truth (green) positions at the label times.
    ``host``: an ``eval_batches`` batch (NumPy); ``positions``: (B, S, 2) metres."""
    valid = np.asarray(host["valid"][index], bool)
    cmap_rgb = viz.potential_map_rgb(np.asarray(host["maps"][index, -1]))
    with_traj = viz.draw_trajectory_on_map(cmap_rgb, host["positions"][index][valid],
                                           (0, 200, 0))
    with_traj = viz.draw_trajectory_on_map(with_traj, np.asarray(positions[index])[valid],
                                           (230, 0, 0))
    return viz.compose_panel([("trajectory (red) vs label (green) on C(t0)", with_traj)],
                             columns=1, cell_height=200)


def create_cict_state(config: CICTTrainConfig) -> combined.CICTState:
    """A fresh state from ``config.seed``, jit-compiled (eager initialisation of the U-Net
    dispatches hundreds of small ops and is several times slower)."""
    create = jax.jit(functools.partial(combined.create_cict_state, config=config))
    return create(jax.random.key(config.seed))


def cict_sample_panel(host: dict, out: dict, index: int = 0) -> np.ndarray:
    """(rows, cols, 3) uint8 panel of one sample: V, R, I (G), I_gt, C (from G) and C with the
    predicted (red) and ground-truth (green) trajectories. ``out`` is
    ``pipeline.make_cict_predict``'s output for the host batch ``host`` (NumPy)."""
    intention = pm.from_network_output(out["intention"][index, ..., 0])
    cmap = pm.from_network_output(out["maps"][index])
    valid = np.asarray(host["valid"][index], bool)
    cmap_rgb = viz.potential_map_rgb(cmap)
    with_traj = viz.draw_trajectory_on_map(cmap_rgb, host["positions"][index][valid],
                                           (0, 200, 0))
    with_traj = viz.draw_trajectory_on_map(
        with_traj, np.asarray(out["kinematics"].position[index]), (230, 0, 0))
    return viz.compose_panel([
        ("V camera", host["camera"][index]),
        ("R route", host["route"][index]),
        ("I from G", intention),
        ("I_gt", host["intention"][index, ..., 0]),
        ("C from G", cmap_rgb),
        ("trajectory (red) vs label (green)", with_traj),
    ], columns=2, cell_height=128)


def cict_task(
    config: CICTTrainConfig, train_source: Sequence, validation_source: Sequence
) -> TrainTask:
    """The hierarchical model (G, D and the trajectory model in one combined step), data
    parallel over every local device (``cict_jax.parallel``)."""
    mesh = parallel.make_data_mesh()
    if config.batch_size % mesh.devices.size:
        raise ValueError(
            f"batch_size {config.batch_size} is not divisible by the {mesh.devices.size} devices "
            "of the data mesh"
        )
    grid = predict_lib.camera_ipm_grid(config)
    predict = jax.jit(predict_lib.make_cict_predict(config, grid))
    eval_step = jax.jit(make_cict_eval_step(config, grid))
    size = (config.intention.image_height, config.intention.image_width)
    sample_host = next(input_pipeline.eval_batches(validation_source, 1, limit=1,
                                                   image_size=size, model=config.trajectory))

    def params_of(state) -> CICTParams:
        return CICTParams(state.gan.generator.params, state.trajectory.params)

    def run_eval(state) -> dict[str, float]:
        rows = evaluate_cict(params_of(state), config, validation_source,
                             batch_size=config.batch_size, limit=config.eval_limit,
                             eval_step=eval_step)
        return rows["CICT (CI+CT)"]

    def sample_panel(state) -> np.ndarray:
        params = params_of(state)
        out = jax.device_get(predict(params.generator, params.trajectory, sample_host,
                                     sample_host["times"]))
        return cict_sample_panel(sample_host, out)

    return TrainTask(
        model_kind=CICT_MODEL_KIND,
        config=config,
        create_state=lambda: create_cict_state(config),
        abstract_state=lambda: jax.eval_shape(
            lambda: combined.create_cict_state(jax.random.key(0), config)),
        model_sections=lambda saved: {k: config_lib.architecture(saved.get(k))
                                      for k in ("intention", "trajectory")},
        train_step=parallel.jit_sharded(combined.make_cict_train_step(config, grid), mesh),
        place_state=lambda state: parallel.replicate(state, mesh),
        place_batch=lambda host: parallel.shard_batch(host, mesh),
        batches=lambda start: input_pipeline.train_iterator(
            train_source, config.batch_size, seed=config.seed, start_step=start,
            image_size=size, model=config.trajectory),
        evaluate=run_eval,
        sample_panel=sample_panel,
        sample_every=config.sample_every,
        params=lambda state: (state.gan.generator.params, state.trajectory.params),
        progress=lambda m: {"L_int": f"{m['g_l1']:.3f}", "L_T": f"{m['traj_loss']:.4f}",
                            "D": f"{m['d_loss']:.3f}"},
    )
