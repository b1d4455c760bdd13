import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cict_jax.kinematics import time_derivatives


def analytic(t):
    w = 1.7
    return jnp.stack([jnp.sin(w * t), 0.5 * t**3 - jnp.cos(t)], axis=-1)


def analytic_derivs(t):
    w = 1.7
    return [
        np.stack([np.sin(w * t), 0.5 * t**3 - np.cos(t)], -1),
        np.stack([w * np.cos(w * t), 1.5 * t**2 + np.sin(t)], -1),
        np.stack([-(w**2) * np.sin(w * t), 3.0 * t + np.cos(t)], -1),
        np.stack([-(w**3) * np.cos(w * t), 3.0 - np.sin(t)], -1),
    ]


@pytest.mark.parametrize("method", ["jvp", "jet"])
@pytest.mark.parametrize("order", [0, 1, 2, 3])
def test_closed_form_derivatives(method, order):
    t = np.linspace(0.0, 3.0, 13).reshape(13)
    got = time_derivatives(analytic, jnp.asarray(t), order, method=method)
    want = analytic_derivs(t)
    assert len(got) == order + 1
    for g, w in zip(got, want, strict=False):
        np.testing.assert_allclose(np.asarray(g), w, rtol=1e-5, atol=1e-5)


def test_any_time_shape_and_jit():
    t = jnp.linspace(0.0, 2.0, 12).reshape(3, 4)
    eager = time_derivatives(analytic, t, 3)
    jitted = jax.jit(lambda s: time_derivatives(analytic, s, 3))(t)
    for e, j in zip(eager, jitted, strict=False):
        assert e.shape == (3, 4, 2)
        np.testing.assert_allclose(e, j, rtol=1e-6, atol=1e-6)


def test_bad_arguments():
    with pytest.raises(ValueError, match="order"):
        time_derivatives(analytic, jnp.zeros(3), -1)
    with pytest.raises(ValueError, match="method"):
        time_derivatives(analytic, jnp.zeros(3), 1, method="finite")
