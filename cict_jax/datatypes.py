"""Pytree dataclasses shared across the library. Shapes and units are in each docstring."""

from __future__ import annotations

import jax
from flax import struct


@struct.dataclass
class Kinematics:
    """A trajectory and its exact time derivatives at query times ``t`` (shape ``S``).

    Attributes:
      position: (*S, 2) metres, ego frame of t0 (x forward, y left).
      velocity: (*S, 2) m/s, or None when not requested.
      acceleration: (*S, 2) m/s^2, or None.
      jerk: (*S, 2) m/s^3, or None.
    """

    position: jax.Array
    velocity: jax.Array | None = None
    acceleration: jax.Array | None = None
    jerk: jax.Array | None = None


@struct.dataclass
class TrajectoryLabels:
    """Ground-truth trajectory of one or more samples, padded to a fixed number of times.

    Attributes:
      times: (..., N) seconds after t0, non-decreasing over the valid entries.
      positions: (..., N, 2) metres, ego frame of t0.
      velocities: (..., N, 2) m/s.
      accelerations: (..., N, 2) m/s^2.
      valid: (..., N) bool; False marks padding (beyond the end of a drive, say).
    """

    times: jax.Array
    positions: jax.Array
    velocities: jax.Array
    accelerations: jax.Array
    valid: jax.Array


@struct.dataclass
class TrajectoryBatch:
    """One batch for the trajectory model.

    Attributes:
      maps: (B, K, H, W) float32 in [-1, 1], past potential maps, oldest first, the last is t0.
      v0: (B,) float32, m/s, speed at t0.
      labels: :class:`TrajectoryLabels` with leading shape (B,).
      images: (B, K, H, W, 3) float32 in [0, 1], the past camera frames (RGB / 255), oldest
        first, for models that read the camera (``TrajectoryConfig.inputs``); else None.
      command: (B,) int32 route command indices (``config.ROUTE_COMMANDS``) for models with
        command branches; else None.
      motion: (B, K, 4) float32, the ego's motion at the K past frames, oldest first: x, y
        metres in the ego frame of t0, speed m/s, yaw rate rad/s (the dataset's
        ``motion_history``), for models with ``TrajectoryConfig.motion_input="history"``;
        else None.
    """

    maps: jax.Array
    v0: jax.Array
    labels: TrajectoryLabels
    images: jax.Array | None = None
    command: jax.Array | None = None
    motion: jax.Array | None = None
