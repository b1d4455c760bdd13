"""The trajectory encoder with bfloat16 matmul operands: the same parameters as float32 (the
policy does not change them), conditions and parameter gradients within bfloat16 tolerance of
float32, gradients float32, and the float32 path unchanged."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cict_jax.config import ConfigError, TrajectoryConfig
from cict_jax.models import trajectory_api as traj
from cict_jax.models.trajectory import PatchConv, block_patches

SMALL = TrajectoryConfig(
    num_frames=3, map_height=200, map_width=200, conv_features=(8, 16, 32, 32), gru_layers=2,
    gru_hidden=32, head_hidden=(32, 32, 32), basis_width=16,
)


@pytest.fixture(scope="module")
def setup():
    rng = np.random.default_rng(0)
    maps = jnp.asarray(rng.uniform(-1, 1, (2, 3, 200, 200)), jnp.float32)
    v0 = jnp.asarray([3.0, 7.0], jnp.float32)
    params = traj.init(jax.random.key(0), SMALL)
    return params, maps, v0


def _relative_error(fast, exact):
    return float(jnp.max(jnp.abs(fast - exact)) / jnp.max(jnp.abs(exact)))


def test_bfloat16_encoder_matches_float32_and_keeps_float32_parameters(setup):
    params, maps, v0 = setup
    fast_config = dataclasses.replace(SMALL, compute_dtype="bfloat16")
    jax.tree.map(np.testing.assert_array_equal, traj.init(jax.random.key(0), fast_config), params)
    t = jnp.linspace(0.0, 3.0, 7)

    def loss(p, config):
        cond = traj.encode(p, maps, v0, config)
        kin = traj.batch_kinematics(p, cond, jnp.broadcast_to(t, (2, 7)), config, order=3)
        return jnp.sum(kin.position ** 2) + jnp.sum(cond ** 2), cond

    grad = jax.jit(jax.value_and_grad(loss, has_aux=True), static_argnums=1)
    (_, exact_cond), exact_grads = grad(params, SMALL)
    (_, fast_cond), fast_grads = grad(params, fast_config)
    assert fast_cond.dtype == jnp.float32
    err = _relative_error(fast_cond, exact_cond)
    assert 0 < err < 0.03, err
    for path, fast in jax.tree_util.tree_leaves_with_path(fast_grads):
        exact = exact_grads
        for key in path:
            exact = exact[key.key]
        assert fast.dtype == jnp.float32, path
        # Weight gradients sum many rounded terms that cancel (and a max-pool may pick another
        # pixel when two are within rounding), so they are compared as directions and norms.
        a, b = np.ravel(fast).astype(np.float64), np.ravel(exact).astype(np.float64)
        cosine = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
        assert cosine > 0.99 and abs(np.linalg.norm(a) / np.linalg.norm(b) - 1) < 0.05, (
            path, cosine)


def test_float32_patch_conv_is_the_plain_product():
    """compute_dtype=None is bit for bit the float32 patches @ kernel + bias."""
    rng = np.random.default_rng(1)
    x = jnp.asarray(rng.standard_normal((2, 11, 13, 3)), jnp.float32)
    conv = PatchConv(5, 3, 2, 1)
    params = conv.init(jax.random.key(0), x)
    out = jax.jit(conv.apply)(params, x)
    patches = block_patches(x, 3, 2, 1)
    n, ho, wo = patches.shape[:3]
    kernel, bias = params["params"]["kernel"], params["params"]["bias"]
    expected = jax.jit(
        lambda p, k, b: (p.reshape(n * ho * wo, 27) @ k.reshape(27, 5) + b[None])
    )(patches, kernel, bias).reshape(n, ho, wo, 5)
    np.testing.assert_array_equal(out, expected)


def test_compute_dtype_is_validated():
    with pytest.raises(ConfigError, match=r"TrajectoryConfig.compute_dtype: expected one of"):
        TrajectoryConfig(compute_dtype="float16")
