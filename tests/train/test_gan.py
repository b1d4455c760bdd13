"""The GAN train step: parameter counts of the state, the D patch grid, gradients equal to a
direct formulation, a few steps lowering L_int, and bad-batch errors."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from cict_jax.config import GANLossConfig, GANOptimizerConfig, IntentionConfig
from cict_jax.losses import gan_discriminator_loss, intention_generator_loss, unpaired_routes
from cict_jax.train.gan import GANState, create_gan_state, gan_train_step

# The architecture at a small width; a larger learning rate than the paper's so that six steps
# show the trend of the loss.
SMALL = IntentionConfig(
    image_height=128,
    image_width=128,
    generator_features=4,
    discriminator_features=4,
    optimizer=GANOptimizerConfig(learning_rate=3e-3),
)


def _count(tree):
    return sum(x.size for x in jax.tree.leaves(tree))


def _batch(batch_size=2, height=128, width=128, seed=0):
    """Camera and route noise and an intention mask like a real one: a band from the bottom
    centre of the image (-1 elsewhere)."""
    rng = np.random.default_rng(seed)
    camera = rng.uniform(-1, 1, (batch_size, height, width, 3)).astype(np.float32)
    route = rng.uniform(-1, 1, (batch_size, height, width, 3)).astype(np.float32)
    intention = -np.ones((batch_size, height, width, 1), np.float32)
    intention[:, height // 2 :, width // 3 : 2 * width // 3] = 1.0
    return {
        "camera": jnp.asarray(camera),
        "route": jnp.asarray(route),
        "intention": jnp.asarray(intention),
    }


def test_full_size_state_has_the_original_parameter_counts():
    state = jax.eval_shape(lambda: create_gan_state(jax.random.key(0), IntentionConfig()))
    assert isinstance(state, GANState)
    assert _count(state.generator.params) == 41_820_161
    assert _count(state.discriminator.params) == 2_768_832


def test_discriminator_patch_grid_is_h_over_16_by_w_over_16():
    state = jax.eval_shape(lambda: create_gan_state(jax.random.key(0), IntentionConfig()))
    image = jax.ShapeDtypeStruct((3, 128, 256, 3), jnp.float32)
    mask = jax.ShapeDtypeStruct((3, 128, 256, 1), jnp.float32)
    logits = jax.eval_shape(
        lambda p, m, v, r: state.discriminator.apply_fn({"params": p}, m, v, r),
        state.discriminator.params,
        mask,
        image,
        image,
    )
    assert logits.shape == (3, 8, 16, 1)


def _direct_formulation(state, batch):
    """D's loss on detached fakes, then G's loss differentiated end to end through D's updated
    params (recomputing G's forward with the step's dropout key)."""
    _, dropout_rng = jax.random.split(state.rng)
    camera, route, intention = batch["camera"], batch["route"], batch["intention"]
    b = camera.shape[0]
    cams = jnp.concatenate([camera, camera])
    routes = jnp.concatenate([route, unpaired_routes(route)])

    def generate(g_params):
        return state.generator.apply_fn(
            {"params": g_params}, cams, routes, deterministic=False, rngs={"dropout": dropout_rng}
        )

    def disc(d_params, masks, v, r):
        return state.discriminator.apply_fn({"params": d_params}, masks, v, r)

    fakes = jax.lax.stop_gradient(generate(state.generator.params))

    def d_loss_fn(d_params):
        real = disc(d_params, intention, camera, route)
        fake = disc(d_params, fakes[:b], camera, route)
        unpaired = disc(d_params, fakes[b:], camera, routes[b:])
        return gan_discriminator_loss(real, fake, unpaired)[0]

    d_loss, d_grads = jax.value_and_grad(d_loss_fn)(state.discriminator.params)
    new_d = state.discriminator.apply_gradients(grads=d_grads)

    def g_loss_fn(g_params):
        out = generate(g_params)
        fake = disc(new_d.params, out[:b], camera, route)
        unpaired = disc(new_d.params, out[b:], camera, routes[b:])
        return intention_generator_loss(out[:b], intention, fake, unpaired)[0]

    g_loss, g_grads = jax.value_and_grad(g_loss_fn)(state.generator.params)
    return {
        "d_loss": d_loss,
        "g_loss": g_loss,
        "discriminator_grads": d_grads,
        "generator_grads": g_grads,
    }


@pytest.fixture(scope="module")
def small_state():
    return jax.jit(lambda key: create_gan_state(key, SMALL))(jax.random.key(0))


@pytest.fixture(scope="module")
def step():
    return jax.jit(gan_train_step)


def test_step_equals_the_direct_formulation(small_state, step):
    """The step's losses and gradient norms equal those of the textbook formulation: D's loss
    on detached fakes, then G's loss differentiated end to end through D's updated params."""
    state, batch = small_state, _batch()
    new_state, metrics = step(state, batch)

    reference = jax.jit(_direct_formulation)(state, batch)
    np.testing.assert_allclose(metrics["d_loss"], reference["d_loss"], rtol=1e-4)
    np.testing.assert_allclose(metrics["g_loss"], reference["g_loss"], rtol=1e-4)
    # Adam's first moment after one step is (1 - b1) * gradient clipped by value at 20:
    # compare whole gradients.
    for name in ("generator", "discriminator"):
        mu = getattr(new_state, name).opt_state[1][0].mu
        jax.tree.map(
            lambda a, b: np.testing.assert_allclose(
                a, 0.5 * np.clip(b, -20.0, 20.0), rtol=2e-3, atol=1e-5
            ),
            mu,
            reference[f"{name}_grads"],
        )
    np.testing.assert_allclose(
        metrics["g_grad_norm"], optax.tree.norm(reference["generator_grads"]), rtol=1e-3
    )
    assert int(new_state.step) == 1 and int(new_state.discriminator.step) == 1


def test_a_few_steps_lower_the_l1_loss(small_state, step):
    state, batch = small_state, _batch()
    l1 = []
    for _ in range(6):
        state, metrics = step(state, batch)
        assert all(np.isfinite(float(v)) for v in metrics.values()), metrics
        l1.append(float(metrics["g_l1"]))
    assert l1[-1] < 0.8 * l1[0], l1
    expected_keys = {
        "d_loss",
        "d_real",
        "d_fake",
        "d_fake_unpaired",
        "g_loss",
        "g_adversarial",
        "g_l1",
        "g_grad_norm",
        "d_grad_norm",
        "g_param_norm",
        "d_param_norm",
    }
    assert set(metrics) == expected_keys
    assert int(state.step) == 6


def test_paired_only_bce_form_runs():
    config = IntentionConfig(
        image_height=128,
        image_width=128,
        generator_features=2,
        discriminator_features=2,
        loss=GANLossConfig(gan_form="bce", unpaired_route=False),
    )
    state = jax.jit(lambda key: create_gan_state(key, config))(jax.random.key(1))
    state, metrics = jax.jit(gan_train_step)(state, _batch(batch_size=1))
    assert "d_fake_unpaired" not in metrics
    assert np.isfinite(float(metrics["g_loss"]))
    assert float(metrics["d_real"]) > 0.0  # BCE terms are positive


def test_bad_batch_errors_name_the_field():
    state = jax.eval_shape(lambda: create_gan_state(jax.random.key(0), SMALL))
    batch = _batch(batch_size=1)
    with pytest.raises(KeyError, match="intention"):
        jax.eval_shape(gan_train_step, state, {"camera": batch["camera"], "route": batch["route"]})
    wrong = dict(batch, camera=jnp.zeros((1, 128, 256, 3)))
    with pytest.raises(ValueError, match=r"camera'\]: expected shape \(B, 128, 128, 3\)"):
        jax.eval_shape(gan_train_step, state, wrong)
    wrong = dict(batch, intention=jnp.zeros((1, 128, 128, 3)))
    with pytest.raises(ValueError, match=r"intention'\]: expected shape \(1, 128, 128, 1\)"):
        jax.eval_shape(gan_train_step, state, wrong)
    wrong = dict(batch, route=jnp.zeros((2, 128, 128, 3)))
    with pytest.raises(ValueError, match=r"route'\]: expected shape \(1, 128, 128, 3\)"):
        jax.eval_shape(gan_train_step, state, wrong)
