"""Loss functions (pure). Shapes and equations in each docstring.

Sections: high-order supervision of the neural trajectory (paper eq. 11), then the driving-
intention losses (L1 and the conditional GAN losses, paper eqs. 2-3).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from cict_jax.config import HOSLossConfig
from cict_jax.datatypes import Kinematics

# ---------------------------------------------------------------------------------------------
# High-order supervision (trajectory)
# ---------------------------------------------------------------------------------------------


def _masked_mean(values: jax.Array, valid: jax.Array) -> jax.Array:
    valid = valid.astype(values.dtype)
    return jnp.sum(values * valid) / jnp.maximum(jnp.sum(valid), 1.0)


def hos_loss(
    predicted: Kinematics,
    positions: jax.Array,
    velocities: jax.Array,
    accelerations: jax.Array,
    valid: jax.Array,
    *,
    max_dist: float,
    max_t: float,
    config: HOSLossConfig = HOSLossConfig(),
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """High-order supervision loss (paper eq. 11; SPEC section 7).

    L_T = mean_k |p_hat - y|^2 + l1 |v_hat - y'|^2 + l2 |a_hat - y''|^2, each term on normalised
    quantities: positions / max_dist, velocities / (max_dist / max_t), accelerations /
    (max_dist / max_t^2), so that l1 and l2 do not depend on units. |.|^2 is the squared L2 norm
    over (x, y); the mean runs over the valid label times of every sample.

    Args:
      predicted: Kinematics with position, velocity, acceleration of shape (..., N, 2) in SI.
      positions, velocities, accelerations: (..., N, 2) labels in SI units.
      valid: (..., N) bool mask of real (not padded) label times.
      max_dist: metres; max_t: seconds (the model's normalisation).
      config: the weights l1 (velocity) and l2 (acceleration).
    Returns:
      (loss, terms) with terms ``position``, ``velocity``, ``acceleration`` (unweighted means).
    """
    v_scale = max_dist / max_t
    a_scale = max_dist / max_t**2
    sq = lambda a, b, s: jnp.sum(jnp.square((a - b) / s), axis=-1)
    terms = {
        "position": _masked_mean(sq(predicted.position, positions, max_dist), valid),
        "velocity": _masked_mean(sq(predicted.velocity, velocities, v_scale), valid),
        "acceleration": _masked_mean(sq(predicted.acceleration, accelerations, a_scale), valid),
    }
    loss = (
        terms["position"]
        + config.lambda_velocity * terms["velocity"]
        + config.lambda_acceleration * terms["acceleration"]
    )
    return loss, terms


# ---------------------------------------------------------------------------------------------
# Driving intention (generator / discriminator)
# ---------------------------------------------------------------------------------------------
