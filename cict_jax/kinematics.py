"""Exact time derivatives of a trajectory function by forward-mode autodiff.

A trajectory function maps times ``t`` of any shape S (seconds) to positions (*S, 2) metres,
each output depending only on its own time (the neural trajectory is evaluated independently
per query time). For such an elementwise function, the directional derivative along a tangent
of ones is exactly the per-time derivative, so one forward pass with a tangent yields
velocities for every query at once, with no ``vmap`` over times and no finite differences.

Two backends: nested ``jax.jvp`` (any primitive; fastest forward query on CPU) and
``jax.experimental.jet`` (Taylor mode; linear compile time in the order; limited primitives,
e.g. no relu).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax.experimental import jet

TrajectoryFn = Callable[[jax.Array], jax.Array]
METHODS = ("jvp", "jet")


def time_derivatives(
    fn: TrajectoryFn, t: jax.Array, order: int = 3, *, method: str = "jvp"
) -> tuple[jax.Array, ...]:
    """Position and its first ``order`` time derivatives.

    Args:
      fn: elementwise trajectory function, times (*S) -> positions (*S, 2).
      t: (*S) float times.
      order: highest derivative, 0 to 3 (velocity 1, acceleration 2, jerk 3); higher orders
        work too.
      method: ``"jvp"`` (nested forward mode) or ``"jet"`` (Taylor mode).
    Returns:
      ``order + 1`` arrays (*S, 2): position, velocity, acceleration, jerk, ... in the units
      of ``fn`` per unit of ``t``.
    """
    if order < 0:
        raise ValueError(f"order: expected a non-negative integer, got {order}")
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    if order == 0:
        return (fn(t),)
    ones = jnp.ones_like(t)
    if method == "jet":
        series = [ones] + [jnp.zeros_like(t)] * (order - 1)
        primal, terms = jet.jet(fn, (t,), ((*series,),))
        # jet's series terms are the derivatives themselves (not divided by k!).
        return (primal, *terms)

    def stack(k: int) -> Callable[[jax.Array], tuple[jax.Array, ...]]:
        # stack(k)(t) = (f, f', ..., f^(k)); one jvp of stack(k - 1) supplies all of them.
        if k == 0:
            return lambda s: (fn(s),)
        lower = stack(k - 1)

        def derivs(s: jax.Array) -> tuple[jax.Array, ...]:
            primals, tangents = jax.jvp(lower, (s,), (jnp.ones_like(s),))
            return (*primals, tangents[-1])

        return derivs

    return stack(order)(t)
