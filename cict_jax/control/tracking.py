"""Tracking a plan by time: the reference at t_now is the plan queried at t = t_now - t_start.

The planner and the controller run at their own rates: a plan made from the sensors of
t_start, in the ego frame the car had then (odometry pose ``origin``), is tracked until the
next one arrives. At each control tick the caller queries the plan's kinematics at
``query_time(t_now - t_start, horizon, config.preview)`` and hands them to :func:`track` with the
car's current
odometry pose and speed; :func:`track_plan` does both for any object of the :class:`Plan`
interface. All arrays are NumPy, batched over N cars; SI units.

:func:`track` also names what went wrong, per car, as a :class:`TrackStatus`:

* ``OK``: 0 <= t <= horizon, the law of :func:`cict_jax.control.controller.control`.
* ``BEYOND_HORIZON``: t > horizon, no newer plan yet. The car steers onto the plan's end
  state (queried at the horizon) with the reference speed replaced by its own (so the steering
  depends on the geometry only) and brakes smoothly: accel = min(law, -comfort_decel).
* ``STALE``: the plan was already older than its horizon when it arrived (its whole validity
  lay in the past): brake with ``stop_decel``, wheels straight.
* ``NAN``: a non-finite value in the plan, the poses, the speed or the time: brake with
  ``stop_decel``, wheels straight; the caller counts these.

``point_tracking_control`` is the synchronous baseline the paper compares against: a pure
pursuit of one look-ahead point of the latest plan.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Protocol, runtime_checkable

import numpy as np

from cict_jax.control import controller as ctl

Control = ctl.Control


class TrackStatus(enum.IntEnum):
    """Per-car outcome of :func:`track` (stored as int8 codes)."""

    OK = 0
    BEYOND_HORIZON = 1
    STALE = 2
    NAN = 3


def query_time(
    t_since_plan: np.ndarray, horizon: np.ndarray | float, preview: float = 0.0
) -> np.ndarray:
    """The time at which to query a plan: t_now - t_start + preview, clamped to [0, horizon]
    seconds.

    A trajectory model is only trained on [0, horizon]; past it the end state is used.
    ``preview`` (``ControllerConfig.preview``, seconds >= 0) reads the reference slightly ahead
    of the present instant; 0 is the paper's tracking by time exactly.
    """
    if not (np.isfinite(preview) and preview >= 0):
        raise ValueError(f"preview: expected seconds >= 0, got {preview}")
    t = np.asarray(t_since_plan, dtype=np.float64) + preview
    return np.clip(t, 0.0, horizon)


def plan_time_origin(
    t_start: np.ndarray | float,
    speed_at_start: np.ndarray | float,
    last_rest: np.ndarray | float,
    rest_speed: float,
) -> np.ndarray:
    """The instant from which a plan's time axis is read: t = t_now - origin.

    ``t_start`` (the instant its inputs were read), except for a plan made while the car stood
    (``speed_at_start`` below ``rest_speed``, ``ControllerConfig.rest_speed``): the car could
    not set off before the plan reached it, so the plan's start is moved to when it did, the
    last instant at which it still stood (``last_rest``, seconds; the present while it still
    stands). Plans made while the car moves are unchanged, and ``rest_speed`` 0 keeps every
    plan at ``t_start`` (the paper's tracking by time exactly).

    Args:
      t_start, speed_at_start, last_rest: broadcasting arrays or scalars (seconds, m/s,
        seconds; ``last_rest`` -inf when the car has not stood yet).
      rest_speed: m/s (>= 0).
    Returns:
      The origin, seconds, of the broadcast shape.
    """
    if not (np.isfinite(rest_speed) and rest_speed >= 0):
        raise ValueError(f"rest_speed: expected m/s >= 0, got {rest_speed}")
    t_start = np.asarray(t_start, dtype=np.float64)
    standing = np.asarray(speed_at_start, dtype=np.float64) < rest_speed
    return np.where(standing, np.maximum(t_start, last_rest), t_start)


def track(
    kin_pos: np.ndarray,
    kin_vel: np.ndarray,
    kin_acc: np.ndarray,
    plan_origin: np.ndarray,
    current_pose: np.ndarray,
    v: np.ndarray,
    t_since_plan: np.ndarray,
    horizon: np.ndarray | float,
    config: ctl.ControllerConfig = ctl.ControllerConfig(),
    age_on_arrival: np.ndarray | None = None,
) -> tuple[Control, np.ndarray]:
    """Commands for N cars tracking their plans by time.

    Args:
      kin_pos, kin_vel, kin_acc: (*B, 2) the plan's position (m), velocity (m/s) and
        acceleration (m/s^2) at ``query_time(t_since_plan, horizon, config.preview)``, in the
        plan's ego frame.
      plan_origin: (*B, 3) (or broadcastable) odometry pose (x m, y m, yaw rad) of the car
        when the plan's inputs were taken (t_start).
      current_pose: (*B, 3) (or broadcastable) odometry pose of the car now.
      v: (*B,) or scalar, the car's measured speed now, m/s.
      t_since_plan: (*B,) or scalar, t_now - t_start, seconds (>= 0).
      horizon: scalar or (*B,), the plan's horizon T, seconds (> 0).
      config: gains and limits.
      age_on_arrival: (*B,) or scalar, how old the plan was (seconds after t_start) when it
        became usable; older than the horizon gives ``STALE``. None: not checked.
    Returns:
      (Control(steer (*B,) rad, accel (*B,) m/s^2), status (*B,) int8 :class:`TrackStatus`).
    Raises:
      ValueError: malformed shapes, a horizon <= 0, or a negative (finite) t_since_plan.
    """
    kin_pos = np.asarray(kin_pos, dtype=np.float64)
    kin_vel = np.asarray(kin_vel, dtype=np.float64)
    kin_acc = np.asarray(kin_acc, dtype=np.float64)
    for name, value in (("kin_pos", kin_pos), ("kin_vel", kin_vel), ("kin_acc", kin_acc)):
        if value.ndim < 1 or value.shape != kin_pos.shape or value.shape[-1] != 2:
            raise ValueError(
                f"{name}: expected shape (..., 2) equal for kin_pos, kin_vel, kin_acc; got "
                f"{kin_pos.shape}, {kin_vel.shape}, {kin_acc.shape}"
            )
    batch = kin_pos.shape[:-1]
    plan_origin = np.asarray(plan_origin, dtype=np.float64)
    current_pose = np.asarray(current_pose, dtype=np.float64)
    for name, pose in (("plan_origin", plan_origin), ("current_pose", current_pose)):
        if pose.ndim < 1 or pose.shape[-1] != 3:
            raise ValueError(f"{name}: expected shape (..., 3) (x m, y m, yaw rad), got "
                             f"{pose.shape}")
    horizon = np.asarray(horizon, dtype=np.float64)
    if np.any(~(horizon > 0)):
        raise ValueError(f"horizon: expected > 0 seconds, got {horizon}")
    try:
        v = np.broadcast_to(np.asarray(v, dtype=np.float64), batch)
        t = np.broadcast_to(np.asarray(t_since_plan, dtype=np.float64), batch)
        horizon = np.broadcast_to(horizon, batch)
        if np.broadcast_shapes(batch, plan_origin.shape[:-1], current_pose.shape[:-1]) != batch:
            raise ValueError("pose batch larger than the plan's")
    except ValueError as err:
        raise ValueError(
            f"v {np.shape(v)}, t_since_plan {np.shape(t_since_plan)}, horizon "
            f"{np.shape(horizon)}, plan_origin {plan_origin.shape}, current_pose "
            f"{current_pose.shape}: must broadcast to the plan's batch shape {batch}"
        ) from err
    if np.any(t < 0):
        raise ValueError(
            f"t_since_plan: expected t_now - t_start >= 0 seconds, got min {np.nanmin(t)} "
            "(a plan from the future: check the clocks)"
        )

    # One (*B, 14) array of every input: a single finiteness test and a single sanitising
    # pass (zeros where anything is non-finite, so no warning fires; those cars are
    # overridden below).
    inputs = np.concatenate(
        [kin_pos, kin_vel, kin_acc, np.broadcast_to(plan_origin, batch + (3,)),
         np.broadcast_to(current_pose, batch + (3,)), v[..., None], t[..., None]], axis=-1)
    finite = np.isfinite(inputs).all(axis=-1)
    status = np.full(batch, TrackStatus.OK, dtype=np.int8)
    beyond = finite & (t > horizon)
    status[beyond] = TrackStatus.BEYOND_HORIZON
    if age_on_arrival is not None:
        age = np.broadcast_to(np.asarray(age_on_arrival, dtype=np.float64), batch)
        stale = finite & ~(age <= horizon)  # a non-finite age is stale too
        status[stale] = TrackStatus.STALE
    status[~finite] = TrackStatus.NAN

    safe = np.where(finite[..., None], inputs, 0.0)
    pos, vel, acc = ctl.to_current_frame(safe[..., 0:2], safe[..., 2:4], safe[..., 4:6],
                                         safe[..., 6:9], safe[..., 9:12])
    v_safe = safe[..., 12]
    ref = ctl.reference_from_kinematics(pos, vel, acc)
    law = ctl.control(ref, v_safe, config)

    steer, accel = law.steer, law.accel
    if beyond.any():
        # Past the horizon: steer by the end state's geometry at the car's own speed, brake
        # gently.
        end_ref = dataclasses.replace(ref, speed=v_safe)
        end_steer = ctl.rear_wheel_feedback_steer(end_ref, v_safe, config)
        end_steer = np.where(v_safe < config.stop_speed, 0.0, end_steer)
        steer = np.where(beyond, end_steer, steer)
        accel = np.where(beyond, np.minimum(accel, -config.comfort_decel), accel)
    stop = status >= TrackStatus.STALE
    steer = np.where(stop, 0.0, steer)
    accel = np.where(stop, -config.stop_decel, accel)
    return Control(steer=steer, accel=accel), status


# --------------------------------------------------------------------------------------------
# The plan interface
# --------------------------------------------------------------------------------------------


@runtime_checkable
class Plan(Protocol):
    """A trajectory made at ``t_start`` in the ego frame whose odometry pose is ``origin``.

    Attributes:
      t_start: (*B,) or scalar, seconds on the controller's clock: the time of the sensor
        inputs the plan was made from.
      origin: (*B, 3) odometry pose (x m, y m, yaw rad) of the car at t_start.
      horizon: T, seconds: the plan is defined on [0, T].
    """

    t_start: np.ndarray
    origin: np.ndarray
    horizon: float

    def kinematics(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position m, velocity m/s, acceleration m/s^2), each (*B, 2), in the plan's frame
        at t (*B,) seconds after t_start."""
        ...


def _check_plan_common(t_start, origin, horizon, owner: str):
    t_start = np.asarray(t_start, dtype=np.float64)
    origin = np.asarray(origin, dtype=np.float64)
    if origin.ndim < 1 or origin.shape[-1] != 3 or not np.all(np.isfinite(origin)):
        raise ValueError(f"{owner}.origin: expected finite (..., 3) poses (x m, y m, yaw rad), "
                         f"got shape {origin.shape}")
    if not np.all(np.isfinite(t_start)):
        raise ValueError(f"{owner}.t_start: expected finite seconds, got {t_start}")
    if not (np.isfinite(horizon) and horizon > 0):
        raise ValueError(f"{owner}.horizon: expected > 0 seconds, got {horizon}")
    return t_start, origin, float(horizon)


@dataclasses.dataclass(frozen=True)
class SampledPlan:
    """A plan given at sample times, linearly interpolated (discrete baselines, tests).

    Attributes:
      times: (K,) strictly increasing seconds after t_start, K >= 2.
      positions: (*B, K, 2) metres in the plan's frame.
      velocities: (*B, K, 2) m/s; None: second-order finite differences of the positions
        (central inside, one-sided at the ends).
      accelerations: (*B, K, 2) m/s^2; None: the same differences of the velocities.
      t_start: (*B,) or scalar seconds.
      origin: (*B, 3) or (3,) odometry pose at t_start.
      horizon: seconds; None: ``times[-1]``.

    Queries outside [times[0], times[-1]] return the first / last sample.
    """

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray | None = None
    accelerations: np.ndarray | None = None
    t_start: np.ndarray | float = 0.0
    origin: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    horizon: float | None = None

    def __post_init__(self) -> None:
        times = np.asarray(self.times, dtype=np.float64)
        if times.ndim != 1 or times.size < 2 or not np.all(np.isfinite(times)):
            raise ValueError(f"SampledPlan.times: expected finite (K,) seconds, K >= 2, got "
                             f"shape {times.shape}")
        if np.any(np.diff(times) <= 0):
            raise ValueError("SampledPlan.times: must be strictly increasing")
        positions = np.asarray(self.positions, dtype=np.float64)
        expected = f"(..., {times.size}, 2)"
        if positions.ndim < 2 or positions.shape[-2:] != (times.size, 2):
            raise ValueError(f"SampledPlan.positions: expected shape {expected} (K = len(times)),"
                             f" got {positions.shape}")
        # Second-order differences at the ends too: a tracker re-planning at 10 Hz reads every
        # plan within its first samples, where first-order one-sided differences of a turn's
        # accelerations are off by a large fraction of the curvature.
        edge = 2 if times.size >= 3 else 1
        velocities = (np.gradient(positions, times, axis=-2, edge_order=edge)
                      if self.velocities is None
                      else np.asarray(self.velocities, dtype=np.float64))
        accelerations = (np.gradient(velocities, times, axis=-2, edge_order=edge)
                         if self.accelerations is None
                         else np.asarray(self.accelerations, dtype=np.float64))
        for name, value in (("velocities", velocities), ("accelerations", accelerations)):
            if value.shape != positions.shape:
                raise ValueError(f"SampledPlan.{name}: expected the shape of positions "
                                 f"{positions.shape}, got {value.shape}")
        horizon = times[-1] if self.horizon is None else self.horizon
        t_start, origin, horizon = _check_plan_common(self.t_start, self.origin, horizon,
                                                      "SampledPlan")
        for name, value in (("times", times), ("positions", positions),
                            ("velocities", velocities), ("accelerations", accelerations),
                            ("t_start", t_start), ("origin", origin), ("horizon", horizon)):
            object.__setattr__(self, name, value)

    def kinematics(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Linear interpolation at t: (*B,) seconds (any shape S when B = ())."""
        t = np.asarray(t, dtype=np.float64)
        batch = self.positions.shape[:-2]
        if batch == ():
            return tuple(
                np.stack([np.interp(t, self.times, a[:, j]) for j in range(2)], axis=-1)
                for a in (self.positions, self.velocities, self.accelerations)
            )
        try:
            t = np.broadcast_to(t, batch)
        except ValueError as err:
            raise ValueError(f"t: expected shape broadcastable to the plan's batch {batch}, got "
                             f"{t.shape}") from err
        t = np.clip(t, self.times[0], self.times[-1])
        k = self.times.size
        idx = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, k - 2)
        w = ((t - self.times[idx]) / (self.times[idx + 1] - self.times[idx]))[..., None]

        def interp(a: np.ndarray) -> np.ndarray:
            lo = np.take_along_axis(a, idx[..., None, None], axis=-2)[..., 0, :]
            hi = np.take_along_axis(a, idx[..., None, None] + 1, axis=-2)[..., 0, :]
            return (1 - w) * lo + w * hi

        return interp(self.positions), interp(self.velocities), interp(self.accelerations)


@dataclasses.dataclass(frozen=True)
class ConstantVelocityPlan:
    """Straight ahead at constant speed: p(t) = (v0 t, 0), v = (v0, 0), a = 0 (plan frame).

    Attributes:
      speed: (*B,) or scalar v0, m/s.
      t_start: (*B,) or scalar seconds.
      origin: (*B, 3) or (3,) odometry pose at t_start.
      horizon: seconds.
    """

    speed: np.ndarray | float
    t_start: np.ndarray | float = 0.0
    origin: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    horizon: float = 3.0

    def __post_init__(self) -> None:
        speed = np.asarray(self.speed, dtype=np.float64)
        if not np.all(np.isfinite(speed)) or np.any(speed < 0):
            raise ValueError(f"ConstantVelocityPlan.speed: expected finite m/s >= 0, got {speed}")
        t_start, origin, horizon = _check_plan_common(self.t_start, self.origin, self.horizon,
                                                      "ConstantVelocityPlan")
        for name, value in (("speed", speed), ("t_start", t_start), ("origin", origin),
                            ("horizon", horizon)):
            object.__setattr__(self, name, value)

    def kinematics(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Analytic kinematics at t (broadcast with ``speed``), seconds."""
        speed, t = np.broadcast_arrays(self.speed, np.asarray(t, dtype=np.float64))
        zeros = np.zeros_like(speed)
        return (np.stack([speed * t, zeros], -1), np.stack([speed, zeros], -1),
                np.stack([zeros, zeros], -1))


def plan_reference(
    plan: Plan, current_pose: np.ndarray, t_now: np.ndarray | float, preview: float = 0.0
) -> ctl.Reference:
    """The reference point :func:`track_plan` tracks, in the current ego frame (for display and
    logging): the plan queried at ``query_time(t_now - plan.t_start, plan.horizon, preview)``.

    Args:
      plan: any :class:`Plan` (batch shape B).
      current_pose: (*B, 3) odometry pose of the car now.
      t_now: seconds, on the clock of ``plan.t_start``.
      preview: seconds (the tracker's ``ControllerConfig.preview``).
    """
    t_since = np.asarray(t_now, dtype=np.float64) - np.asarray(plan.t_start, dtype=np.float64)
    pos, vel, acc = plan.kinematics(query_time(t_since, plan.horizon, preview))
    return ctl.reference_from_kinematics(
        *ctl.to_current_frame(pos, vel, acc, plan.origin, current_pose))


def track_plan(
    plan: Plan,
    current_pose: np.ndarray,
    v: np.ndarray,
    t_now: np.ndarray | float,
    config: ctl.ControllerConfig = ctl.ControllerConfig(),
    age_on_arrival: np.ndarray | None = None,
) -> tuple[Control, np.ndarray]:
    """Queries ``plan`` at ``query_time(t_now - plan.t_start, plan.horizon, config.preview)``
    and tracks it.

    Args:
      plan: any :class:`Plan` (batch shape B).
      current_pose: (*B, 3) odometry pose of the car now.
      v: (*B,) m/s.
      t_now: seconds, on the clock of ``plan.t_start``.
    Returns:
      As :func:`track`.
    """
    t_since = np.asarray(t_now, dtype=np.float64) - np.asarray(plan.t_start, dtype=np.float64)
    pos, vel, acc = plan.kinematics(query_time(t_since, plan.horizon, config.preview))
    return track(pos, vel, acc, plan.origin, current_pose, v, t_since, plan.horizon, config,
                 age_on_arrival=age_on_arrival)


# --------------------------------------------------------------------------------------------
# The synchronous baseline
# --------------------------------------------------------------------------------------------


def lookahead_point(plan: Plan, lookahead_time: float) -> tuple[np.ndarray, np.ndarray]:
    """The point the synchronous baseline tracks: the plan at ``lookahead_time`` seconds.

    Returns:
      (position (*B, 2) m in the plan's frame, speed |velocity| (*B,) m/s there).
    """
    if not 0 <= lookahead_time <= plan.horizon:
        raise ValueError(
            f"lookahead_time: expected seconds in [0, horizon = {plan.horizon}], got "
            f"{lookahead_time}"
        )
    batch_t = np.broadcast_to(lookahead_time, np.shape(plan.t_start))
    pos, vel, _ = plan.kinematics(batch_t)
    return pos, np.hypot(vel[..., 0], vel[..., 1])


def point_tracking_control(
    point: np.ndarray,
    target_speed: np.ndarray,
    v: np.ndarray,
    config: ctl.ControllerConfig = ctl.ControllerConfig(),
) -> Control:
    """Pure pursuit of one point by the rear axle, with the P speed law.

    The rear axle reaches ``point`` = (x, y) on the circle through both that is tangent to the
    car's heading: curvature k = 2 y / (x^2 + y^2), delta = atan(k L) (clipped). Speed:
    accel = k_v (target_speed - v), clipped; a car slower than ``stop_speed`` with a target
    slower than ``stop_speed`` is held (accel = -stop_decel, steer 0). A non-finite point or
    speed stops the car the same way.

    Args:
      point: (*B, 2) metres in the frame the car is taken to be at the origin of (the
        synchronous baseline passes the plan's own frame: it does not compensate the motion
        during planning, which is what makes it suffer from latency).
      target_speed: (*B,) m/s.
      v: (*B,) or scalar, the car's speed, m/s.
    Returns:
      ``Control(steer (*B,) rad, accel (*B,) m/s^2)``.
    """
    point = np.asarray(point, dtype=np.float64)
    if point.ndim < 1 or point.shape[-1] != 2:
        raise ValueError(f"point: expected shape (..., 2) metres, got {point.shape}")
    batch = point.shape[:-1]
    target_speed = np.broadcast_to(np.asarray(target_speed, dtype=np.float64), batch)
    v = np.broadcast_to(np.asarray(v, dtype=np.float64), batch)
    finite = np.all(np.isfinite(point), axis=-1) & np.isfinite(target_speed) & np.isfinite(v)
    x = np.where(finite, point[..., 0], 0.0)
    y = np.where(finite, point[..., 1], 0.0)
    dist_sq = x**2 + y**2
    curvature = np.where(dist_sq > 1e-9, 2 * y / np.maximum(dist_sq, 1e-9), 0.0)
    steer = np.clip(np.arctan(curvature * config.wheelbase), -config.max_steer, config.max_steer)
    accel = np.clip(config.k_v * (np.where(finite, target_speed, 0.0) - np.where(finite, v, 0.0)),
                    -config.max_brake, config.max_accel)
    hold = ~finite | ((target_speed < config.stop_speed) & (v < config.stop_speed))
    return Control(steer=np.where(hold, 0.0, steer),
                   accel=np.where(hold, -config.stop_decel, accel))
