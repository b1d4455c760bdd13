"""Optimizers built from the config dataclasses (pure: they return optax transformations)."""

from __future__ import annotations

import optax

from cict_jax.config import OptimizerConfig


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
