"""Kinematic bicycle model of the ego vehicle (wheelbase 2.405 m: docs/conventions.md,
"Controller").

The ego origin is the rear axle centre on the ground. With steering angle delta the rear axle
moves on a circle of curvature ``tan(delta) / L``; under constant steering and acceleration
over a step the path geometry depends only on the distance travelled, so :func:`step`
integrates it exactly (a circular arc, or a straight line when delta = 0). Speed never goes
negative: braking to a stop within a step stops there.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cict_jax.control.controller import WHEELBASE


@dataclasses.dataclass(frozen=True)
class VehicleParams:
    """Geometry and limits of the ego car.

    Attributes:
      wheelbase: L, metres.
      max_steer: |delta| limit, radians.
      max_accel: throttle limit, m/s^2.
      max_brake: braking limit (positive), m/s^2.
      length, width, height: body box, metres.
      rear_overhang: body behind the rear axle, metres.
    """

    wheelbase: float = WHEELBASE
    max_steer: float = 0.7
    max_accel: float = 3.0
    max_brake: float = 8.0
    length: float = 4.6
    width: float = 1.9
    height: float = 1.5
    rear_overhang: float = 1.0

    @property
    def centre_offset(self) -> float:
        """Distance from the rear axle forward to the body centre, metres."""
        return self.length / 2 - self.rear_overhang


@dataclasses.dataclass(frozen=True)
class VehicleState:
    """Ego pose and speed (any matching shapes; scalars for one vehicle).

    Attributes:
      x, y: rear axle position, world metres.
      yaw: heading, radians, counter-clockwise from +x.
      v: speed along the heading, m/s (>= 0).
    """

    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    v: np.ndarray


def step(
    state: VehicleState,
    steer: np.ndarray,
    accel: np.ndarray,
    dt: float,
    params: VehicleParams = VehicleParams(),
) -> VehicleState:
    """Advances the kinematic bicycle by ``dt`` seconds (exact for constant inputs).

    Args:
      state: current state.
      steer: front wheel angle delta, radians (clipped to ``params.max_steer``).
      accel: longitudinal acceleration, m/s^2 (clipped to [-max_brake, max_accel]).
      dt: seconds, > 0.
    Returns:
      The state after ``dt``.
    """
    if dt <= 0:
        raise ValueError(f"vehicle.step: dt must be > 0 seconds, got {dt}")
    steer = np.clip(steer, -params.max_steer, params.max_steer)
    accel = np.clip(accel, -params.max_brake, params.max_accel)
    v = np.asarray(state.v, np.float64)
    v_new = v + accel * dt
    stops = v_new < 0
    # Distance travelled this step; a vehicle that brakes to a stop covers v^2 / (2 |a|).
    dist = np.where(stops, v**2 / np.maximum(-2.0 * accel, 1e-12), v * dt + 0.5 * accel * dt**2)
    dist = np.maximum(dist, 0.0)
    v_new = np.maximum(v_new, 0.0)
    kappa = np.tan(steer) / params.wheelbase
    dyaw = kappa * dist
    # Chord of the arc: length dist * sinc(dyaw / 2), direction yaw + dyaw / 2.
    chord = dist * np.sinc(dyaw / (2 * np.pi))
    mid = state.yaw + dyaw / 2
    return VehicleState(
        x=state.x + chord * np.cos(mid),
        y=state.y + chord * np.sin(mid),
        yaw=_wrap(state.yaw + dyaw),
        v=v_new,
    )


def step_one(
    state: VehicleState,
    steer: float,
    accel: float,
    dt: float,
    params: VehicleParams = VehicleParams(),
) -> VehicleState:
    """:func:`step` for one vehicle (scalar state and inputs), the same numbers bit for bit at
    a fraction of the cost (the world steps its ego this way every step).

    The arithmetic runs on Python floats (IEEE double, as NumPy's); the transcendental
    functions stay NumPy's ufuncs, whose vectorised implementations can differ from libm's in
    the last bit.
    """
    if dt <= 0:
        raise ValueError(f"vehicle.step_one: dt must be > 0 seconds, got {dt}")
    steer = min(max(float(steer), -params.max_steer), params.max_steer)
    accel = min(max(float(accel), -params.max_brake), params.max_accel)
    v = float(state.v)
    v_new = v + accel * dt
    if v_new < 0:
        dist = v * v / max(-2.0 * accel, 1e-12)
    else:
        dist = v * dt + 0.5 * accel * dt**2
    dist = max(dist, 0.0)
    v_new = max(v_new, 0.0)
    kappa = float(np.tan(steer)) / params.wheelbase
    dyaw = kappa * dist
    # np.sinc(dyaw / (2 pi)) as NumPy computes it: sin(pi x) / (pi x), eps at x = 0.
    sinc_arg = math.pi * (dyaw / (2 * math.pi))
    if not sinc_arg:
        sinc_arg = _EPS
    chord = dist * (float(np.sin(sinc_arg)) / sinc_arg)
    yaw = float(state.yaw)
    mid = yaw + dyaw / 2
    return VehicleState(
        x=float(state.x) + chord * float(np.cos(mid)),
        y=float(state.y) + chord * float(np.sin(mid)),
        yaw=(yaw + dyaw + math.pi) % (2 * math.pi) - math.pi,
        v=v_new,
    )


_EPS = float(np.finfo(np.float64).eps)


def steer_for_curvature(kappa: np.ndarray, params: VehicleParams = VehicleParams()) -> np.ndarray:
    """Steering angle that puts the rear axle on a path of curvature ``kappa`` (1/m)."""
    return np.arctan(np.asarray(kappa) * params.wheelbase)


def body_box(state: VehicleState, params: VehicleParams = VehicleParams()) -> np.ndarray:
    """(7,) world box of the body (x, y, z_bottom, yaw, length, width, height), Scene form."""
    c = params.centre_offset
    return np.array(
        [
            float(state.x + c * np.cos(state.yaw)),
            float(state.y + c * np.sin(state.yaw)),
            0.0,
            float(state.yaw),
            params.length,
            params.width,
            params.height,
        ]
    )


def _wrap(angle):
    return (angle + np.pi) % (2 * np.pi) - np.pi
