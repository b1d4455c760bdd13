"""Pure functional API of the trajectory model (docs/conventions.md, "Trajectory model"), for
every head (``TrajectoryConfig.head``: the neural trajectory, the polynomial or the discrete
head).

    params = init(rng, config)
    condition = encode(params, maps, v0, config)          # (B, D), once per plan
    kin = kinematics(params, condition[0], t, config)      # any number of queries, exact
    kins = jax.vmap(lambda c: kinematics(params, c, t, config))(condition)

``kinematics`` differentiates with respect to physical time in seconds: the 3 s / 25 m
normalisation is inside the model, so velocity is m/s, acceleration m/s^2, jerk m/s^3.

Streaming: ``frame_features`` runs the CNN on one new frame; ``encode_features`` runs the GRU
over the K cached per-frame features, so a planner that keeps a ring buffer of features encodes
one frame per plan instead of K.

The discrete head's grid outputs themselves: ``times, positions, velocities =
discrete_outputs(params, condition[0], config)``.

Variants (``TrajectoryConfig.inputs``, ``encoder``, ``branches``, ``motion_input``): with
``inputs="camera"`` ``encode`` reads camera frames (B, K, H, W, 3) RGB in [0, 1] in place of
maps; the stacked encoder has no per-frame features to stream; with
``motion_input="history"`` ``encode`` also takes ``history=`` (B, K, 4), the ego's motion at
the past frames (x, y m, speed m/s, yaw rate rad/s), and nothing streams; with
``branches="command"`` every call that evaluates the head takes the route command that
selects its branch (``command``: () int for one condition, (B,) for a batch), while
``encode`` needs none (the encoder is shared by the branches, so one condition serves every
command):

    kin = kinematics(params, condition[0], t, config, command=command[0])
    kins = batch_kinematics(params, condition, t_batch, config, command=command)
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cict_jax import kinematics as kin_lib
from cict_jax.config import MOTION_HISTORY_CHANNELS, TrajectoryConfig
from cict_jax.datatypes import Kinematics, TrajectoryBatch
from cict_jax.models import branches
from cict_jax.models.inputs import batch_accel0, batch_motion_history, encoder_inputs
from cict_jax.models.trajectory import TrajectoryModel, discrete_grid, head_kinematics

Params = Any


def model(config: TrajectoryConfig) -> TrajectoryModel:
    return TrajectoryModel(config)


def init(rng: jax.Array, config: TrajectoryConfig = TrajectoryConfig()) -> Params:
    """Initial parameters (a pytree of float32 arrays; 3,065,858 values at the paper config).
    With command branches every leaf under ``head`` has a leading axis of ``num_branches``."""
    return _init(rng, config)


# Compiled: Flax's init runs the whole forward pass, which eagerly is hundreds of separately
# compiled small ops.
@functools.partial(jax.jit, static_argnums=1)
def _init(rng: jax.Array, config: TrajectoryConfig) -> Params:
    inputs = jnp.zeros((1, config.num_frames, *config.frame_shape), jnp.float32)
    args = [inputs, jnp.zeros((1,), jnp.float32), jnp.zeros((1, 1), jnp.float32)]
    kwargs = {}
    if config.branches == "command":
        args.append(jnp.zeros((1,), jnp.int32))
    if config.motion_input == "history":
        kwargs["history"] = jnp.zeros((1, config.num_frames, MOTION_HISTORY_CHANNELS))
    if config.reads_accel0:
        kwargs["accel0"] = jnp.zeros((1, 2), jnp.float32)
    return model(config).init(rng, *args, **kwargs)["params"]


def num_params(params: Params) -> int:
    return int(sum(np.prod(x.shape) for x in jax.tree.leaves(params)))


def _is_concrete(x: Any) -> bool:
    return not isinstance(x, jax.core.Tracer)


def _check_finite(x: Any, name: str) -> None:
    """Raises ValueError for non-finite values, where they are known (not under a trace)."""
    if _is_concrete(x) and not np.all(np.isfinite(np.asarray(x))):
        raise ValueError(f"{name}: expected finite values")


def check_maps(maps: Any, config: TrajectoryConfig, name: str = "maps") -> None:
    """Raises ValueError unless ``maps`` is (B, K, H, W) floating with values in [-1, 1]."""
    shape = tuple(np.shape(maps))
    expected = (config.num_frames, config.map_height, config.map_width)
    if len(shape) != 4 or shape[2:] != expected[1:]:
        raise ValueError(
            f"{name}: expected shape (B, K, {config.map_height}, {config.map_width}) float32 in "
            f"[-1, 1] (K={config.num_frames} past potential maps), got {shape}"
        )
    dtype = jnp.result_type(maps)
    if not jnp.issubdtype(dtype, jnp.floating):
        raise ValueError(
            f"{name}: expected a floating dtype with values in [-1, 1], got {dtype}; convert "
            "uint8 potential maps with potential_map.to_network_input"
        )
    if _is_concrete(maps):
        arr = np.asarray(maps)
        finite = np.isfinite(arr)
        if arr.size and not (finite.all() and arr.min() >= -1.0 and arr.max() <= 1.0):
            seen = arr[finite]
            span = f"min {seen.min():.3g}, max {seen.max():.3g}, " if seen.size else ""
            raise ValueError(
                f"{name}: expected values in [-1, 1], got {span}"
                f"{int((~finite).sum())} non-finite values"
            )


def check_camera_frames(frames: Any, config: TrajectoryConfig, name: str = "frames") -> None:
    """Raises ValueError unless ``frames`` is (B, K, H, W, 3) floating with values in [0, 1]
    (camera RGB / 255, ``cict_jax.models.inputs.camera_to_network_input``)."""
    shape = tuple(np.shape(frames))
    h, w, c = config.frame_shape
    if len(shape) != 5 or shape[2:] != (h, w, c):
        raise ValueError(
            f"{name}: expected shape (B, K, {h}, {w}, 3) float32 in [0, 1] (K={config.num_frames}"
            f" past camera frames, RGB / 255), got {shape}"
        )
    dtype = jnp.result_type(frames)
    if not jnp.issubdtype(dtype, jnp.floating):
        raise ValueError(
            f"{name}: expected a floating dtype with values in [0, 1], got {dtype}; convert "
            "uint8 camera frames with cict_jax.models.inputs.camera_to_network_input"
        )
    if _is_concrete(frames):
        arr = np.asarray(frames)
        if arr.size and not (np.isfinite(arr).all() and arr.min() >= 0.0 and arr.max() <= 1.0):
            raise ValueError(f"{name}: expected finite values in [0, 1], got min "
                             f"{np.nanmin(arr):.3g}, max {np.nanmax(arr):.3g}")


def check_inputs(inputs: Any, config: TrajectoryConfig, name: str = "maps") -> None:
    """:func:`check_maps` or, with ``config.inputs == "camera"``, :func:`check_camera_frames`."""
    if config.inputs == "camera":
        check_camera_frames(inputs, config, "frames" if name == "maps" else name)
    else:
        check_maps(inputs, config, name)


def check_v0(v0: Any, batch: int, name: str = "v0") -> None:
    if tuple(np.shape(v0)) != (batch,):
        raise ValueError(f"{name}: expected shape ({batch},) m/s, got {tuple(np.shape(v0))}")
    if _is_concrete(v0) and not np.all(np.isfinite(np.asarray(v0))):
        raise ValueError(f"{name}: expected finite speeds in m/s")


def check_history(history: Any, config: TrajectoryConfig, batch: int,
                  name: str = "history") -> None:
    """Raises ValueError unless ``history`` fits ``config``: None with ``motion_input="v0"``;
    with ``"history"`` a floating (B, K, 4) array of finite values (when known): x, y metres
    in the ego frame of t0, speed m/s, yaw rate rad/s at the K past frames, oldest first."""
    if config.motion_input == "v0":
        if history is not None:
            raise ValueError(f"{name}: the model reads no motion history (TrajectoryConfig."
                             "motion_input='v0'); pass none")
        return
    expected = (batch, config.num_frames, MOTION_HISTORY_CHANNELS)
    if history is None:
        raise ValueError(
            f"{name}: the model reads the ego's motion history (motion_input='history'); "
            f"expected (B, K, 4) = {expected} float32 (x, y m, speed m/s, yaw rate rad/s), "
            "got None"
        )
    if tuple(np.shape(history)) != expected or not jnp.issubdtype(
            jnp.result_type(history), jnp.floating):
        raise ValueError(
            f"{name}: expected {expected} float32 (x, y m in the ego frame of t0, speed m/s, "
            f"yaw rate rad/s per past frame), got {jnp.result_type(history)} "
            f"{tuple(np.shape(history))}"
        )
    _check_finite(history, name)


def check_accel0(accel0: Any, config: TrajectoryConfig, batch: int,
                 name: str = "accel0") -> None:
    """Raises ValueError unless ``accel0`` fits ``config``: a floating (B, 2) array of finite
    values (when known), the acceleration at t0 in m/s^2 in the ego frame of t0, with
    ``anchor="origin_acceleration"``; None otherwise."""
    if not config.reads_accel0:
        if accel0 is not None:
            raise ValueError(f"{name}: only a model with anchor='origin_acceleration' reads the "
                             f"acceleration at t0 (this one has anchor={config.anchor!r}); "
                             "pass none")
        return
    if accel0 is None or tuple(np.shape(accel0)) != (batch, 2) or not jnp.issubdtype(
            jnp.result_type(accel0), jnp.floating):
        got = "None" if accel0 is None else f"{jnp.result_type(accel0)} {np.shape(accel0)}"
        raise ValueError(
            f"{name}: the model is anchored at the acceleration measured at t0 (anchor="
            f"'origin_acceleration'); expected ({batch}, 2) float32 m/s^2 (x forward, y left "
            f"in the ego frame of t0), got {got}"
        )
    _check_finite(accel0, name)


def check_times(t: Any, name: str = "t") -> None:
    """Raises ValueError for negative or non-finite query times (when the values are known)."""
    if _is_concrete(t):
        arr = np.asarray(t)
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name}: expected finite times in seconds, got non-finite values")
        if arr.size and arr.min() < 0:
            raise ValueError(
                f"{name}: expected times >= 0 seconds after the planning instant, got min "
                f"{arr.min():.3g}"
            )


def encode(
    params: Params,
    maps: jax.Array,
    v0: jax.Array,
    config: TrajectoryConfig = TrajectoryConfig(),
    *,
    history: jax.Array | None = None,
    accel0: jax.Array | None = None,
    train: bool = False,
    rng: jax.Array | None = None,
) -> jax.Array:
    """The condition c = [r(C), v0] of each sample ([r, v0, a0] with ``anchor=
    "origin_acceleration"``).

    Args:
      params: from :func:`init`.
      maps: (B, K, H, W) float32 in [-1, 1], past potential maps, oldest first; with
        ``config.inputs == "camera"`` the past camera frames (B, K, H, W, 3) float32 RGB in
        [0, 1], oldest first.
      v0: (B,) float32 speed at t0, m/s.
      history: with ``config.motion_input == "history"``, the ego's motion at the K past
        frames (B, K, 4) float32, oldest first: x, y metres in the ego frame of t0, speed
        m/s, yaw rate rad/s (the dataset's ``motion_history``); else None.
      accel0: with ``config.anchor == "origin_acceleration"``, the acceleration at t0 (B, 2)
        float32 m/s^2 in the ego frame of t0 (x forward: the tangential acceleration; y left:
        the centripetal v0 x yaw rate), which the trajectory's y''(0) is pinned to; else None.
      train: enables GRU dropout (needs ``rng``).
    Returns:
      (B, D) float32 conditions, D = ``config.condition_dim`` (shared by every branch of a
      branched head: the route command is given where the head is evaluated).
    """
    check_inputs(maps, config)
    check_v0(v0, np.shape(maps)[0])
    check_history(history, config, np.shape(maps)[0])
    check_accel0(accel0, config, np.shape(maps)[0])
    rngs = {"dropout": rng} if train else None
    return model(config).apply(
        {"params": params}, maps, v0, history, accel0=accel0, train=train,
        method=TrajectoryModel.encode, rngs=rngs,
    )


def frame_features(
    params: Params, frames: jax.Array, config: TrajectoryConfig = TrajectoryConfig()
) -> jax.Array:
    """Per-frame CNN features: frames (N, H, W) in [-1, 1] (camera inputs: (N, H, W, 3) in
    [0, 1]) -> (N, F) (streaming cache; the recurrent encoder only)."""
    _check_recurrent(config, "frame_features")
    check_inputs(frames[:, None], config, name="frames")
    return model(config).apply({"params": params}, frames, method=TrajectoryModel.frame_features)


def encode_batch(
    params: Params,
    batch: TrajectoryBatch,
    config: TrajectoryConfig = TrajectoryConfig(),
    *,
    train: bool = False,
    rng: jax.Array | None = None,
) -> jax.Array:
    """:func:`encode` of a :class:`~cict_jax.datatypes.TrajectoryBatch` with what the model's
    variant reads from it: maps or camera frames (``inputs.encoder_inputs``), v0, with
    ``motion_input="history"`` the motion history (``inputs.batch_motion_history``) and with
    ``anchor="origin_acceleration"`` the acceleration at t0 (``inputs.batch_accel0``)."""
    return encode(params, encoder_inputs(batch, config), batch.v0, config,
                  history=batch_motion_history(batch, config),
                  accel0=batch_accel0(batch, config), train=train, rng=rng)


def encode_features(
    params: Params,
    features: jax.Array,
    v0: jax.Array,
    config: TrajectoryConfig = TrajectoryConfig(),
    *,
    accel0: jax.Array | None = None,
) -> jax.Array:
    """Conditions (B, D) from cached per-frame features (B, K, F), oldest first, v0 (B,) and
    with ``anchor="origin_acceleration"`` the acceleration at t0 (B, 2) m/s^2 (the recurrent
    encoder only)."""
    _check_recurrent(config, "encode_features")
    if config.motion_input != "v0":
        raise ValueError(
            "encode_features: streaming from cached per-frame features is for models without "
            "a motion history (motion_input='v0'); use encode(..., history=...)"
        )
    check_v0(v0, np.shape(features)[0])
    check_accel0(accel0, config, np.shape(features)[0])
    return model(config).apply(
        {"params": params}, features, v0, accel0=accel0, method=TrajectoryModel.encode_features
    )


def _check_recurrent(config: TrajectoryConfig, what: str) -> None:
    if config.encoder == "stacked":
        raise ValueError(
            f"{what}: per-frame features exist for the recurrent encoder only ('recurrent' "
            "or 'lstm'); the "
            f"{config.encoder!r} encoder reads the K frames at once (use encode)"
        )


def branch_params(params: Params, config: TrajectoryConfig, command: Any) -> tuple[Params, Any]:
    """(params, config) of the one head that ``command`` selects: unchanged without branches,
    else branch ``command`` (() int, checked) of a branched model's head as an unbranched
    model's parameters and config (:mod:`cict_jax.models.branches`)."""
    branches.check_command(command, config, ())
    if config.branches == "none":
        return params, config
    head = branches.select_branch(params["head"], jnp.asarray(command))
    return {**params, "head": head}, branches.branch_config(config)


def position(
    params: Params,
    condition: jax.Array,
    t: jax.Array,
    config: TrajectoryConfig = TrajectoryConfig(),
    *,
    command: Any = None,
) -> jax.Array:
    """Positions (*S, 2) metres of one condition (D,) at times t (*S) seconds (of branch
    ``command``, () int, with command branches)."""
    params, config = branch_params(params, config, command)
    return model(config).apply({"params": params}, condition, t, method=TrajectoryModel.position)


def kinematics(
    params: Params,
    condition: jax.Array,
    t: jax.Array,
    config: TrajectoryConfig = TrajectoryConfig(),
    order: int = 3,
    *,
    method: str = "taylor",
    command: Any = None,
) -> Kinematics:
    """Position and its exact time derivatives for one condition (the discrete head's: its
    outputs and their finite differences).

    The neural and polynomial heads' derivatives are exact; the discrete head's velocity is
    its interpolated velocity outputs and its acceleration and jerk finite differences
    (:func:`cict_jax.models.trajectory.discrete_kinematics`), for every ``method``: the
    derivatives of its piecewise linear positions are not its velocities.

    Args:
      params: from :func:`init`.
      condition: (D,) one row of :func:`encode`'s output (``jax.vmap`` for a batch).
      t: (*S) float32 seconds after t0 (>= 0), any shape.
      order: 0 position only, 1 + velocity, 2 + acceleration, 3 + jerk.
      method: ``"taylor"`` (default: forward Taylor-mode propagation through the neural
        head, :func:`cict_jax.models.trajectory.position_taylor`; the polynomial head's
        analytic derivatives), ``"jvp"`` (nested ``jax.jvp`` of the position function) or
        ``"jet"`` (``jax.experimental.jet``; not with relu).
      command: with ``config.branches == "command"``, the route command (() int, an index of
        ``config.ROUTE_COMMANDS``) whose branch is evaluated; None without branches.
    Returns:
      :class:`Kinematics` with arrays (*S, 2) in m, m/s, m/s^2, m/s^3 (None above ``order``).
    """
    if np.ndim(condition) != 1 or np.shape(condition)[0] != config.condition_dim:
        raise ValueError(
            f"condition: expected shape ({config.condition_dim},) for one sample (use jax.vmap "
            f"over a batch), got {tuple(np.shape(condition))}"
        )
    if not 0 <= order <= 3:
        raise ValueError(f"order: expected 0, 1, 2 or 3, got {order}")
    check_times(t)
    t = jnp.asarray(t)
    if not jnp.issubdtype(t.dtype, jnp.floating):
        t = t.astype(jnp.float32)
    if method != "taylor" and method not in kin_lib.METHODS:
        raise ValueError(
            f"method: expected 'taylor' or one of {kin_lib.METHODS}, got {method!r}"
        )
    params, config = branch_params(params, config, command)
    if method == "taylor" or config.head == "discrete":
        derivs = head_kinematics(params["head"], condition, t / config.max_t, config, order)
        values = [config.max_dist / config.max_t**k * d for k, d in enumerate(derivs)]
    else:
        fn = lambda s: position(params, condition, s, config)
        values = kin_lib.time_derivatives(fn, t, order, method=method)
    values = list(values) + [None] * (4 - len(values))
    return Kinematics(*values)


def batch_kinematics(
    params: Params,
    conditions: jax.Array,
    t: jax.Array,
    config: TrajectoryConfig = TrajectoryConfig(),
    order: int = 3,
    *,
    method: str = "taylor",
    command: Any = None,
) -> Kinematics:
    """:func:`kinematics` vmapped over conditions (B, D) with per-condition times t (B, *S)
    (``jnp.broadcast_to`` shared times first) and, with command branches, per-condition route
    commands ``command`` (B,) int. Returns Kinematics with arrays (B, *S, 2)."""
    batch = np.shape(conditions)[0]
    if np.ndim(t) < 1 or np.shape(t)[0] != batch:
        raise ValueError(
            f"t: expected shape (B, ...) with B = {batch} conditions, got "
            f"{tuple(np.shape(t))}"
        )
    check_times(t)
    branches.check_command(command, config, (batch,))
    if command is None:
        return jax.vmap(lambda c, s: kinematics(params, c, s, config, order, method=method))(
            conditions, t
        )
    return jax.vmap(lambda c, s, k: kinematics(params, c, s, config, order, method=method,
                                               command=k))(conditions, t, jnp.asarray(command))


def discrete_outputs(
    params: Params, condition: jax.Array, config: TrajectoryConfig, *, command: Any = None
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The discrete head's grid for one condition: what its MLP outputs, in physical units.

    Args:
      params: from :func:`init` with ``config.head == "discrete"``.
      condition: (D,) one row of :func:`encode`'s output (``jax.vmap`` for a batch).
      command: the branch's route command (() int) with command branches, else None.
    Returns:
      times (N + 1,) seconds t_i = i max_t / N, positions (N + 1, 2) metres (the origin at
      t_0) and velocities (N + 1, 2) m/s, N = ``config.discrete_steps``.
    """
    if config.head != "discrete":
        raise ValueError(
            f"discrete_outputs: needs the discrete head (TrajectoryConfig.head='discrete'), "
            f"got head={config.head!r}"
        )
    if np.ndim(condition) != 1 or np.shape(condition)[0] != config.condition_dim:
        raise ValueError(
            f"condition: expected shape ({config.condition_dim},) for one sample (use jax.vmap "
            f"over a batch), got {tuple(np.shape(condition))}"
        )
    params, config = branch_params(params, config, command)
    positions, velocities = discrete_grid(params["head"], condition, config)
    n = config.discrete_steps
    times = jnp.arange(n + 1, dtype=positions.dtype) * (config.max_t / n)
    return (times, config.max_dist * positions,
            config.max_dist / config.max_t * velocities)
