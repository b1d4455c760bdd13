"""Per-step traces of closed-loop episodes: how a car leaves its lane, step by step.

A trace row is written at every world step (20 Hz by default), with ground truth the policy
never sees (a diagnostic, not an input):

    t                    simulated seconds since the episode started (before the step)
    lane_offset_m        rear axle's signed offset from the route's lane centre (left +)
    heading_error_deg    ego yaw minus the route's heading there, wrapped to (-180, 180]
    speed                m/s
    steer, accel         the command executed at this step (steer: normalised [-1, 1])
    plan_age_s           seconds since the plan being tracked was requested (None: no plan)
    gnss_error_m         the GPS's correlated position error in the ego frame, (forward, left)
                         metres: how far from the car the route map is cropped
    plan_lane_offset_m   only at the steps where a plan was requested: the lane offsets of that
                         plan's positions at PLAN_OFFSET_TIMES seconds, carried into the world by
                         the true pose (where the plan aims relative to the lane centre)

A car drifting out of its lane with plans that go straight ahead shows a heading error that
stays while ``plan_lane_offset_m`` grows with ``lane_offset_m``; a plan that recovers aims
nearer the centre than the car is.
"""

from __future__ import annotations

import math

import numpy as np

from cict_jax import geometry
from cict_jax.sim import routing
from cict_jax.sim import world as world_lib

PLAN_OFFSET_TIMES = (1.0, 2.0, 3.0)  # seconds into a plan at which its lane offset is traced


def wrap_degrees(angle_rad: float) -> float:
    """``angle_rad`` in degrees, wrapped to (-180, 180]."""
    # geometry.wrap_angle wraps to [-pi, pi); mirrored, the half-open end is at +180.
    return -math.degrees(float(geometry.wrap_angle(-angle_rad)))


def plan_lane_offsets(state: world_lib.WorldState, positions: np.ndarray,
                      draw_times: np.ndarray) -> list[float | None]:
    """Lane offsets (m, left +) of a plan's positions at ``PLAN_OFFSET_TIMES``.

    Args:
      state: the world when the plan's observation was taken (its ego pose is the plan frame).
      positions: (T, 2) plan positions at ``draw_times`` (T,) seconds, in that ego frame.
    Returns:
      one offset per time of ``PLAN_OFFSET_TIMES`` (None where the plan is not finite there or
      the time lies outside ``draw_times``).
    """
    positions = np.asarray(positions, np.float64)
    draw_times = np.asarray(draw_times, np.float64)
    ego = state.ego
    to_world = geometry.rotation_2d(float(ego.yaw))
    route = state.static.route
    out: list[float | None] = []
    for t in PLAN_OFFSET_TIMES:
        if not draw_times[0] <= t <= draw_times[-1]:
            out.append(None)
            continue
        x = float(np.interp(t, draw_times, positions[:, 0]))
        y = float(np.interp(t, draw_times, positions[:, 1]))
        if not (math.isfinite(x) and math.isfinite(y)):
            out.append(None)
            continue
        world_xy = np.array([ego.x, ego.y]) + to_world @ np.array([x, y])
        projected = routing.project(route.points, route.heading, route.s, world_xy,
                                    s_hint=state.route_s)
        out.append(float(projected[1]))
    return out


def trace_row(state: world_lib.WorldState, steer: float, accel: float,
              plan_age_s: float | None) -> dict:
    """The trace row of one world step (module docstring), before the step is taken."""
    _, offset, route_heading, _ = world_lib.route_projection(state)
    return {
        "t": round(state.time, 6),
        "lane_offset_m": float(offset),
        "heading_error_deg": wrap_degrees(float(state.ego.yaw) - float(route_heading)),
        "speed": float(state.ego.v),
        "steer": float(steer),
        "accel": float(accel),
        "plan_age_s": None if plan_age_s is None else round(plan_age_s, 6),
        "gnss_error_m": [round(float(e), 3) for e in world_lib.gnss_error_ego(state)],
    }


def straight_ahead_offset(lane_offset, heading_error_deg, speed, horizon_s: float = 3.0):
    """The lane offset (m) a car at ``lane_offset`` m, ``heading_error_deg`` off its lane's
    heading, at ``speed`` m/s, reaches ``horizon_s`` seconds later driving straight ahead on a
    straight road: o + horizon * v * sin(e). Scalars or arrays (broadcast)."""
    e = np.radians(np.asarray(heading_error_deg, np.float64))
    v = np.asarray(speed, np.float64)
    return np.asarray(lane_offset, np.float64) + horizon_s * v * np.sin(e)


def drifting_outwards(
    lane_offset,
    heading_error_deg,
    speed,
    *,
    min_speed: float = 3.0,
    heading_error_range: tuple[float, float] = (4.0, 15.0),
    min_drift_m: float = 1.0,
) -> np.ndarray:
    """Bool (broadcast shape): whether a car drifts out of its lane, the state of the failures
    traces show: speed >= ``min_speed``, |heading error| within ``heading_error_range``
    degrees, and its straight-ahead offset in 3 s (:func:`straight_ahead_offset`) at least
    ``min_drift_m`` m from the lane centre and farther than the car is now (the heading points
    away from the centre). Applies to trace rows and to recorded drives alike."""
    lo, hi = heading_error_range
    error = np.abs(np.asarray(heading_error_deg, np.float64))
    offset = np.asarray(lane_offset, np.float64)
    straight = straight_ahead_offset(offset, heading_error_deg, speed)
    return (
        (np.asarray(speed, np.float64) >= min_speed) & (error >= lo) & (error <= hi)
        & (np.abs(straight) >= min_drift_m) & (np.abs(straight) >= np.abs(offset))
    )


def outward_drift_recovery(
    rows: list[dict],
    *,
    min_speed: float = 3.0,
    heading_error_deg: tuple[float, float] = (4.0, 15.0),
    min_drift_m: float = 1.0,
    max_aim_m: float = 6.0,
) -> np.ndarray:
    """How much of an outward drift each plan takes back, from a trace's planning rows.

    For a car at lane offset o with heading error e and speed v, a plan that goes straight
    ahead would be at d = o + 3 v sin(e) from the lane centre 3 s later. The plan's own lane
    offset at 3 s is a; the fraction returned for that plan is (d - a) / d: 0 for a plan that
    goes straight ahead, 1 for one that aims back at the lane centre, < 0 for one that turns
    further out. Only plans made while the car drifts outwards count
    (:func:`drifting_outwards`: speed >= ``min_speed``, |e| within ``heading_error_deg``,
    |d| >= ``min_drift_m`` and |d| >= |o|), and only where |a| <= ``max_aim_m`` (plans into
    a turn aim off this lane).

    Returns:
      (P,) fractions, one per plan that counts, in trace order.
    """
    out = []
    for r in rows:
        offsets = r.get("plan_lane_offset_m")
        if offsets is None:
            continue
        aim = offsets[PLAN_OFFSET_TIMES.index(3.0)]
        if aim is None or abs(aim) > max_aim_m:
            continue
        offset, error, speed = r["lane_offset_m"], r["heading_error_deg"], r["speed"]
        if not drifting_outwards(offset, error, speed, min_speed=min_speed,
                                 heading_error_range=heading_error_deg,
                                 min_drift_m=min_drift_m):
            continue
        straight = float(straight_ahead_offset(offset, error, speed))
        out.append((straight - aim) / straight)
    return np.asarray(out, np.float64)
