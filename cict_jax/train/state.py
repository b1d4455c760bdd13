"""Training states (pytrees: params, optimizer state, step and the dropout key)."""

from __future__ import annotations

from typing import Any

import jax
from flax.training import train_state

from cict_jax.config import TrajectoryTrainConfig
from cict_jax.models import trajectory_api as traj
from cict_jax.train.optim import trajectory_optimizer


class TrajectoryTrainState(train_state.TrainState):
    """``TrainState`` of the trajectory model plus the key that dropout folds the step into."""

    rng: Any = None


def create_trajectory_state(
    rng: jax.Array, config: TrajectoryTrainConfig = TrajectoryTrainConfig()
) -> TrajectoryTrainState:
    """Fresh parameters and optimizer state for ``config`` (deterministic given ``rng``)."""
    init_rng, dropout_rng = jax.random.split(rng)
    params = traj.init(init_rng, config.model)
    model = traj.model(config.model)
    return TrajectoryTrainState.create(
        apply_fn=model.apply,
        params=params,
        tx=trajectory_optimizer(config.optimizer),
        rng=dropout_rng,
    )
