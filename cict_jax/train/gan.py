"""The driving-intention GAN: state and one pure training step updating D, then G.

    state = create_gan_state(jax.random.key(0), IntentionConfig())
    step = jax.jit(gan_train_step, donate_argnums=0)      # callers jit (or parallel.jit_sharded)
    state, metrics = step(state, {"camera": V, "route": R, "intention": I_gt})

:func:`gan_pass` is the GAN half of a step (G's forward, D's update, the cotangent of G's
loss), public so that the combined step adds other losses of G's output before G's update.
The step follows the original release (``scripts/carla/train_cGAN.py``; with the unpaired route,
``train_GAN_unpaired.py``) and pix2pix: G runs once on the paired and the unpaired inputs
together, D takes an Adam step on the detached fakes, then G takes one on its adversarial loss
under the updated D plus l1_weight * L_int. G's forward is not recomputed for its gradient:
its VJP is kept from the one forward pass.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct
from flax.training import train_state

from cict_jax.config import GANLossConfig, GANOptimizerConfig, IntentionConfig
from cict_jax.losses import (
    gan_discriminator_loss,
    intention_generator_loss,
    unpaired_routes,
)
from cict_jax.pipeline.models import (
    discriminator_model,
    generator_model,
    init_discriminator_params,
    init_generator_params,
)
from cict_jax.train.optim import apply_scaled_gradients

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
    g_params = init_generator_params(g_rng, config)
    d_params = init_discriminator_params(d_rng, config)
    tx = gan_optimizer(config.optimizer)
    return GANState(
        generator=train_state.TrainState.create(apply_fn=generator.apply, params=g_params, tx=tx),
        discriminator=train_state.TrainState.create(
            apply_fn=discriminator.apply, params=d_params, tx=tx
        ),
        rng=step_rng,
        config=config,
    )


def check_batch(
    batch: Mapping[str, jax.Array], config: IntentionConfig
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(camera, route, intention) of ``batch`` after checking keys and shapes against
    ``config``'s image size; errors name the field and the expected shape."""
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


def generator_inputs(
    camera: jax.Array, route: jax.Array, config: GANLossConfig
) -> tuple[jax.Array, jax.Array]:
    """G's inputs for a batch: (V, R), followed with the unpaired route by (V, R') (paper
    eq. 3), so that one G pass makes both fakes. (B, H, W, 3) each -> (B or 2 B, H, W, 3)."""
    if not config.unpaired_route:
        return camera, route
    return (
        jnp.concatenate([camera, camera], axis=0),
        jnp.concatenate([route, unpaired_routes(route)], axis=0),
    )


def split_fakes(
    logits: jax.Array, batch_size: int, config: GANLossConfig
) -> tuple[jax.Array, jax.Array | None]:
    """D's logits of the fakes (B or 2 B, ...) -> (paired, unpaired or None)."""
    if config.unpaired_route:
        return logits[:batch_size], logits[batch_size:]
    return logits, None


def discriminator_update(
    discriminator: train_state.TrainState,
    batch: tuple[jax.Array, jax.Array, jax.Array],
    g_inputs: tuple[jax.Array, jax.Array],
    fakes: jax.Array,
    config: GANLossConfig,
    lr_factor: jax.Array | None = None,
) -> tuple[train_state.TrainState, jax.Array, dict[str, jax.Array], Any]:
    """One optimizer step of D on real (V, R, I_gt) and the detached fakes.

    Args:
      discriminator: D's TrainState.
      batch: (camera, route, intention), (B, H, W, 3 / 3 / 1).
      g_inputs: (camera, route) that G was applied to (:func:`generator_inputs`).
      fakes: G(g_inputs), (B or 2 B, H, W, 1); gradients do not flow into it.
      config: loss settings.
      lr_factor: the learning-rate schedule's factor for this step (None: 1).
    Returns:
      (updated TrainState, loss, loss terms, gradients).
    """
    camera, route, intention = batch
    batch_size = camera.shape[0]

    def loss_fn(params: Any) -> tuple[jax.Array, dict[str, jax.Array]]:
        # One D pass over [real; fakes]: better matmul shapes than separate passes.
        logits = discriminator.apply_fn(
            {"params": params},
            jnp.concatenate([intention, jax.lax.stop_gradient(fakes)], axis=0),
            jnp.concatenate([camera, g_inputs[0]], axis=0),
            jnp.concatenate([route, g_inputs[1]], axis=0),
        )
        fake, fake_unpaired = split_fakes(logits[batch_size:], batch_size, config)
        return gan_discriminator_loss(
            logits[:batch_size], fake, fake_unpaired, gan_form=config.gan_form
        )

    (loss, terms), grads = jax.value_and_grad(loss_fn, has_aux=True)(discriminator.params)
    return apply_scaled_gradients(discriminator, grads, lr_factor), loss, terms, grads


def generator_loss_at(
    discriminator: train_state.TrainState,
    fakes: jax.Array,
    g_inputs: tuple[jax.Array, jax.Array],
    intention: jax.Array,
    config: GANLossConfig,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """G's loss (adversarial under ``discriminator`` + l1_weight * L_int) as a function of the
    fakes, so that callers differentiate it w.r.t. ``fakes`` and pull back through G's VJP
    (adding other losses of the fakes, e.g. a trajectory loss through the potential map).

    Args:
      discriminator: D's TrainState (normally just updated by :func:`discriminator_update`).
      fakes: G(g_inputs), (B or 2 B, H, W, 1); the first B are G(V, R).
      g_inputs: (camera, route) of :func:`generator_inputs`.
      intention: I_gt, (B, H, W, 1).
      config: loss settings.
    Returns:
      (loss, terms) as :func:`cict_jax.losses.intention_generator_loss`.
    """
    batch_size = intention.shape[0]
    logits = discriminator.apply_fn({"params": discriminator.params}, fakes, *g_inputs)
    fake, fake_unpaired = split_fakes(logits, batch_size, config)
    return intention_generator_loss(
        fakes[:batch_size], intention, fake, fake_unpaired, config=config
    )


class GANPass(NamedTuple):
    """The GAN half of a training step, before G's update (:func:`gan_pass`).

    Attributes:
      fakes: G(g_inputs), (B or 2 B, H, W, 1); the first B are G(V, R).
      fakes_cotangent: d(G's loss) / d fakes, same shape (add other losses' cotangents here).
      generator_vjp: pulls a cotangent of ``fakes`` back to G's parameter gradient.
      discriminator: D's TrainState after its step.
      d_loss, d_terms, d_grads: D's loss, its terms and its gradient.
      g_loss, g_terms: G's GAN loss (adversarial + l1_weight L_int) and its terms.
      rng: the key for the next step.
    """

    fakes: jax.Array
    fakes_cotangent: jax.Array
    generator_vjp: Callable[[jax.Array], tuple[Any]]
    discriminator: train_state.TrainState
    d_loss: jax.Array
    d_terms: dict[str, jax.Array]
    d_grads: Any
    g_loss: jax.Array
    g_terms: dict[str, jax.Array]
    rng: jax.Array


def gan_pass(
    state: GANState,
    camera: jax.Array,
    route: jax.Array,
    intention: jax.Array,
    lr_factor: jax.Array | None = None,
) -> GANPass:
    """G's forward (once, on the paired and the unpaired inputs), D's step on the detached
    fakes, and the cotangent of G's loss under the updated D w.r.t. the fakes.

    Args:
      state: GANState.
      camera, route: (B, H, W, 3) float32 in [-1, 1]; intention: I_gt (B, H, W, 1).
      lr_factor: the learning-rate schedule's factor for D's step (None: 1).
    """
    config = state.config.loss
    rng, dropout_rng = jax.random.split(state.rng)
    g_inputs = generator_inputs(camera, route, config)

    def generate(params: Any) -> jax.Array:
        return state.generator.apply_fn(
            {"params": params}, *g_inputs, deterministic=False, rngs={"dropout": dropout_rng}
        )

    # G's forward runs once; its VJP gives G's gradient after D's update.
    fakes, generator_vjp = jax.vjp(generate, state.generator.params)
    discriminator, d_loss, d_terms, d_grads = discriminator_update(
        state.discriminator, (camera, route, intention), g_inputs, fakes, config, lr_factor
    )
    (g_loss, g_terms), fakes_cotangent = jax.value_and_grad(
        lambda f: generator_loss_at(discriminator, f, g_inputs, intention, config), has_aux=True
    )(fakes)
    return GANPass(fakes, fakes_cotangent, generator_vjp, discriminator, d_loss, d_terms,
                   d_grads, g_loss, g_terms, rng)


def gan_metrics(result: GANPass, g_grads: Any) -> dict[str, jax.Array]:
    """``d_loss``, ``d_<term>``, ``g_loss``, ``g_<term>``, ``g_grad_norm``, ``d_grad_norm``."""
    return {
        "d_loss": result.d_loss,
        **{f"d_{name}": value for name, value in result.d_terms.items()},
        "g_loss": result.g_loss,
        **{f"g_{name}": value for name, value in result.g_terms.items()},
        "g_grad_norm": optax.tree.norm(g_grads),
        "d_grad_norm": optax.tree.norm(result.d_grads),
    }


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
    camera, route, intention = check_batch(batch, state.config)
    result = gan_pass(state, camera, route, intention)
    (g_grads,) = result.generator_vjp(result.fakes_cotangent)
    generator = state.generator.apply_gradients(grads=g_grads)
    metrics = {
        **gan_metrics(result, g_grads),
        "g_param_norm": optax.tree.norm(generator.params),
        "d_param_norm": optax.tree.norm(result.discriminator.params),
    }
    new_state = state.replace(
        generator=generator, discriminator=result.discriminator, rng=result.rng
    )
    return new_state, metrics
