"""Open-loop evaluation of a trajectory model on a dataset split (impure edge: reads data)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cict_jax import metrics as metrics_lib
from cict_jax.config import TrajectoryTrainConfig
from cict_jax.datatypes import Kinematics, TrajectoryLabels
from cict_jax.io import input_pipeline
from cict_jax.train.steps import make_trajectory_eval_step


def constant_velocity(host_batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per-sample metrics of the constant-velocity baseline: straight ahead at v0 (the
    heading of t0 is the ego x axis), zero acceleration and jerk."""
    t = host_batch["times"]
    v0 = host_batch["v0"][:, None]
    zeros = np.zeros_like(t)
    position = np.stack([v0 * t, zeros], -1)
    velocity = np.stack([np.broadcast_to(v0, t.shape), zeros], -1)
    predicted = Kinematics(position, velocity, np.zeros_like(position), np.zeros_like(position))
    labels = TrajectoryLabels(
        host_batch["times"],
        host_batch["positions"],
        host_batch["velocities"],
        host_batch["accelerations"],
        host_batch["valid"],
    )
    return jax.tree.map(np.asarray, metrics_lib.trajectory_metrics(predicted, labels))


def evaluate(
    params: Any,
    config: TrajectoryTrainConfig,
    source: Sequence,
    *,
    batch_size: int = 32,
    limit: int | None = None,
    eval_step=None,
) -> dict[str, dict[str, float]]:
    """SPEC section 10 metrics of the model and of the constant-velocity baseline.

    Returns:
      ``{"CICT (CT)": {...}, "constant velocity": {...}}``, each with ADE, FDE, E_x, E_y,
      E_v, S (exact jerk for the model) and ``num_samples``.
    """
    step = eval_step or jax.jit(make_trajectory_eval_step(config))
    model_rows, baseline_rows = [], []
    for batch in input_pipeline.eval_batches(source, batch_size, limit=limit):
        device_batch = jax.tree.map(jnp.asarray, batch)
        model_rows.append(jax.tree.map(np.asarray, step(params, device_batch)))
        baseline_rows.append(constant_velocity(batch))
    return {
        "CICT (CT)": metrics_lib.aggregate(model_rows),
        "constant velocity": metrics_lib.aggregate(baseline_rows),
    }
