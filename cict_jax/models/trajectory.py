"""The trajectory generation model (paper appendix, table "Architecture of the Trajectory
Generation Model"; docs/conventions.md, "Trajectory model"): a per-frame CNN over past potential
maps, a 3-layer GRU over
the frames, and the neural trajectory head y(t; c), an MLP of time with tanh layers and a cos
basis layer.

Layout matches the original's layer definitions, so their checkpoints map one to one: the four
convolutions have biases and no normalisation (that is what the original's parameter count,
3,065,858, implies); the GRU keeps PyTorch's separate input and hidden biases for every gate;
LeakyReLU uses PyTorch's default slope 0.01. The spatial size that reaches the flatten is
1 x 1 for 200 x 400 maps (67x134 -> pool 33x67 -> 9x17 -> pool 4x8 -> 2x4 -> pool 1x2 -> 1x1),
so no global pooling is needed; other map sizes are max-pooled globally to a 256-vector.

XLA:CPU slow spots are rewritten into equivalent fast forms: every strided convolution becomes
patch extraction from stride x stride blocks plus one matmul (:class:`PatchConv`); max-pooling
is the maximum of its four strided phases instead of ``reduce_window`` (whose gradient is slow
on CPU); LeakyReLU runs after the pool (it is monotonic, so the two commute), on a 4x smaller
tensor. Query-time derivatives propagate through the head in Taylor mode (:func:`head_taylor`).

Two comparison heads share the encoder (``TrajectoryConfig.head``): the polynomial head
(CI+Poly, :class:`PolynomialHead`: an MLP of the condition gives polynomial coefficients, whose
derivatives are analytic) and the discrete head (CI+DT, :class:`DiscreteHead`: an MLP of the
condition gives positions and velocities at fixed times; acceleration and jerk are finite
differences). :func:`head_kinematics` gives any head's trajectory and derivatives.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from cict_jax.config import VELOCITY_ANCHORS, TrajectoryConfig
from cict_jax.models.inputs import motion_to_network_input, without_intention_layer
from cict_jax.models.layers import matmul

LEAKY_SLOPE = 0.01  # torch.nn.functional.leaky_relu default


def encoder_compute_dtype(config: TrajectoryConfig) -> Any:
    """The encoder matmuls' operand dtype: None (exact float32) or ``jnp.bfloat16``."""
    return None if config.compute_dtype == "float32" else jnp.dtype(config.compute_dtype).type


def leaky_relu(x: jax.Array) -> jax.Array:
    return jnp.where(x >= 0, x, LEAKY_SLOPE * x)


def max_pool_2x2(x: jax.Array) -> jax.Array:
    """Non-overlapping 2 x 2 max-pool of (N, H, W, C), flooring odd sizes (PyTorch's
    ``max_pool2d(x, 2, 2)``), as the maximum of the four strided phases: forward and gradient
    are elementwise selects, much faster on CPU than ``reduce_window`` or a reshape-max."""
    h2, w2 = x.shape[1] // 2, x.shape[2] // 2
    phase = lambda a, b: x[:, a : 2 * h2 : 2, b : 2 * w2 : 2, :]
    return jnp.maximum(jnp.maximum(phase(0, 0), phase(1, 0)), jnp.maximum(phase(0, 1), phase(1, 1)))


def conv_output_size(size: int, kernel: int, stride: int, padding: int) -> int:
    return (size + 2 * padding - kernel) // stride + 1


def block_patches(x: jax.Array, kernel: int, stride: int, padding: int) -> jax.Array:
    """Convolution patches (N, Ho, Wo, k, k, C) of x (N, H, W, C) for stride < k <= 2 * stride.

    Built from the stride x stride blocks of the padded input with reshapes, contiguous slices
    and concatenations only (no strided slicing), so the patches and their gradient (the
    col2im of the input gradient) are cheap memory moves on CPU.
    """
    k, s, p = kernel, stride, padding
    if not s <= k <= 2 * s:
        raise ValueError(f"block_patches: needs stride <= kernel <= 2 * stride, got k={k}, s={s}")
    n, h, w, c = x.shape
    ho, wo = conv_output_size(h, k, s, p), conv_output_size(w, k, s, p)
    hb, wb = ho + 1, wo + 1
    xp = jnp.pad(x, ((0, 0), (p, max(hb * s - h - p, 0)), (p, max(wb * s - w - p, 0)), (0, 0)))
    blocks = xp[:, : hb * s, : wb * s].reshape(n, hb, s, wb, s, c)
    rows = jnp.concatenate([blocks[:, :ho], blocks[:, 1 : ho + 1, : k - s]], axis=2)
    cols = jnp.concatenate([rows[:, :, :, :wo], rows[:, :, :, 1 : wo + 1, : k - s]], axis=4)
    return cols.transpose(0, 1, 3, 2, 4, 5)


class PatchConv(nn.Module):
    """``nn.Conv(features, (k, k), strides=s, padding=p)`` with the same (k, k, C, features)
    kernel and bias, computed as :func:`block_patches` and one matmul. XLA:CPU runs strided
    convolutions of these shapes (1 input channel; stride 4; 4 x 8 and 2 x 4 inputs) and
    especially their gradients far below its matmul speed; this form stays on the fast path.
    ``compute_dtype`` (None: float32; ``jnp.bfloat16``) is the matmul's operand dtype, forward
    and backward (``models.layers.matmul``); the kernel, bias and output stay float32."""

    features: int
    kernel: int
    stride: int
    padding: int
    compute_dtype: Any = None

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        k = self.kernel
        c = x.shape[-1]
        kernel = self.param(
            "kernel", nn.initializers.lecun_normal(), (k, k, c, self.features), jnp.float32
        )
        bias = self.param("bias", nn.initializers.zeros, (self.features,), jnp.float32)
        patches = block_patches(x, k, self.stride, self.padding)
        n, ho, wo = patches.shape[:3]
        out = matmul(
            patches.reshape(n * ho * wo, k * k * c),
            kernel.reshape(k * k * c, self.features),
            self.compute_dtype,
            rhs_layout="kn",
        )
        return (out + bias[None]).reshape(n, ho, wo, self.features)


def with_coordinate_channels(x: jax.Array) -> jax.Array:
    """(N, H, W, C) -> (N, H, W, C + 2): the row and the column coordinate of each pixel
    appended, each scaled linearly to [-1, 1] (first row / column -1, last +1)."""
    n, h, w, _ = x.shape
    rows = jnp.broadcast_to(jnp.linspace(-1.0, 1.0, h, dtype=x.dtype)[:, None], (h, w))
    cols = jnp.broadcast_to(jnp.linspace(-1.0, 1.0, w, dtype=x.dtype)[None, :], (h, w))
    coords = jnp.broadcast_to(jnp.stack([rows, cols], axis=-1)[None], (n, h, w, 2))
    return jnp.concatenate([x, coords], axis=-1)


class FrameCNN(nn.Module):
    """Per-frame CNN: (N, H, W) maps in [-1, 1], or (N, H, W, C) frames with C channels (camera
    RGB, or frames stacked along channels: ``cict_jax.models.encoders``) -> (N,
    conv_features[-1]) features. The first convolution's kernel has C input channels, C + 2
    with ``coord_channels`` (:func:`with_coordinate_channels`)."""

    config: TrajectoryConfig

    @nn.compact
    def __call__(self, frames: jax.Array) -> jax.Array:
        f1, f2, f3, f4 = self.config.conv_features
        dtype = encoder_compute_dtype(self.config)
        x = frames[..., None] if frames.ndim == 3 else frames
        if self.config.coord_channels:
            x = with_coordinate_channels(x)
        x = PatchConv(f1, 5, 3, 2, dtype, name="conv1")(x)
        x = leaky_relu(max_pool_2x2(x))
        x = PatchConv(f2, 5, 4, 2, dtype, name="conv2")(x)
        x = leaky_relu(max_pool_2x2(x))
        x = PatchConv(f3, 3, 2, 1, dtype, name="conv3")(x)
        x = leaky_relu(max_pool_2x2(x))
        x = PatchConv(f4, 3, 2, 1, dtype, name="conv4")(x)
        x = leaky_relu(x)
        if x.shape[1:3] != (1, 1):
            x = jnp.max(x, axis=(1, 2), keepdims=True)
        return x.reshape(x.shape[0], f4)


def _torch_rnn_input_gates(layer: nn.Module, inputs: jax.Array, num_gates: int):
    """The parameters of a PyTorch-style recurrent ``layer`` (``w_ih``, ``w_hh``, ``b_ih``,
    ``b_hh``, each uniform in +-1 / sqrt(hidden), created in that order) and the input half of
    its gates at every step, one matmul over all K steps. Returns (gates_x (B, K, num_gates
    hidden), w_hh, b_hh)."""
    b, k, f = inputs.shape
    hdim = layer.hidden
    init = nn.initializers.uniform(scale=2.0 / hdim**0.5)
    shifted = lambda key, shape, dtype=jnp.float32: init(key, shape, dtype) - 1.0 / hdim**0.5
    w_ih = layer.param("w_ih", shifted, (f, num_gates * hdim))
    w_hh = layer.param("w_hh", shifted, (hdim, num_gates * hdim))
    b_ih = layer.param("b_ih", shifted, (num_gates * hdim,))
    b_hh = layer.param("b_hh", shifted, (num_gates * hdim,))
    gates_x = matmul(inputs.reshape(b * k, f), w_ih, layer.compute_dtype, rhs_layout="kn")
    return (gates_x + b_ih[None]).reshape(b, k, num_gates * hdim), w_hh, b_hh


class TorchGRULayer(nn.Module):
    """One GRU layer with PyTorch's parameterisation (gates r, z, n; separate input and hidden
    biases): r = s(W_ir x + b_ir + W_hr h + b_hr), z = s(W_iz x + b_iz + W_hz h + b_hz),
    n = tanh(W_in x + b_in + r * (W_hn h + b_hn)), h' = (1 - z) * n + z * h.
    ``compute_dtype`` (None: float32; ``jnp.bfloat16``) is the operand dtype of the two
    matmuls; the gates, the state and the parameters stay float32."""

    hidden: int
    compute_dtype: Any = None

    @nn.compact
    def __call__(self, inputs: jax.Array) -> jax.Array:
        # inputs: (B, K, F) -> outputs (B, K, hidden); initial state zeros.
        b, k, _ = inputs.shape
        hdim = self.hidden
        dtype = self.compute_dtype
        gates_x, w_hh, b_hh = _torch_rnn_input_gates(self, inputs, 3)
        h = jnp.zeros((b, hdim), inputs.dtype)
        outputs = []
        for step in range(k):  # K is small (10): unrolling compiles and runs faster than scan
            gx = gates_x[:, step]
            gh = matmul(h, w_hh, dtype, rhs_layout="kn") + b_hh[None]
            r = jax.nn.sigmoid(gx[:, :hdim] + gh[:, :hdim])
            z = jax.nn.sigmoid(gx[:, hdim : 2 * hdim] + gh[:, hdim : 2 * hdim])
            n = jnp.tanh(gx[:, 2 * hdim :] + r * gh[:, 2 * hdim :])
            h = (1.0 - z) * n + z * h
            outputs.append(h)
        return jnp.stack(outputs, axis=1)


class TorchLSTMLayer(nn.Module):
    """One LSTM layer with PyTorch's parameterisation (gates i, f, g, o in that order; separate
    input and hidden biases; every parameter uniform in +-1 / sqrt(hidden)):
    [i, f, g, o] = W_ih x + b_ih + W_hh h + b_hh, c' = s(f) * c + s(i) * tanh(g),
    h' = s(o) * tanh(c'). ``compute_dtype`` as :class:`TorchGRULayer`'s; the gates, the states
    and the parameters stay float32."""

    hidden: int
    compute_dtype: Any = None

    @nn.compact
    def __call__(self, inputs: jax.Array) -> jax.Array:
        # inputs: (B, K, F) -> outputs (B, K, hidden); initial states zeros.
        b, k, _ = inputs.shape
        hdim = self.hidden
        dtype = self.compute_dtype
        gates_x, w_hh, b_hh = _torch_rnn_input_gates(self, inputs, 4)
        h = jnp.zeros((b, hdim), inputs.dtype)
        c = jnp.zeros((b, hdim), inputs.dtype)
        outputs = []
        for step in range(k):  # unrolled, as the GRU
            gates = gates_x[:, step] + matmul(h, w_hh, dtype, rhs_layout="kn") + b_hh[None]
            i, f_gate, g, o = jnp.split(gates, 4, axis=-1)
            c = jax.nn.sigmoid(f_gate) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
            h = jax.nn.sigmoid(o) * jnp.tanh(c)
            outputs.append(h)
        return jnp.stack(outputs, axis=1)


RECURRENT_LAYERS: dict[str, tuple[str, type[nn.Module]]] = {
    "recurrent": ("gru", TorchGRULayer),
    "lstm": ("lstm", TorchLSTMLayer),
}


class MapEncoder(nn.Module):
    """CNN + GRU over K past potential maps: (B, K, H, W) -> r (B, gru_hidden); camera frames
    (B, K, H, W, 3) likewise (``TrajectoryConfig.inputs``); LSTM layers (``lstm_i``) in
    place of the GRU's (``gru_i``) with ``encoder="lstm"``. With ``motion_input="history"``
    each frame's CNN features are concatenated with its motion (``history``, (B, K, 4) in the
    network scale: :func:`cict_jax.models.inputs.motion_to_network_input`) before the
    recurrent layers.

    ``frame_features`` and ``recurrent`` are exposed separately so a streaming planner can cache
    per-frame CNN features and only run the CNN on the newest frame.
    """

    config: TrajectoryConfig

    def setup(self) -> None:
        self.cnn = FrameCNN(self.config)
        prefix, layer = RECURRENT_LAYERS[self.config.encoder]
        self.gru = [
            layer(self.config.gru_hidden, encoder_compute_dtype(self.config), name=f"{prefix}_{i}")
            for i in range(self.config.gru_layers)
        ]
        self.dropout = nn.Dropout(self.config.gru_dropout)

    def frame_features(self, frames: jax.Array) -> jax.Array:
        """(N, H, W) or (N, H, W, C) -> (N, F) per-frame CNN features."""
        return self.cnn(frames)

    def recurrent(self, features: jax.Array, *, train: bool = False) -> jax.Array:
        """(B, K, F) per-frame features, oldest first -> r (B, gru_hidden)."""
        x = features
        for i, layer in enumerate(self.gru):
            if i > 0:
                x = self.dropout(x, deterministic=not train)
            x = layer(x)
        return leaky_relu(x[:, -1])

    def __call__(self, maps: jax.Array, history: jax.Array | None = None, *,
                 train: bool = False) -> jax.Array:
        b, k = maps.shape[:2]
        features = self.frame_features(maps.reshape((b * k,) + maps.shape[2:])).reshape(b, k, -1)
        if (history is None) != (self.config.motion_input == "v0"):
            raise ValueError(
                f"history: a model with motion_input={self.config.motion_input!r} needs "
                f"{'a' if history is None else 'no'} motion history"
            )
        if history is not None:
            features = jnp.concatenate([features, history.astype(features.dtype)], axis=-1)
        return self.recurrent(features, train=train)


ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "tanh": jnp.tanh,
    "cos": jnp.cos,
    "relu": jax.nn.relu,
}


def head_layers(config: TrajectoryConfig) -> list[tuple[str, int, str]]:
    """The head's layers, in order, as (parameter name, width, activation after it): the one
    definition that :class:`TrajectoryHead` builds and :func:`head_taylor` propagates through.
    ``fc1`` is the :class:`ConditionedDense` over [r, tau, v0(, a0)]; the last layer is linear."""
    widths = (*config.head_hidden, config.basis_width, 2)
    activations = ["tanh"] * len(config.head_hidden) + [config.activation, "linear"]
    return [(f"fc{i + 1}", w, act) for i, (w, act) in enumerate(zip(widths, activations,
                                                                      strict=True))]


def conditioned_dense_terms(
    kernel: jax.Array, bias: jax.Array, condition: jax.Array, hidden: int, use_v0: bool
) -> tuple[jax.Array, jax.Array]:
    """(base, time_weight) of the head's first layer: its pre-activation at normalised time
    tau is ``base + tau * time_weight``, with base = W_r r + W_v v0 (+ W_a a0) + b (once per
    condition).

    Args:
      kernel: (D + 1, F), rows in the input order [r, tau, v0(, a0_x, a0_y)].
      bias: (F,); condition: (D,) = [r, v0 / max_speed] (r alone without v0; with
        ``anchor="origin_acceleration"`` also the measured a0, so the head learns how the
        initial acceleration goes on).
    Returns:
      base (F,), time_weight (F,).
    """
    base = condition[:hidden] @ kernel[:hidden] + bias
    if use_v0:
        base = base + condition[hidden] * kernel[hidden + 1]
        if condition.shape[0] > hidden + 1:
            base = base + condition[hidden + 1:] @ kernel[hidden + 2:]
    return base, kernel[hidden]


class ConditionedDense(nn.Module):
    """The head's first layer, ``Dense`` over [r, tau, v0(, a0)] with the same (in, out) kernel,
    split so that the condition's part W_r r + W_v v0 + b is computed once per condition and only
    the time column is evaluated per query time (and differentiated with respect to time)."""

    features: int
    time_init_scale: float = 1.0

    @nn.compact
    def __call__(self, condition: jax.Array, tau: jax.Array, hidden: int, use_v0: bool):
        in_dim = condition.shape[0] + 1

        def init(key, shape, dtype=jnp.float32):
            kernel = nn.initializers.lecun_normal()(key, shape, dtype)
            return kernel.at[hidden].multiply(self.time_init_scale)

        kernel = self.param("kernel", init, (in_dim, self.features))
        bias = self.param("bias", nn.initializers.zeros, (self.features,))
        base, time_weight = conditioned_dense_terms(kernel, bias, condition, hidden, use_v0)
        expand = (1,) * tau.ndim + (self.features,)
        return base.reshape(expand) + tau[..., None] * time_weight.reshape(expand)


class TrajectoryHead(nn.Module):
    """The neural trajectory: (condition c, normalised time tau = t / T) -> normalised position.

    Input [r, tau, v0 / max_speed] (the original's order; then a0_x, a0_y m/s^2 with
    ``anchor="origin_acceleration"``); FC 512 tanh x 3, FC 256 cos (or relu for the "w/o cos"
    ablation), FC 2 linear (:func:`head_layers`). Positions in metres are the output x
    max_dist. ``condition`` is one condition (D,) with D = gru_hidden (+1 with v0, +2 with a0);
    ``tau`` has any shape S; the output is (*S, 2). Batch over conditions with ``jax.vmap``.
    """

    config: TrajectoryConfig

    @nn.compact
    def __call__(self, condition: jax.Array, tau: jax.Array) -> jax.Array:
        cfg = self.config
        if condition.ndim != 1:
            raise ValueError(
                f"TrajectoryHead: expected one condition of shape (D,), got {condition.shape}; "
                "use jax.vmap for a batch"
            )
        (first, width, activation), *rest = head_layers(cfg)
        x = ConditionedDense(width, cfg.time_init_scale, name=first)(
            condition, tau, cfg.gru_hidden, cfg.use_v0
        )
        for name, width, next_activation in rest:
            x = nn.Dense(width, name=name)(ACTIVATIONS[activation](x))
            activation = next_activation
        return x


def _activation_derivatives(name: str, z: jax.Array, order: int) -> tuple[jax.Array, ...]:
    """(sigma(z), sigma'(z), ..., sigma^(order)(z)) of tanh, cos or relu (:data:`ACTIVATIONS`)."""
    if name not in ACTIVATIONS:
        raise ValueError(f"activation: expected one of {sorted(ACTIVATIONS)}, got {name!r}")
    if name == "tanh":
        y = jnp.tanh(z)
        d1 = 1.0 - y * y
        out = [y, d1, -2.0 * y * d1, -2.0 * d1 * (d1 - 2.0 * y * y)]
    elif name == "cos":
        sin, cos = jnp.sin(z), jnp.cos(z)
        out = [cos, -sin, -cos, sin]
    else:  # relu: piecewise linear, higher derivatives vanish almost everywhere
        zero = jnp.zeros_like(z)
        out = [jax.nn.relu(z), (z > 0).astype(z.dtype), zero, zero]
    return tuple(out[: order + 1])


def _compose(sigma: tuple[jax.Array, ...], z: list[jax.Array]) -> list[jax.Array]:
    """Time derivatives of sigma(z(t)) up to order 3 (Faa di Bruno)."""
    out = [sigma[0]]
    if len(z) > 1:
        out.append(sigma[1] * z[1])
    if len(z) > 2:
        out.append(sigma[2] * z[1] * z[1] + sigma[1] * z[2])
    if len(z) > 3:
        out.append(sigma[3] * z[1] ** 3 + 3.0 * sigma[2] * z[1] * z[2] + sigma[1] * z[3])
    return out


def head_taylor(
    head_params, condition: jax.Array, tau: jax.Array, config: TrajectoryConfig, order: int
) -> tuple[jax.Array, ...]:
    """Exact derivatives of the head's output with respect to tau, by forward (Taylor-mode)
    propagation through the layers of :func:`head_layers`: each Dense maps the stack of input
    derivatives with one matmul, each activation composes them by Faa di Bruno's formula. The
    same numbers as nested ``jax.jvp`` or ``jet`` (tested), at (order + 1) matmuls per layer
    instead of ~2^order.

    Args:
      head_params: the ``head`` subtree of the model parameters.
      condition: (D,); tau: (*S) normalised time.
      order: 0 to 3.
    Returns:
      order + 1 arrays (*S, 2): d^k y_hat / d tau^k (normalised output).
    """
    if not 0 <= order <= 3:
        raise ValueError(f"order: expected 0 to 3, got {order}")
    (first, width, activation), *rest = head_layers(config)
    fc1 = head_params[first]
    base, time_weight = conditioned_dense_terms(
        fc1["kernel"], fc1["bias"], condition, config.gru_hidden, config.use_v0
    )
    expand = (1,) * tau.ndim + (width,)
    w_t = time_weight.reshape(expand)
    z0 = base.reshape(expand) + tau[..., None] * w_t
    ones = jnp.ones(tau.shape + (1,), z0.dtype)
    z = [z0, ones * w_t] + [jnp.zeros_like(z0)] * (order - 1)
    z = z[: order + 1]
    for name, _, next_activation in rest:
        x = _compose(_activation_derivatives(activation, z[0], order), z)
        dense = head_params[name]
        stacked = jnp.stack(x) @ dense["kernel"]
        bias = dense["bias"].reshape((1,) * (stacked.ndim - 1) + (-1,))
        z = [stacked[0] + bias[0]] + [stacked[k] for k in range(1, order + 1)]
        activation = next_activation
    return tuple(z)


# The derivative orders of y_hat that each anchor pins at tau = 0 (0: position, 1: velocity,
# 2: acceleration).
ANCHOR_ORDERS = {"none": 0, "origin": 1, "origin_velocity": 2, "origin_acceleration": 3}


def anchor_terms(
    head_params, condition: jax.Array, config: TrajectoryConfig
) -> tuple[jax.Array, ...]:
    """The pinned Taylor coefficients c_0.., each (2,) in normalised units, such that the
    anchored trajectory is y_hat(tau) = f(tau) - sum_j c_j tau^j / j!
    (``TrajectoryConfig.anchor``): c_0 = f(0) pins y(0) = 0; c_1 = f'(0) - u0 with
    u0 = (v0 T / max_dist, 0) pins y'(0) = (v0, 0); c_2 = f''(0) - a_n with a_n the measured
    acceleration at t0 (:func:`initial_acceleration`) pins y''(0) = a0. As many as the anchor
    pins orders (:data:`ANCHOR_ORDERS`; none for ``"none"``)."""
    count = ANCHOR_ORDERS[config.anchor]
    if count == 0:
        return ()
    f = head_taylor(head_params, condition, jnp.zeros((), condition.dtype), config, count - 1)
    measured = [initial_velocity, initial_acceleration][:count - 1]
    return (f[0], *(f[j + 1] - fn(condition, config) for j, fn in enumerate(measured)))


def anchored(
    derivs: list[jax.Array], head_params, condition: jax.Array, tau: jax.Array,
    config: TrajectoryConfig,
) -> list[jax.Array]:
    """The head's derivatives ``derivs`` (d^k f / d tau^k, k = 0.., each (*S, 2)) turned into
    the anchored trajectory's by subtracting the derivatives of the polynomial of
    :func:`anchor_terms` (orders at or above the number of pinned ones are unchanged)."""
    coefficients = [c.reshape((1,) * tau.ndim + (2,))
                    for c in anchor_terms(head_params, condition, config)]
    tt = tau[..., None]
    out = []
    for k, value in enumerate(derivs):
        # d^k/dtau^k of c_j tau^j / j! is c_j tau^(j - k) / (j - k)!.
        for j in range(k, len(coefficients)):
            power = j - k
            term = coefficients[j] if power == 0 else (
                tt * coefficients[j] if power == 1 else 0.5 * tt * tt * coefficients[j])
            value = value - term
        out.append(value)
    return out


def position_taylor(
    head_params, condition: jax.Array, tau: jax.Array, config: TrajectoryConfig, order: int
) -> tuple[jax.Array, ...]:
    """:func:`head_taylor` of the anchored trajectory: d^k y_hat / d tau^k, k = 0..order, each
    (*S, 2) in normalised units (x max_dist / max_t^k for metres and seconds)."""
    derivs = list(head_taylor(head_params, condition, tau, config, order))
    return tuple(anchored(derivs, head_params, condition, tau, config))


# --------------------------------------------------------------------------------------------
# The comparison heads on the same condition: polynomial (CI+Poly) and discrete (CI+DT)
# --------------------------------------------------------------------------------------------


def condition_mlp_layers(config: TrajectoryConfig, outputs: int) -> list[tuple[str, int, str]]:
    """The layers of an MLP over the condition, as (parameter name, width, activation after
    it): ``fc1..`` with the ``head_hidden`` widths and tanh, then ``out`` (``outputs`` wide,
    linear). The polynomial and discrete heads are such MLPs."""
    names = [f"fc{i + 1}" for i in range(len(config.head_hidden))] + ["out"]
    widths = (*config.head_hidden, outputs)
    activations = ["tanh"] * len(config.head_hidden) + ["linear"]
    return list(zip(names, widths, activations, strict=True))


def condition_mlp(layer_params, condition: jax.Array, layers: list[tuple[str, int, str]]):
    """The MLP of :func:`condition_mlp_layers` on one condition (D,) -> (outputs,)."""
    x = condition
    for name, _, activation in layers:
        x = x @ layer_params[name]["kernel"] + layer_params[name]["bias"]
        if activation != "linear":
            x = ACTIVATIONS[activation](x)
    return x


def declare_condition_mlp(module: nn.Module, in_dim: int, layers) -> dict:
    """Declares the parameters of :func:`condition_mlp_layers` in ``module`` (a compact
    method): per layer ``{"kernel": (in, out) lecun normal, "bias": (out,) zeros}``, flax's
    Dense initialisation and layout. Returns them as a dict keyed by layer name."""
    params = {}
    for name, width, _ in layers:
        def init(key, fan_in=in_dim, width=width):
            return {"kernel": nn.initializers.lecun_normal()(key, (fan_in, width), jnp.float32),
                    "bias": jnp.zeros((width,), jnp.float32)}

        params[name] = module.param(name, init)
        in_dim = width
    return params


def initial_velocity(condition: jax.Array, config: TrajectoryConfig) -> jax.Array:
    """u0 = (v0 max_t / max_dist, 0): the velocity (v0, 0) in normalised units (position /
    max_dist per tau = t / max_t), v0 read from the condition (needs ``use_v0``)."""
    v0 = condition[config.gru_hidden] * config.max_speed
    return jnp.stack([v0 * config.max_t / config.max_dist, jnp.zeros_like(v0)])


def initial_acceleration(condition: jax.Array, config: TrajectoryConfig) -> jax.Array:
    """a_n = a0 max_t^2 / max_dist: the measured acceleration at t0 (a0_x, a0_y) m/s^2 in
    normalised units, read from the condition (``anchor="origin_acceleration"``: the two
    values after v0)."""
    start = config.gru_hidden + 1
    return condition[start:start + 2] * config.max_t ** 2 / config.max_dist


def polynomial_coefficients(
    head_params, condition: jax.Array, config: TrajectoryConfig
) -> jax.Array:
    """(K, 2) normalised coefficients c_1..c_K of the polynomial head, y_hat(tau) =
    sum_k c_k tau^k (position / max_dist against tau = t / max_t). With ``anchor=
    "origin_velocity"`` c_1 is u0 (:func:`initial_velocity`), so y'(0) = (v0, 0), and with
    ``"origin_acceleration"`` also c_2 = a_n / 2 (:func:`initial_acceleration`), so y''(0) =
    a0; the MLP's outputs for those coefficients are then unused."""
    k = config.poly_degree
    out = condition_mlp(head_params, condition, condition_mlp_layers(config, 2 * k))
    coefficients = out.reshape(k, 2)
    if config.anchor in VELOCITY_ANCHORS:
        coefficients = coefficients.at[0].set(initial_velocity(condition, config))
    if config.reads_accel0:
        coefficients = coefficients.at[1].set(0.5 * initial_acceleration(condition, config))
    return coefficients


def polynomial_derivatives(
    coefficients: jax.Array, tau: jax.Array, order: int
) -> tuple[jax.Array, ...]:
    """d^n y_hat / d tau^n, n = 0..order, of y_hat(tau) = sum_{k=1..K} c_k tau^k: the
    analytic sum_{k>=n} k! / (k - n)! c_k tau^(k - n).

    Args:
      coefficients: (K, 2), rows c_1..c_K; tau: (*S).
    Returns:
      order + 1 arrays (*S, 2).
    """
    k_max = coefficients.shape[0]
    powers = [jnp.ones_like(tau)]
    for _ in range(k_max):  # products, not jnp.power: no 0 ** 0 or 0 ** -1 in derivatives
        powers.append(powers[-1] * tau)
    rows = coefficients.reshape((k_max,) + (1,) * tau.ndim + (2,))
    out = []
    for n in range(order + 1):
        total = jnp.zeros(tau.shape + (2,), coefficients.dtype)
        for k in range(max(n, 1), k_max + 1):
            factor = float(math.factorial(k) // math.factorial(k - n))
            total = total + factor * powers[k - n][..., None] * rows[k - 1]
        out.append(total)
    return tuple(out)


class PolynomialHead(nn.Module):
    """CI+Poly: (condition c, tau = t / max_t) -> normalised position sum_k c_k(c) tau^k, the
    coefficients from an MLP of the condition (:func:`polynomial_coefficients`). ``condition``
    (D,), ``tau`` (*S) -> (*S, 2)."""

    config: TrajectoryConfig

    @nn.compact
    def __call__(self, condition: jax.Array, tau: jax.Array) -> jax.Array:
        cfg = self.config
        layers = condition_mlp_layers(cfg, 2 * cfg.poly_degree)
        params = declare_condition_mlp(self, condition.shape[-1], layers)
        return polynomial_derivatives(polynomial_coefficients(params, condition, cfg), tau, 0)[0]


def discrete_grid(
    head_params, condition: jax.Array, config: TrajectoryConfig
) -> tuple[jax.Array, jax.Array]:
    """The discrete head's normalised outputs on its grid tau_i = i / N, i = 0..N: positions
    (N + 1, 2) / max_dist and velocities (N + 1, 2) / (max_dist / max_t). The MLP gives
    i = 1..N; at i = 0 the position is the origin and the velocity u0 (:func:`initial_velocity`)
    with ``anchor="origin_velocity"``, else the linear extrapolation 2 v_1 - v_2."""
    n = config.discrete_steps
    out = condition_mlp(head_params, condition, condition_mlp_layers(config, 4 * n))
    positions, velocities = out[: 2 * n].reshape(n, 2), out[2 * n :].reshape(n, 2)
    if config.anchor == "origin_velocity":
        v_start = initial_velocity(condition, config)
    else:
        v_start = 2.0 * velocities[0] - velocities[1]
    positions = jnp.concatenate([jnp.zeros((1, 2), positions.dtype), positions])
    velocities = jnp.concatenate([v_start[None], velocities])
    return positions, velocities


def grid_coordinate(tau: jax.Array, steps: int) -> tuple[jax.Array, jax.Array]:
    """(segment index i (*S) int32 in 0..steps - 1, fraction w (*S)) of tau on the grid
    tau_i = i / steps: tau = (i + w) / steps. A tau within float32 rounding of a grid time is
    snapped to it (so a query at t_i gets the grid value exactly); beyond the ends w leaves
    [0, 1] and the first or last segment is extrapolated linearly."""
    s = tau * steps
    nearest = jnp.round(s)
    s = jnp.where(jnp.abs(s - nearest) <= 1e-6 * jnp.maximum(1.0, jnp.abs(s)), nearest, s)
    index = jnp.clip(jnp.floor(s), 0, steps - 1)
    return index.astype(jnp.int32), s - index


def interpolate_grid(values: jax.Array, index: jax.Array, fraction: jax.Array) -> jax.Array:
    """Linear interpolation of grid values (M, 2) at segment ``index`` and ``fraction`` (*S)
    (:func:`grid_coordinate`) -> (*S, 2); (1 - w) v_i + w v_{i+1} is exact at both ends."""
    w = fraction[..., None]
    return (1.0 - w) * values[index] + w * values[index + 1]


def discrete_kinematics(
    positions: jax.Array, velocities: jax.Array, tau: jax.Array, order: int
) -> tuple[jax.Array, ...]:
    """The discrete trajectory at tau (*S), normalised (each order n in units of max_dist /
    max_t^n), from its grid values at tau_i = i / N (N + 1 rows each):

    position and velocity: linear interpolation of the grid's positions and velocities;
    acceleration: the finite difference (v_{i+1} - v_i) N of the velocities on tau's segment
    (the slope of the interpolated velocity); jerk: the third finite differences of the
    positions, (x_{m+3} - 3 x_{m+2} + 3 x_{m+1} - x_m) N^3 at tau = (m + 1.5) / N,
    interpolated linearly and held constant beyond the first and last of them. Returns
    order + 1 arrays (*S, 2).
    """
    steps = positions.shape[0] - 1
    index, fraction = grid_coordinate(tau, steps)
    out = [interpolate_grid(positions, index, fraction)]
    if order >= 1:
        out.append(interpolate_grid(velocities, index, fraction))
    if order >= 2:
        out.append((velocities[index + 1] - velocities[index]) * steps)
    if order >= 3:
        x = positions
        jerks = (x[3:] - 3.0 * x[2:-1] + 3.0 * x[1:-2] - x[:-3]) * float(steps) ** 3
        # jerks[m] sits at s = m + 1.5; clamp s to [1.5, N - 1.5] and interpolate.
        last = jerks.shape[0] - 1
        s = jnp.clip(tau * steps - 1.5, 0.0, float(last))
        if last == 0:
            out.append(jnp.broadcast_to(jerks[0], tau.shape + (2,)))
        else:
            m = jnp.clip(jnp.floor(s), 0, last - 1)
            out.append(interpolate_grid(jerks, m.astype(jnp.int32), s - m))
    return tuple(out)


class DiscreteHead(nn.Module):
    """CI+DT: (condition c, tau = t / max_t) -> normalised position, linearly interpolated
    between the positions that an MLP of the condition gives at the N fixed times
    (:func:`discrete_grid`). ``condition`` (D,), ``tau`` (*S) -> (*S, 2)."""

    config: TrajectoryConfig

    @nn.compact
    def __call__(self, condition: jax.Array, tau: jax.Array) -> jax.Array:
        cfg = self.config
        layers = condition_mlp_layers(cfg, 4 * cfg.discrete_steps)
        params = declare_condition_mlp(self, condition.shape[-1], layers)
        positions, velocities = discrete_grid(params, condition, cfg)
        return discrete_kinematics(positions, velocities, tau, 0)[0]


HEADS: dict[str, type[nn.Module]] = {
    "neural": TrajectoryHead,
    "polynomial": PolynomialHead,
    "discrete": DiscreteHead,
}


def head_kinematics(
    head_params, condition: jax.Array, tau: jax.Array, config: TrajectoryConfig, order: int
) -> tuple[jax.Array, ...]:
    """The trajectory of ``config.head`` at tau (*S) and its time derivatives, k = 0..order,
    each (*S, 2) in normalised units (x max_dist / max_t^k for metres and seconds): exact
    Taylor-mode derivatives of the neural head (:func:`position_taylor`), the polynomial's
    analytic ones (:func:`polynomial_derivatives`), or the discrete head's interpolated
    outputs and finite differences (:func:`discrete_kinematics`)."""
    if not 0 <= order <= 3:
        raise ValueError(f"order: expected 0 to 3, got {order}")
    if config.head == "polynomial":
        coefficients = polynomial_coefficients(head_params, condition, config)
        return polynomial_derivatives(coefficients, tau, order)
    if config.head == "discrete":
        positions, velocities = discrete_grid(head_params, condition, config)
        return discrete_kinematics(positions, velocities, tau, order)
    return position_taylor(head_params, condition, tau, config, order)


class TrajectoryModel(nn.Module):
    """Encoder (``config.encoder``: :data:`cict_jax.models.encoders.ENCODERS`) + head
    (``config.head``: :data:`HEADS`, one per route command with ``config.branches ==
    "command"``: :mod:`cict_jax.models.branches`); used for ``init`` and as the ``apply``
    target of every method. The head's parameters are under ``head`` whichever it is (with a
    leading branch axis when branched)."""

    config: TrajectoryConfig

    def setup(self) -> None:
        # Imported here: both modules build on this one's layers and heads.
        from cict_jax.models import branches, encoders

        self.encoder = encoders.ENCODERS[self.config.encoder](self.config)
        self.head = branches.make_head(self.config)

    def condition(self, r: jax.Array, v0: jax.Array, accel0: jax.Array | None = None
                  ) -> jax.Array:
        """Concatenates r (B, hidden), v0 / max_speed (B,) and, with ``anchor=
        "origin_acceleration"``, the measured acceleration at t0 ``accel0`` (B, 2) m/s^2 into
        the condition (B, D)."""
        needs_accel = self.config.reads_accel0
        if needs_accel != (accel0 is not None):
            raise ValueError(
                f"accel0: a model with anchor={self.config.anchor!r} needs "
                f"{'the' if needs_accel else 'no'} measured acceleration at t0"
            )
        if not self.config.use_v0:
            return r
        parts = [r, (v0 / self.config.max_speed)[:, None]]
        if needs_accel:
            parts.append(accel0.astype(r.dtype))
        return jnp.concatenate(parts, axis=-1)

    def model_input(self, maps: jax.Array) -> jax.Array:
        """The maps the encoder sees: without their intention layer in the "w/o intention"
        ablation (``config.intention_layer`` False), else as given."""
        if self.config.intention_layer:
            return maps
        return without_intention_layer(maps)

    def encode(self, maps: jax.Array, v0: jax.Array, history: jax.Array | None = None, *,
               accel0: jax.Array | None = None, train: bool = False) -> jax.Array:
        """Conditions (B, D) of the frames (B, K, *frame), v0 (B,) m/s, with
        ``motion_input="history"`` the motion history (B, K, 4): x, y metres (ego frame of
        t0), speed m/s, yaw rate rad/s (scaled to the network's inputs here), and with
        ``anchor="origin_acceleration"`` the acceleration at t0 (B, 2) m/s^2."""
        if history is not None:
            history = motion_to_network_input(history, self.config)
        r = self.encoder(self.model_input(maps), history, train=train)
        return self.condition(r, v0, accel0)

    def frame_features(self, frames: jax.Array) -> jax.Array:
        return self.encoder.frame_features(self.model_input(frames))

    def encode_features(
        self, features: jax.Array, v0: jax.Array, *, accel0: jax.Array | None = None,
        train: bool = False,
    ) -> jax.Array:
        return self.condition(self.encoder.recurrent(features, train=train), v0, accel0)

    def position(
        self, condition: jax.Array, t: jax.Array, command: jax.Array | None = None
    ) -> jax.Array:
        """Position (*S, 2) metres of one condition (D,) at physical times t (*S) seconds; the
        normalisation (t / max_t in, x max_dist out) happens here. A branched head computes
        every branch and returns branch ``command`` (() int)."""
        branched = self.config.branches == "command"
        if branched != (command is not None):
            raise ValueError(
                f"command: a model with branches={self.config.branches!r} needs "
                f"{'a' if branched else 'no'} route command"
            )
        tau = t / self.config.max_t
        y_hat = self.head(condition, tau)  # (num_branches, *S, 2) when branched
        if self.config.head == "neural" and self.config.anchor != "none":
            params = self.head.variables["params"]
            anchor = lambda p, y: anchored([y], p, condition, tau, self.config)[0]
            y_hat = jax.vmap(anchor)(params, y_hat) if branched else anchor(params, y_hat)
        if branched:
            y_hat = y_hat[command]
        return self.config.max_dist * y_hat

    def __call__(
        self, maps: jax.Array, v0: jax.Array, t: jax.Array, command: jax.Array | None = None,
        history: jax.Array | None = None, accel0: jax.Array | None = None,
    ) -> jax.Array:
        """maps (B, K, *frame), v0 (B,), t (B, N), command (B,) int with branches, history
        (B, K, 4) with ``motion_input="history"``, accel0 (B, 2) with ``anchor=
        "origin_acceleration"`` -> positions (B, N, 2); used by ``init``."""
        condition = self.encode(maps, v0, history, accel0=accel0)
        if command is None:
            return jax.vmap(self.position)(condition, t)
        return jax.vmap(self.position)(condition, t, command)
