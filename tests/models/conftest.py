"""Shared helpers of the model tests."""

import jax.numpy as jnp
import numpy as np
import pytest

from cict_jax.datatypes import TrajectoryLabels


def random_trajectory_labels(seed: int, batch: int = 2, steps: int = 5) -> TrajectoryLabels:
    """Labels of ``batch`` examples at ``steps`` times in [0.1, 3] s with normal random
    positions, velocities and accelerations (for gradient checks), all valid."""
    rng = np.random.default_rng(seed)
    normal = lambda: jnp.asarray(rng.normal(size=(batch, steps, 2)), jnp.float32)
    return TrajectoryLabels(
        times=jnp.broadcast_to(jnp.linspace(0.1, 3.0, steps), (batch, steps)),
        positions=normal(),
        velocities=normal(),
        accelerations=normal(),
        valid=jnp.ones((batch, steps), bool),
    )


@pytest.fixture
def random_labels():
    return random_trajectory_labels
