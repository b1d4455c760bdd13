"""Kinematic baselines: the trajectory a car would drive if it kept its state at t0.

    kin = constant_velocity(v0, t)                  # straight ahead at v0
    kin = constant_acceleration(v0, a0, t)          # straight ahead, v0 + a0 t, never reversing
    kin = constant_turn_rate(v0, yaw_rate, t)       # CTRV: an arc of radius v0 / yaw_rate
    kin = constant_turn_rate_acceleration(v0, a0, yaw_rate, t)  # CTRA: CTRV with v0 + a0 t
    rows = kinematic_metrics(host_batch)            # per-sample metrics of all four

Every function is pure NumPy (they need no parameters and no device), works on a batch
(``v0`` (B,), ``t`` (B, N)) and returns :class:`cict_jax.datatypes.Kinematics` in the ego frame
of t0 (x forward, y left, heading 0 at t0) with analytic derivatives, so the smoothness S of a
baseline is its exact jerk, as for the continuous model.

The state at t0 comes from the trajectory labels' first time (t = 0): the speed ``v0``, the
tangential acceleration ``a0 = a_x(0)`` and the yaw rate ``a_y(0) / v0`` (the ego frame's x
axis is the direction of travel at t0, so the acceleration's y component is the centripetal
part v0 * yaw_rate). This is the state an IMU and wheel odometry measure at t0; where a
dataset's labels are derivatives of a smoothed fit, it carries the little future information
of that fit's window, so these baselines are if anything optimistic. The learned models see
``v0``, and with ``anchor="origin_acceleration"`` also the acceleration at t0 (both of its
components: what CTRA reads).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import numpy as np

from cict_jax import metrics as metrics_lib
from cict_jax.datatypes import Kinematics, TrajectoryLabels

# Below this speed (m/s) the yaw rate a_y / v is noise: the car is treated as not turning.
MIN_TURNING_SPEED = 0.5


def _column(x: np.ndarray | float, t: np.ndarray) -> np.ndarray:
    return np.broadcast_to(np.asarray(x, np.float64)[..., None], t.shape)


def _straight(distance: np.ndarray, speed: np.ndarray, accel: np.ndarray) -> Kinematics:
    zeros = np.zeros_like(distance)
    pair = lambda x: np.stack([x, zeros], -1).astype(np.float32)
    return Kinematics(pair(distance), pair(speed), pair(accel), pair(zeros))


def constant_velocity(v0: np.ndarray, t: np.ndarray) -> Kinematics:
    """Straight ahead at ``v0`` (B,) m/s, at times ``t`` (B, N) s."""
    t = np.asarray(t, np.float64)
    speed = _column(v0, t)
    return _straight(speed * t, speed, np.zeros_like(t))


def constant_acceleration(v0: np.ndarray, a0: np.ndarray, t: np.ndarray) -> Kinematics:
    """Straight ahead with speed ``v0 + a0 t``; a braking car stops at ``t = -v0 / a0`` and
    stands (it does not drive backwards). ``v0``, ``a0`` (B,), ``t`` (B, N)."""
    t = np.asarray(t, np.float64)
    v0 = _column(v0, t)
    a0 = _column(a0, t)
    with np.errstate(divide="ignore", invalid="ignore"):
        stop = np.where(a0 < 0, -v0 / a0, np.inf)
    moving = t < stop
    tau = np.minimum(t, stop)
    distance = v0 * tau + 0.5 * a0 * tau**2
    return _straight(distance, np.where(moving, v0 + a0 * t, 0.0), np.where(moving, a0, 0.0))


def constant_turn_rate(v0: np.ndarray, yaw_rate: np.ndarray, t: np.ndarray) -> Kinematics:
    """CTRV: constant speed ``v0`` and yaw rate ``yaw_rate`` (B,) rad/s (positive turns left),
    an arc of radius v0 / yaw_rate through the origin tangent to x; ``t`` (B, N).

    Written without dividing by the yaw rate (:func:`_turn_integrals`), so that a zero yaw
    rate is the straight line exactly."""
    t = np.asarray(t, np.float64)
    v = _column(v0, t)
    w = _column(yaw_rate, t)
    theta = w * t
    cos_int, sin_int, _, _ = _turn_integrals(theta, t)
    x, y = v * cos_int, v * sin_int
    cos, sin = np.cos(theta), np.sin(theta)
    f32 = lambda a, b: np.stack([a, b], -1).astype(np.float32)
    return Kinematics(
        f32(x, y),
        f32(v * cos, v * sin),
        f32(-v * w * sin, v * w * cos),
        f32(-v * w**2 * cos, -v * w**2 * sin),
    )


def _turn_integrals(theta: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, ...]:
    """With theta = w tau: int_0^tau (cos, sin)(w s) ds and int_0^tau s (cos, sin)(w s) ds,
    written without dividing by w so that w -> 0 gives the straight-line limits."""
    sinc = np.sinc(theta / np.pi)  # sin(theta) / theta
    half = np.sinc(theta / (2 * np.pi))  # sin(theta / 2) / (theta / 2)
    cos_int = tau * sinc
    sin_int = tau * np.sin(theta / 2) * half
    s_cos_int = tau**2 * (sinc - 0.5 * half**2)
    # (sin theta - theta cos theta) / theta^2; its series where the difference cancels.
    small = np.abs(theta) < 1e-2
    safe = np.where(small, 1.0, theta)
    ratio = np.where(small, theta / 3 - theta**3 / 30,
                     (np.sin(safe) - safe * np.cos(safe)) / safe**2)
    s_sin_int = tau**2 * ratio
    return cos_int, sin_int, s_cos_int, s_sin_int


def constant_turn_rate_acceleration(
    v0: np.ndarray, a0: np.ndarray, yaw_rate: np.ndarray, t: np.ndarray
) -> Kinematics:
    """CTRA: constant tangential acceleration ``a0`` and yaw rate ``yaw_rate`` (B,) each, from
    speed ``v0`` (B,) m/s, at times ``t`` (B, N) s: speed v0 + a0 t along the heading yaw_rate
    t. As in :func:`constant_acceleration` a braking car stops at ``t = -v0 / a0`` and stands
    (no reversing, no turning on the spot). Zero yaw rate is constant acceleration, zero a0
    is CTRV."""
    t = np.asarray(t, np.float64)
    v0, a, w = _column(v0, t), _column(a0, t), _column(yaw_rate, t)
    with np.errstate(divide="ignore", invalid="ignore"):
        stop = np.where(a < 0, -v0 / a, np.inf)
    moving = t < stop
    tau = np.minimum(t, stop)
    theta = w * tau
    cos_int, sin_int, s_cos_int, s_sin_int = _turn_integrals(theta, tau)
    x = v0 * cos_int + a * s_cos_int
    y = v0 * sin_int + a * s_sin_int
    speed = np.where(moving, v0 + a * t, 0.0)
    a_on = np.where(moving, a, 0.0)
    w_on = np.where(moving, w, 0.0)
    cos, sin = np.cos(theta), np.sin(theta)
    f32 = lambda p, q: np.stack([p, q], -1).astype(np.float32)
    # v = s u(theta); a = s' u + s w n; jerk = 2 s' w n - s w^2 u (n = u rotated by 90 deg).
    return Kinematics(
        f32(x, y),
        f32(speed * cos, speed * sin),
        f32(a_on * cos - speed * w_on * sin, a_on * sin + speed * w_on * cos),
        f32(-2 * a_on * w_on * sin - speed * w_on**2 * cos,
            2 * a_on * w_on * cos - speed * w_on**2 * sin),
    )


def initial_state(host_batch: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(v0, a0, yaw_rate)`` (B,) each, from ``v0`` and the labels' acceleration at t = 0
    (see the module docstring). Raises ValueError unless the labels start at t = 0."""
    times = np.asarray(host_batch["times"])
    if times.ndim != 2 or not np.allclose(times[:, 0], 0.0, atol=1e-6):
        raise ValueError(
            "kinematic baselines: the labels' times must be (B, N) starting at t = 0 s (the "
            f"state at t0 is read there), got shape {times.shape} starting at "
            f"{times[:, 0].min() if times.ndim == 2 else times}"
        )
    v0 = np.asarray(host_batch["v0"], np.float64)
    accel = np.asarray(host_batch["accelerations"], np.float64)[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        yaw_rate = np.where(v0 >= MIN_TURNING_SPEED, accel[:, 1] / v0, 0.0)
    return v0, accel[:, 0], yaw_rate


def _labels(host_batch: dict[str, np.ndarray]) -> TrajectoryLabels:
    return TrajectoryLabels(
        host_batch["times"],
        host_batch["positions"],
        host_batch["velocities"],
        host_batch["accelerations"],
        host_batch["valid"],
    )


BASELINES: dict[str, Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], Kinematics]] = {
    "constant velocity": lambda v0, a0, w, t: constant_velocity(v0, t),
    "constant acceleration": lambda v0, a0, w, t: constant_acceleration(v0, a0, t),
    "CTRV": lambda v0, a0, w, t: constant_turn_rate(v0, w, t),
    "CTRA": constant_turn_rate_acceleration,
}


def kinematic_predictions(host_batch: dict[str, np.ndarray]) -> dict[str, Kinematics]:
    """Each baseline's kinematics at the labels' times, by row name (:data:`BASELINES`)."""
    v0, a0, yaw_rate = initial_state(host_batch)
    t = host_batch["times"]
    return {name: fn(v0, a0, yaw_rate, t) for name, fn in BASELINES.items()}


def kinematic_metrics(host_batch: dict[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
    """Per-sample metrics (ADE, FDE, E_x, E_y, E_v, S exact jerk, ``valid``) of each baseline
    against the batch's labels, by row name."""
    labels = _labels(host_batch)
    return {
        name: jax.tree.map(np.asarray, metrics_lib.trajectory_metrics(kin, labels))
        for name, kin in kinematic_predictions(host_batch).items()
    }
