"""Training states (pytrees: params, optimizer state, step and the dropout key)."""

from __future__ import annotations

from typing import Any

import jax
from flax.training import train_state

from cict_jax.config import OptimizerConfig, TrajectoryConfig
from cict_jax.models import trajectory_api as traj
from cict_jax.train.optim import trajectory_optimizer


class TrajectoryTrainState(train_state.TrainState):
    """``TrainState`` of the trajectory model plus the key that dropout folds the step into."""

    rng: Any = None


def create_trajectory_state(
    rng: jax.Array, model: TrajectoryConfig, optimizer: OptimizerConfig
) -> TrajectoryTrainState:
    """Fresh parameters of the trajectory model ``model`` and the state of ``optimizer``
    (deterministic given ``rng``)."""
    init_rng, dropout_rng = jax.random.split(rng)
    params = traj.init(init_rng, model)
    return TrajectoryTrainState.create(
        apply_fn=traj.model(model).apply,
        params=params,
        tx=trajectory_optimizer(optimizer),
        rng=dropout_rng,
    )
