"""The driving-intention losses (paper eqs. 2-3) against hand-worked values, both GAN forms."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cict_jax.config import ConfigError, GANLossConfig
from cict_jax.losses import (
    gan_discriminator_loss,
    gan_generator_adversarial_loss,
    intention_generator_loss,
    intention_l1_loss,
    unpaired_routes,
)


def patches(*values):
    """A (1, 1, N, 1) patch-logit map."""
    return jnp.asarray(values, jnp.float32).reshape(1, 1, -1, 1)


REAL = patches(1.0, 0.5)
FAKE = patches(0.0, 1.0)
FAKE_UNPAIRED = patches(-1.0, 0.5)


def test_l1_loss_hand_worked():
    predicted = jnp.asarray([0.5, -1.0, 0.0, 1.0]).reshape(1, 2, 2, 1)
    target = jnp.asarray([1.0, -1.0, -1.0, 1.0]).reshape(1, 2, 2, 1)
    assert float(intention_l1_loss(predicted, target)) == pytest.approx((0.5 + 0 + 1 + 0) / 4)
    with pytest.raises(ValueError, match="predicted"):
        intention_l1_loss(predicted, target[:, :1])


def test_lsgan_discriminator_loss_hand_worked():
    # real: ((1-1)^2 + (0.5-1)^2)/2 = 0.125; fake: (0 + 1)/2 = 0.5; unpaired: (1 + 0.25)/2.
    loss, terms = gan_discriminator_loss(REAL, FAKE, FAKE_UNPAIRED, gan_form="lsgan")
    assert float(terms["real"]) == pytest.approx(0.125)
    assert float(terms["fake"]) == pytest.approx(0.5)
    assert float(terms["fake_unpaired"]) == pytest.approx(0.625)
    assert float(loss) == pytest.approx(0.5 * (0.125 + 0.5 * (0.5 + 0.625)))
    paired, terms = gan_discriminator_loss(REAL, FAKE, gan_form="lsgan")
    assert float(paired) == pytest.approx(0.5 * (0.125 + 0.5))
    assert "fake_unpaired" not in terms


def test_lsgan_generator_loss_hand_worked():
    # paired: ((0-1)^2 + (1-1)^2)/2 = 0.5; unpaired: ((-1-1)^2 + (0.5-1)^2)/2 = 2.125.
    assert float(gan_generator_adversarial_loss(FAKE)) == pytest.approx(0.5)
    assert float(gan_generator_adversarial_loss(FAKE, FAKE_UNPAIRED)) == pytest.approx(
        0.5 * (0.5 + 2.125)
    )


def test_bce_losses_hand_worked():
    """With logits 0 and ln 3, sigmoid is 1/2 and 3/4: -log values are ln 2, ln 4/3 (target 1)
    and ln 2, ln 4 (target 0)."""
    ln3 = math.log(3.0)
    real, fake, unpaired = patches(0.0, ln3), patches(0.0, ln3), patches(-ln3, -ln3)
    loss, terms = gan_discriminator_loss(real, fake, unpaired, gan_form="bce")
    assert float(terms["real"]) == pytest.approx((math.log(2) + math.log(4 / 3)) / 2, rel=1e-6)
    assert float(terms["fake"]) == pytest.approx((math.log(2) + math.log(4)) / 2, rel=1e-6)
    # sigmoid(-ln 3) = 1/4: -log(1 - 1/4) = ln 4/3 for both patches.
    assert float(terms["fake_unpaired"]) == pytest.approx(math.log(4 / 3), rel=1e-6)
    expected = 0.5 * (float(terms["real"]) + 0.5 * (float(terms["fake"]) + math.log(4 / 3)))
    assert float(loss) == pytest.approx(expected, rel=1e-6)
    # G, non-saturating: -log sigmoid(x); -log(1/4) = ln 4 for the unpaired patches.
    g = gan_generator_adversarial_loss(fake, unpaired, gan_form="bce")
    assert float(g) == pytest.approx(0.5 * ((math.log(2) + math.log(4 / 3)) / 2 + math.log(4)))


def test_bce_is_stable_for_large_logits():
    big = patches(80.0, -80.0)
    loss, terms = gan_discriminator_loss(big, big, gan_form="bce")
    assert np.isfinite(float(loss))
    assert float(terms["real"]) == pytest.approx(40.0, rel=1e-5)  # (0 + 80) / 2
    grads = jax.grad(lambda x: gan_generator_adversarial_loss(x, gan_form="bce"))(big)
    assert np.all(np.isfinite(np.asarray(grads)))


def test_generator_loss_weights_l1_by_config():
    predicted = jnp.full((1, 2, 2, 1), 0.5)
    target = jnp.ones((1, 2, 2, 1))
    loss, terms = intention_generator_loss(predicted, target, FAKE, FAKE_UNPAIRED)
    assert float(terms["l1"]) == pytest.approx(0.5)
    assert float(terms["adversarial"]) == pytest.approx(1.3125)
    assert float(loss) == pytest.approx(1.3125 + 100 * 0.5)
    config = GANLossConfig(gan_form="lsgan", l1_weight=10.0)
    loss, _ = intention_generator_loss(predicted, target, FAKE, config=config)
    assert float(loss) == pytest.approx(0.5 + 10 * 0.5)


def test_unpaired_routes_rolls_the_batch():
    route = jnp.arange(3.0).reshape(3, 1, 1, 1) * jnp.ones((3, 2, 2, 3))
    np.testing.assert_array_equal(unpaired_routes(route)[:, 0, 0, 0], [2.0, 0.0, 1.0])


def test_unknown_gan_form_is_an_error():
    with pytest.raises(ValueError, match="gan_form"):
        gan_discriminator_loss(REAL, FAKE, gan_form="wgan")
    with pytest.raises(ConfigError, match="gan_form"):
        GANLossConfig(gan_form="wgan")


def test_losses_jit_and_grad():
    loss_fn = jax.jit(lambda r, f: gan_discriminator_loss(r, f)[0])
    assert float(loss_fn(REAL, FAKE)) == pytest.approx(0.3125)
    grad = jax.grad(lambda f: gan_generator_adversarial_loss(f))(FAKE)
    # d/dx mean((x - 1)^2) = 2 (x - 1) / N with N = 2.
    np.testing.assert_allclose(np.asarray(grad).ravel(), [-1.0, 0.0], atol=1e-6)
