"""The driving-intention GAN: state and one pure training step updating D, then G.

    state = create_gan_state(jax.random.key(0), IntentionConfig())
    step = jax.jit(gan_train_step, donate_argnums=0)      # callers jit (or parallel.jit_sharded)
    state, metrics = step(state, {"camera": V, "route": R, "intention": I_gt})

The step follows the original release (``scripts/carla/train_cGAN.py``; with the unpaired route,
``train_GAN_unpaired.py``) and pix2pix: G runs once on the paired and the unpaired inputs
together, D takes an Adam step on the detached fakes, then G takes one on its adversarial loss
under the updated D plus l1_weight * L_int. G's forward is not recomputed for its gradient:
its VJP is kept from the one forward pass.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct
from flax.training import train_state

from cict_jax.config import GANOptimizerConfig, IntentionConfig
from cict_jax.losses import (
    gan_discriminator_loss,
    intention_generator_loss,
    unpaired_routes,
)
from cict_jax.models.patchgan import PatchDiscriminator
from cict_jax.models.unet import GeneratorUNet

BATCH_KEYS = ("camera", "route", "intention")
DEFAULT_CONFIG = IntentionConfig()


@struct.dataclass
class GANState:
    """Generator and discriminator TrainStates, the dropout key and the (static) config.

    Attributes:
      generator: TrainState of G (``apply_fn`` = GeneratorUNet.apply).
      discriminator: TrainState of D (``apply_fn`` = PatchDiscriminator.apply).
      rng: typed PRNG key; split once per step for G's dropout.
      config: IntentionConfig the state was created for (not a pytree leaf: image size and
        losses are part of the compiled step).
    """

    generator: train_state.TrainState
    discriminator: train_state.TrainState
    rng: jax.Array
    config: IntentionConfig = struct.field(pytree_node=False, default=DEFAULT_CONFIG)

    @property
    def step(self) -> jax.Array:
        """Number of completed training steps."""
        return self.generator.step


def generator_model(config: IntentionConfig, compute_dtype: Any = None) -> GeneratorUNet:
    """G for ``config`` (image size, width, dropout).

    ``compute_dtype=jnp.bfloat16`` gives the fast inference variant (bfloat16 operands, float32
    accumulation; see GeneratorUNet); apply it to :func:`inference_params` for full speed.
    """
    return GeneratorUNet(
        image_height=config.image_height,
        image_width=config.image_width,
        features=config.generator_features,
        dropout_rate=config.dropout_rate,
        compute_dtype=compute_dtype,
    )


def inference_params(params: Any, dtype: Any = jnp.bfloat16) -> Any:
    """G's parameters cast once to ``dtype`` for a ``compute_dtype=dtype`` generator (casting
    41.8 M float32 weights inside every call would cost more than the bfloat16 saves)."""
    return jax.tree.map(lambda p: p.astype(dtype), params)


def discriminator_model(config: IntentionConfig) -> PatchDiscriminator:
    """D for ``config`` (image size, width)."""
    return PatchDiscriminator(
        image_height=config.image_height,
        image_width=config.image_width,
        features=config.discriminator_features,
    )


def gan_optimizer(config: GANOptimizerConfig) -> optax.GradientTransformation:
    """``clip_grad_value_(clip_value)`` then Adam(learning_rate, (b1, b2)), as the original."""
    return optax.chain(
        optax.clip(config.clip_value),
        optax.adam(config.learning_rate, b1=config.b1, b2=config.b2),
    )


def create_gan_state(rng: jax.Array, config: IntentionConfig = DEFAULT_CONFIG) -> GANState:
    """Fresh G and D parameters (PyTorch's default initialisation) and Adam states.

    Args:
      rng: a PRNG key (typed ``jax.random.key`` or raw uint32); deterministic given it.
      config: networks, losses and optimizers.
    """
    if not jax.dtypes.issubdtype(rng.dtype, jax.dtypes.prng_key):
        rng = jax.random.wrap_key_data(rng)
    g_rng, d_rng, step_rng = jax.random.split(rng, 3)
    generator, discriminator = generator_model(config), discriminator_model(config)
    image = jnp.zeros((1, config.image_height, config.image_width, 3), jnp.float32)
    g_params = generator.init(g_rng, image, image)["params"]
    d_params = discriminator.init(d_rng, image[..., :1], image, image)["params"]
    tx = gan_optimizer(config.optimizer)
    return GANState(
        generator=train_state.TrainState.create(apply_fn=generator.apply, params=g_params, tx=tx),
        discriminator=train_state.TrainState.create(
            apply_fn=discriminator.apply, params=d_params, tx=tx
        ),
        rng=step_rng,
        config=config,
    )


def _unpack_batch(
    batch: Mapping[str, jax.Array], config: IntentionConfig
) -> tuple[jax.Array, jax.Array, jax.Array]:
    missing = [key for key in BATCH_KEYS if key not in batch]
    if missing:
        raise KeyError(
            f"batch: missing key(s) {missing}; expected {list(BATCH_KEYS)} with camera and "
            "route (B, H, W, 3) and intention (B, H, W, 1), float in [-1, 1]"
        )
    camera, route, intention = batch["camera"], batch["route"], batch["intention"]
    size = (config.image_height, config.image_width)
    if camera.ndim != 4 or tuple(camera.shape[1:]) != (*size, 3):
        raise ValueError(
            f"batch['camera']: expected shape (B, {size[0]}, {size[1]}, 3), float in [-1, 1], "
            f"got {camera.shape}"
        )
    for name, value, channels in (("route", route, 3), ("intention", intention, 1)):
        expected = (camera.shape[0], *size, channels)
        if tuple(value.shape) != expected:
            raise ValueError(
                f"batch['{name}']: expected shape {expected} (B as camera), got {value.shape}"
            )
    return camera, route, intention


def gan_train_step(
    state: GANState, batch: Mapping[str, jax.Array]
) -> tuple[GANState, dict[str, jax.Array]]:
    """One D update, then one G update (pure; jit it at the call site).

    Args:
      state: GANState.
      batch: ``camera`` V (B, H, W, 3), ``route`` R (B, H, W, 3), ``intention`` I_gt
        (B, H, W, 1), float32 in [-1, 1], H x W the configured image size.
    Returns:
      (new state, metrics): ``d_loss``, ``d_real``, ``d_fake`` (and ``d_fake_unpaired``),
      ``g_loss``, ``g_adversarial``, ``g_l1``, and the global norms ``g_grad_norm``,
      ``d_grad_norm``, ``g_param_norm``, ``d_param_norm`` (after the update); all () float32.
    """
    config = state.config.loss
    camera, route, intention = _unpack_batch(batch, state.config)
    batch_size = camera.shape[0]
    rng, dropout_rng = jax.random.split(state.rng)

    # G's inputs: the paired routes, then (paper eq. 3) each camera with another sample's route.
    if config.unpaired_route:
        g_camera = jnp.concatenate([camera, camera], axis=0)
        g_route = jnp.concatenate([route, unpaired_routes(route)], axis=0)
    else:
        g_camera, g_route = camera, route

    def generate(params: Any) -> jax.Array:
        return state.generator.apply_fn(
            {"params": params},
            g_camera,
            g_route,
            deterministic=False,
            rngs={"dropout": dropout_rng},
        )

    fakes, generator_vjp = jax.vjp(generate, state.generator.params)

    def split(logits: jax.Array) -> tuple[jax.Array, jax.Array | None]:
        if config.unpaired_route:
            return logits[:batch_size], logits[batch_size:]
        return logits, None

    def discriminator_loss(params: Any) -> tuple[jax.Array, dict[str, jax.Array]]:
        # One D pass over [real; fakes]: better matmul shapes than separate passes.
        logits = state.discriminator.apply_fn(
            {"params": params},
            jnp.concatenate([intention, jax.lax.stop_gradient(fakes)], axis=0),
            jnp.concatenate([camera, g_camera], axis=0),
            jnp.concatenate([route, g_route], axis=0),
        )
        fake, fake_unpaired = split(logits[batch_size:])
        return gan_discriminator_loss(
            logits[:batch_size], fake, fake_unpaired, gan_form=config.gan_form
        )

    (d_loss, d_terms), d_grads = jax.value_and_grad(discriminator_loss, has_aux=True)(
        state.discriminator.params
    )
    discriminator = state.discriminator.apply_gradients(grads=d_grads)

    def generator_loss(fakes: jax.Array) -> tuple[jax.Array, dict[str, jax.Array]]:
        logits = discriminator.apply_fn({"params": discriminator.params}, fakes, g_camera, g_route)
        fake, fake_unpaired = split(logits)
        return intention_generator_loss(
            fakes[:batch_size], intention, fake, fake_unpaired, config=config
        )

    (g_loss, g_terms), d_fakes = jax.value_and_grad(generator_loss, has_aux=True)(fakes)
    (g_grads,) = generator_vjp(d_fakes)
    generator = state.generator.apply_gradients(grads=g_grads)

    metrics = {
        "d_loss": d_loss,
        **{f"d_{name}": value for name, value in d_terms.items()},
        "g_loss": g_loss,
        **{f"g_{name}": value for name, value in g_terms.items()},
        "g_grad_norm": optax.tree.norm(g_grads),
        "d_grad_norm": optax.tree.norm(d_grads),
        "g_param_norm": optax.tree.norm(generator.params),
        "d_param_norm": optax.tree.norm(discriminator.params),
    }
    new_state = state.replace(generator=generator, discriminator=discriminator, rng=rng)
    return new_state, metrics
