import jax.numpy as jnp
import numpy as np
import pytest

from cict_jax.config import HOSLossConfig
from cict_jax.datatypes import Kinematics
from cict_jax.losses import hos_loss


def _hand_worked_prediction() -> Kinematics:
    zeros = jnp.zeros((1, 2, 2))
    return Kinematics(
        position=zeros.at[0, 0].set(jnp.array([2.5, 0.0])),
        velocity=zeros.at[0, 0].set(jnp.array([0.0, 25.0 / 3.0])),
        acceleration=zeros.at[0, 0].set(jnp.array([25.0 / 9.0, 25.0 / 9.0])),
    )


def test_hos_loss_hand_worked():
    # One sample, two times; errors: position (2.5, 0) m, velocity (0, 25/3) m/s,
    # acceleration (25/9, 25/9) m/s^2 at t0; zero at t1 (masked out in the second case).
    zeros = jnp.zeros((1, 2, 2))
    pred = _hand_worked_prediction()
    valid = jnp.ones((1, 2), bool)
    loss, terms = hos_loss(pred, zeros, zeros, zeros, valid, max_dist=25.0, max_t=3.0)
    # normalised squared errors at t0: 0.01, 1.0, 2.0; mean over 2 times halves them.
    assert float(terms["position"]) == pytest.approx(0.005)
    assert float(terms["velocity"]) == pytest.approx(0.5)
    assert float(terms["acceleration"]) == pytest.approx(1.0)
    assert float(loss) == pytest.approx(0.005 + 0.2 * 0.5 + 0.05 * 1.0)
    big, _ = hos_loss(
        pred,
        zeros,
        zeros,
        zeros,
        valid,
        max_dist=25.0,
        max_t=3.0,
        config=HOSLossConfig(lambda_velocity=1.0, lambda_acceleration=0.5),
    )
    assert float(big) == pytest.approx(0.005 + 0.5 + 0.5)
    masked, terms = hos_loss(
        pred, zeros, zeros, zeros, jnp.array([[True, False]]), max_dist=25.0, max_t=3.0
    )
    assert float(terms["position"]) == pytest.approx(0.01)
    np.testing.assert_allclose(float(masked), 0.01 + 0.2 + 0.1, rtol=1e-6)


def test_hos_loss_lateral_weight_scales_only_the_y_components():
    # Same errors as the hand-worked case: position (2.5, 0), velocity (0, 25/3),
    # acceleration (25/9, 25/9) at t0 of two times. Weight 4 on y: position unchanged 0.01,
    # velocity 4 * 1.0, acceleration 1 + 4 * 1 = 5 (normalised squared errors, halved by the
    # mean over the two times).
    zeros = jnp.zeros((1, 2, 2))
    pred = _hand_worked_prediction()
    valid = jnp.ones((1, 2), bool)
    loss, terms = hos_loss(pred, zeros, zeros, zeros, valid, max_dist=25.0, max_t=3.0,
                           config=HOSLossConfig(lateral_weight=4.0))
    assert float(terms["position"]) == pytest.approx(0.005)
    assert float(terms["velocity"]) == pytest.approx(2.0)
    assert float(terms["acceleration"]) == pytest.approx(2.5)
    assert float(loss) == pytest.approx(0.005 + 0.2 * 2.0 + 0.05 * 2.5)


@pytest.mark.parametrize("weight", [0.0, -1.0, float("nan"), float("inf")])
def test_hos_loss_config_rejects_a_lateral_weight_that_is_not_positive(weight):
    with pytest.raises(ValueError, match="lateral_weight"):
        HOSLossConfig(lateral_weight=weight)
