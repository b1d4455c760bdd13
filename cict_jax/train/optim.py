"""Optimizers built from the config dataclasses (pure: they return optax transformations)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax.training import train_state

from cict_jax.config import LRScheduleConfig, OptimizerConfig


def trajectory_optimizer(
    config: OptimizerConfig = OptimizerConfig(),
) -> optax.GradientTransformation:
    """The original's ``torch.optim.Adam(lr, weight_decay)`` after ``clip_grad_value_``:
    gradients are clipped by value, then the L2 term weight_decay * params is added (PyTorch's
    coupled weight decay), then Adam."""
    parts = []
    if config.clip_value > 0:
        parts.append(optax.clip(config.clip_value))
    if config.weight_decay > 0:
        parts.append(optax.add_decayed_weights(config.weight_decay))
    parts.append(
        optax.inject_hyperparams(optax.adam)(
            learning_rate=config.learning_rate, b1=config.b1, b2=config.b2
        )
    )
    return optax.chain(*parts)


def lr_factor_schedule(
    schedule: LRScheduleConfig, num_steps: int
) -> Callable[[jax.Array], jax.Array] | None:
    """step -> the factor of ``schedule`` at that step, () float32 (``None`` for
    ``"constant"``: the caller then applies its updates unscaled, as before schedules
    existed, so that a constant run stays bit-identical)."""
    if schedule.kind == "constant":
        return None
    start, span = schedule.decay_start, schedule.end(num_steps) - schedule.decay_start
    if schedule.kind == "cosine":
        decay = optax.cosine_decay_schedule(1.0, span, alpha=schedule.final_scale)
    else:
        decay = optax.linear_schedule(1.0, schedule.final_scale, span)
    joined = optax.join_schedules([optax.constant_schedule(1.0), decay], [start])
    return lambda step: jnp.asarray(joined(step), jnp.float32)


def apply_scaled_gradients(
    state: train_state.TrainState, grads: Any, factor: jax.Array | None
) -> train_state.TrainState:
    """``state.apply_gradients(grads=grads)`` with the optimizer's update multiplied by
    ``factor`` (() float32; ``None``: unscaled). For Adam, scaling the update is scaling the
    learning rate; the optimizer's moments are those of the unscaled run."""
    if factor is None:
        return state.apply_gradients(grads=grads)
    updates, opt_state = state.tx.update(grads, state.opt_state, state.params)
    updates = jax.tree.map(lambda u: (u * factor).astype(u.dtype), updates)
    return state.replace(step=state.step + 1, params=optax.apply_updates(state.params, updates),
                         opt_state=opt_state)

