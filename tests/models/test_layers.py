"""The fast layers equal the reference ops they replace (values and gradients), with PyTorch's
padding semantics, and their kernel layouts convert to and from PyTorch's exactly."""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

from cict_jax.models import layers

DIMS = ("NHWC", "HWIO", "NHWC")
IMPLS = ["conv", "matmul", "auto"]


def _rand(rng, *shape):
    return rng.standard_normal(shape).astype(np.float32)


def torch_conv_transpose_reference(x, weight):
    """PyTorch's ConvTranspose2d(k=4, s=2, p=1) by its definition, in float64: every input pixel
    (i, j) adds x[i, j] @ weight[:, :, u, v] to output (2 i - 1 + u, 2 j - 1 + v)."""
    x = np.asarray(x, np.float64)
    w = np.asarray(weight, np.float64)  # (C, O, 4, 4)
    b, h, wd, _ = x.shape
    out = np.zeros((b, 2 * h + 2, 2 * wd + 2, w.shape[1]))
    for u in range(4):
        for v in range(4):
            out[:, u : u + 2 * h : 2, v : v + 2 * wd : 2] += x @ w[:, :, u, v]
    return out[:, 1:-1, 1:-1]


def torch_conv_reference(x, weight, stride, pad):
    """PyTorch's Conv2d (cross-correlation) with symmetric zero padding, float64 NumPy."""
    x = np.pad(np.asarray(x, np.float64), ((0, 0), (pad, pad), (pad, pad), (0, 0)))
    w = np.asarray(weight, np.float64)  # (O, C, k, k)
    k = w.shape[2]
    oh = (x.shape[1] - k) // stride + 1
    ow = (x.shape[2] - k) // stride + 1
    out = np.zeros((x.shape[0], oh, ow, w.shape[0]))
    for u in range(k):
        for v in range(k):
            patch = x[:, u : u + stride * oh : stride, v : v + stride * ow : stride]
            out += patch @ w[:, :, u, v].T
    return out


@pytest.mark.parametrize("impl", IMPLS)
@pytest.mark.parametrize("shape", [(2, 8, 12, 5), (1, 2, 4, 3)])
def test_conv4x4s2_equals_pytorch_conv2d(impl, shape):
    rng = np.random.default_rng(0)
    x = _rand(rng, *shape)
    weight = _rand(rng, 7, shape[-1], 4, 4)  # PyTorch (O, C, kh, kw)
    out = layers.conv4x4s2(jnp.asarray(x), jnp.asarray(layers.conv_kernel_from_torch(weight)), impl)
    assert out.shape == (shape[0], shape[1] // 2, shape[2] // 2, 7)
    np.testing.assert_allclose(out, torch_conv_reference(x, weight, 2, 1), rtol=1e-5, atol=1e-5)
    lax_out = lax.conv_general_dilated(
        x, weight.transpose(2, 3, 1, 0), (2, 2), ((1, 1), (1, 1)), dimension_numbers=DIMS
    )
    np.testing.assert_allclose(out, lax_out, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("impl", IMPLS)
@pytest.mark.parametrize("shape", [(2, 3, 5, 6), (1, 1, 2, 4)])
def test_conv_transpose4x4s2_equals_pytorch_conv_transpose2d(impl, shape):
    rng = np.random.default_rng(1)
    x = _rand(rng, *shape)
    weight = _rand(rng, shape[-1], 40, 4, 4)  # PyTorch (C, O, kh, kw)
    kernel = jnp.asarray(layers.conv_transpose_kernel_from_torch(weight))
    out = layers.conv_transpose4x4s2(jnp.asarray(x), kernel, impl)
    assert out.shape == (shape[0], 2 * shape[1], 2 * shape[2], 40)  # p=1 doubles H and W
    np.testing.assert_allclose(out, torch_conv_transpose_reference(x, weight), rtol=1e-5, atol=1e-5)
    # lax.conv_transpose with PyTorch's padding k - 1 - p = 2 and the flipped kernel.
    lax_out = lax.conv_transpose(
        x,
        weight.transpose(2, 3, 0, 1)[::-1, ::-1],
        (2, 2),
        ((2, 2), (2, 2)),
        dimension_numbers=DIMS,
    )
    np.testing.assert_allclose(out, lax_out, rtol=1e-5, atol=1e-5)


def test_conv_transpose_equals_flax_conv_transpose():
    """flax.linen.ConvTranspose(transpose_kernel=True) with explicit padding 2 is PyTorch's
    ConvTranspose2d(k=4, s=2, p=1) with the kernel in (kh, kw, O, C) layout."""
    rng = np.random.default_rng(2)
    x = jnp.asarray(_rand(rng, 2, 4, 6, 8))
    weight = _rand(rng, 8, 16, 4, 4)
    flax_layer = nn.ConvTranspose(
        16, (4, 4), (2, 2), padding=((2, 2), (2, 2)), use_bias=False, transpose_kernel=True
    )
    flax_out = flax_layer.apply({"params": {"kernel": weight.transpose(2, 3, 1, 0)}}, x)
    fast = layers.ConvTranspose4x4S2(16)
    fast_out = fast.apply(
        {"params": {"kernel": layers.conv_transpose_kernel_from_torch(weight)}}, x
    )
    np.testing.assert_allclose(fast_out, flax_out, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("impl", IMPLS)
def test_upsample_conv_equals_upsample_pad_conv(impl):
    rng = np.random.default_rng(3)
    x = _rand(rng, 2, 3, 5, 6)
    kernel = _rand(rng, 2, 4, 4, 6)  # (O, kh, kw, C)
    bias = _rand(rng, 2)
    out = layers.upsample_conv4x4(jnp.asarray(x), jnp.asarray(kernel), jnp.asarray(bias), impl)
    up = np.repeat(np.repeat(x, 2, axis=1), 2, axis=2)  # nn.Upsample(scale_factor=2), nearest
    up = np.pad(up, ((0, 0), (1, 0), (1, 0), (0, 0)))  # ZeroPad2d((1, 0, 1, 0))
    expected = torch_conv_reference(up, kernel.transpose(0, 3, 1, 2), 1, 1) + bias
    assert out.shape == (2, 6, 10, 2)
    np.testing.assert_allclose(out, expected, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("impl", IMPLS)
def test_pad_conv_head_equals_zero_pad_then_conv(impl):
    rng = np.random.default_rng(4)
    x = jnp.asarray(_rand(rng, 2, 4, 6, 5))
    kernel = _rand(rng, 1, 4, 4, 5)  # (O, kh, kw, C)
    out = layers.PadConv4x4(1, impl=impl).apply({"params": {"kernel": kernel}}, x)
    padded = np.pad(np.asarray(x), ((0, 0), (1, 0), (1, 0), (0, 0)))
    expected = torch_conv_reference(padded, kernel.transpose(0, 3, 1, 2), 1, 1)
    assert out.shape == (2, 4, 6, 1)
    np.testing.assert_allclose(out, expected, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("impl", ["conv", "matmul"])
def test_gradients_equal_reference_gradients(impl):
    """The backward passes (what the fast forms are for) match those of the lax reference ops."""
    rng = np.random.default_rng(5)
    x = jnp.asarray(_rand(rng, 2, 4, 8, 6))
    w_conv = _rand(rng, 5, 6, 4, 4)
    w_tr = _rand(rng, 6, 5, 4, 4)

    def ref_conv(x, w):
        return lax.conv_general_dilated(
            x, w.transpose(2, 3, 1, 0), (2, 2), ((1, 1), (1, 1)), dimension_numbers=DIMS
        )

    def ref_tr(x, w):
        return lax.conv_transpose(
            x, w.transpose(2, 3, 0, 1)[::-1, ::-1], (2, 2), ((2, 2), (2, 2)), dimension_numbers=DIMS
        )

    # Strided conv: the fast kernel is a permutation of PyTorch's, so the gradients w.r.t. the
    # input agree directly and those w.r.t. the kernel agree after the same permutation.
    kernel = jnp.asarray(layers.conv_kernel_from_torch(w_conv))
    gx_fast, gk_fast = jax.grad(
        lambda x, k: jnp.sum(jnp.sin(layers.conv4x4s2(x, k, impl))), argnums=(0, 1)
    )(x, kernel)
    gx_ref, gw_ref = jax.grad(lambda x, w: jnp.sum(jnp.sin(ref_conv(x, w))), argnums=(0, 1))(
        x, jnp.asarray(w_conv)
    )
    np.testing.assert_allclose(gx_fast, gx_ref, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(
        gk_fast, layers.conv_kernel_from_torch(np.asarray(gw_ref)), rtol=1e-4, atol=1e-4
    )

    # Transposed conv: gradient w.r.t. the input and w.r.t. the fast-layout kernel, compared
    # with the reference gradient w.r.t. PyTorch's kernel mapped through the same permutation.
    kernel = jnp.asarray(layers.conv_transpose_kernel_from_torch(w_tr))
    gx_fast, gk_fast = jax.grad(
        lambda x, k: jnp.sum(jnp.sin(layers.conv_transpose4x4s2(x, k, impl))), argnums=(0, 1)
    )(x, kernel)
    gx_ref, gw_ref = jax.grad(lambda x, w: jnp.sum(jnp.sin(ref_tr(x, w))), argnums=(0, 1))(
        x, jnp.asarray(w_tr)
    )
    np.testing.assert_allclose(gx_fast, gx_ref, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(
        gk_fast, layers.conv_transpose_kernel_from_torch(np.asarray(gw_ref)), rtol=1e-4, atol=1e-4
    )


def test_kernel_conversions_are_inverse_permutations():
    rng = np.random.default_rng(6)
    w = _rand(rng, 3, 5, 4, 4)
    k = layers.conv_kernel_from_torch(w)
    assert k.shape == (3, 2, 2, 20)
    np.testing.assert_array_equal(layers.conv_kernel_to_torch(k), w)
    np.testing.assert_array_equal(np.sort(k.ravel()), np.sort(w.ravel()))
    kt = layers.conv_transpose_kernel_from_torch(w)
    assert kt.shape == (20, 2, 2, 3)
    np.testing.assert_array_equal(layers.conv_transpose_kernel_to_torch(kt), w)
    np.testing.assert_array_equal(np.sort(kt.ravel()), np.sort(w.ravel()))
    with pytest.raises(ValueError, match=r"\(O, C, 4, 4\)"):
        layers.conv_kernel_from_torch(np.zeros((3, 5, 3, 3)))


def test_instance_norm_matches_pytorch_definition():
    rng = np.random.default_rng(7)
    x = rng.standard_normal((3, 5, 7, 4)) * 3.0 + 2.0
    mean = x.mean(axis=(1, 2), keepdims=True)
    var = x.var(axis=(1, 2), keepdims=True)  # biased, as InstanceNorm2d
    expected = (x - mean) / np.sqrt(var + 1e-5)
    out = layers.InstanceNorm().apply({}, jnp.asarray(x, jnp.float32))
    np.testing.assert_allclose(out, expected, rtol=1e-4, atol=1e-4)
    assert layers.InstanceNorm().init(jax.random.key(0), jnp.zeros((1, 2, 2, 3))) == {}


def test_modules_have_pytorch_parameter_counts():
    x = jnp.zeros((1, 8, 8, 6))
    count = lambda m: sum(p.size for p in jax.tree.leaves(m.init(jax.random.key(0), x)))
    assert count(layers.Conv4x4S2(64)) == 6 * 64 * 16
    assert count(layers.Conv4x4S2(64, use_bias=True)) == 6 * 64 * 16 + 64
    assert count(layers.ConvTranspose4x4S2(64)) == 6 * 64 * 16
    assert count(layers.UpsampleConv4x4(1)) == 6 * 16 + 1


def test_bad_input_rank_names_the_argument():
    with pytest.raises(ValueError, match=r"x: expected an NHWC array"):
        layers.conv4x4s2(jnp.zeros((8, 8, 3)), jnp.zeros((4, 2, 2, 12)))
    with pytest.raises(ValueError, match=r"x: height and width must be even"):
        layers.conv4x4s2(jnp.zeros((1, 7, 8, 3)), jnp.zeros((4, 2, 2, 12)))
    with pytest.raises(ValueError, match="impl"):
        layers.conv_stride1(jnp.zeros((1, 4, 4, 3)), jnp.zeros((4, 2, 2, 3)), "fft")
