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
    out = layers.instance_norm(jnp.asarray(x, jnp.float32))
    np.testing.assert_allclose(out, expected, rtol=1e-4, atol=1e-4)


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


# ---------------------------------------------------------------------------------------------
# Mixed precision: bfloat16 operands, float32 accumulation, bfloat16 backward dots
# ---------------------------------------------------------------------------------------------


def _legacy_conv_stride1(x, kernel, impl="auto", compute_dtype=None):
    """conv_stride1 as it was before the mixed-precision matmul (the float32 reference)."""
    out_dtype = x.dtype
    compute_dtype = x.dtype if compute_dtype is None else compute_dtype
    x, kernel = x.astype(compute_dtype), kernel.astype(compute_dtype)
    o, kh, kw, c = kernel.shape
    b, h, w, _ = x.shape
    out_h, out_w = h - kh + 1, w - kw + 1
    if impl == "auto":
        impl = "matmul" if o >= 32 else "conv"
    if impl == "conv":
        return lax.conv_general_dilated(
            x, kernel, (1, 1), "VALID", dimension_numbers=("NHWC", "OHWI", "NHWC"),
            preferred_element_type=out_dtype,
        )
    views = [x[:, i : i + out_h, j : j + out_w, :] for i in range(kh) for j in range(kw)]
    columns = jnp.concatenate(views, axis=-1) if len(views) > 1 else views[0]
    product = lax.dot_general(
        columns.reshape(b * out_h * out_w, kh * kw * c),
        kernel.reshape(o, kh * kw * c),
        (((1,), (1,)), ((), ())),
        preferred_element_type=out_dtype,
    )
    return product.reshape(b, out_h, out_w, o)


def _bf16_round(x):
    return np.asarray(jnp.asarray(x, jnp.float32).astype(jnp.bfloat16).astype(jnp.float32),
                      np.float64)


@pytest.mark.parametrize("k", [24, 12])
@pytest.mark.parametrize("rhs_layout", ["nk", "kn"])
def test_bfloat16_matmul_values_and_gradients(rhs_layout, k):
    """Against float64 NumPy on the bfloat16-rounded operands (what the product computes
    exactly up to float32 accumulation), and within bfloat16 tolerance of the float32 form; the
    gradients are the analytic ones, g rhs and g^T lhs, returned in float32."""
    rng = np.random.default_rng(3)
    lhs = _rand(rng, 37, k)
    rhs = _rand(rng, 19, k) if rhs_layout == "nk" else _rand(rng, k, 19)
    cot = _rand(rng, 37, 19)
    rhs_nk = lambda r: r if rhs_layout == "nk" else r.T

    def loss(a, b, dtype):
        return jnp.sum(jnp.asarray(cot) * layers.matmul(a, b, dtype, rhs_layout=rhs_layout))

    lo, hi = _bf16_round(lhs), _bf16_round(rhs)
    out = layers.matmul(jnp.asarray(lhs), jnp.asarray(rhs), jnp.bfloat16, rhs_layout=rhs_layout)
    assert out.dtype == jnp.float32
    np.testing.assert_allclose(out, lo @ rhs_nk(hi).T, rtol=1e-5, atol=1e-5)
    exact = layers.matmul(jnp.asarray(lhs), jnp.asarray(rhs), None, rhs_layout=rhs_layout)
    scale = np.abs(lhs) @ np.abs(rhs_nk(rhs)).T
    assert np.all(np.abs(np.asarray(out) - np.asarray(exact)) <= 2 * 2.0**-8 * scale + 1e-6)

    grad = jax.jit(jax.grad(loss, argnums=(0, 1)), static_argnums=2)
    g_lhs, g_rhs = grad(jnp.asarray(lhs), jnp.asarray(rhs), jnp.bfloat16)
    assert g_lhs.dtype == g_rhs.dtype == jnp.float32
    g = _bf16_round(cot)
    np.testing.assert_allclose(g_lhs, g @ rhs_nk(hi), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(rhs_nk(np.asarray(g_rhs)), g.T @ lo, rtol=1e-5, atol=1e-5)
    f_lhs, f_rhs = grad(jnp.asarray(lhs), jnp.asarray(rhs), None)
    np.testing.assert_allclose(g_lhs, f_lhs, rtol=0.03, atol=0.03 * np.abs(f_lhs).max())
    np.testing.assert_allclose(g_rhs, f_rhs, rtol=0.03, atol=0.03 * np.abs(f_rhs).max())


def test_bfloat16_backward_dots_have_bfloat16_operands():
    """Every dot XLA compiles for the forward and the gradient reads bfloat16 operands (XLA:CPU
    rewrites a transposed-lhs bfloat16 contraction into a float32 one unless the transpose is a
    kept copy)."""
    import re

    cases = [(layout, k, n) for layout in ("nk", "kn") for k, n in ((32, 16), (8, 16))]
    for layout, k, n in cases:  # N <= K and N > K take different transposed copies
        rhs = jnp.ones((n, k) if layout == "nk" else (k, n))
        fn = jax.grad(
            lambda a, b: jnp.sum(layers.matmul(a, b, jnp.bfloat16, rhs_layout=layout) ** 2),
            argnums=(0, 1),
        )
        hlo = jax.jit(fn).lower(jnp.ones((64, k)), rhs).compile().as_text()
        types = dict(re.findall(r"%(\S+) = (\w+)\[", hlo))
        dots = re.findall(r" dot\(%([^,\s]+), %([^,\s)]+)", hlo)
        assert len(dots) == 3, hlo
        for operands in dots:
            assert [types[name] for name in operands] == ["bf16", "bf16"], (layout, operands)


def test_matmul_checks_shapes():
    with pytest.raises(ValueError, match="contraction sizes differ"):
        layers.matmul(jnp.zeros((3, 4)), jnp.zeros((5, 3)))
    with pytest.raises(ValueError, match="rhs_layout"):
        layers.matmul(jnp.zeros((3, 4)), jnp.zeros((5, 4)), rhs_layout="nn")
    with pytest.raises(ValueError, match="2-D"):
        layers.matmul(jnp.zeros((3, 4, 1)), jnp.zeros((5, 4)))


@pytest.mark.parametrize("impl", ["matmul", "conv"])
def test_float32_path_is_bit_identical_to_the_previous_code(impl):
    rng = np.random.default_rng(5)
    x, kernel = jnp.asarray(_rand(rng, 2, 6, 9, 5)), jnp.asarray(_rand(rng, 33, 2, 2, 5))
    cot = jnp.asarray(_rand(rng, 2, 5, 8, 33))
    for fn_new, fn_old in [(layers.conv_stride1, _legacy_conv_stride1)]:
        new = jax.jit(lambda x, k: fn_new(x, k, impl))(x, kernel)
        old = jax.jit(lambda x, k: fn_old(x, k, impl))(x, kernel)
        np.testing.assert_array_equal(new, old)
        grad = lambda f: jax.jit(jax.grad(lambda x, k: jnp.sum(cot * f(x, k, impl)), (0, 1)))
        for a, b in zip(grad(fn_new)(x, kernel), grad(fn_old)(x, kernel), strict=True):
            np.testing.assert_array_equal(a, b)


def test_float32_generator_is_bit_identical_to_the_previous_code(monkeypatch):
    """G's output and parameter gradient through the layers' float32 path equal, bit for bit,
    those computed with the previous convolution code swapped in."""
    from cict_jax.models.unet import GeneratorUNet

    model = GeneratorUNet(image_height=128, image_width=128, features=4)
    rng = np.random.default_rng(0)
    camera = jnp.asarray(rng.uniform(-1, 1, (1, 128, 128, 3)), jnp.float32)
    route = jnp.asarray(rng.uniform(-1, 1, (1, 128, 128, 3)), jnp.float32)
    params = jax.jit(model.init)(jax.random.key(1), camera, route)["params"]

    def run():
        fn = lambda p: jnp.sum(jnp.square(model.apply({"params": p}, camera, route)))
        return jax.jit(jax.value_and_grad(fn))(params)

    loss, grads = run()
    monkeypatch.setattr(layers, "conv_stride1", _legacy_conv_stride1)
    old_loss, old_grads = run()
    np.testing.assert_array_equal(loss, old_loss)
    jax.tree.map(np.testing.assert_array_equal, grads, old_grads)


@pytest.mark.parametrize("layer", ["down", "up", "upsample"])
def test_bfloat16_layers_match_float32_values_and_gradients(layer):
    """Each layer with float32 parameters and compute_dtype=bfloat16: output and both
    gradients within bfloat16 tolerance of float32 (relative to each array's scale), the
    gradients float32."""
    rng = np.random.default_rng(11)
    x = jnp.asarray(_rand(rng, 2, 8, 12, 16))
    if layer == "down":
        kernel, fn = jnp.asarray(_rand(rng, 40, 2, 2, 64)), layers.conv4x4s2
    elif layer == "up":
        kernel, fn = jnp.asarray(_rand(rng, 4 * 40, 2, 2, 16)), layers.conv_transpose4x4s2
    else:
        kernel = jnp.asarray(_rand(rng, 40, 4, 4, 16))
        fn = lambda x, k, impl, dtype: layers.upsample_conv4x4(x, k, None, impl, dtype)
    out32 = fn(x, kernel, "matmul", None)
    cot = jnp.asarray(rng.standard_normal(out32.shape).astype(np.float32))
    grad = jax.jit(
        jax.value_and_grad(lambda x, k, d: jnp.sum(cot * fn(x, k, "matmul", d)), (0, 1)),
        static_argnums=2,
    )
    (_, g32), (_, g16) = grad(x, kernel, None), grad(x, kernel, jnp.bfloat16)
    out16 = fn(x, kernel, "matmul", jnp.bfloat16)
    assert out16.dtype == jnp.float32
    for fast, exact in [(out16, out32), *zip(g16, g32, strict=True)]:
        assert fast.dtype == jnp.float32
        err = float(jnp.max(jnp.abs(fast - exact)) / jnp.max(jnp.abs(exact)))
        assert 0 < err < 0.02, err
