"""Dead reckoning from what the car measures: wheel speed and IMU yaw (optionally GPS).

The controller needs the car's motion between the plan's t_start and now, not its position in
the world, so the odometry pose lives in its own frame: it starts at ``position`` (default the
origin) with the IMU's yaw, and each update moves it along the measured heading:

    dyaw  = wrap(yaw_imu[k+1] - yaw_imu[k])
    d     = (v[k] + v[k+1]) / 2 * dt                  (exact for a constant acceleration)
    x    += d sinc(dyaw / 2) cos(yaw + dyaw / 2)      (the chord of a circular arc: exact for a
    y    += d sinc(dyaw / 2) sin(yaw + dyaw / 2)       constant steering angle)
    yaw   = wrap(yaw + dyaw)

A constant IMU yaw bias rotates the whole odometry frame and so cancels in the relative pose
of two instants; what remains is the change of the bias and the white noise of the readings.
The white noise of the first reading turns the whole displacement, so the position error is
about (distance travelled) x (yaw white noise): with the world's 0.3 deg at 8 m/s, about 2 cm
after 0.5 s and 15 cm after 3 s. GPS, if given, pulls the position towards
the reading with a small gain (a complementary filter); start the odometry at a GPS reading
then, so both live in the world frame. Pure functions of an explicit state, batched over N
cars (any leading shape).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cict_jax.control import controller as ctl


@dataclasses.dataclass(frozen=True)
class OdometryState:
    """Dead-reckoned pose and the last measurements.

    Attributes:
      pose: (*B, 3) (x m, y m, yaw rad) in the odometry frame.
      imu_yaw: (*B,) the last IMU yaw reading, radians.
      speed: (*B,) the last speed reading, m/s.
    """

    pose: np.ndarray
    imu_yaw: np.ndarray
    speed: np.ndarray


def _finite(value, name: str) -> np.ndarray:
    value = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(value)):
        raise ValueError(f"{name}: expected finite values, got {value}")
    return value


def init_odometry(
    imu_yaw: np.ndarray | float,
    speed: np.ndarray | float = 0.0,
    position: np.ndarray | None = None,
) -> OdometryState:
    """The odometry of cars starting now.

    Args:
      imu_yaw: (*B,) or scalar, the first IMU yaw reading, radians.
      speed: (*B,) or scalar, the first speed reading, m/s.
      position: (*B, 2) or (2,) start position, metres (default 0; a GPS reading to fuse GPS).
    """
    imu_yaw = _finite(imu_yaw, "imu_yaw")
    speed = _finite(speed, "speed")
    batch = np.broadcast_shapes(imu_yaw.shape, speed.shape)
    if position is None:
        position = np.zeros(batch + (2,))
    position = _finite(position, "position")
    if position.ndim < 1 or position.shape[-1] != 2:
        raise ValueError(f"position: expected shape (..., 2) metres, got {position.shape}")
    batch = np.broadcast_shapes(batch, position.shape[:-1])
    yaw = np.broadcast_to(ctl.wrap_angle(imu_yaw), batch)
    pose = np.concatenate([np.broadcast_to(position, batch + (2,)), yaw[..., None]], axis=-1)
    return OdometryState(pose=pose, imu_yaw=np.broadcast_to(imu_yaw, batch).copy(),
                         speed=np.broadcast_to(speed, batch).copy())


def update_odometry(
    state: OdometryState,
    speed: np.ndarray | float,
    imu_yaw: np.ndarray | float,
    dt: float,
    gps: np.ndarray | None = None,
    gps_gain: float = 0.0,
) -> OdometryState:
    """Advances the odometry by one step of ``dt`` seconds ending at the given readings.

    Args:
      state: from :func:`init_odometry` or the previous update.
      speed: (*B,) or scalar, the speed now, m/s (>= 0).
      imu_yaw: (*B,) or scalar, the IMU yaw now, radians (any wrapping).
      dt: seconds since the previous readings, > 0.
      gps: (*B, 2) GPS position now, metres, in the frame the odometry was started in; None:
        dead reckoning only.
      gps_gain: in [0, 1], the fraction of the GPS innovation applied per update.
    Returns:
      The new state.
    """
    if not dt > 0:
        raise ValueError(f"dt: expected > 0 seconds, got {dt}")
    if not 0 <= gps_gain <= 1:
        raise ValueError(f"gps_gain: expected a fraction in [0, 1], got {gps_gain}")
    if gps is None and state.imu_yaw.ndim == 0 and np.ndim(speed) == 0 and np.ndim(imu_yaw) == 0:
        return _update_one(state, float(speed), float(imu_yaw), dt)
    speed = _finite(speed, "speed")
    imu_yaw = _finite(imu_yaw, "imu_yaw")
    if np.any(speed < 0):
        raise ValueError(f"speed: expected m/s >= 0, got {speed}")
    batch = state.imu_yaw.shape
    speed = np.broadcast_to(speed, batch)
    imu_yaw = np.broadcast_to(imu_yaw, batch)
    dyaw = ctl.wrap_angle(imu_yaw - state.imu_yaw)
    distance = 0.5 * (state.speed + speed) * dt
    chord = distance * np.sinc(dyaw / (2 * np.pi))  # np.sinc(x) = sin(pi x) / (pi x)
    mid = state.pose[..., 2] + dyaw / 2
    xy = state.pose[..., :2] + chord[..., None] * np.stack([np.cos(mid), np.sin(mid)], -1)
    if gps is not None:
        gps = _finite(gps, "gps")
        if gps.shape[-1:] != (2,):
            raise ValueError(f"gps: expected shape (..., 2) metres, got {gps.shape}")
        xy = xy + gps_gain * (gps - xy)
    yaw = ctl.wrap_angle(state.pose[..., 2] + dyaw)
    return OdometryState(pose=np.concatenate([xy, yaw[..., None]], axis=-1),
                         imu_yaw=imu_yaw.copy(), speed=speed.copy())


_EPS = float(np.finfo(np.float64).eps)


def _update_one(state: OdometryState, speed: float, imu_yaw: float, dt: float) -> OdometryState:
    """:func:`update_odometry` of one car without GPS, on Python floats (the closed-loop runner
    updates every car every step): the same numbers bit for bit (the arithmetic is IEEE
    double either way; sin and cos stay NumPy's)."""
    if not math.isfinite(speed):
        raise ValueError(f"speed: expected finite values, got {np.asarray(speed)}")
    if not math.isfinite(imu_yaw):
        raise ValueError(f"imu_yaw: expected finite values, got {np.asarray(imu_yaw)}")
    if speed < 0:
        raise ValueError(f"speed: expected m/s >= 0, got {np.asarray(speed)}")
    x, y, yaw = state.pose.tolist()
    dyaw = (imu_yaw - float(state.imu_yaw) + math.pi) % (2 * math.pi) - math.pi
    distance = 0.5 * (float(state.speed) + speed) * dt
    # np.sinc(dyaw / (2 pi)) as NumPy computes it: sin(pi x) / (pi x), eps at x = 0.
    sinc_arg = math.pi * (dyaw / (2 * math.pi))
    if not sinc_arg:
        sinc_arg = _EPS
    chord = distance * (float(np.sin(sinc_arg)) / sinc_arg)
    mid = yaw + dyaw / 2
    pose = np.array(
        [
            x + chord * float(np.cos(mid)),
            y + chord * float(np.sin(mid)),
            (yaw + dyaw + math.pi) % (2 * math.pi) - math.pi,
        ]
    )
    return OdometryState(pose=pose, imu_yaw=np.array(imu_yaw), speed=np.array(speed))
