"""What kind of collision ended an episode: which part of each body touched, and what that
says about who ran into whom.

The contact point is the mean of the footprint corners of each box that lie inside the other
(the midpoint of the two centres when no corner does, as when two edges cross). Its side on a
body is read in that body's frame, scaled by the half length and half width, so a point on a
corner belongs to the longer reach: ``front`` or ``rear`` when ``|x| / (L/2) >= |y| / (W/2)``,
else ``left`` or ``right``.

Collision types, for a moving car (``other_speed`` at least ``MOVING_SPEED``):

=======================  ===================================================================
type                     contact
=======================  ===================================================================
``rear_end``             the ego's front on the other car's rear: the ego did not brake
``struck_from_behind``   the other car's front on the ego's rear
``head_on``              front to front with headings more than ``HEAD_ON_ANGLE`` apart
``ego_into_side``        the ego's front on the other car's side (a crossing car, or a car the
                         ego cut across)
``struck_in_side``       the other car's front on the ego's side (the ego stood or drove in
                         the path of a car)
``sideswipe``            any other contact (side to side, rear to side, ...)
=======================  ===================================================================

A car slower than ``MOVING_SPEED`` is ``stopped_car`` (a queue the ego ran into or a car
waiting at a junction), a parked car ``parked_car``, a building ``static``, a pedestrian
``pedestrian``.
"""

from __future__ import annotations

import math

import numpy as np

from cict_jax import geometry
from cict_jax.sim import scene as scene_lib

MOVING_SPEED = 0.5  # m/s: a traffic car below this counts as stopped
HEAD_ON_ANGLE = 135.0  # degrees between the headings of a front-to-front contact
TYPES = (
    "rear_end",
    "struck_from_behind",
    "head_on",
    "ego_into_side",
    "struck_in_side",
    "sideswipe",
    "stopped_car",
    "parked_car",
    "static",
    "pedestrian",
)


def _footprint(box: np.ndarray) -> np.ndarray:
    return geometry.box_corners(np.asarray(box, float)[None])[0, :4, :2]


def _local(box: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``points`` (N, 2) in the frame of ``box`` (x forward, y left), in metres."""
    c, s = math.cos(box[3]), math.sin(box[3])
    d = np.asarray(points, float) - np.asarray(box[:2], float)
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], -1)


def _inside(box: np.ndarray, points: np.ndarray) -> np.ndarray:
    p = _local(box, points)
    return (np.abs(p[:, 0]) <= box[4] / 2 + 1e-9) & (np.abs(p[:, 1]) <= box[5] / 2 + 1e-9)


def contact_point(box_a: np.ndarray, box_b: np.ndarray) -> np.ndarray:
    """(2,) where two overlapping boxes (7,) Scene form touch, on the ground."""
    a, b = _footprint(box_a), _footprint(box_b)
    points = np.concatenate([a[_inside(box_b, a)], b[_inside(box_a, b)]])
    if len(points) == 0:
        return (np.asarray(box_a[:2], float) + np.asarray(box_b[:2], float)) / 2
    return points.mean(0)


def contact_side(box: np.ndarray, point: np.ndarray) -> str:
    """``front``, ``rear``, ``left`` or ``right``: the side of ``box`` that ``point`` is on."""
    x, y = _local(box, np.asarray(point, float)[None])[0]
    u, w = x / (box[4] / 2), y / (box[5] / 2)
    if abs(u) >= abs(w):
        return "front" if u >= 0 else "rear"
    return "left" if w >= 0 else "right"


def _heading_gap_deg(yaw_a: float, yaw_b: float) -> float:
    """Absolute angle between two headings, degrees in [0, 180]."""
    return abs(math.degrees((yaw_a - yaw_b + math.pi) % (2 * math.pi) - math.pi))


def collision_type(ego_side: str, other_side: str, heading_gap_deg: float, other_kind: int,
                   other_speed: float) -> str:
    """The collision type (``TYPES``) of a contact; see the module docstring."""
    if other_kind == scene_lib.KIND_PEDESTRIAN:
        return "pedestrian"
    if other_kind == scene_lib.KIND_BUILDING:
        return "static"
    if other_kind == scene_lib.KIND_PARKED_CAR:
        return "parked_car"
    if other_kind != scene_lib.KIND_CAR:
        raise ValueError(f"other_kind: expected a scene.KIND_* constant, got {other_kind!r}")
    if abs(other_speed) < MOVING_SPEED:
        return "stopped_car"
    sides = {"left", "right"}
    if ego_side == "front" and other_side == "rear":
        return "rear_end"
    if ego_side == "rear" and other_side == "front":
        return "struck_from_behind"
    if ego_side == "front" and other_side == "front" and heading_gap_deg > HEAD_ON_ANGLE:
        return "head_on"
    if ego_side == "front" and other_side in sides:
        return "ego_into_side"
    if other_side == "front" and ego_side in sides:
        return "struck_in_side"
    return "sideswipe"


_SEVERITY = (scene_lib.KIND_PEDESTRIAN, scene_lib.KIND_CAR, scene_lib.KIND_PARKED_CAR,
             scene_lib.KIND_BUILDING)


def describe(ego_box: np.ndarray, ego_speed: float, boxes: np.ndarray, kinds: np.ndarray,
             speeds: np.ndarray) -> dict | None:
    """The collision record of the ego box (7,) overlapping ``boxes`` (K, 7) of ``kinds`` (K,)
    at ``speeds`` (K,) m/s: the type, both contact sides, both speeds and the angle between
    the headings, of the most severe box (a pedestrian, then a traffic car, a parked car, a
    building; the nearest of those). None when ``boxes`` is empty."""
    boxes = np.asarray(boxes, float).reshape(-1, 7)
    kinds = np.asarray(kinds, int).reshape(-1)
    speeds = np.asarray(speeds, float).reshape(-1)
    if len(boxes) == 0:
        return None
    if len(kinds) != len(boxes) or len(speeds) != len(boxes):
        raise ValueError(f"kinds, speeds: expected {len(boxes)} values each (one per box), got "
                         f"{len(kinds)} and {len(speeds)}")
    rank = np.array([_SEVERITY.index(int(k)) if int(k) in _SEVERITY else len(_SEVERITY)
                     for k in kinds])
    dist = np.hypot(boxes[:, 0] - ego_box[0], boxes[:, 1] - ego_box[1])
    i = int(np.lexsort((dist, rank))[0])
    other = boxes[i]
    point = contact_point(ego_box, other)
    ego_side, other_side = contact_side(ego_box, point), contact_side(other, point)
    gap = _heading_gap_deg(float(ego_box[3]), float(other[3]))
    other_speed = float(speeds[i])
    return {
        "type": collision_type(ego_side, other_side, gap, int(kinds[i]), other_speed),
        "ego_side": ego_side,
        "other_side": other_side,
        "heading_gap_deg": gap,
        "ego_speed": float(ego_speed),
        "other_speed": other_speed,
    }
