"""Other road users: cars on the lane graph (IDM car-following, random turns, right of way at
junctions) and pedestrians on the sidewalks who sometimes cross the road.

Everything here is vectorised over agents and pure: a step maps (state, inputs, rng) to a new
state. The world (``cict_jax.sim.world``) orchestrates cars, pedestrians and the ego.

Densities follow NoCrash's three conditions (empty, regular, dense), scaled to lane length:
``DENSITIES[name] = (cars per km of lane, pedestrians per km of road)``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cict_jax.sim import frozen, kernels
from cict_jax.sim import scene as scene_lib
from cict_jax.sim import town as town_lib

DENSITIES = {"empty": (0.0, 0.0), "regular": (8.0, 12.0), "dense": (20.0, 40.0)}

LOOKAHEAD = 50.0  # metres of path ahead that cars and the expert watch
LOOKAHEAD_STEP = 1.0
REQUEST_DISTANCE = 35.0  # metres before a junction at which right of way is requested
RELEASE_DISTANCE = 4.0  # metres into the exit lane at which a junction is released
VEHICLE_CORRIDOR = 2.0  # lateral distance (m) at which a vehicle counts as on one's path
PEDESTRIAN_CORRIDOR = 6.0  # a crossing pedestrian anywhere on the road ahead makes drivers wait
_NO_EXCLUDE = np.zeros((1, 1), bool)  # kernels.nearest_leaders's exclude when there is none
LATERAL_ACCEL = 2.0  # m/s^2, curvature speed limit of traffic cars
SPEED_LIMIT = 30.0 / 3.6


def check_density(density: str) -> tuple[float, float]:
    """Cars per km of lane and pedestrians per km of road of a density name."""
    if density not in DENSITIES:
        raise ValueError(f"traffic density: expected one of {sorted(DENSITIES)}, got {density!r}")
    return DENSITIES[density]


class LaneTable:
    """All lane polylines of a town concatenated with gaps, so that (lane id, s) of many agents
    can be turned into poses with one ``np.interp`` (vectorised over agents)."""

    def __init__(self, town: town_lib.Town):
        gap = 1.0e4
        self.town = town
        n = len(town.lanes)
        self.length = np.array([lane.length for lane in town.lanes])
        self.offset = np.concatenate([[0.0], np.cumsum(self.length + gap)[:-1]])
        pairs = zip(town.lanes, self.offset, strict=True)
        self.s = np.concatenate([lane.s + o for lane, o in pairs])
        pts = np.concatenate([lane.points for lane in town.lanes])
        self.x, self.y = pts[:, 0], pts[:, 1]
        hd = np.concatenate([lane.heading for lane in town.lanes])
        self.cos, self.sin = np.cos(hd), np.sin(hd)
        self.k = np.concatenate([lane.curvature for lane in town.lanes])
        self.is_connector = np.array([lane.kind != town_lib.ROAD for lane in town.lanes])
        self.node = np.array([lane.node for lane in town.lanes])
        self.exit_lane = np.array(
            [lane.link[1] if lane.kind != town_lib.ROAD else -1 for lane in town.lanes]
        )
        self.successors = [np.array(lane.successors, np.int64) for lane in town.lanes]
        self.num_lanes = n
        self._knot_lookup = _KnotLookup(self.s, self.offset, self.length, (self.x, self.y, self.k))
        self._pose_lookup = _KnotLookup(
            self.s, self.offset, self.length, (self.x, self.y, self.sin, self.cos)
        )

    def pose(self, lane: np.ndarray, s: np.ndarray):
        """Poses at arc length ``s`` of ``lane`` (broadcasting arrays).

        Returns (x, y, yaw, curvature), each of the broadcast shape.
        """
        lane = np.asarray(lane)
        s = np.minimum(np.maximum(s, 0.0), self.length[lane])  # np.clip, minus its wrapper
        g = self.offset[lane] + s
        x = np.interp(g, self.s, self.x)
        y = np.interp(g, self.s, self.y)
        c = np.interp(g, self.s, self.cos)
        sn = np.interp(g, self.s, self.sin)
        k = np.interp(g, self.s, self.k)
        return x, y, np.arctan2(sn, c), k

    def path_ahead(self, lane: np.ndarray, s: np.ndarray, plan: np.ndarray, distances: np.ndarray):
        """Points along the planned lane sequence ahead of agents.

        Args:
          lane: (C,) current lane ids.
          s: (C,) arc length on the current lane.
          plan: (C, P) next lane ids (-1: none; the path stops at the last lane's end).
          distances: (D,) metres ahead.
        Returns:
          (x, y, curvature, lane_at, s_at), each (C, D).
        """
        cur, rem, local, g, finite = kernels.lane_paths(
            lane, s, plan, distances, self.length, self.offset
        )
        if finite:
            x, y, k = self._knot_lookup.interp(g, cur, local)
        else:
            x, y, k = (np.interp(g, self.s, f) for f in (self.x, self.y, self.k))
        return x, y, k, cur, rem


class _KnotLookup:
    """``np.interp(g, s, f)`` for several ``f`` at points ``g = offset[lane] + local`` of a
    :class:`LaneTable` (0 <= local <= length[lane]), the same numbers bit for bit, without a
    binary search over all knots per point (the cost of ``np.interp`` on long tables).

    Each lane's arc length is cut into buckets of ``BUCKET`` metres (narrower than the
    knot spacing of generated towns, about 0.3-0.5 m); a bucket stores the last knot at or
    before its start, and a point steps forward from there over the (at most ``steps``)
    knots its bucket can hold. The value is then NumPy's own formula,
    ``slope[j] * (g - s[j]) + f[j]`` with ``slope[j] = (f[j+1] - f[j]) / (s[j+1] - s[j])``
    (``f[-1]`` past the last knot), which equals ``f[j]`` on a knot unless ``f[j]`` is -0.0:
    tables holding a -0.0 are left to ``np.interp``.
    """

    BUCKET = 0.125  # metres
    _MARGIN = 1e-6  # metres; far above the rounding of offset + local, far below a bucket

    def __init__(self, s: np.ndarray, offset: np.ndarray, length: np.ndarray, values):
        self.s = s
        self.s_ext = np.concatenate([s, [np.inf]])  # s[j + 1] for the last knot: never passed
        self.bucket = self.BUCKET
        self.inv_bucket = 1.0 / self.bucket
        counts = (length // self.bucket).astype(np.intp) + 2
        self.lane_bucket = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.intp)
        lane_of = np.repeat(np.arange(len(length)), counts)
        b = np.arange(int(counts.sum())) - self.lane_bucket[lane_of]
        lo = offset[lane_of] + (b * self.bucket - self._MARGIN)
        hi = offset[lane_of] + ((b + 1) * self.bucket + self._MARGIN)
        self.bucket_first = np.maximum(np.searchsorted(s, lo, side="right") - 1, 0)
        last = np.searchsorted(s, hi, side="right") - 1
        self.steps = int((last - self.bucket_first).max())
        self.values = tuple(values)  # for np.interp where the lookup is not exact
        # (F, K) tables of the values and of their slopes to the next knot, as the kernel
        # reads them.
        self.value_table = np.ascontiguousarray(np.stack(self.values))
        with np.errstate(divide="ignore", invalid="ignore"):
            self.slope_table = np.concatenate(
                [np.diff(self.value_table, axis=1) / (s[1:] - s[:-1]),
                 np.zeros((len(self.values), 1))], axis=1
            )
        negative_zero = any(bool((np.signbit(f) & (f == 0)).any()) for f in values)
        # No point lies before the first knot (np.interp's ``left``).
        self.exact = len(s) > 1 and s[0] <= offset.min() and not negative_zero

    def interp(self, g: np.ndarray, lane: np.ndarray, local: np.ndarray) -> tuple:
        """``np.interp(g, s, f)`` for every ``f`` of the table; g, lane, local: same shapes."""
        if not self.exact:
            return tuple(np.interp(g, self.s, f) for f in self.values)
        out = kernels.knot_interp(
            g.ravel(), lane.ravel(), local.ravel(), self.s, self.s_ext, self.bucket_first,
            self.lane_bucket, self.inv_bucket, self.steps, self.value_table, self.slope_table,
        )
        return tuple(row.reshape(g.shape) for row in out)


@dataclasses.dataclass(frozen=True)
class Cars:
    """Traffic cars, (C,) arrays. ``lane``/``s``: position on the lane graph (s of the body
    centre); ``plan`` (C, 3): next lanes; ``granted``: the connector a car may enter or is
    crossing (-1: none); ``v`` m/s, ``a`` m/s^2; body ``length``/``width``/``height`` m."""

    lane: np.ndarray
    s: np.ndarray
    v: np.ndarray
    a: np.ndarray
    plan: np.ndarray
    granted: np.ndarray
    desired_speed: np.ndarray
    length: np.ndarray
    width: np.ndarray
    height: np.ndarray
    color: np.ndarray
    # Poses derived from these (immutable) arrays, computed once: {"poses": (table, (x, y, yaw))}.
    _derived: dict = dataclasses.field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    def __len__(self) -> int:
        return len(self.lane)


@dataclasses.dataclass(frozen=True)
class Pedestrians:
    """Pedestrians, (P,) arrays. A pedestrian walks the sidewalk of road ``link`` (index into
    ``Town.links``) at ``u`` metres from the link's first node, on ``side`` (+1 left of the
    link direction, -1 right); ``lateral`` is the signed offset from the road centreline (it
    changes sign while ``crossing``)."""

    link: np.ndarray
    u: np.ndarray
    side: np.ndarray
    lateral: np.ndarray
    speed: np.ndarray
    direction: np.ndarray
    crossing: np.ndarray
    # Poses derived from these (immutable) arrays, computed once: {"poses": (town, (x, y, yaw))}.
    _derived: dict = dataclasses.field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    def __len__(self) -> int:
        return len(self.link)


def _plan_next(table: LaneTable, last: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    out = np.empty_like(last)
    for i, lane in enumerate(last):
        succ = table.successors[lane] if lane >= 0 else np.zeros(0, np.int64)
        out[i] = rng.choice(succ) if len(succ) else -1
    return out


def spawn(
    town: town_lib.Town,
    table: LaneTable,
    density: str,
    rng: np.random.Generator,
    keep_clear: np.ndarray | None = None,
    clear_radius: float = 25.0,
) -> tuple[Cars, Pedestrians]:
    """Places cars on road lanes and pedestrians on sidewalks for a density.

    Args:
      keep_clear: (K, 2) world points (e.g. the ego start) with no car within ``clear_radius``.
    """
    cars_per_km, peds_per_km = check_density(density)
    road = np.array(town.road_lanes, np.int64)
    lane_km = table.length[road].sum() / 1000.0
    num_cars = int(round(cars_per_km * lane_km))
    lanes, ss = [], []
    for _ in range(num_cars * 5):
        if len(lanes) >= num_cars:
            break
        lane = int(rng.choice(road))
        s = float(rng.uniform(3.0, table.length[lane] - 3.0))
        if any(l2 == lane and abs(s2 - s) < 12.0 for l2, s2 in zip(lanes, ss, strict=False)):
            continue
        x, y, _, _ = table.pose(np.array([lane]), np.array([s]))
        if keep_clear is not None and len(keep_clear):
            if np.min(np.hypot(keep_clear[:, 0] - x[0], keep_clear[:, 1] - y[0])) < clear_radius:
                continue
        lanes.append(lane)
        ss.append(s)
    c = len(lanes)
    lane_arr = np.array(lanes, np.int64)
    plan = np.full((c, 3), -1, np.int64)
    last = lane_arr
    for j in range(3):
        plan[:, j] = _plan_next(table, last, rng) if c else plan[:, j]
        last = plan[:, j]
    palette = np.array(
        [
            [200, 30, 30],
            [30, 60, 170],
            [230, 230, 230],
            [20, 20, 20],
            [120, 120, 125],
            [180, 180, 190],
            [30, 120, 60],
            [220, 180, 40],
        ]
    )
    desired = rng.uniform(0.7, 1.0, c) * SPEED_LIMIT
    cars = Cars(
        lane=lane_arr,
        s=np.array(ss, np.float64),
        v=desired * rng.uniform(0.5, 1.0, c),
        a=np.zeros(c),
        plan=plan,
        granted=np.full(c, -1, np.int64),
        desired_speed=desired,
        length=rng.uniform(4.0, 4.9, c),
        width=rng.uniform(1.75, 1.95, c),
        height=rng.uniform(1.4, 1.8, c),
        color=palette[rng.integers(0, len(palette), c)].astype(np.uint8),
    )
    # Pedestrians: uniformly along the sidewalks of all links.
    links = town.links
    lengths = np.linalg.norm(town.nodes[links[:, 1]] - town.nodes[links[:, 0]], axis=1)
    num_peds = int(round(peds_per_km * lengths.sum() / 1000.0))
    cfg = town.config
    walk = cfg.carriageway_half_width + cfg.sidewalk_width / 2
    link_idx = (
        rng.choice(len(links), size=num_peds, p=lengths / lengths.sum())
        if num_peds
        else np.zeros(0, np.int64)
    )
    lo = cfg.carriageway_half_width + 1.0
    u = rng.uniform(lo, lengths[link_idx] - lo) if num_peds else np.zeros(0)
    side = rng.choice([-1.0, 1.0], size=num_peds)
    peds = Pedestrians(
        link=link_idx.astype(np.int64),
        u=u,
        side=side,
        lateral=side * walk,
        speed=rng.uniform(0.9, 1.5, num_peds),
        direction=rng.choice([-1.0, 1.0], size=num_peds),
        crossing=np.zeros(num_peds, bool),
    )
    return cars, peds


def _read_only(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    for a in arrays:
        a.setflags(write=False)
    return arrays


def car_poses(table: LaneTable, cars: Cars):
    """(x, y, yaw) of every car body centre, each (C,) and read-only (computed once per
    ``cars`` and table: the world, the expert and the collision test all ask for them)."""
    cached = cars._derived.get("poses")
    if cached is not None and cached[0] is table:
        return cached[1]
    # ``table.pose`` without the curvature.
    lane = cars.lane
    local = np.minimum(np.maximum(cars.s, 0.0), table.length[lane])
    g = table.offset[lane] + local
    if np.isfinite(g).all():
        x, y, sin, cos = table._pose_lookup.interp(g, lane, local)
    else:
        x, y, sin, cos = (np.interp(g, table.s, f) for f in (table.x, table.y, table.sin,
                                                              table.cos))
    yaw = np.arctan2(sin, cos)
    poses = _read_only(x, y, yaw)
    cars._derived["poses"] = (table, poses)
    return poses


_LINK_FRAMES: dict[int, tuple] = {}  # id(town) -> (town, start, unit direction, length)
_LINK_FRAMES_SIZE = 16


def _link_frames(town: town_lib.Town) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(L, 2) first node, (L, 2) unit direction and (L,) length (m) of every road link, computed
    once per town (pedestrians walk along links)."""
    cached = _LINK_FRAMES.get(id(town))
    if cached is not None and cached[0] is town:
        return cached[1:]
    a = town.nodes[town.links[:, 0]]
    d = town.nodes[town.links[:, 1]] - a
    length = np.linalg.norm(d, axis=1)
    unit = d / np.linalg.norm(d, axis=1, keepdims=True)
    frames = _read_only(a, unit, length)
    _LINK_FRAMES[id(town)] = (town, *frames)
    while len(_LINK_FRAMES) > _LINK_FRAMES_SIZE:
        _LINK_FRAMES.pop(next(iter(_LINK_FRAMES)))
    return frames


def pedestrian_poses(town: town_lib.Town, peds: Pedestrians):
    """(x, y, yaw) of every pedestrian, each (P,) and read-only (computed once per ``peds``
    and town)."""
    cached = peds._derived.get("poses")
    if cached is not None and cached[0] is town:
        return cached[1]
    ax, ay, dx, dy = _pedestrian_frames(town, peds.link)
    # a + d u + n lateral with the normal n = (-dy, dx), column by column.
    x = ax + dx * peds.u + -dy * peds.lateral
    y = ay + dy * peds.u + dx * peds.lateral
    # Heading: along d * direction, or across along -n * sign(side) while crossing.
    walk_x = dx * peds.direction
    walk_y = dy * peds.direction
    if peds.crossing.any():
        sign = np.sign(peds.side)
        walk_x = np.where(peds.crossing, dy * sign, walk_x)
        walk_y = np.where(peds.crossing, -dx * sign, walk_y)
    poses = _read_only(x, y, np.arctan2(walk_y, walk_x))
    peds._derived["poses"] = (town, poses)
    return poses


_PEDESTRIAN_FRAMES: dict[tuple[int, int], tuple] = {}  # (id(town), id(link)) -> frames
_PEDESTRIAN_FRAMES_SIZE = 16


def _pedestrian_frames(town: town_lib.Town, link: np.ndarray) -> tuple[np.ndarray, ...]:
    """(P,) x and y of the first node and of the unit direction of each pedestrian's link,
    computed once per pedestrian link array (pedestrians never change links)."""
    key = (id(town), id(link))
    cached = _PEDESTRIAN_FRAMES.get(key)
    if cached is not None and cached[0] is town and cached[1] is link:
        return cached[2]
    start, unit, _ = _link_frames(town)
    frames = _read_only(
        start[link, 0].copy(), start[link, 1].copy(), unit[link, 0].copy(), unit[link, 1].copy()
    )
    _PEDESTRIAN_FRAMES[key] = (town, link, frames)
    while len(_PEDESTRIAN_FRAMES) > _PEDESTRIAN_FRAMES_SIZE:
        _PEDESTRIAN_FRAMES.pop(next(iter(_PEDESTRIAN_FRAMES)))
    return frames


def leader_gaps(
    path_x: np.ndarray,
    path_y: np.ndarray,
    path_d: np.ndarray,
    agents_xy: np.ndarray,
    agents_v: np.ndarray,
    agents_half_length: np.ndarray,
    corridor: np.ndarray,
    exclude: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest agent on each path ahead.

    Args:
      path_x, path_y: (C, D) points ahead of C followers, world metres.
      path_d: (D,) distance of each point ahead of the follower's reference point, metres.
      agents_xy: (M, 2) agent centres; agents_v: (M,) their speeds along the path (m/s).
      agents_half_length: (M,) metres subtracted from the distance (the agent's rear).
      corridor: (M,) an agent is on a path when it comes within this distance of a point.
      exclude: (C, M) bool, True where agent m must be ignored by follower c (itself).
    Returns:
      (distance (C,) along the path to the nearest agent's rear (the agent's place on the
      path is the path point nearest to it), inf if none; its speed (C,)).
    """
    agents_xy = np.asarray(agents_xy, np.float64).reshape(-1, 2)
    return nearest_leaders(
        path_x, path_y, path_d, agents_xy[:, 0].copy(), agents_xy[:, 1].copy(), agents_v,
        agents_half_length, corridor, exclude=exclude,
    )


def nearest_leaders(
    path_x: np.ndarray,
    path_y: np.ndarray,
    path_d: np.ndarray,
    agents_x: np.ndarray,
    agents_y: np.ndarray,
    agents_v: np.ndarray,
    agents_half_length: np.ndarray,
    corridor: np.ndarray,
    *,
    exclude: np.ndarray | None = None,
    exclude_own_index: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`leader_gaps` with the agents' x and y as (M,) arrays, ``path_d`` either (D,) or
    (C, D) (one row of distances per follower), and, with ``exclude_own_index``, follower c
    ignoring agent c (the followers are the first agents, as traffic cars are). Each
    follower's result depends only on its own row, so followers of different kinds (traffic
    cars and the ego) can share one call."""
    c, m = path_x.shape[0], agents_x.shape[0]
    best = np.full(c, np.inf)
    speed = np.zeros(c)
    if c == 0 or m == 0:
        return best, speed
    # The bounding circle of each path: its centre as np.mean computes it (sum, then divide by
    # the count, minus its wrapper: the sum's order is NumPy's), its radius and the exact
    # tests of the agents within reach in the compiled loop.
    centre_x = np.add.reduce(path_x, axis=1) / path_x.shape[1]
    centre_y = np.add.reduce(path_y, axis=1) / path_y.shape[1]
    per_follower_d = path_d.ndim == 2
    # The compiled loop reads without bounds checks: the shapes are checked here.
    if path_y.shape != path_x.shape or path_d.shape[-1] != path_x.shape[1] or (
        per_follower_d and path_d.shape[0] != c
    ):
        raise ValueError(
            f"nearest_leaders: path_x and path_y (C, D) and path_d (D,) or (C, D), got "
            f"{path_x.shape}, {path_y.shape} and {path_d.shape}"
        )
    if exclude is not None and exclude.shape != (c, m):
        raise ValueError(f"nearest_leaders: exclude expected shape {(c, m)}, got {exclude.shape}")
    if not (len(agents_y) == len(agents_v) == len(agents_half_length) == len(corridor) == m):
        raise ValueError("nearest_leaders: every agents_* array and corridor must have length M")
    return kernels.nearest_leaders(
        path_x, path_y, path_d if per_follower_d else path_d[None], per_follower_d,
        centre_x, centre_y, agents_x, agents_y, agents_v, agents_half_length, corridor,
        _NO_EXCLUDE if exclude is None else exclude, exclude is not None, exclude_own_index,
    )


def idm_accel(v, v0, gap, v_lead, *, a_max, b, headway, s0):
    """Intelligent Driver Model acceleration (Treiber et al. 2000), m/s^2.

    a = a_max * (1 - (v / v0)^4 - (s* / gap)^2), s* = s0 + v T + v (v - v_lead) / (2 sqrt(a b)).
    ``gap = inf`` means a free road.
    """
    v0 = np.maximum(v0, 0.1)
    s_star = s0 + np.maximum(0.0, v * headway + v * (v - v_lead) / (2 * np.sqrt(a_max * b)))
    interaction = np.where(np.isfinite(gap), (s_star / np.maximum(gap, 0.1)) ** 2, 0.0)
    return a_max * (1.0 - (v / v0) ** 4 - interaction)


def curvature_speed(path_k: np.ndarray, path_d: np.ndarray, *, lateral_accel: float, brake: float):
    """Highest speed now from which every point ahead can be reached, at comfortable braking
    ``brake``, no faster than sqrt(lateral_accel / |curvature|). (C, D) -> (C,)."""
    v_lim = np.sqrt(lateral_accel / np.maximum(np.abs(path_k), 1e-4))
    # The smallest root is the root of the smallest value (sqrt is monotone and correctly
    # rounded): one root per row instead of one per point.
    return np.sqrt(
        np.minimum.reduce(v_lim**2 + 2 * brake * np.maximum(path_d - 1.0, 0.0)[None, :], axis=1)
    )


def grant_right_of_way(
    table: LaneTable,
    town: town_lib.Town,
    requests: list[tuple[float, int, int]],
    holders: set[int],
    exit_blocked: set[int],
) -> dict[int, int]:
    """First come, first served right of way at junctions.

    Args:
      requests: (time to the stop line s, requester id, connector id) of agents that want to
        enter a connector and do not hold it yet.
      holders: connectors currently held (being crossed or granted).
      exit_blocked: road lanes whose entry is queued full (no room for one more car).
    Returns:
      {requester id: connector id} of the requests granted now.
    """
    held = set(holders)
    granted = {}
    for _, who, conn in sorted(requests):
        if table.exit_lane[conn] in exit_blocked:
            continue
        if town.conflicts[conn] & held:
            continue
        held.add(conn)
        granted[who] = conn
    return granted


PATH_D = np.arange(1.0, LOOKAHEAD + LOOKAHEAD_STEP, LOOKAHEAD_STEP)
PATH_D.setflags(write=False)  # metres ahead of a car's centre at which it reads its path


def step_cars(
    table: LaneTable,
    cars: Cars,
    others_xy: np.ndarray,
    others_v: np.ndarray,
    others_half_length: np.ndarray,
    others_corridor: np.ndarray,
    grants: dict[int, int],
    dt: float,
    rng: np.random.Generator,
) -> Cars:
    """Advances the traffic cars by ``dt`` with IDM along their planned lanes.

    Args:
      others_xy etc.: (M, ...) non-car agents (the ego, pedestrians) that cars must not hit.
      grants: {car index: connector} granted this step.
    """
    if len(cars) == 0:
        return cars
    others_xy = np.asarray(others_xy, np.float64).reshape(-1, 2)
    x, y, _ = car_poses(table, cars)
    px, py, pk, _, _ = table.path_ahead(cars.lane, cars.s, cars.plan, PATH_D)
    gap, v_lead = nearest_leaders(
        px, py, PATH_D,
        np.concatenate([x, others_xy[:, 0]]),
        np.concatenate([y, others_xy[:, 1]]),
        np.concatenate([cars.v, others_v]),
        np.concatenate([cars.length / 2, others_half_length]),
        np.concatenate([np.full(len(cars), VEHICLE_CORRIDOR), others_corridor]),
        exclude_own_index=True,
    )
    return advance_cars(table, cars, gap, v_lead, pk, grants, dt, rng)


def advance_cars(
    table: LaneTable,
    cars: Cars,
    leader_gap: np.ndarray,
    leader_v: np.ndarray,
    path_k: np.ndarray,
    grants: dict[int, int],
    dt: float,
    rng: np.random.Generator,
) -> Cars:
    """The IDM step of :func:`step_cars` from what the cars see: ``leader_gap``, ``leader_v``
    (C,) from :func:`nearest_leaders` (distance of the leader's rear from the car's centre, m;
    its speed, m/s) and ``path_k`` (C, D) the curvature of their paths at ``PATH_D``."""
    c = len(cars)
    if c == 0:
        return cars
    granted = cars.granted
    if grants:
        granted = granted.copy()
        granted[list(grants)] = list(grants.values())
    d = PATH_D
    half_length = cars.length / 2
    # Stop at the stop line unless the next connector is granted ...
    on_road = ~table.is_connector[cars.lane]
    nxt = cars.plan[:, 0]
    # ... and at the end of a lane with nothing planned after it.
    must_stop = (on_road & (nxt >= 0) & (granted != nxt)) | (nxt < 0)
    stop_gap = table.length[cars.lane] - cars.s - half_length
    # curvature_speed, idm_accel towards the leader and the stop line, and the clamp, per car.
    v0 = kernels.idm_desired_speed(cars.desired_speed, path_k, d, LATERAL_ACCEL, 2.0)
    acc, v_new, ds = kernels.idm_step(
        cars.v, (cars.v / v0) ** 4, leader_gap - half_length, leader_v, must_stop, stop_gap,
        dt, 1.5, 2.0, 1.5, 2.5, 1.0, -8.0, 1.5,
    )
    s = cars.s + ds
    lane, plan = cars.lane, cars.plan
    # Lane changes at lane ends (at most two per step is plenty at 30 km/h).
    for change in range(2):
        over = (s > table.length[lane]) & (plan[:, 0] >= 0)
        if not over.any():
            break
        if change == 0:
            lane, plan = lane.copy(), plan.copy()
        idx = np.nonzero(over)[0]
        s[idx] -= table.length[lane[idx]]
        lane[idx] = plan[idx, 0]
        plan[idx, :-1] = plan[idx, 1:]
        plan[idx, -1] = _plan_next(table, plan[idx, -2], rng)
    s = np.minimum(s, table.length[lane])
    # Release junctions once a car is a few metres into its exit lane.
    # (left for another lane) and (on a connector, or a few metres into a road lane).
    release = (granted >= 0) & (lane != granted)
    release &= table.is_connector[lane] | (s > RELEASE_DISTANCE)
    granted = np.where(release, -1, granted)
    return frozen.replace(cars, lane=lane, s=s, v=v_new, a=acc, plan=plan, granted=granted)


def step_pedestrians(
    town: town_lib.Town,
    peds: Pedestrians,
    vehicles_xy: np.ndarray,
    vehicles_yaw: np.ndarray,
    vehicles_v: np.ndarray,
    dt: float,
    rng: np.random.Generator,
    *,
    cross_rate: float = 0.01,
) -> Pedestrians:
    """Walks pedestrians along sidewalks; some start crossing when no vehicle is close.

    A pedestrian crosses only mid-block (>= 12 m from the stop lines) and only when no vehicle
    is within 12 m and none within 45 m is heading towards the crossing point, so that drivers
    can always stop comfortably.

    Args:
      vehicles_xy, vehicles_yaw, vehicles_v: (V, ...) all vehicles (traffic and ego).
      cross_rate: probability per second that a walking pedestrian wants to cross.
    """
    p = len(peds)
    if p == 0:
        return peds
    cfg = town.config
    links = town.links
    length = _link_frames(town)[2][peds.link]
    lo = cfg.carriageway_half_width + 1.0
    walk = cfg.carriageway_half_width + cfg.sidewalk_width / 2
    margin = cfg.stop_offset + 12.0
    # Walking, crossing and who wants to cross (the draws, from NumPy's generator) per
    # pedestrian; the vehicle check below is rare (few draws pass).
    u, lateral, side, direction, crossing, want = kernels.pedestrian_walk(
        peds.u, peds.lateral, peds.side, peds.direction, peds.crossing, peds.speed, length,
        rng.random(p), dt, lo, walk, margin, cross_rate * dt,
    )
    if want.any() and len(vehicles_xy):
        a = town.nodes[links[peds.link, 0]]
        b = town.nodes[links[peds.link, 1]]
        d = (b - a) / length[:, None]
        cross_pt = a + d * u[:, None]
        heading = np.stack([np.cos(vehicles_yaw), np.sin(vehicles_yaw)], 1)
        for i in np.nonzero(want)[0]:
            rel = cross_pt[i] - vehicles_xy
            dist = np.hypot(rel[:, 0], rel[:, 1])
            towards = (rel * heading).sum(1) > 0.3 * dist
            if np.any(dist < 12.0) or np.any(towards & (dist < 45.0)):
                want[i] = False
    crossing = crossing | want
    return frozen.replace(
        peds, u=u, lateral=lateral, side=side, direction=direction, crossing=crossing
    )


def car_boxes(table: LaneTable, cars: Cars) -> np.ndarray:
    """(C, 7) Scene boxes of the traffic cars."""
    x, y, yaw = car_poses(table, cars)
    z = np.zeros_like(x)
    return np.stack([x, y, z, yaw, cars.length, cars.width, cars.height], 1)


PED_SIZE = (0.5, 0.6, 1.75)
PED_COLORS = np.array(
    [[180, 60, 60], [60, 60, 160], [60, 140, 60], [200, 160, 60], [90, 90, 90]], np.uint8
)


def pedestrian_boxes(town: town_lib.Town, peds: Pedestrians) -> tuple[np.ndarray, np.ndarray]:
    """(P, 7) Scene boxes and (P, 3) colours of the pedestrians."""
    x, y, yaw = pedestrian_poses(town, peds)
    n = len(x)
    boxes = np.stack(
        [
            x,
            y,
            np.zeros(n),
            yaw,
            np.full(n, PED_SIZE[0]),
            np.full(n, PED_SIZE[1]),
            np.full(n, PED_SIZE[2]),
        ],
        1,
    )
    colors = PED_COLORS[np.arange(n) % len(PED_COLORS)]
    return boxes, colors


def kinds(n_cars: int, n_peds: int) -> np.ndarray:
    return np.concatenate(
        [
            np.full(n_cars, scene_lib.KIND_CAR, np.int32),
            np.full(n_peds, scene_lib.KIND_PEDESTRIAN, np.int32),
        ]
    )
