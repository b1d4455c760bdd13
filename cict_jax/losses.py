"""Loss functions (pure). Shapes and equations in each docstring.

Sections: high-order supervision of the neural trajectory (paper eq. 11), then the driving-
intention losses (L1 and the conditional GAN losses, paper eqs. 2-3).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from cict_jax.config import GANLossConfig, HOSLossConfig
from cict_jax.datatypes import Kinematics
from cict_jax.metrics import masked_mean

# ---------------------------------------------------------------------------------------------
# High-order supervision (trajectory)
# ---------------------------------------------------------------------------------------------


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
    """High-order supervision loss (paper eq. 11; docs/conventions.md, "Losses").

    L_T = mean_k |p_hat - y|^2 + l1 |v_hat - y'|^2 + l2 |a_hat - y''|^2, each term on normalised
    quantities: positions / max_dist, velocities / (max_dist / max_t), accelerations /
    (max_dist / max_t^2), so that l1 and l2 do not depend on units. |.|^2 is the squared L2 norm
    over (x, y), its y (lateral) component weighted by ``config.lateral_weight`` (1: the
    paper's); the mean runs over the valid label times of every sample.

    Args:
      predicted: Kinematics with position, velocity, acceleration of shape (..., N, 2) in SI.
      positions, velocities, accelerations: (..., N, 2) labels in SI units.
      valid: (..., N) bool mask of real (not padded) label times.
      max_dist: metres; max_t: seconds (the model's normalisation).
      config: the weights l1 (velocity), l2 (acceleration) and the lateral weight.
    Returns:
      (loss, terms) with terms ``position``, ``velocity``, ``acceleration`` (means before the
      lambda weights; with ``lateral_weight`` applied).
    """
    v_scale = max_dist / max_t
    a_scale = max_dist / max_t**2
    # Weight 1 keeps the sum over (x, y): x + 1.0 * y compiles to other float bits (the
    # bit-exact fixture test of the default loss and gradient fails with it).
    if config.lateral_weight == 1.0:
        sq = lambda a, b, s: jnp.sum(jnp.square((a - b) / s), axis=-1)
    else:
        def sq(a, b, s):
            e = jnp.square((a - b) / s)
            return e[..., 0] + config.lateral_weight * e[..., 1]
    terms = {
        "position": masked_mean(sq(predicted.position, positions, max_dist), valid, axis=None),
        "velocity": masked_mean(sq(predicted.velocity, velocities, v_scale), valid, axis=None),
        "acceleration": masked_mean(
            sq(predicted.acceleration, accelerations, a_scale), valid, axis=None
        ),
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

DEFAULT_GAN_LOSS = GANLossConfig()


def intention_l1_loss(predicted: jax.Array, target: jax.Array) -> jax.Array:
    """L_int = mean |I_gt - G(V, R)| over every pixel and example (paper eq. 2).

    Args:
      predicted: G(V, R), (B, H, W, 1) in (-1, 1).
      target: I_gt, same shape, in [-1, 1].
    Returns:
      () float32.
    """
    if predicted.shape != target.shape:
        raise ValueError(
            f"intention_l1_loss: predicted {predicted.shape} and target {target.shape} differ"
        )
    return jnp.mean(jnp.abs(target - predicted))


def unpaired_routes(route: jax.Array) -> jax.Array:
    """R': every sample gets the route of the previous sample of the batch (a roll by one), the
    unpaired route of paper eq. 3. route: (B, H, W, 3) -> (B, H, W, 3). With B = 1, R' = R."""
    return jnp.roll(route, 1, axis=0)


def _gan_criterion(logits: jax.Array, target: float, gan_form: str) -> jax.Array:
    """Mean over patches and examples of the per-patch loss against a constant target."""
    if gan_form == "lsgan":
        return jnp.mean(jnp.square(logits - target))
    if gan_form == "bce":
        # -[t log s(x) + (1 - t) log(1 - s(x))], in the overflow-free form.
        softplus_abs = jnp.log1p(jnp.exp(-jnp.abs(logits)))
        per_patch = jnp.maximum(logits, 0.0) - logits * target + softplus_abs
        return jnp.mean(per_patch)
    raise ValueError(f"gan_form: expected 'lsgan' or 'bce', got {gan_form!r}")


def gan_discriminator_loss(
    real_logits: jax.Array,
    fake_logits: jax.Array,
    fake_unpaired_logits: jax.Array | None = None,
    *,
    gan_form: str = "lsgan",
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """D's loss, the negated conditional adversarial objective of paper eq. 3.

    With c(x, t) the per-patch criterion (``"lsgan"``: (x - t)^2, the original release;
    ``"bce"``: binary cross-entropy of sigmoid(x), the paper's log form), averaged over patches:

        fake = c(D(V, R, G(V, R)), 0), or with the unpaired route
        fake = 1/2 [c(D(V, R, G(V, R)), 0) + c(D(V, R', G(V, R')), 0)]
        L_D  = 1/2 [c(D(V, R, I_gt), 1) + fake]

    The outer 1/2 is pix2pix's (and the original's) slow-down of D relative to G.

    Args:
      real_logits: D(V, R, I_gt), (B, h, w, 1).
      fake_logits: D(V, R, G(V, R)), same shape.
      fake_unpaired_logits: D(V, R', G(V, R')) or None (paired term only).
      gan_form: ``"lsgan"`` or ``"bce"``.
    Returns:
      (loss, terms) with terms ``real``, ``fake`` (the paired term) and, when given,
      ``fake_unpaired``.
    """
    terms = {
        "real": _gan_criterion(real_logits, 1.0, gan_form),
        "fake": _gan_criterion(fake_logits, 0.0, gan_form),
    }
    fake = terms["fake"]
    if fake_unpaired_logits is not None:
        terms["fake_unpaired"] = _gan_criterion(fake_unpaired_logits, 0.0, gan_form)
        fake = 0.5 * (fake + terms["fake_unpaired"])
    return 0.5 * (terms["real"] + fake), terms


def gan_generator_adversarial_loss(
    fake_logits: jax.Array,
    fake_unpaired_logits: jax.Array | None = None,
    *,
    gan_form: str = "lsgan",
) -> jax.Array:
    """G's adversarial term: c(D(V, R, G(V, R)), 1), or with the unpaired route the mean of it
    and c(D(V, R', G(V, R')), 1) (half weight each, paper eq. 3). For ``"bce"`` this is the
    non-saturating -log D(G) form that pix2pix trains with, not log(1 - D(G)).

    Args:
      fake_logits: (B, h, w, 1); fake_unpaired_logits: same shape or None.
    Returns:
      () float32.
    """
    loss = _gan_criterion(fake_logits, 1.0, gan_form)
    if fake_unpaired_logits is not None:
        loss = 0.5 * (loss + _gan_criterion(fake_unpaired_logits, 1.0, gan_form))
    return loss


def intention_generator_loss(
    predicted: jax.Array,
    target: jax.Array,
    fake_logits: jax.Array,
    fake_unpaired_logits: jax.Array | None = None,
    *,
    config: GANLossConfig = DEFAULT_GAN_LOSS,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """G's total loss: adversarial term + l1_weight * L_int (the original: weight 100).

    Args:
      predicted: G(V, R), (B, H, W, 1); target: I_gt, same shape.
      fake_logits, fake_unpaired_logits: as in :func:`gan_generator_adversarial_loss`.
      config: gan_form and l1_weight.
    Returns:
      (loss, terms) with terms ``adversarial`` and ``l1`` (unweighted).
    """
    terms = {
        "adversarial": gan_generator_adversarial_loss(
            fake_logits, fake_unpaired_logits, gan_form=config.gan_form
        ),
        "l1": intention_l1_loss(predicted, target),
    }
    return terms["adversarial"] + config.l1_weight * terms["l1"], terms
