"""Open-loop evaluation of the trained models on a dataset split (the step functions are pure;
``evaluate`` and ``evaluate_cict`` are the impure edge that reads the data).

    rows = evaluate(params, config, source)        # trajectory model (CT) + kinematic rows
    rows = evaluate_cict(params, config, source)   # CI+CT, CT on I_gt maps + kinematic rows
    rows = evaluate_dwa(source, dwa.DWAConfig())   # CI+DWA on the dataset's maps

The kinematic rows (``cict_jax.baselines.kinematic``) are constant velocity, constant
acceleration, constant turn rate and velocity (CTRV) and constant turn rate and acceleration
(CTRA), extrapolated from the state at t0.
The CI+DWA row (``cict_jax.baselines.dwa``) plans on the potential map with the dynamic window
approach, nothing learned.

The metrics (ADE, FDE, E_x, E_y, E_v, S) are defined in ``docs/conventions.md``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from cict_jax import metrics as metrics_lib
from cict_jax import potential_map as pm
from cict_jax.baselines import dwa, kinematic
from cict_jax.config import CICTTrainConfig, TrajectoryTrainConfig
from cict_jax.io import input_pipeline
from cict_jax.models import trajectory_api as traj
from cict_jax.models.inputs import batch_command
from cict_jax.pipeline.models import CICTParams
from cict_jax.pipeline.predict import batch_from_host, intention_iou, make_cict_predict

Metrics = dict[str, jax.Array]


def sample_progress(source: Sequence, limit: int | None, desc: str, enabled: bool) -> tqdm:
    """A progress bar over the examples that ``input_pipeline.eval_batches`` reads, counting
    samples (its rate is in samples/s; it is advanced after each batch's metrics have been
    copied to the host, so the rate is of finished work)."""
    total = len(source) if limit is None else min(limit, len(source))
    return tqdm(total=total, desc=desc, unit=" samples", disable=not enabled)


def make_trajectory_eval_step(config: TrajectoryTrainConfig) -> Callable:
    """eval_step(params, host_batch) -> per-sample metric arrays (B,) + their valid mask:
    ADE, FDE, E_x, E_y, E_v, S (the head's jerk: exact for the neural trajectory, analytic
    for the polynomial head, finite differences for the discrete head), for aggregation on
    host. The model reads what its variant needs (camera frames, route command) from the
    batch. Pure; jit it."""
    model_cfg = config.model

    def eval_step(params, host_batch: dict) -> Metrics:
        batch = batch_from_host(host_batch)
        conditions = traj.encode_batch(params, batch, model_cfg)
        labels = batch.labels
        predicted = traj.batch_kinematics(params, conditions, labels.times, model_cfg, order=3,
                                          command=batch_command(batch, model_cfg))
        return metrics_lib.trajectory_metrics(predicted, labels)

    return eval_step


def make_cict_eval_step(config: CICTTrainConfig, grid: pm.IpmGrid | None = None) -> Callable:
    """eval_step(g_params, traj_params, host_batch) -> per-sample metrics of the hierarchical
    model (``CI+CT``: ADE, FDE, E_x, E_y, E_v, S exact jerk, ``valid``), of the trajectory
    model on the dataset's maps (keys prefixed ``gt_maps/``) and ``iou`` / ``iou_valid``.
    Pure; jit it."""
    predict = make_cict_predict(config, grid)

    def eval_step(g_params, traj_params, host_batch) -> Metrics:
        out = predict(g_params, traj_params, host_batch, host_batch["times"])
        labels = batch_from_host(host_batch).labels
        model = metrics_lib.trajectory_metrics(out["kinematics"], labels)
        oracle = metrics_lib.trajectory_metrics(out["kinematics_gt_maps"], labels)
        iou, iou_valid = intention_iou(out["intention"], host_batch["intention"])
        any_valid = jnp.any(labels.valid, axis=-1)
        return {
            **model,
            **{f"gt_maps/{k}": v for k, v in oracle.items()},
            "iou": iou,
            "iou_valid": iou_valid & any_valid,
        }

    return eval_step


def evaluate(
    params: Any,
    config: TrajectoryTrainConfig,
    source: Sequence,
    *,
    batch_size: int = 32,
    limit: int | None = None,
    eval_step: Callable | None = None,
    progress: bool = False,
) -> dict[str, dict[str, float]]:
    """The open-loop metrics of the trajectory model and of the kinematic baselines.

    Args:
      progress: show a progress bar with the rate in samples/s (stderr).
    Returns:
      ``{"CICT (CT)": {...}, "constant velocity": {...}, "constant acceleration": {...},
      "CTRV": {...}, "CTRA": {...}}``, each with ADE, FDE, E_x, E_y, E_v, S (exact jerk) and
      ``num_samples``.
    """
    step = eval_step or jax.jit(make_trajectory_eval_step(config))
    model_rows, baseline_rows = [], []
    with sample_progress(source, limit, "eval", progress) as bar:
        for batch in input_pipeline.eval_batches(source, batch_size, limit=limit,
                                                 model=config.model):
            device_batch = jax.tree.map(jnp.asarray, batch)
            model_rows.append(jax.tree.map(np.asarray, step(params, device_batch)))
            baseline_rows.append(kinematic.kinematic_metrics(batch))
            bar.update(min(batch_size, bar.total - bar.n))
    return {"CICT (CT)": metrics_lib.aggregate(model_rows), **_kinematic_rows(baseline_rows)}


def _kinematic_rows(batches: list[dict[str, dict]]) -> dict[str, dict[str, float]]:
    return {name: metrics_lib.aggregate([b[name] for b in batches])
            for name in kinematic.BASELINES}


def evaluate_cict(
    params: CICTParams,
    config: CICTTrainConfig,
    source: Sequence,
    *,
    batch_size: int = 16,
    limit: int | None = None,
    eval_step: Callable | None = None,
    progress: bool = False,
) -> dict[str, dict[str, float]]:
    """The open-loop metrics of the hierarchical model (CI+CT), of its trajectory model on the
    dataset's potential maps (maps from I_gt), and of the kinematic baselines; the
    CI+CT row also has ``IoU``, the mean intention-mask IoU of G against I_gt. ``progress``
    shows a progress bar with the rate in samples/s (stderr)."""
    step = eval_step or jax.jit(make_cict_eval_step(config))
    size = (config.intention.image_height, config.intention.image_width)
    model_rows, oracle_rows, baseline_rows, ious = [], [], [], []
    bar = sample_progress(source, limit, "eval", progress)
    with bar:
        for batch in input_pipeline.eval_batches(source, batch_size, limit=limit,
                                                 image_size=size, model=config.trajectory):
            out = jax.tree.map(np.asarray, step(params.generator, params.trajectory,
                                                 jax.tree.map(jnp.asarray, batch)))
            model_rows.append({k: v for k, v in out.items() if "/" not in k and "iou" not in k})
            oracle_rows.append({k.split("/", 1)[1]: v for k, v in out.items()
                                if k.startswith("gt_maps/")})
            baseline_rows.append(kinematic.kinematic_metrics(batch))
            ious.append(out["iou"][out["iou_valid"]])
            bar.update(min(batch_size, bar.total - bar.n))
    model = metrics_lib.aggregate(model_rows)
    all_iou = np.concatenate(ious)
    model["IoU"] = float(all_iou.mean()) if all_iou.size else float("nan")
    return {
        "CICT (CI+CT)": model,
        "CT on I_gt maps": metrics_lib.aggregate(oracle_rows),
        **_kinematic_rows(baseline_rows),
    }


def evaluate_dwa(
    source: Sequence,
    config: dwa.DWAConfig | None = None,
    *,
    batch_size: int = 32,
    limit: int | None = None,
    progress: bool = False,
) -> dict[str, dict[str, float]]:
    """The open-loop metrics of the dynamic window approach on the dataset's potential maps of
    t0 (``cict_jax.baselines.dwa``; the maps are made from I_gt, so the row compares with "CT
    on I_gt maps"; the paper's CI+DWA plans on G's).

    Args:
      source: a dataset split (``data_pipelines.build.data_source``).
      config: the planner's window, arcs and weights (default ``DWAConfig()``).
      batch_size: maps planned per vmapped call.
      limit: evaluate the first N examples only.
      progress: show a progress bar with the rate in samples/s (stderr).
    Returns:
      ``{"CI+DWA": {...}}`` with ADE, FDE, E_x, E_y, E_v, S (exact jerk of the arc) and
      ``num_samples``.
    """
    config = config or dwa.DWAConfig()
    rows = []
    with sample_progress(source, limit, "eval CI+DWA", progress) as bar:
        for batch in input_pipeline.eval_batches(source, batch_size, limit=limit):
            rows.append(dwa.dwa_metrics(batch, config))
            bar.update(min(batch_size, bar.total - bar.n))
    return {"CI+DWA": metrics_lib.aggregate(rows)}
