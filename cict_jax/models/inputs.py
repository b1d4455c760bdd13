"""What the trajectory model's encoder reads from a batch (``TrajectoryConfig.inputs``,
``motion_input``) and the route command its branches read (``TrajectoryConfig.branches``).

    frames = camera_to_network_input(host["past_images"])    # uint8 (B, K, H, W, 3) -> [0, 1]
    conditions = traj.encode(params, encoder_inputs(batch, config), batch.v0, config)
    kins = traj.batch_kinematics(params, conditions, t, config, command=batch_command(batch,
                                 config))

With ``motion_input="history"`` the encoder also reads the motion history
(``traj.encode(..., history=batch_motion_history(batch, config))``), and with
``anchor="origin_acceleration"`` the condition carries the acceleration at t0
(``traj.encode(..., accel0=batch_accel0(batch, config))``: the labels' at t = 0);
``traj.encode_batch(params, batch, config)`` passes whatever the variant reads.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from cict_jax import potential_map as pm
from cict_jax.config import TrajectoryConfig
from cict_jax.datatypes import TrajectoryBatch


def camera_to_network_input(frames: jax.Array) -> jax.Array:
    """uint8 camera RGB (any shape) -> float32 in [0, 1]: value / 255, no per-channel
    standardisation (the CNN's first convolution has a bias and learns any offset)."""
    if jnp.result_type(frames) != jnp.uint8:
        raise ValueError(
            f"camera frames: expected uint8 RGB (0..255), got {jnp.result_type(frames)}"
        )
    return jnp.asarray(frames).astype(jnp.float32) / 255.0


def encoder_inputs(batch: TrajectoryBatch, config: TrajectoryConfig) -> jax.Array:
    """The encoder's input of ``batch``: its potential maps (B, K, H, W) in [-1, 1], or with
    ``config.inputs == "camera"`` its camera frames (B, K, H, W, 3) in [0, 1]."""
    if config.inputs == "camera":
        if batch.images is None:
            raise ValueError(
                "batch: the model reads camera frames (TrajectoryConfig.inputs='camera') but "
                "the batch has none; decode the dataset's 'past_images' (the input pipeline "
                "does, given the model config)"
            )
        return batch.images
    return batch.maps


def motion_to_network_input(history: jax.Array, config: TrajectoryConfig) -> jax.Array:
    """The motion history (..., K, 4) in physical units -- x, y metres in the ego frame of t0,
    speed m/s, yaw rate rad/s -- scaled as the network reads it: x / max_dist, y / max_dist,
    speed / max_speed, yaw rate unchanged (rad/s are already of order 1)."""
    history = jnp.asarray(history, jnp.float32)
    scale = jnp.asarray([1.0 / config.max_dist, 1.0 / config.max_dist,
                         1.0 / config.max_speed, 1.0], jnp.float32)
    return history * scale.reshape((1,) * (history.ndim - 1) + (4,))


def batch_motion_history(batch: TrajectoryBatch, config: TrajectoryConfig) -> jax.Array | None:
    """The motion histories (B, K, 4) of ``batch`` for a model with
    ``motion_input="history"``, else None."""
    if config.motion_input == "v0":
        return None
    if batch.motion is None:
        raise ValueError(
            "batch: the model reads the ego's motion history (TrajectoryConfig.motion_input="
            "'history') but the batch has none; decode the dataset's 'motion_history' (the "
            "input pipeline does, given the model config)"
        )
    return batch.motion


def batch_accel0(batch: TrajectoryBatch, config: TrajectoryConfig) -> jax.Array | None:
    """The accelerations at t0 (B, 2) m/s^2 (ego frame: forward, left) of ``batch`` for a
    model with ``anchor="origin_acceleration"``, else None. ``accel0_source="labels"``: the
    labels' acceleration at their first time, which every builder puts at t = 0 (where the
    kinematic baselines read the state at t0, ``cict_jax.baselines.kinematic.initial_state``).
    ``"history"``: :func:`accel0_from_motion` of the batch's motion history (causal)."""
    if not config.reads_accel0:
        return None
    if config.accel0_source == "labels":
        return jnp.asarray(batch.labels.accelerations, jnp.float32)[:, 0]
    if batch.motion is None:
        raise ValueError(
            "batch: the model reads a0 from the ego's motion history (TrajectoryConfig."
            "accel0_source='history') but the batch has none; decode the dataset's "
            "'motion_history' (the input pipeline does, given the model config)"
        )
    return accel0_from_motion(batch.motion, config.past_frame_interval)


def accel0_from_motion(motion: jax.Array, interval: float) -> jax.Array:
    """The causal acceleration at t0 (..., 2) m/s^2 from a motion history (..., K, 4) (x, y,
    speed, yaw rate of the K past frames, the last at t0; ``interval`` seconds apart): the
    mean tangential acceleration over the last interval, (v_K - v_{K-1}) / interval, and the
    centripetal v_K x the yaw rate over it (what the dataset's yaw rate at t0 is)."""
    motion = jnp.asarray(motion, jnp.float32)
    speed, yaw_rate = motion[..., 2], motion[..., 3]
    return jnp.stack([(speed[..., -1] - speed[..., -2]) / interval,
                      speed[..., -1] * yaw_rate[..., -1]], axis=-1)


def without_intention_layer(maps: jax.Array) -> jax.Array:
    """Potential maps in the network scale [-1, 1] with the intention layer removed: values
    above free space (127 on the uint8 scale) become free space, obstacles stay (the "w/o
    intention" ablation, ``TrajectoryConfig.intention_layer=False``: the model applies it to
    whatever maps it is given, in ``TrajectoryModel.encode`` and ``frame_features``)."""
    free = pm.to_network_input(np.uint8(pm.FREE))
    return jnp.minimum(maps, jnp.asarray(free, maps.dtype))


def batch_command(batch: TrajectoryBatch, config: TrajectoryConfig) -> jax.Array | None:
    """The route commands (B,) int32 of ``batch`` for a command-branched model, else None."""
    if config.branches == "none":
        return None
    if batch.command is None:
        raise ValueError(
            "batch: the model's head has command branches (TrajectoryConfig.branches="
            "'command') but the batch has no route command; decode the dataset's 'command' "
            "(the input pipeline does, given the model config)"
        )
    return batch.command
