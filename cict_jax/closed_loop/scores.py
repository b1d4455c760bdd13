"""Closed-loop scores: success as the CARLA benchmark and NoCrash count it, and the CARLA
leaderboard's Driving Score, Route Completion and Infraction Score.

- **Success**: the goal reached within the time limit without any collision (a lane departure
  alone does not fail an episode, as in NoCrash). An episode ends at its first collision.
- **Route Completion** RC (percent): the part of the route driven (progress of the rear axle's
  projection on the route from its start to the arrival point), minus the distance driven while
  departed from the route's lane (more than ``world.LANE_DEPARTURE_OFFSET`` from its centre),
  as a percentage of the route; clipped to [0, 100].
- **Infraction Score** IS: the product of one penalty per infraction, with the leaderboard's
  factors ``PENALTIES``: collision with a pedestrian 0.50, a vehicle (moving or parked) 0.60,
  a static object (building) 0.65. The built-in world has no traffic lights or stop signs, so
  their penalties (0.70, 0.80) never apply.
- **Driving Score** DS = RC x IS (percent).

A collision's record (``collision_detail``) also says which parts of the two bodies
touched and what that makes it (``rear_end``, ``head_on``, ``struck_in_side``, ...: see
:mod:`cict_jax.closed_loop.collisions`), whether the ego was in a junction and held its right
of way, and its lane offset; the summary counts the types per task (``collision_types``).

Failure causes, in the order they are assigned: ``collision_pedestrian``,
``collision_vehicle``, ``collision_static``, ``off_route`` (more than ``OFF_ROUTE_OFFSET``
metres from the route: the car is lost), ``timeout``.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from cict_jax.sim import scene as scene_lib

PENALTIES = {"pedestrian": 0.50, "vehicle": 0.60, "static": 0.65}
OFF_ROUTE_OFFSET = 15.0  # metres from the route's lane centre at which an episode ends (lost)
COLLISION_CLASS = {
    scene_lib.KIND_PEDESTRIAN: "pedestrian",
    scene_lib.KIND_CAR: "vehicle",
    scene_lib.KIND_PARKED_CAR: "vehicle",
    scene_lib.KIND_BUILDING: "static",
}
_CLASS_ORDER = ("pedestrian", "vehicle", "static")


def collision_class(kinds: Iterable[int]) -> str | None:
    """The infraction class of a collision with boxes of ``kinds`` (``scene.KIND_*``): the
    most severe of pedestrian > vehicle > static; None for no collision."""
    classes = {COLLISION_CLASS[int(k)] for k in kinds}
    for name in _CLASS_ORDER:
        if name in classes:
            return name
    return None


def infraction_score(collisions: dict[str, int]) -> float:
    """Product of ``PENALTIES[kind] ** count``."""
    score = 1.0
    for kind, count in collisions.items():
        if kind not in PENALTIES:
            raise ValueError(f"collisions: unknown kind {kind!r}; expected {sorted(PENALTIES)}")
        score *= PENALTIES[kind] ** int(count)
    return float(score)


def route_completion(progress: float, route_to_drive: float, departed_distance: float) -> float:
    """Percent of the route completed: ``progress`` metres of the ``route_to_drive`` metres,
    less ``departed_distance`` metres driven outside the lane."""
    if not route_to_drive > 0:
        raise ValueError(f"route_to_drive: expected > 0 m, got {route_to_drive}")
    rc = (min(max(progress, 0.0), route_to_drive) - max(departed_distance, 0.0)) / route_to_drive
    return float(100.0 * np.clip(rc, 0.0, 1.0))


def _collision_types(episodes: list[dict]) -> dict[str, int]:
    """Counts of ``collision_detail["type"]`` (``closed_loop.collisions.TYPES``); records
    written before the field count nothing."""
    counts: dict[str, int] = {}
    for ep in episodes:
        detail = ep.get("collision_detail")
        if detail:
            counts[detail["type"]] = counts.get(detail["type"], 0) + 1
    return counts


def summarize(episodes: list[dict]) -> dict:
    """Per-task aggregates of episode records (see ``runner``): success rate, DS, RC, IS (means,
    percent where the record is), collision counts, failures by cause, comfort and time."""
    tasks: dict[str, list[dict]] = {}
    for ep in episodes:
        tasks.setdefault(ep["task"], []).append(ep)
    out = {}
    for task, eps in tasks.items():
        failures: dict[str, int] = {}
        for ep in eps:
            if ep["failure"]:
                failures[ep["failure"]] = failures.get(ep["failure"], 0) + 1
        out[task] = {
            "episodes": len(eps),
            "success_rate": 100.0 * float(np.mean([ep["success"] for ep in eps])),
            "driving_score": float(np.mean([ep["driving_score"] for ep in eps])),
            "route_completion": float(np.mean([ep["route_completion"] for ep in eps])),
            "infraction_score": float(np.mean([ep["infraction_score"] for ep in eps])),
            "collisions": {k: int(sum(ep["collisions"][k] for ep in eps)) for k in PENALTIES},
            "lane_departures": int(sum(ep["lane_departures"] for ep in eps)),
            "failures": failures,
            "collision_types": _collision_types(eps),
            "mean_time_s": float(np.mean([ep["time_s"] for ep in eps])),
            "max_abs_jerk": float(np.max([ep["max_abs_jerk"] for ep in eps])),
            "max_abs_lateral_accel": float(np.max([ep["max_abs_lateral_accel"] for ep in eps])),
            "nan_plans": int(sum(ep["nan_plans"] for ep in eps)),
            "lane_side": _lane_side(eps),
        }
    return out


def _lane_side(eps: list[dict]) -> dict | None:
    """Which side of its lane the car kept while moving, over the episodes that record it:
    the percentages of the moving time more than 0.5 m (``episodes.SIDE_OFFSET``) left and
    right of the lane centre and the time-weighted mean signed offset (left +); None when
    none moved (or the records predate these fields)."""
    sided = [ep for ep in eps if ep.get("moving_time_s")]
    moving = sum(ep["moving_time_s"] for ep in sided)
    if not moving:
        return None
    return {
        "moving_time_s": moving,
        "left_pct": 100.0 * sum(ep["left_of_lane_s"] for ep in sided) / moving,
        "right_pct": 100.0 * sum(ep["right_of_lane_s"] for ep in sided) / moving,
        "mean_offset_m": sum(ep["lane_offset_mean_m"] * ep["moving_time_s"] for ep in sided)
        / moving,
    }
