"""The paper's trajectory-tracking controller: rear-wheel feedback steering and a P speed law.

Everything is NumPy and vectorised over any leading batch shape ``B`` (N cars at once).
Frames: the *current ego frame* has x forward, y left, origin at the rear axle of the car now,
yaw counter-clockwise; the car itself is at the origin with heading 0. SI units throughout
(metres, seconds, m/s, m/s^2, radians, 1/m).

The reference point at time t_now is read from a plan made at t_start by querying the plan at
``t = t_now - t_start`` (see :mod:`cict_jax.control.tracking`). From the reference position
``p_r``, heading ``theta_r``, speed ``v_r``, curvature ``k_r`` and tangential acceleration
``a_r`` the errors of the car are

    e       =  p_r,x sin(theta_r) - p_r,y cos(theta_r)   lateral: car left of the reference > 0
    theta_e =  wrap(0 - theta_r)                         heading: car yaw minus reference yaw
    e_d     =  p_r,x cos(theta_r) + p_r,y sin(theta_r)   longitudinal: reference ahead > 0

and the commands are (rear-wheel position feedback, Paden et al. 2016, as in the paper)

    omega = g * ( k_k v_r k_r cos(theta_e) / (1 - k_r e)
                  - k_theta |v_r| theta_e
                  - k_e v_r sin(theta_e) / theta_e * e )
    delta = atan(omega L / max(v, v_min))                  clipped to [-max_steer, max_steer]
    p_c   = k_d e_d + k_v (v_r - v) + a_r                  clipped to [-max_brake, max_accel]

With ``g = k_k = 1`` the steering law is exactly the paper's. The original release scales the
curvature feed-forward by ``k_k = 1.235`` and the whole yaw rate by ``g = 0.8`` (net
feed-forward 0.988); those are the defaults here.
"""

from __future__ import annotations

import dataclasses
import math
import numbers

import numpy as np

WHEELBASE = 2.405  # metres: the original release's vehicle, and the built-in world's


@dataclasses.dataclass(frozen=True)
class Control:
    """A vehicle command: front wheel angle ``steer`` (rad) and longitudinal acceleration
    ``accel`` (m/s^2, < 0 brakes); scalars for one car, arrays of the batch shape for several.
    The built-in world's ``step`` takes it as it is."""

    steer: float
    accel: float

# Below this speed (m/s) a reference velocity has no usable direction: the heading is taken
# from the acceleration instead and the curvature is 0.
REFERENCE_SPEED_EPS = 1e-3

# Lower bound of the feed-forward denominator 1 - k_r e. It reaches 0 when the car sits on the
# reference's centre of curvature, where the projection onto the path is undefined.
MIN_CURVATURE_DENOMINATOR = 0.1


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Gains and limits of the tracking controller (defaults: the original release).

    Attributes:
      wheelbase: L, metres (the original's 2.405 m, the world's vehicle).
      k_k: gain of the curvature feed-forward term v_r k_r cos(theta_e) / (1 - k_r e).
      k_theta: heading error gain, 1/m (omega = k_theta |v_r| theta_e).
      k_e: lateral error gain, 1/m^2 (omega = k_e v_r e).
      yaw_rate_gain: g, overall factor on omega (the original release multiplies by 0.8).
      k_v: speed error gain, 1/s (the original's speed P gain 1.0).
      k_d: longitudinal (along-track) distance gain, 1/s^2: the paper's k_d e_d. The original
        release has no such term, hence 0.
      max_steer: |delta| limit, radians. The original's "max steer 1" is CARLA's normalised
        full-lock command, so it maps to the full lock of this world's vehicle,
        ``VehicleParams.max_steer`` = 0.7 rad.
      min_speed: v_min, m/s, the speed below which delta = atan(omega L / v) uses v_min instead
        of v, so a standing car gets a bounded steering angle.
      max_accel: throttle limit, m/s^2 (the world's vehicle: 3.0).
      max_brake: braking limit (positive), m/s^2 (the world's vehicle: 8.0).
      stop_speed: m/s. A reference slower than this that is not accelerating (a_r below
        ``start_accel``) "stands": a car slower than this is then held (straight wheels, and
        braked to rest as ``stop_time`` says; the original: 0.3 m/s).
      start_accel: m/s^2, the reference acceleration above which a standing reference counts
        as starting (the car then gets throttle).
      stop_decel: deceleration (positive, m/s^2) used to hold a standing car and to stop on a
        stale or broken (non-finite) plan.
      stop_time: seconds. A held car still rolling is braked with v / stop_time (at most
        ``stop_decel``), so that its speed decays to rest in about this time from the law's own
        braking (a car at 0.3 m/s stopping at 0.6 m/s^2 enters the hold without a jolt), and
        with ``stop_decel`` once slower than ``HOLD_SPEED``. 0 brakes with ``stop_decel`` at
        once, as the original release does: a step of about 3.4 m/s^2 in one control tick
        (68 m/s^3 at 20 Hz), the largest jerk of every episode that stops.
      comfort_decel: deceleration (positive, m/s^2) of the smooth stop once a plan has run past
        its horizon.
      preview: seconds (>= 0, below 1 s) by which the tracker reads the plan ahead of the present:
        the reference at t_now is the plan at t_now - t_start + preview. 0 (the default) reads
        the present, as the paper's law does. A trajectory model cannot see the car's current
        steering angle, so the curvature of its first tenths of a second lags the turn it
        draws; tracking slightly ahead follows the turn itself (as a human driver's steering
        preview does). ``cict drive`` uses ``closed_loop.episodes.DRIVE_PREVIEW_S``.
      rest_speed: m/s. A plan made while the car was slower than this (standing) is read from
        the instant the car set off after it (:func:`cict_jax.control.tracking.plan_time_origin`)
        instead of from the instant it was made: a standing car cannot follow the first L
        seconds of a plan that reaches it L seconds late, and read at t_now - t_start such a
        plan asks at once for the speed it should have gained meanwhile (a step in
        acceleration). 0 turns this off: the paper's law exactly.
    """

    wheelbase: float = WHEELBASE
    k_k: float = 1.235
    k_theta: float = 0.456
    k_e: float = 0.11
    yaw_rate_gain: float = 0.8
    k_v: float = 1.0
    k_d: float = 0.0
    max_steer: float = 0.7
    min_speed: float = 0.5
    max_accel: float = 3.0
    max_brake: float = 8.0
    stop_speed: float = 0.3
    start_accel: float = 0.2
    stop_decel: float = 4.0
    stop_time: float = 0.5
    comfort_decel: float = 2.0
    preview: float = 0.0
    rest_speed: float = 0.05

    def __post_init__(self) -> None:
        positive = ("wheelbase", "min_speed", "max_accel", "max_brake", "stop_decel",
                    "comfort_decel")
        non_negative = ("k_k", "k_theta", "k_e", "yaw_rate_gain", "k_v", "k_d", "stop_speed",
                        "start_accel", "preview", "rest_speed", "stop_time")
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise TypeError(
                    f"ControllerConfig.{field.name}: expected a real number, got {value!r}"
                )
            if not math.isfinite(value):
                raise ValueError(f"ControllerConfig.{field.name}: must be finite, got {value}")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"ControllerConfig.{name}: must be > 0, got {getattr(self, name)}")
        for name in non_negative:
            if getattr(self, name) < 0:
                raise ValueError(
                    f"ControllerConfig.{name}: must be >= 0, got {getattr(self, name)}"
                )
        if self.preview >= 1.0:
            raise ValueError(
                f"ControllerConfig.preview: expected seconds in [0, 1), got {self.preview}"
            )
        if not 0 < self.max_steer < math.pi / 2:
            raise ValueError(
                f"ControllerConfig.max_steer: expected radians in (0, pi/2), got {self.max_steer}"
            )
        for name in ("stop_decel", "comfort_decel"):
            if getattr(self, name) > self.max_brake:
                raise ValueError(
                    f"ControllerConfig.{name}: must be <= max_brake = {self.max_brake} m/s^2, "
                    f"got {getattr(self, name)}"
                )


@dataclasses.dataclass(frozen=True)
class Reference:
    """The reference state of a plan at one instant, in the current ego frame.

    Attributes (batch shape ``B``, any, shared by all fields):
      position: (*B, 2) metres.
      heading: (*B,) radians, counter-clockwise from the current x axis.
      speed: (*B,) v_r, m/s (>= 0).
      curvature: (*B,) k_r, 1/m, > 0 turning left.
      accel: (*B,) a_r, tangential acceleration, m/s^2.
    """

    position: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    curvature: np.ndarray
    accel: np.ndarray

    def __post_init__(self) -> None:
        position = np.asarray(self.position, dtype=np.float64)
        if position.ndim < 1 or position.shape[-1] != 2:
            raise ValueError(
                f"Reference.position: expected shape (..., 2) metres, got {position.shape}"
            )
        object.__setattr__(self, "position", position)
        for name in ("heading", "speed", "curvature", "accel"):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != position.shape[:-1]:
                raise ValueError(
                    f"Reference.{name}: expected shape {position.shape[:-1]} (the batch shape "
                    f"of position {position.shape}), got {value.shape}"
                )
            object.__setattr__(self, name, value)

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """B, the shape of the per-car fields."""
        return self.position.shape[:-1]


def _vectors(value, name: str) -> np.ndarray:
    value = np.asarray(value, dtype=np.float64)
    if value.ndim < 1 or value.shape[-1] != 2:
        raise ValueError(f"{name}: expected shape (..., 2), got {value.shape}")
    return value


def _poses(value, name: str) -> np.ndarray:
    value = np.asarray(value, dtype=np.float64)
    if value.ndim < 1 or value.shape[-1] != 3:
        raise ValueError(f"{name}: expected shape (..., 3) poses (x m, y m, yaw rad), got "
                         f"{value.shape}")
    return value


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Wraps radians to [-pi, pi)."""
    return (np.asarray(angle, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi


def reference_from_kinematics(
    position: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray
) -> Reference:
    """The reference state from a plan's position and its exact time derivatives.

    heading = atan2(v_y, v_x), v_r = |v|, k_r = (v_x a_y - v_y a_x) / |v|^3 (the signed curvature
    of the path, from the derivatives with respect to time), a_r = a . v / |v|.

    Where |v| < ``REFERENCE_SPEED_EPS`` (a standing or just starting plan) the velocity has no
    direction: the heading is then the direction of the acceleration, folded to the half plane
    ahead of the car (the car never reverses, so a backward acceleration of a plan that is
    braking to a stop means the same axis as a forward one), or 0 where the acceleration is 0
    too; k_r = 0 and a_r = a . (cos heading, sin heading) (> 0 for a start, < 0 for a stop).

    Args:
      position, velocity, acceleration: (*B, 2) metres, m/s, m/s^2, all in one frame (give
        them in the current ego frame, see :func:`to_current_frame`).
    Returns:
      :class:`Reference` of batch shape B.
    """
    position = _vectors(position, "position")
    velocity = _vectors(velocity, "velocity")
    acceleration = _vectors(acceleration, "acceleration")
    if not position.shape == velocity.shape == acceleration.shape:
        raise ValueError(
            "position, velocity, acceleration: expected equal shapes (..., 2), got "
            f"{position.shape}, {velocity.shape}, {acceleration.shape}"
        )
    vx, vy = velocity[..., 0], velocity[..., 1]
    ax, ay = acceleration[..., 0], acceleration[..., 1]
    speed = np.hypot(vx, vy)
    moving = speed >= REFERENCE_SPEED_EPS
    safe_speed = np.where(moving, speed, 1.0)
    # The acceleration axis, folded forward (x >= 0 in the frame of the car).
    sign = np.where(ax < 0, -1.0, 1.0)
    standing_heading = np.where(np.hypot(ax, ay) > 0, np.arctan2(sign * ay, sign * ax), 0.0)
    heading = np.where(moving, np.arctan2(vy, vx), standing_heading)
    curvature = np.where(moving, (vx * ay - vy * ax) / safe_speed**3, 0.0)
    accel = np.where(
        moving, (ax * vx + ay * vy) / safe_speed, ax * np.cos(heading) + ay * np.sin(heading)
    )
    return Reference(position=position, heading=heading, speed=speed, curvature=curvature,
                     accel=accel)


def to_current_frame(
    position: np.ndarray,
    velocity: np.ndarray,
    acceleration: np.ndarray,
    plan_origin: np.ndarray,
    current_pose: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Carries a plan's kinematics from its own ego frame into the current ego frame (SE(2)).

    The plan was made in the ego frame of the car at t_start, whose pose in the odometry frame
    is ``plan_origin``; the car is now at ``current_pose`` in the same odometry frame. With
    dyaw = yaw_origin - yaw_now and R(.) the counter-clockwise rotation:

        p_now = R(-yaw_now) (xy_origin - xy_now) + R(dyaw) p_plan
        v_now = R(dyaw) v_plan,    a_now = R(dyaw) a_plan

    Non-finite inputs pass through (they come out non-finite), so the caller can detect them.

    Args:
      position, velocity, acceleration: (*B, 2) in the plan's frame: m, m/s, m/s^2.
      plan_origin: (*P, 3) odometry pose (x m, y m, yaw rad) of the plan's frame.
      current_pose: (*P, 3) odometry pose of the car now. ``P`` broadcasts against ``B`` (for
        samples (N, K, 2) of N cars give poses (N, 1, 3)).
    Returns:
      (position, velocity, acceleration), each (*B, 2) in the current ego frame.
    """
    position = _vectors(position, "position")
    velocity = _vectors(velocity, "velocity")
    acceleration = _vectors(acceleration, "acceleration")
    plan_origin = _poses(plan_origin, "plan_origin")
    current_pose = _poses(current_pose, "current_pose")
    try:
        np.broadcast_shapes(position.shape[:-1], plan_origin.shape[:-1], current_pose.shape[:-1])
    except ValueError as err:
        raise ValueError(
            f"plan_origin {plan_origin.shape}, current_pose {current_pose.shape}: their batch "
            f"shapes must broadcast against the plan's {position.shape[:-1]}"
        ) from err
    d_world = plan_origin[..., :2] - current_pose[..., :2]
    yaw_now = current_pose[..., 2]
    dyaw = plan_origin[..., 2] - yaw_now
    offset = _rotate(d_world, -yaw_now)
    return (
        offset + _rotate(position, dyaw),
        _rotate(velocity, dyaw),
        _rotate(acceleration, dyaw),
    )


def _rotate(vectors: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotates (..., 2) vectors counter-clockwise by ``angle`` (...) radians (broadcasting)."""
    c, s = np.cos(angle), np.sin(angle)
    x, y = vectors[..., 0], vectors[..., 1]
    return np.stack([c * x - s * y, s * x + c * y], axis=-1)


def tracking_errors(ref: Reference) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Errors of the car (origin, heading 0 of the current frame) against the reference.

    Returns:
      (e, theta_e, e_d), each (*B,): lateral error e (m, car left of the reference's tangent
      line > 0), heading error theta_e = wrap(-theta_r) (rad), longitudinal error e_d (m, the
      reference ahead of the car along its tangent > 0).
    """
    px, py = ref.position[..., 0], ref.position[..., 1]
    c, s = np.cos(ref.heading), np.sin(ref.heading)
    lateral = px * s - py * c
    heading_error = wrap_angle(-ref.heading)
    longitudinal = px * c + py * s
    return lateral, heading_error, longitudinal


def yaw_rate_command(ref: Reference, config: ControllerConfig = ControllerConfig()) -> np.ndarray:
    """omega (rad/s, (*B,)) of the rear-wheel feedback law (module docstring)."""
    lateral, heading_error, _ = tracking_errors(ref)
    v_r, k_r = ref.speed, ref.curvature
    denominator = np.maximum(1.0 - k_r * lateral, MIN_CURVATURE_DENOMINATOR)
    sinc = np.sinc(heading_error / np.pi)  # sin(x) / x, 1 at x = 0
    omega = (
        config.k_k * v_r * k_r * np.cos(heading_error) / denominator
        - config.k_theta * np.abs(v_r) * heading_error
        - config.k_e * v_r * sinc * lateral
    )
    return config.yaw_rate_gain * omega


def rear_wheel_feedback_steer(
    ref: Reference, v: np.ndarray, config: ControllerConfig = ControllerConfig()
) -> np.ndarray:
    """Front wheel angle delta = atan(omega L / max(v, v_min)), clipped to +-max_steer.

    Args:
      ref: the reference, batch shape B, current ego frame.
      v: (*B,) or scalar, the car's speed, m/s.
    Returns:
      (*B,) steering angle, radians (> 0 turns left).
    """
    omega = yaw_rate_command(ref, config)
    v_eff = np.maximum(np.asarray(v, dtype=np.float64), config.min_speed)
    steer = np.arctan(omega * config.wheelbase / v_eff)
    return np.clip(steer, -config.max_steer, config.max_steer)


def longitudinal_accel(
    ref: Reference,
    v: np.ndarray,
    config: ControllerConfig = ControllerConfig(),
    distance_error: np.ndarray | None = None,
) -> np.ndarray:
    """p_c = k_d e_d + k_v (v_r - v) + a_r, clipped to [-max_brake, max_accel].

    p_c > 0 is throttle, p_c < 0 brake; in this world both are the commanded longitudinal
    acceleration in m/s^2.

    Args:
      ref: the reference, batch shape B.
      v: (*B,) or scalar, the car's speed, m/s.
      distance_error: (*B,) e_d in metres; default: the along-track offset of the reference
        point from the car (:func:`tracking_errors`).
    Returns:
      (*B,) acceleration command, m/s^2.
    """
    if distance_error is None:
        distance_error = tracking_errors(ref)[2]
    v = np.asarray(v, dtype=np.float64)
    accel = config.k_d * np.asarray(distance_error) + config.k_v * (ref.speed - v) + ref.accel
    return np.clip(accel, -config.max_brake, config.max_accel)


def reference_stands(ref: Reference, config: ControllerConfig = ControllerConfig()) -> np.ndarray:
    """(*B,) bool: the reference is (nearly) at rest and not starting off."""
    return (ref.speed < config.stop_speed) & (ref.accel < config.start_accel)


def control(
    ref: Reference, v: np.ndarray, config: ControllerConfig = ControllerConfig()
) -> Control:
    """The full command for N cars: steering and speed laws, plus the standstill hold.

    Where the reference stands (:func:`reference_stands`) and the car is slower than
    ``stop_speed``, the car is held: straight wheels (a car that stands still cannot drift;
    steering it at rest only wears the tyres) and accel = -min(stop_decel, v / stop_time), or
    -stop_decel below ``HOLD_SPEED`` or with ``stop_time`` 0. Everywhere else the laws of
    :func:`rear_wheel_feedback_steer` and :func:`longitudinal_accel` apply.

    Args:
      ref: batch shape B, current ego frame.
      v: (*B,) or scalar, m/s.
    Returns:
      ``Control(steer (*B,) rad, accel (*B,) m/s^2)``.
    """
    v = np.broadcast_to(np.asarray(v, dtype=np.float64), ref.batch_shape)
    steer = rear_wheel_feedback_steer(ref, v, config)
    accel = longitudinal_accel(ref, v, config)
    hold = reference_stands(ref, config) & (v < config.stop_speed)
    return Control(
        steer=np.where(hold, 0.0, steer),
        accel=np.where(hold, -hold_decel(v, config), accel),
    )


# m/s: below this a held car is braked with ``stop_decel`` (it then stops within one 20 Hz
# step at a deceleration of at most HOLD_SPEED / 0.05 s = 0.2 m/s^2).
HOLD_SPEED = 0.01


def hold_decel(v: np.ndarray, config: ControllerConfig = ControllerConfig()) -> np.ndarray:
    """(*B,) the deceleration (positive, m/s^2) holding a car of speed ``v`` whose reference
    stands: min(stop_decel, v / stop_time), and stop_decel below ``HOLD_SPEED`` or with
    ``stop_time`` 0 (:class:`ControllerConfig`)."""
    v = np.asarray(v, dtype=np.float64)
    if config.stop_time == 0:
        return np.full(v.shape, config.stop_decel)
    rolling = np.minimum(config.stop_decel, np.abs(v) / config.stop_time)
    return np.where(np.abs(v) < HOLD_SPEED, config.stop_decel, rolling)
