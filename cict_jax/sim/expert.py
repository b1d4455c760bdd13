"""The expert driver: the "human" whose driving the datasets record.

It follows the planned route along the lane centre (feed-forward path curvature plus a
rear-axle feedback on lateral and heading error, with a rate-limited steering wheel), keeps
to the speed limit (30 km/h, the paper's data) and to a curvature speed limit (lateral
acceleration <= ``DriverParams.lateral_accel``), follows leaders and stops for queued cars,
crossing pedestrians, junctions it has no right of way at, and the route end (IDM), with
bounded jerk. Every drive draws its own :class:`DriverParams` (desired speed, headway,
reaction delay, comfort limits, slight lateral wander), so the data is not one deterministic
policy.

Comfort bounds that the recorded data respects (checked by the tests):
``SPEED_LIMIT``, ``MAX_ACCEL``, ``MAX_DECEL``, ``MAX_LATERAL_ACCEL``, ``MAX_JERK``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cict_jax.control.controller import Control  # noqa: F401  (the world's control type)
from cict_jax.sim import traffic as traffic_lib
from cict_jax.sim import vehicle as vehicle_lib

SPEED_LIMIT = 30.0 / 3.6  # m/s
MAX_ACCEL = 2.0  # m/s^2
MAX_DECEL = 3.5  # m/s^2 (comfortable braking; emergencies are counted, see ExpertMemory)
MAX_LATERAL_ACCEL = 2.4  # m/s^2, including tracking corrections and wander
MAX_JERK = 3.0  # m/s^3, longitudinal
EMERGENCY_DECEL = 7.0


@dataclasses.dataclass(frozen=True)
class DriverParams:
    """One driver's style (drawn per drive by :func:`sample_driver`).

    Attributes:
      desired_speed: m/s on a free straight road.
      headway: IDM time headway, s.
      min_gap: IDM standstill gap, m.
      accel: IDM maximum acceleration, m/s^2.
      brake: IDM comfortable deceleration, m/s^2.
      jerk: longitudinal jerk limit, m/s^3.
      lateral_accel: curvature speed limit, m/s^2.
      reaction_steps: perception delay in control steps.
      wander_sigma: standard deviation of the slow lateral offset from the lane centre, m.
      wander_tau: its correlation time, s.
      preview: steering preview time, s.
    """

    desired_speed: float = 0.9 * SPEED_LIMIT
    headway: float = 1.6
    min_gap: float = 3.5
    accel: float = 1.4
    brake: float = 2.0
    jerk: float = 2.0
    lateral_accel: float = 1.8
    reaction_steps: int = 3
    wander_sigma: float = 0.12
    wander_tau: float = 5.0
    preview: float = 0.25


def sample_driver(rng: np.random.Generator, dt: float = 0.1) -> DriverParams:
    """A random human-like driver."""
    return DriverParams(
        desired_speed=float(rng.uniform(0.8, 1.0) * SPEED_LIMIT),
        headway=float(rng.uniform(1.4, 2.2)),
        min_gap=float(rng.uniform(3.0, 4.5)),
        accel=float(rng.uniform(1.0, 1.7)),
        brake=float(rng.uniform(1.5, 2.3)),
        jerk=float(rng.uniform(1.5, 2.4)),
        lateral_accel=float(rng.uniform(1.4, 1.8)),
        reaction_steps=int(round(rng.uniform(0.2, 0.6) / dt)),
        wander_sigma=float(rng.uniform(0.04, 0.2)),
        wander_tau=float(rng.uniform(3.0, 8.0)),
        preview=float(rng.uniform(0.15, 0.35)),
    )


@dataclasses.dataclass(frozen=True)
class ExpertMemory:
    """What the driver carries between steps.

    Attributes:
      perceived: (reaction_steps + 1, 3) past perceptions (leader gap m, leader speed m/s,
        stop gap m), oldest first; the driver acts on the oldest.
      accel: last commanded acceleration, m/s^2.
      steer: last steering angle, rad.
      wander: current lateral offset target, m.
      emergencies: number of steps that needed braking beyond the comfort limits.
    """

    perceived: np.ndarray
    accel: float
    steer: float
    wander: float
    emergencies: int


def _clip_scalar(x: float, lo: float, hi: float) -> float:
    """``float(np.clip(x, lo, hi))`` for one number (NaN stays NaN), without numpy's overhead
    per call (the driver clips a handful of scalars every step)."""
    return float(min(max(x, lo), hi))


def _idm_scalar(
    v: float, v0: float, gap: float, v_lead: float, a_max: float, b: float, headway: float,
    s0: float,
) -> float:
    """``traffic.idm_accel`` of one vehicle on Python floats, the same number bit for bit:
    NumPy's scalar power is libm's ``pow``, as Python's is; the other operations are IEEE
    arithmetic and square roots (NaN stays NaN through the max as through np.maximum)."""
    v0 = max(v0, 0.1)
    s_star = s0 + max(v * headway + v * (v - v_lead) / (2 * math.sqrt(a_max * b)), 0.0)
    interaction = (s_star / max(gap, 0.1)) ** 2 if math.isfinite(gap) else 0.0
    return a_max * (1.0 - (v / v0) ** 4 - interaction)


def initial_memory(driver: DriverParams) -> ExpertMemory:
    perceived = np.tile(np.array([np.inf, 0.0, np.inf]), (driver.reaction_steps + 1, 1))
    return ExpertMemory(perceived=perceived, accel=0.0, steer=0.0, wander=0.0, emergencies=0)


def longitudinal_accel(
    driver: DriverParams,
    v: float,
    last_accel: float,
    desired_speed: float,
    gap: float,
    v_lead: float,
    stop: float,
    leader_gap: float,
    leader_v: float,
    stop_gap: float,
    dt: float,
) -> tuple[float, bool]:
    """The driver's acceleration command (m/s^2) and whether it is an emergency stop.

    IDM towards ``desired_speed`` behind the perceived leader (``gap`` m, ``v_lead`` m/s) and
    before the perceived stop point (``stop`` m, inf if none), released towards standstill so
    the car stops without a jerk, within the comfort limits and the driver's jerk limit from
    ``last_accel``; the emergency brake (``EMERGENCY_DECEL``) when the true gaps
    (``leader_gap``, ``leader_v``, ``stop_gap``) need more than ``MAX_DECEL`` to stop 0.5 m
    short, or are below 0.5 m.
    """
    a_des = _idm_scalar(v, desired_speed, gap, v_lead, driver.accel, driver.brake,
                        driver.headway, driver.min_gap)
    if math.isfinite(stop):
        a_des = min(a_des, _idm_scalar(v, desired_speed, stop, 0.0, driver.accel, driver.brake,
                                       1.2, 1.5))
    # Release the brake towards standstill so the car stops without a jerk.
    a_des = max(a_des, -math.sqrt(2.0 * driver.jerk * max(v, 0.0)) - 0.05)
    a_des = _clip_scalar(a_des, -MAX_DECEL, MAX_ACCEL)
    emergency = False
    real_gap = min(leader_gap, stop_gap)
    if math.isfinite(real_gap):
        closing = v - (leader_v if leader_gap <= stop_gap else 0.0)
        needed = closing**2 / (2 * max(real_gap - 0.5, 0.05)) if closing > 0 else 0.0
        emergency = needed > MAX_DECEL or real_gap < 0.5
    if emergency:
        return (-EMERGENCY_DECEL if v > 0 else 0.0), True
    step = driver.jerk * dt
    accel = last_accel + _clip_scalar(a_des - last_accel, -step, step)
    # Same standstill release after the jerk limit: braking that follows
    # a = -sqrt(2 j v) reaches a = 0 exactly when v reaches 0, at jerk j.
    accel = max(accel, -float(math.sqrt(2.0 * driver.jerk * max(v + accel * dt, 0.0))))
    return accel, False


def act(
    driver: DriverParams,
    memory: ExpertMemory,
    ego: vehicle_lib.VehicleState,
    params: vehicle_lib.VehicleParams,
    route_s: float,
    lateral: float,
    heading_error: float,
    route_curvature_at,
    ahead_curvature: np.ndarray,
    ahead_d: np.ndarray,
    leader_gap: float,
    leader_v: float,
    stop_gap: float,
    dt: float,
    rng: np.random.Generator,
) -> tuple[Control, ExpertMemory]:
    """One decision of the driver.

    Args:
      ego: current state; params: its geometry and limits.
      route_s, lateral, heading_error: projection of the rear axle on the route (m, m left of
        the route, rad = yaw - route heading).
      route_curvature_at: function s -> route curvature (1/m).
      ahead_curvature, ahead_d: (D,) route curvature at distances ``ahead_d`` ahead (m).
      leader_gap, leader_v: bumper gap (m, inf if none) and speed of the nearest agent ahead.
      stop_gap: gap from the front bumper to where the car must stop (stop line without right
        of way, route end), inf if none.
    Returns:
      (control, new memory).
    """
    v = float(ego.v)
    perceived = np.concatenate([memory.perceived[1:], [[leader_gap, leader_v, stop_gap]]])
    gap_d, v_lead_d, stop_d = perceived[0].tolist()
    # Perception delay, except that a driver never misses an obstacle that got closer.
    gap = min(gap_d, leader_gap + 1.0) if math.isfinite(leader_gap) else gap_d
    v_lead = v_lead_d if math.isfinite(gap_d) else leader_v
    stop = stop_gap if stop_gap < stop_d else stop_d

    v0 = min(
        driver.desired_speed,
        float(
            traffic_lib.curvature_speed(
                ahead_curvature[None],
                ahead_d,
                lateral_accel=driver.lateral_accel,
                brake=driver.brake * 0.7,
            )[0]
        ),
    )
    accel, emergency = longitudinal_accel(driver, v, memory.accel, v0, gap, v_lead, stop,
                                          leader_gap, leader_v, stop_gap, dt)
    # Lateral: slow wander around the lane centre, feed-forward curvature plus feedback.
    alpha = dt / driver.wander_tau
    wander = memory.wander * (1 - alpha) + driver.wander_sigma * math.sqrt(2 * alpha) * rng.normal()
    wander = _clip_scalar(wander, -2 * driver.wander_sigma, 2 * driver.wander_sigma)
    k_ref = float(route_curvature_at(route_s + v * driver.preview))
    k1, k2 = 0.04, 0.36
    kappa = k_ref - k1 * (lateral - wander) - k2 * np.sin(heading_error)
    target = float(np.arctan(kappa * params.wheelbase))  # vehicle.steer_for_curvature
    rate = 0.8 * dt
    steer = memory.steer + _clip_scalar(target - memory.steer, -rate, rate)
    steer = _clip_scalar(steer, -params.max_steer, params.max_steer)
    new_memory = ExpertMemory(
        perceived=perceived,
        accel=accel,
        steer=steer,
        wander=wander,
        emergencies=memory.emergencies + int(emergency),
    )
    return Control(steer=steer, accel=accel), new_memory


def stopping_profile(
    driver: DriverParams,
    v0: float,
    a0: float,
    gap: float,
    horizon: float,
    dt: float = 0.05,
    params: vehicle_lib.VehicleParams = vehicle_lib.VehicleParams(),
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """How the driver brakes for a car standing ``gap`` metres ahead of its front bumper:
    :func:`longitudinal_accel` against a stopped leader, seen without delay, driving the
    vehicle straight ahead (``vehicle.step_one``).

    Args:
      v0: speed now, m/s (>= 0); a0: acceleration now, m/s^2 (the jerk limit starts there).
      gap: metres from the front bumper to the standing car's rear (> 0).
      horizon: seconds; dt: the integration step (the world's, 0.05 s).
      params: the vehicle (its acceleration limits).
    Returns:
      (times, s, v, a), each (N,) with times = 0, dt, ..., >= horizon: distance travelled (m),
      speed (m/s) and the commanded acceleration (m/s^2; 0 once the car stands).
    """
    if not (v0 >= 0 and math.isfinite(v0)):
        raise ValueError(f"stopping_profile: v0 must be a finite speed >= 0 m/s, got {v0!r}")
    if not (gap > 0 and math.isfinite(gap)):
        raise ValueError(f"stopping_profile: gap must be a finite distance > 0 m, got {gap!r}")
    if not (horizon > 0 and dt > 0):
        raise ValueError(f"stopping_profile: horizon and dt must be > 0 s, got {horizon}, {dt}")
    steps = int(math.ceil(horizon / dt - 1e-9))
    times = np.arange(steps + 1) * dt
    s = np.zeros(steps + 1)
    v = np.zeros(steps + 1)
    a = np.zeros(steps + 1)
    car = vehicle_lib.VehicleState(x=0.0, y=0.0, yaw=0.0, v=float(v0))
    accel = float(a0)
    for k in range(steps + 1):
        s[k], v[k] = car.x, car.v
        remaining = max(gap - car.x, 0.0)
        accel, _ = longitudinal_accel(driver, car.v, accel, driver.desired_speed, remaining,
                                      0.0, math.inf, remaining, 0.0, math.inf, dt)
        a[k] = accel if car.v > 0 or accel > 0 else 0.0
        if k < steps:
            car = vehicle_lib.step_one(car, 0.0, accel, dt, params)
    return times, s, v, a
