"""Convolution layers of the pix2pix networks in a form XLA:CPU runs fast, with PyTorch's semantics.

A direct port of ``Conv2d(k=4, s=2, p=1)`` and ``ConvTranspose2d(k=4, s=2, p=1)`` to
``lax.conv_general_dilated`` / ``lax.conv_transpose`` falls off XLA:CPU's fast path: the
transposed convolution on the U-Net's 2 x 4 x 1024 bottleneck takes ~160 ms instead of ~1 ms,
and the gradients of every strided or input-dilated convolution are 5-50x slower than their
FLOPs on XLA:CPU. Both layers are rewritten here as a
*stride-1 2 x 2 convolution*, which XLA runs well forwards and backwards:

* ``Conv4x4S2``: zero-pad by 1, space-to-depth by 2 (each 2 x 2 block becomes 4 C channels),
  then a 2 x 2 stride-1 VALID convolution. Exactly the same sums as the strided 4 x 4 one.
* ``ConvTranspose4x4S2``: zero-pad by 1, a 2 x 2 stride-1 VALID convolution with 4 C_out
  outputs (one per output phase, the "sub-pixel" form), depth-to-space by 2, crop 1 pixel
  from every border.
* ``UpsampleConv4x4``: nearest upsampling x2, zero-pad (left 1, top 1), 4 x 4 convolution with
  padding 1, computed on the low-resolution grid as a 3 x 3 convolution with 4 outputs per
  channel (one per phase) and depth-to-space: 4x fewer FLOPs, no upsampled tensor.

The stride-1 convolution is computed either by ``lax.conv_general_dilated`` or as one matmul
over the shifted views of the input ("im2col"), whose forward and backward passes are plain
matmuls that XLA:CPU runs near peak; both are exact.

Kernel layouts. Kernels are stored in the layout the fast form consumes, so no weight
shuffling happens in the hot path (at the bottleneck, shuffling an 8 M-entry kernel costs more
than the convolution). They are output-major, (O, kh, kw, C) ("OHWI"), because XLA:CPU's GEMM
runs the few-row products of the small bottleneck layers at batch 1 up to 2x faster with the
weight matrix as (O, K) than as (K, O) (no difference at large batch). Each layout is a
permutation of PyTorch's kernel (the same parameter count); ``conv_kernel_from_torch`` /
``conv_transpose_kernel_from_torch`` and their inverses convert, so the original's
checkpoints can be imported:

* ``Conv4x4S2`` kernel ``(C_out, 2, 2, 4 * C_in)``:
  ``k[o, i, j, (2 a + b) * C_in + c] = torch_weight[o, c, 2 i + a, 2 j + b]``.
* ``ConvTranspose4x4S2`` kernel ``(4 * C_out, 2, 2, C_in)``:
  ``k[(2 p + q) * C_out + o, i, j, c] = torch_weight[c, o, TAP[p, i], TAP[q, j]]`` with
  ``TAP = [[2, 0], [3, 1]]`` (output phase p, window tap i -> kernel row).
* ``UpsampleConv4x4`` and ``PadConv4x4`` kernels ``(C_out, 4, 4, C_in)``:
  ``k[o, u, v, c] = torch_weight[o, c, u, v]`` (plus a bias ``(C_out,)`` for the former).

Initialisation is PyTorch's default for these layers (uniform in +-1 / sqrt(fan_in), fan_in =
C_in * 16, for kernels and biases), which is what the original release trains from.
"""

from __future__ import annotations

import functools
from typing import Any, Literal

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

Impl = Literal["auto", "conv", "matmul"]

_DIMENSIONS = ("NHWC", "OHWI", "NHWC")
# Convolutions with at least this many output channels use the matmul form: forward plus
# backward it was 1.2-5x faster than lax's convolution for every U-Net and PatchGAN layer
# (2-core CPU, batch 4); with 1-4 outputs (the final layers) the matmul is a matrix-vector
# product over a 16x larger im2col tensor and lax's convolution is 5-10x faster.
_MATMUL_MIN_OUTPUTS = 32
# Kernel row of the 4 x 4 transposed-convolution kernel used by output phase p and window tap
# i of the sub-pixel form (see the module docstring).
_TAP = np.array([[2, 0], [3, 1]])


def torch_uniform_init(fan_in: int) -> nn.initializers.Initializer:
    """PyTorch's default Conv2d initialisation: uniform in [-1/sqrt(fan_in), 1/sqrt(fan_in)]."""
    bound = 1.0 / np.sqrt(fan_in)

    def init(key: jax.Array, shape: tuple[int, ...], dtype=jnp.float32) -> jax.Array:
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return init


def _check_nhwc(x: jax.Array, name: str) -> None:
    if x.ndim != 4:
        raise ValueError(f"{name}: expected an NHWC array (B, H, W, C), got shape {x.shape}")


def space_to_depth(x: jax.Array) -> jax.Array:
    """(B, H, W, C) -> (B, H/2, W/2, 4 C); channel (2 a + b) C + c holds x[2 h + a, 2 w + b, c]."""
    b, h, w, c = x.shape
    x = x.reshape(b, h // 2, 2, w // 2, 2, c)
    return x.transpose(0, 1, 3, 2, 4, 5).reshape(b, h // 2, w // 2, 4 * c)


def depth_to_space(x: jax.Array) -> jax.Array:
    """(B, H, W, 4 C) -> (B, 2 H, 2 W, C); the inverse of :func:`space_to_depth`."""
    b, h, w, c4 = x.shape
    c = c4 // 4
    x = x.reshape(b, h, w, 2, 2, c)
    return x.transpose(0, 1, 3, 2, 4, 5).reshape(b, 2 * h, 2 * w, c)


# dot_general dimension numbers of the 2-D products: (M, K) x (N, K) -> (M, N) ("NT", the
# kernels' output-major layout), (M, K) x (K, N) -> (M, N) ("NN") and the weight gradients'
# contraction over the rows of both operands, (M, A) x (M, B) -> (A, B) ("TN").
_NT = (((1,), (1,)), ((), ()))
_NN = (((1,), (0,)), ((), ()))
_TN = (((0,), (0,)), ((), ()))
RhsLayout = Literal["nk", "kn"]


def is_float32(dtype: Any) -> bool:
    """True for None or float32: the compute dtypes that take the exact float32 code path."""
    return dtype is None or jnp.dtype(dtype) == jnp.float32


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3))
def _mixed_dot(lhs: jax.Array, rhs: jax.Array, rhs_layout: str, compute_dtype: str) -> jax.Array:
    return _mixed_dot_forward(lhs, rhs, rhs_layout, compute_dtype)[0]


def _mixed_dot_forward(lhs, rhs, rhs_layout, compute_dtype):
    lhs_c, rhs_c = lhs.astype(compute_dtype), rhs.astype(compute_dtype)
    dims = _NT if rhs_layout == "nk" else _NN
    out = lax.dot_general(lhs_c, rhs_c, dims, preferred_element_type=jnp.float32)
    # The residuals are the low-precision operands (half the memory of float32 ones), and the
    # input dtypes (as zero-size arrays: residuals must be arrays) so that the cotangents
    # return in them.
    return out, (lhs_c, rhs_c, jnp.zeros((0,), lhs.dtype), jnp.zeros((0,), rhs.dtype))


def _materialized_transpose(x: jax.Array) -> jax.Array:
    """x.T (2-D) as a copy that XLA keeps: a plain transpose would be folded into the
    consuming dot as a transposed-lhs contraction, which XLA:CPU computes by converting
    bfloat16 operands to float32 (3-4x slower than the bfloat16 product of the copy)."""
    m, n = x.shape
    return jnp.swapaxes(x.reshape(m, n, 1), 0, 1).reshape(n, m)


def _mixed_dot_backward(rhs_layout, compute_dtype, residuals, cotangent):
    lhs_c, rhs_c, lhs_type, rhs_type = residuals
    # The cotangent is cast at the dot boundary: a float32 operand would take XLA:CPU's float32
    # GEMM and not the bfloat16 matrix units. The weight gradient contracts over the rows M of
    # both operands; it is computed as a plain product with the narrower of g (M, N) and lhs
    # (M, K) transposed into a kept copy, so that the dot keeps bfloat16 operands and the copy
    # is the cheaper one (g for the U-Net's layers, lhs for a 1-channel CNN input or the GRU).
    g = cotangent.astype(compute_dtype)
    if g.shape[1] <= lhs_c.shape[1]:
        d_nk = lax.dot_general(_materialized_transpose(g), lhs_c, _NN,
                               preferred_element_type=jnp.float32)  # (N, K) = g^T lhs
        d_kn = None
    else:
        d_kn = lax.dot_general(_materialized_transpose(lhs_c), g, _NN,
                               preferred_element_type=jnp.float32)  # (K, N) = lhs^T g
        d_nk = None
    if rhs_layout == "nk":  # out = lhs rhs^T: d lhs = g rhs, d rhs = g^T lhs
        d_lhs = lax.dot_general(g, rhs_c, _NN, preferred_element_type=jnp.float32)
        d_rhs = d_nk if d_nk is not None else _materialized_transpose(d_kn)
    else:  # out = lhs rhs: d lhs = g rhs^T, d rhs = lhs^T g
        d_lhs = lax.dot_general(g, rhs_c, _NT, preferred_element_type=jnp.float32)
        d_rhs = d_kn if d_kn is not None else _materialized_transpose(d_nk)
    return d_lhs.astype(lhs_type.dtype), d_rhs.astype(rhs_type.dtype)


_mixed_dot.defvjp(_mixed_dot_forward, _mixed_dot_backward)


def matmul(
    lhs: jax.Array,
    rhs: jax.Array,
    compute_dtype: Any = None,
    *,
    rhs_layout: RhsLayout = "nk",
) -> jax.Array:
    """The 2-D product of every matmul form: lhs (M, K) with rhs (N, K) (``rhs_layout="nk"``:
    lhs rhs^T) or (K, N) (``"kn"``: lhs rhs) -> (M, N).

    ``compute_dtype`` None or float32: the plain float32 product (lhs.dtype result). A lower
    precision (``jnp.bfloat16``): both operands are cast to it, the product accumulates in
    float32 and the result is float32; the gradient runs its two dots with the same
    low-precision operands (the float32 cotangent is cast at the dot) and returns each
    operand's gradient in that operand's own dtype, so float32 parameters get float32
    gradients. On CPUs with AMX-BF16 these dots take the matrix units (several times the
    float32 GEMM); results carry bfloat16's ~3 significant digits of the operands.
    """
    if lhs.ndim != 2 or rhs.ndim != 2:
        raise ValueError(f"matmul: expected 2-D lhs and rhs, got {lhs.shape} and {rhs.shape}")
    if rhs_layout not in ("nk", "kn"):
        raise ValueError(f"rhs_layout: expected 'nk' or 'kn', got {rhs_layout!r}")
    k_rhs = rhs.shape[1] if rhs_layout == "nk" else rhs.shape[0]
    if lhs.shape[1] != k_rhs:
        raise ValueError(
            f"matmul: contraction sizes differ, lhs {lhs.shape} vs rhs {rhs.shape} "
            f"(rhs_layout={rhs_layout!r})"
        )
    if is_float32(compute_dtype):
        if rhs_layout == "kn":
            return lhs @ rhs
        return lax.dot_general(lhs, rhs, _NT, preferred_element_type=lhs.dtype)
    return _mixed_dot(lhs, rhs, rhs_layout, jnp.dtype(compute_dtype).name)


def conv_stride1(
    x: jax.Array, kernel: jax.Array, impl: Impl = "auto", compute_dtype: Any = None
) -> jax.Array:
    """VALID stride-1 convolution (cross-correlation), x (B, H, W, C), kernel (O, kh, kw, C).

    ``impl="matmul"`` computes it as one matmul over the kh * kw shifted views of ``x``
    concatenated along channels; ``"conv"`` calls ``lax.conv_general_dilated``; ``"auto"``
    picks the matmul unless there are few output channels (see ``_MATMUL_MIN_OUTPUTS``).
    ``compute_dtype`` (e.g. ``jnp.bfloat16``) casts both operands of the matmul form before the
    product, which accumulates in float32 (see :func:`matmul`, whose gradient also runs in
    ``compute_dtype``); None or float32 computes in ``x.dtype``. The ``"conv"`` form always
    computes in float32 (see the comment there). The result is ``x.dtype`` (float32 for
    float32 x).
    """
    out_dtype = x.dtype
    o, kh, kw, c = kernel.shape
    b, h, w, _ = x.shape
    out_h, out_w = h - kh + 1, w - kw + 1
    if impl == "auto":
        impl = "matmul" if o >= _MATMUL_MIN_OUTPUTS else "conv"
    if impl == "conv":
        # lax's convolution gets no matrix units on XLA:CPU: with bfloat16 operands it ran the
        # few-output layers that use it 2-9x slower than float32 (G's final layer, batch 8:
        # 185 vs 21 ms forward), and their im2col matmul is slower still in either dtype, so
        # these stay float32 under any compute_dtype (bfloat16 inputs are promoted).
        compute = jnp.promote_types(x.dtype, jnp.float32)
        return lax.conv_general_dilated(
            x.astype(compute),
            kernel.astype(compute),
            (1, 1),
            "VALID",
            dimension_numbers=_DIMENSIONS,
            preferred_element_type=compute,
        ).astype(out_dtype)
    if impl != "matmul":
        raise ValueError(f"impl: expected 'auto', 'conv' or 'matmul', got {impl!r}")
    if is_float32(compute_dtype):
        x, kernel = x.astype(out_dtype), kernel.astype(out_dtype)
    views = [x[:, i : i + out_h, j : j + out_w, :] for i in range(kh) for j in range(kw)]
    columns = jnp.concatenate(views, axis=-1) if len(views) > 1 else views[0]
    # A plain 2-D matmul: the form XLA:CPU hands to its fastest GEMM (also for bfloat16).
    product = matmul(
        columns.reshape(b * out_h * out_w, kh * kw * c),
        kernel.reshape(o, kh * kw * c),
        compute_dtype,
    )
    return product.astype(out_dtype).reshape(b, out_h, out_w, o)


def _pad_hw(x: jax.Array, top: int, bottom: int, left: int, right: int) -> jax.Array:
    return jnp.pad(x, ((0, 0), (top, bottom), (left, right), (0, 0)))


def conv4x4s2(
    x: jax.Array, kernel: jax.Array, impl: Impl = "auto", compute_dtype: Any = None
) -> jax.Array:
    """PyTorch ``Conv2d(k=4, s=2, p=1)`` (no bias) with a kernel in ``Conv4x4S2``'s layout.

    Args:
      x: (B, H, W, C) with H, W even.
      kernel: (O, 2, 2, 4 C).
    Returns:
      (B, H/2, W/2, O).
    """
    _check_nhwc(x, "x")
    if x.shape[1] % 2 or x.shape[2] % 2:
        raise ValueError(f"x: height and width must be even for a stride-2 conv, got {x.shape}")
    return conv_stride1(space_to_depth(_pad_hw(x, 1, 1, 1, 1)), kernel, impl, compute_dtype)


def conv_transpose4x4s2(
    x: jax.Array, kernel: jax.Array, impl: Impl = "auto", compute_dtype: Any = None
) -> jax.Array:
    """PyTorch ``ConvTranspose2d(k=4, s=2, p=1)`` (no bias), kernel in ``ConvTranspose4x4S2``'s
    layout.

    Args:
      x: (B, H, W, C).
      kernel: (4 O, 2, 2, C).
    Returns:
      (B, 2 H, 2 W, O).
    """
    _check_nhwc(x, "x")
    phases = conv_stride1(_pad_hw(x, 1, 1, 1, 1), kernel, impl, compute_dtype)  # (B, H+1, W+1, 4 O)
    return depth_to_space(phases)[:, 1:-1, 1:-1, :]


def upsample_conv_phase_kernel(kernel: jax.Array) -> jax.Array:
    """The 3 x 3 low-resolution kernel (4 O, 3, 3, C) equivalent to nearest-upsampling x2,
    zero-padding (left 1, top 1) and a 4 x 4 convolution with padding 1 by ``kernel``
    (O, 4, 4, C). Output channel (2 p + q) * O + o is output phase (p, q)."""
    # Along one axis: even outputs read low-res taps (m-1, m) with kernel rows (0+1, 2+3); odd
    # outputs read (m-1, m, m+1) with rows (0, 1+2, 3). Rows of M: phase * 3 + tap.
    mix = np.zeros((2, 3, 4), np.float32)
    mix[0, 0, [0, 1]] = 1.0
    mix[0, 1, [2, 3]] = 1.0
    mix[1, 0, 0] = 1.0
    mix[1, 1, [1, 2]] = 1.0
    mix[1, 2, 3] = 1.0
    mix = jnp.asarray(mix, kernel.dtype)
    k = jnp.einsum("pau,qbv,ouvc->pqoabc", mix, mix, kernel)
    o, c = kernel.shape[0], kernel.shape[3]
    return k.reshape(4 * o, 3, 3, c)


def upsample_conv4x4(
    x: jax.Array,
    kernel: jax.Array,
    bias: jax.Array | None = None,
    impl: Impl = "auto",
    compute_dtype: Any = None,
) -> jax.Array:
    """PyTorch ``Sequential(Upsample(scale_factor=2), ZeroPad2d((1, 0, 1, 0)),
    Conv2d(C, O, 4, padding=1))`` on x (B, H, W, C), kernel (O, 4, 4, C) -> (B, 2 H, 2 W, O)."""
    _check_nhwc(x, "x")
    phases = conv_stride1(
        _pad_hw(x, 1, 1, 1, 1), upsample_conv_phase_kernel(kernel), impl, compute_dtype
    )
    out = depth_to_space(phases)
    if bias is not None:
        out = out + bias.reshape(1, 1, 1, -1)
    return out


# ---------------------------------------------------------------------------------------------
# Conversions to and from PyTorch's kernel layouts (checkpoint import / export)
# ---------------------------------------------------------------------------------------------


def conv_kernel_from_torch(weight: np.ndarray) -> np.ndarray:
    """``Conv2d(k=4, s=2)`` weight (O, C, 4, 4) -> ``Conv4x4S2`` kernel (O, 2, 2, 4 C)."""
    weight = np.asarray(weight)
    o, c = weight.shape[:2]
    if weight.shape[2:] != (4, 4):
        raise ValueError(f"weight: expected (O, C, 4, 4), got {weight.shape}")
    k = weight.reshape(o, c, 2, 2, 2, 2)  # (o, c, i, a, j, b)
    return k.transpose(0, 2, 4, 3, 5, 1).reshape(o, 2, 2, 4 * c)


def conv_kernel_to_torch(kernel: np.ndarray) -> np.ndarray:
    """Inverse of :func:`conv_kernel_from_torch`: (O, 2, 2, 4 C) -> (O, C, 4, 4)."""
    kernel = np.asarray(kernel)
    o, c = kernel.shape[0], kernel.shape[3] // 4
    k = kernel.reshape(o, 2, 2, 2, 2, c)  # (o, i, j, a, b, c)
    return k.transpose(0, 5, 1, 3, 2, 4).reshape(o, c, 4, 4)


def conv_transpose_kernel_from_torch(weight: np.ndarray) -> np.ndarray:
    """``ConvTranspose2d(k=4, s=2, p=1)`` weight (C, O, 4, 4) -> ``ConvTranspose4x4S2`` kernel
    (4 O, 2, 2, C)."""
    weight = np.asarray(weight)
    c, o = weight.shape[:2]
    if weight.shape[2:] != (4, 4):
        raise ValueError(f"weight: expected (C, O, 4, 4), got {weight.shape}")
    # taps[p, i, q, j, c, o] = weight[c, o, TAP[p, i], TAP[q, j]]
    taps = weight.transpose(2, 3, 0, 1)[_TAP][:, :, _TAP]
    return taps.transpose(0, 2, 5, 1, 3, 4).reshape(4 * o, 2, 2, c)


def conv_transpose_kernel_to_torch(kernel: np.ndarray) -> np.ndarray:
    """Inverse of :func:`conv_transpose_kernel_from_torch`: (4 O, 2, 2, C) -> (C, O, 4, 4)."""
    kernel = np.asarray(kernel)
    o, c = kernel.shape[0] // 4, kernel.shape[3]
    taps = kernel.reshape(2, 2, o, 2, 2, c)  # (p, q, o, i, j, c)
    weight = np.zeros((c, o, 4, 4), kernel.dtype)
    for p in range(2):
        for i in range(2):
            for q in range(2):
                for j in range(2):
                    weight[:, :, _TAP[p, i], _TAP[q, j]] = taps[p, q, :, i, j, :].T
    return weight


# ---------------------------------------------------------------------------------------------
# Flax modules
# ---------------------------------------------------------------------------------------------


def instance_norm(x: jax.Array, eps: float = 1e-5) -> jax.Array:
    """PyTorch ``InstanceNorm2d`` defaults (no affine parameters, no running statistics):
    each (example, channel) normalised by its mean and biased variance over H and W."""
    _check_nhwc(x, "x")
    mean = jnp.mean(x, axis=(1, 2), keepdims=True)
    centred = x - mean
    var = jnp.mean(jnp.square(centred), axis=(1, 2), keepdims=True)
    return centred * lax.rsqrt(var + eps)


class Conv4x4S2(nn.Module):
    """``Conv2d(C, features, 4, stride=2, padding=1, bias=use_bias)``; kernel layout in the
    module docstring. (B, H, W, C) -> (B, H/2, W/2, features)."""

    features: int
    use_bias: bool = False
    impl: Impl = "auto"
    compute_dtype: Any = None

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        c = x.shape[-1]
        kernel = self.param(
            "kernel", torch_uniform_init(16 * c), (self.features, 2, 2, 4 * c), jnp.float32
        )
        y = conv4x4s2(x, kernel, self.impl, self.compute_dtype)
        if self.use_bias:
            bias = self.param("bias", torch_uniform_init(16 * c), (self.features,), jnp.float32)
            y = y + bias.astype(x.dtype).reshape(1, 1, 1, -1)
        return y


class ConvTranspose4x4S2(nn.Module):
    """``ConvTranspose2d(C, features, 4, stride=2, padding=1, bias=False)``; kernel layout in
    the module docstring. (B, H, W, C) -> (B, 2 H, 2 W, features)."""

    features: int
    impl: Impl = "auto"
    compute_dtype: Any = None

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        c = x.shape[-1]
        kernel = self.param(
            "kernel", torch_uniform_init(16 * c), (4 * self.features, 2, 2, c), jnp.float32
        )
        return conv_transpose4x4s2(x, kernel, self.impl, self.compute_dtype)


class UpsampleConv4x4(nn.Module):
    """pix2pix's final block: ``Upsample(2)``, ``ZeroPad2d((1, 0, 1, 0))``,
    ``Conv2d(C, features, 4, padding=1)`` with bias. (B, H, W, C) -> (B, 2 H, 2 W, features)."""

    features: int
    impl: Impl = "auto"
    compute_dtype: Any = None

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        c = x.shape[-1]
        init = torch_uniform_init(16 * c)
        kernel = self.param("kernel", init, (self.features, 4, 4, c), jnp.float32)
        bias = self.param("bias", init, (self.features,), jnp.float32)
        return upsample_conv4x4(x, kernel, bias.astype(x.dtype), self.impl, self.compute_dtype)


class PadConv4x4(nn.Module):
    """PatchGAN's head: ``ZeroPad2d((1, 0, 1, 0))`` then ``Conv2d(C, features, 4, padding=1,
    bias=False)``, a stride-1 4 x 4 convolution that keeps H and W. Kernel (features, 4, 4, C):
    ``k[o, u, v, c] = torch_weight[o, c, u, v]``."""

    features: int
    impl: Impl = "auto"
    compute_dtype: Any = None

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        c = x.shape[-1]
        kernel = self.param(
            "kernel", torch_uniform_init(16 * c), (self.features, 4, 4, c), jnp.float32
        )
        return conv_stride1(_pad_hw(x, 2, 1, 2, 1), kernel, self.impl, self.compute_dtype)
