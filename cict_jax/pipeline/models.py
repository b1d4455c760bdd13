"""The networks of the trained pipeline and the type of its parameters.

    g = generator_model(config.intention)            # G: (V, R) -> intention mask I
    d = discriminator_model(config.intention)        # D: (I, V, R) -> patch logits
    g_params = init_generator_params(rng, config.intention)
    params = CICTParams(generator=g_params, trajectory=traj.init(rng, config.trajectory))

Training builds its states from these factories; inference (prediction, planning, loading a
checkpoint for inference) needs nothing else.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from cict_jax.config import IntentionConfig
from cict_jax.models.patchgan import PatchDiscriminator
from cict_jax.models.unet import GeneratorUNet


@struct.dataclass
class CICTParams:
    """The trained pipeline's parameters.

    Attributes:
      generator: G's parameters (:func:`generator_model`).
      trajectory: the trajectory model's parameters (``cict_jax.models.trajectory_api.init``).
    """

    generator: Any
    trajectory: Any


def model_compute_dtype(name: str) -> Any:
    """The ``compute_dtype`` a model takes for a config's ``compute_dtype`` name: None (the
    exact float32 path) for ``"float32"``, ``jnp.bfloat16`` for ``"bfloat16"``."""
    return None if name == "float32" else jnp.dtype(name).type


def generator_model(config: IntentionConfig, compute_dtype: Any = None) -> GeneratorUNet:
    """G for ``config`` (image size, width, dropout, ``config.compute_dtype``).

    ``compute_dtype`` overrides the config's (e.g. ``jnp.bfloat16`` for the fast inference
    variant, bfloat16 operands with float32 accumulation, see GeneratorUNet; apply it to
    :func:`inference_params` to skip the per-call cast of the weights; ``jnp.float32`` for the
    float32 reference).
    """
    if compute_dtype is None:
        compute_dtype = model_compute_dtype(config.compute_dtype)
    elif jnp.dtype(compute_dtype) == jnp.float32:
        compute_dtype = None
    return GeneratorUNet(
        image_height=config.image_height,
        image_width=config.image_width,
        features=config.generator_features,
        dropout_rate=config.dropout_rate,
        compute_dtype=compute_dtype,
    )


def discriminator_model(config: IntentionConfig) -> PatchDiscriminator:
    """D for ``config`` (image size, width, ``config.compute_dtype``)."""
    return PatchDiscriminator(
        image_height=config.image_height,
        image_width=config.image_width,
        features=config.discriminator_features,
        compute_dtype=model_compute_dtype(config.compute_dtype),
    )


def _blank_image(config: IntentionConfig, channels: int) -> jax.Array:
    return jnp.zeros((1, config.image_height, config.image_width, channels), jnp.float32)


# Compiled, as every init here: Flax's init runs the whole forward pass, which eagerly is
# hundreds of separately compiled small ops.
@functools.partial(jax.jit, static_argnums=1)
def init_generator_params(rng: jax.Array, config: IntentionConfig) -> Any:
    """G's initial parameters (PyTorch's default initialisation; deterministic given rng)."""
    image = _blank_image(config, 3)
    return generator_model(config).init(rng, image, image)["params"]


@functools.partial(jax.jit, static_argnums=1)
def init_discriminator_params(rng: jax.Array, config: IntentionConfig) -> Any:
    """D's initial parameters (deterministic given rng)."""
    image = _blank_image(config, 3)
    return discriminator_model(config).init(rng, image[..., :1], image, image)["params"]


def inference_params(params: Any, dtype: Any = jnp.bfloat16) -> Any:
    """G's parameters cast once to ``dtype`` for a ``compute_dtype=dtype`` generator (casting
    41.8 M float32 weights inside every call would cost more than the bfloat16 saves)."""
    return jax.tree.map(lambda p: p.astype(dtype), params)
