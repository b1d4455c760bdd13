"""Routes on the lane graph: A* between lanes, the route as a world polyline, and the discrete
command (left / straight / right / follow) at every point from the upcoming manoeuvre.
"""

from __future__ import annotations

import dataclasses
import heapq
import math

import numpy as np

from cict_jax.sim import kernels
from cict_jax.sim import town as town_lib

COMMAND_LEFT, COMMAND_STRAIGHT, COMMAND_RIGHT, COMMAND_FOLLOW = 0, 1, 2, 3
COMMAND_NAMES = ("left", "straight", "right", "follow")  # data_pipelines.features.COMMANDS order
COMMAND_LOOKAHEAD = 20.0  # metres before a junction at which its manoeuvre becomes the command

_KIND_COMMAND = {
    town_lib.LEFT: COMMAND_LEFT,
    town_lib.STRAIGHT: COMMAND_STRAIGHT,
    town_lib.RIGHT: COMMAND_RIGHT,
    town_lib.ROAD: COMMAND_FOLLOW,
}


def astar(town: town_lib.Town, start_lane: int, goal_lane: int) -> list[int]:
    """Shortest lane sequence from ``start_lane`` to ``goal_lane`` (both included).

    Cost is lane length; the heuristic is the straight-line distance from a lane's end to the
    goal lane's start (admissible), so the result is a shortest path.

    Raises:
      ValueError: a lane id out of range, or no path (cannot happen in a connected town).
    """
    n = len(town.lanes)
    for name, lane in (("start_lane", start_lane), ("goal_lane", goal_lane)):
        if not 0 <= lane < n:
            raise ValueError(f"astar: {name} must be a lane id in [0, {n}), got {lane}")
    goal_xy = town.lanes[goal_lane].points[0]

    def h(lane_id: int) -> float:
        return float(np.linalg.norm(town.lanes[lane_id].points[-1] - goal_xy))

    if start_lane == goal_lane:
        return [start_lane]
    best = {start_lane: 0.0}
    parent = {start_lane: -1}
    heap = [(h(start_lane), 0.0, start_lane)]
    while heap:
        _, cost, lane = heapq.heappop(heap)
        if lane == goal_lane:
            path = [lane]
            while parent[path[-1]] != -1:
                path.append(parent[path[-1]])
            return path[::-1]
        if cost > best.get(lane, np.inf):
            continue
        for nxt in town.lanes[lane].successors:
            # Cost of entering nxt: the length of the lane we leave (goal lane cost 0 extra).
            c = cost + town.lanes[lane].length
            if c < best.get(nxt, np.inf):
                best[nxt] = c
                parent[nxt] = lane
                heapq.heappush(heap, (c + h(nxt), c, nxt))
    raise ValueError(f"astar: no route from lane {start_lane} to lane {goal_lane}")


@dataclasses.dataclass(frozen=True)
class Route:
    """A planned route as a dense world polyline.

    Attributes:
      lanes: lane ids in driving order.
      points: (M, 2) world metres, ~0.5 m apart.
      s: (M,) arc length, metres.
      heading: (M,) radians.
      curvature: (M,) 1/m, positive to the left.
      lane_index: (M,) int, index into ``lanes`` of the lane each point lies on.
      commands: (M,) int, ``COMMAND_*`` at each point.
    """

    lanes: tuple[int, ...]
    points: np.ndarray
    s: np.ndarray
    heading: np.ndarray
    curvature: np.ndarray
    lane_index: np.ndarray
    commands: np.ndarray

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def lane_start_s(self) -> np.ndarray:
        """(len(lanes),) arc length at which each lane of the route begins."""
        first = np.searchsorted(self.lane_index, np.arange(len(self.lanes)), side="left")
        return self.s[first]


def make_route(town: town_lib.Town, lanes: list[int]) -> Route:
    """Concatenates lane polylines into a :class:`Route` and assigns commands."""
    if not lanes:
        raise ValueError("make_route: expected at least one lane")
    for a, b in zip(lanes[:-1], lanes[1:], strict=False):
        if b not in town.lanes[a].successors:
            raise ValueError(f"make_route: lane {b} does not follow lane {a}")
    pts, lane_idx = [], []
    for i, lid in enumerate(lanes):
        p = town.lanes[lid].points
        if i > 0:
            p = p[1:]  # shared end point
        pts.append(p)
        lane_idx.append(np.full(len(p), i))
    points = np.concatenate(pts)
    lane_index = np.concatenate(lane_idx)
    lane = town_lib.polyline_lane(points, town_lib.ROAD, (0, 0), -1)
    kinds = np.array([_KIND_COMMAND[town.lanes[lid].kind] for lid in lanes])
    commands = np.full(len(points), COMMAND_FOLLOW)
    s = lane.s
    start_s = s[np.searchsorted(lane_index, np.arange(len(lanes)))]
    for i, kind in enumerate(kinds):
        if kind == COMMAND_FOLLOW:
            continue
        end_s = start_s[i + 1] if i + 1 < len(lanes) else s[-1]
        mask = (s >= start_s[i] - COMMAND_LOOKAHEAD) & (s < end_s)
        commands[mask] = kind
    return Route(tuple(lanes), points, s, lane.heading, lane.curvature, lane_index, commands)


def random_route(
    town: town_lib.Town, rng: np.random.Generator, min_length: float = 300.0, max_legs: int = 20
) -> Route:
    """A route through random goals: A* from a random road lane to a random goal, then on to
    further goals until the route is at least ``min_length`` metres long."""
    road = town.road_lanes
    lanes = [int(rng.choice(road))]
    for _ in range(max_legs):
        goal = int(rng.choice(road))
        while goal == lanes[-1]:
            goal = int(rng.choice(road))
        lanes += astar(town, lanes[-1], goal)[1:]
        if sum(town.lanes[i].length for i in lanes) >= min_length:
            break
    return make_route(town, lanes)


def _search_range(
    s: np.ndarray, s_hint: float | None, window: float
) -> tuple[int, int]:
    """Segments [lo, hi) searched by :func:`project` (segment i joins points i and i + 1)."""
    if s_hint is None:
        return 0, len(s) - 1
    lo = max(0, int(s.searchsorted(s_hint - window)) - 1)
    hi = min(len(s) - 1, int(s.searchsorted(s_hint + window)) + 1)
    return lo, hi


_SEGMENTS: dict[int, tuple] = {}  # id(points) -> (points, segment vectors, clamped squares)
_SEGMENTS_SIZE = 16


def _segments(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N-1, 2) segment vectors and (N-1,) their squared lengths (at least 1e-12) of a
    polyline, computed once per points array (a car projects onto its route every step)."""
    cached = _SEGMENTS.get(id(points))
    if cached is not None and cached[0] is points:
        return cached[1], cached[2]
    ab = points[1:] - points[:-1]
    denom = np.maximum((ab**2).sum(1), 1e-12)
    for a in (ab, denom):
        a.setflags(write=False)
    _SEGMENTS[id(points)] = (points, ab, denom)
    while len(_SEGMENTS) > _SEGMENTS_SIZE:
        _SEGMENTS.pop(next(iter(_SEGMENTS)))
    return ab, denom


def _segment_feet(points: np.ndarray, xy: np.ndarray, lo: int, hi: int):
    """Foot of ``xy`` on each segment lo..hi-1: (squared segment lengths, segment vectors,
    feet, squared distances), each row computed on its own (so slices of a wider range give
    the same numbers)."""
    all_ab, all_denom = _segments(points)
    t, foot, d2 = kernels.segment_feet(
        points, all_ab, all_denom, float(xy[0]), float(xy[1]), lo, hi
    )
    return all_denom[lo:hi], all_ab[lo:hi], t, foot, d2


def _nearest(s: np.ndarray, xy: np.ndarray, base: int, feet, lo: int, hi: int):
    """The projection onto the nearest segment of lo..hi-1, from ``_segment_feet`` of a range
    starting at segment ``base``."""
    denom, ab, t, foot, d2 = feet
    k = lo - base + int(d2[lo - base : hi - base].argmin())
    i = base + k
    # On Python floats (IEEE arithmetic and sqrt, as NumPy's); arctan2 stays NumPy's.
    seg_len = math.sqrt(denom[k])
    s_proj = float(s[i]) + float(t[k]) * seg_len
    ab_x, ab_y = ab[k].tolist()
    tangent_x, tangent_y = ab_x / seg_len, ab_y / seg_len
    foot_x, foot_y = foot[k].tolist()
    rel_x, rel_y = float(xy[0]) - foot_x, float(xy[1]) - foot_y
    lateral = tangent_x * rel_y - tangent_y * rel_x
    hd = float(np.arctan2(tangent_y, tangent_x))
    return s_proj, lateral, hd, i


def project(
    points: np.ndarray,
    heading: np.ndarray,
    s: np.ndarray,
    xy: np.ndarray,
    s_hint: float | None = None,
    window: float = 30.0,
) -> tuple[float, float, float, int]:
    """Projects a world point onto a polyline.

    Args:
      points, heading, s: the polyline (see :class:`Route`).
      xy: (2,) world metres.
      s_hint: search only within ``window`` metres around this arc length (faster, and avoids
        jumping to another part of a self-crossing route); None searches everywhere.
    Returns:
      (s, lateral offset (left positive, metres), heading at s (rad), index of the segment).
    """
    s = np.asarray(s)
    lo, hi = _search_range(s, s_hint, window)
    if hi <= lo:  # the hint lies past the end: the last segment
        lo, hi = len(points) - 2, len(points) - 1
    return _nearest(s, xy, lo, _segment_feet(points, xy, lo, hi), lo, hi)


def project_and_reproject(
    points: np.ndarray,
    heading: np.ndarray,
    s: np.ndarray,
    xy: np.ndarray,
    s_hint: float,
    window: float = 30.0,
) -> tuple[tuple[float, float, float, int], tuple[float, float, float, int]]:
    """``first = project(..., xy, s_hint, window)`` and ``project(..., xy, first[0], window)``
    (the same point searched again around where it was found, as the next query of a moving
    car does), from one pass over the segments. Returns (first, second), equal to the two
    calls."""
    s = np.asarray(s)
    lo, hi = _search_range(s, s_hint, window)
    wide_lo, wide_hi = _search_range(s, s_hint, 2.0 * window)
    if hi <= lo:
        first = project(points, heading, s, xy, s_hint, window)
        return first, project(points, heading, s, xy, first[0], window)
    feet = _segment_feet(points, xy, wide_lo, wide_hi)
    first = _nearest(s, xy, wide_lo, feet, lo, hi)
    lo2, hi2 = _search_range(s, first[0], window)
    if wide_lo <= lo2 < hi2 <= wide_hi:
        return first, _nearest(s, xy, wide_lo, feet, lo2, hi2)
    return first, project(points, heading, s, xy, first[0], window)
