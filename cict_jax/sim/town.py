"""Seeded town generator: a grid of blocks with two-lane roads, intersections, sidewalks,
buildings, parked cars, and the lane graph that routing and traffic drive on.

Layout (right-hand traffic, world frame x east, y north, metres):

- Intersections are the nodes of a grid whose spacings (the block sizes, centreline to
  centreline) are drawn from ``[block_min, block_max]``. Some links are removed for variety
  (T junctions, corners, parks) while every node keeps at least two links and the road graph
  stays connected.
- A road across a link: two driving lanes of ``lane_width`` (one per direction), a parking strip
  of ``parking_width`` along each kerb, then a sidewalk of ``sidewalk_width``; buildings stand
  ``building_setback`` further back.
- The lane graph has one *road lane* per direction of every link (its centre ``lane_width / 2``
  right of the road centreline, from stop line to stop line, ``stop_offset`` metres from the
  intersection centres) and one *connector* for every allowed manoeuvre through an intersection
  (straight, left, right; no U-turns). Turn connectors are smooth: their curvature rises from
  zero and falls back to zero (a sin^2 ramp and a constant middle), so a vehicle that follows
  them has continuous steering and bounded lateral jerk.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from cict_jax.sim import scene as scene_lib

# Lane kinds.
ROAD = "road"
STRAIGHT = "straight"
LEFT = "left"
RIGHT = "right"

SAMPLE_SPACING = 0.5  # metres between lane polyline points


@dataclasses.dataclass(frozen=True)
class TownConfig:
    """Parameters of the town generator (metres unless stated).

    Attributes:
      num_blocks_x, num_blocks_y: blocks along x and y (the grid has one more node each way).
      block_min, block_max: range of block sizes, centreline to centreline.
      link_removal: fraction of grid links to try to remove (connectivity is kept).
      lane_width: driving lane width (one lane per direction).
      parking_width: kerbside parking strip width on each side.
      sidewalk_width: sidewalk width beyond the kerb.
      building_setback: (min, max) distance from the back of the sidewalk to a building.
      stop_offset: distance from an intersection centre to the stop lines.
      parked_car_probability: probability that a kerbside parking slot holds a car.
      texture_resolution: metres per pixel of the ground texture.
      randomize_colors: draw the ground palette with small random colour/brightness changes.
    """

    num_blocks_x: int = 4
    num_blocks_y: int = 3
    block_min: float = 50.0
    block_max: float = 120.0
    link_removal: float = 0.15
    lane_width: float = 3.5
    parking_width: float = 2.0
    sidewalk_width: float = 3.0
    building_setback: tuple[float, float] = (1.0, 4.0)
    stop_offset: float = 10.0
    parked_car_probability: float = 0.3
    texture_resolution: float = 0.15
    randomize_colors: bool = True

    def __post_init__(self) -> None:
        _check_range("num_blocks_x", self.num_blocks_x, 1, 12, integer=True)
        _check_range("num_blocks_y", self.num_blocks_y, 1, 12, integer=True)
        if self.num_blocks_x * self.num_blocks_y < 2:
            raise ValueError(
                "TownConfig: num_blocks_x * num_blocks_y must be >= 2 (a town needs at least "
                f"one junction); got {self.num_blocks_x} x {self.num_blocks_y}"
            )
        _check_range("block_min", self.block_min, 50.0, 120.0)
        _check_range("block_max", self.block_max, 50.0, 120.0)
        if self.block_min > self.block_max:
            raise ValueError(
                f"TownConfig.block_min ({self.block_min}) must be <= block_max ({self.block_max})"
            )
        _check_range("link_removal", self.link_removal, 0.0, 0.5)
        _check_range("lane_width", self.lane_width, 2.5, 5.0)
        _check_range("parking_width", self.parking_width, 1.8, 3.0)
        _check_range("sidewalk_width", self.sidewalk_width, 1.5, 6.0)
        lo, hi = self.building_setback
        if not 0.0 <= lo <= hi <= 20.0:
            raise ValueError(
                "TownConfig.building_setback: expected (min, max) with 0 <= min <= max <= 20 m, "
                f"got {self.building_setback}"
            )
        min_stop = self.carriageway_half_width + 1.0
        _check_range("stop_offset", self.stop_offset, min_stop, 20.0)
        _check_range("parked_car_probability", self.parked_car_probability, 0.0, 1.0)
        _check_range("texture_resolution", self.texture_resolution, 0.05, 0.5)

    @property
    def carriageway_half_width(self) -> float:
        """Road centreline to kerb: one lane plus the parking strip."""
        return self.lane_width + self.parking_width


def _check_range(name: str, value, lo, hi, *, integer: bool = False) -> None:
    if integer and (not isinstance(value, (int, np.integer)) or isinstance(value, bool)):
        raise ValueError(f"TownConfig.{name}: expected an integer in [{lo}, {hi}], got {value!r}")
    if not lo <= value <= hi:
        raise ValueError(f"TownConfig.{name}: expected a value in [{lo}, {hi}], got {value!r}")


@dataclasses.dataclass(frozen=True)
class Lane:
    """One lane centre polyline of the lane graph.

    Attributes:
      points: (M, 2) float64 world metres, in driving direction, ~``SAMPLE_SPACING`` apart.
      s: (M,) arc length from the first point, metres.
      heading: (M,) radians, direction of travel.
      curvature: (M,) 1/m, positive to the left.
      kind: ``ROAD`` or a connector kind (``STRAIGHT``, ``LEFT``, ``RIGHT``).
      link: (a, b) node indices: the road's link for road lanes, (entry, exit) road lane ids
        for connectors.
      node: the intersection node of a connector, -1 for road lanes.
      successors: lane ids that may follow this one.
    """

    points: np.ndarray
    s: np.ndarray
    heading: np.ndarray
    curvature: np.ndarray
    kind: str
    link: tuple[int, int]
    node: int
    successors: tuple[int, ...]

    @property
    def length(self) -> float:
        return float(self.s[-1])


@dataclasses.dataclass(frozen=True)
class Town:
    """A generated town: road network, lane graph, static boxes and ground texture.

    Attributes:
      config: the generator parameters.
      seed: the generator seed.
      nodes: (N, 2) intersection centres, world metres.
      links: (E, 2) int node pairs (a < b) of the roads that exist.
      lanes: the lane graph (road lanes first, then connectors).
      road_lane_of_link: {(a, b): lane id} for the directed road lane from a to b.
      conflicts: {connector id: frozenset of connector ids of the same node whose paths cross
        or merge}; used by the intersection right-of-way.
      static_boxes, static_colors, static_kinds: buildings and parked cars in ``Scene`` form.
      ground: the bird's-eye ground texture.
    """

    config: TownConfig
    seed: int
    nodes: np.ndarray
    links: np.ndarray
    lanes: tuple[Lane, ...]
    road_lane_of_link: dict
    conflicts: dict
    static_boxes: np.ndarray
    static_colors: np.ndarray
    static_kinds: np.ndarray
    ground: scene_lib.GroundTexture

    @property
    def road_lanes(self) -> list[int]:
        return [i for i, lane in enumerate(self.lanes) if lane.kind == ROAD]

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the road network, metres."""
        lo, hi = self.nodes.min(0), self.nodes.max(0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def polyline_lane(points: np.ndarray, kind: str, link, node: int, successors=()) -> Lane:
    """A :class:`Lane` from its polyline (heading and curvature by finite differences)."""
    points = np.asarray(points, np.float64)
    seg = np.diff(points, axis=0)
    seglen = np.hypot(seg[:, 0], seg[:, 1])
    s = np.concatenate([[0.0], np.cumsum(seglen)])
    heading_seg = np.arctan2(seg[:, 1], seg[:, 0])
    heading = np.concatenate([heading_seg, heading_seg[-1:]])
    heading[1:-1] = _mean_angle(heading_seg[:-1], heading_seg[1:])
    dh = np.diff(np.unwrap(heading))
    ds = np.maximum(np.diff(s), 1e-9)
    k_mid = dh / ds
    curvature = np.concatenate([k_mid[:1], 0.5 * (k_mid[:-1] + k_mid[1:]), k_mid[-1:]])
    return Lane(points, s, heading, curvature, kind, tuple(link), node, tuple(successors))


def _mean_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.arctan2(np.sin(a) + np.sin(b), np.cos(a) + np.cos(b))


@functools.lru_cache(maxsize=8)
def _unit_turn(ramp_fraction: float = 0.4, n: int = 2001) -> tuple[np.ndarray, np.ndarray]:
    """A left 90-degree turn of unit length whose curvature ramps smoothly from and to zero.

    Returns (points (n, 2), curvature (n,)) for arc length u in [0, 1]; by symmetry the end
    point has x == y.
    """
    u = np.linspace(0.0, 1.0, n)
    f = ramp_fraction
    w = np.ones_like(u)
    w[u < f] = np.sin(np.pi * u[u < f] / (2 * f)) ** 2
    w[u > 1 - f] = np.sin(np.pi * (1 - u[u > 1 - f]) / (2 * f)) ** 2
    k = w * (np.pi / 2) / np.trapezoid(w, u)
    dtheta = 0.5 * (k[1:] + k[:-1]) * np.diff(u)
    theta = np.concatenate([[0.0], np.cumsum(dtheta)])
    dx = 0.5 * (np.cos(theta[1:]) + np.cos(theta[:-1])) * np.diff(u)
    dy = 0.5 * (np.sin(theta[1:]) + np.sin(theta[:-1])) * np.diff(u)
    pts = np.stack(
        [np.concatenate([[0.0], np.cumsum(dx)]), np.concatenate([[0.0], np.cumsum(dy)])], 1
    )
    return pts, k


def turn_polyline(start: np.ndarray, direction: np.ndarray, leg: float, left: bool) -> np.ndarray:
    """Points of a smooth 90-degree turn that starts at ``start`` heading ``direction`` and ends
    ``leg`` metres further along ``direction`` and ``leg`` metres to the side (left or right)."""
    pts, _ = _unit_turn()
    scale = leg / pts[-1, 0]
    length = scale
    m = max(2, int(np.ceil(length * np.pi / 2 / SAMPLE_SPACING)) + 1)
    idx = np.linspace(0, len(pts) - 1, m).round().astype(int)
    local = pts[idx] * scale
    if not left:
        local = local * np.array([1.0, -1.0])
    d = direction / np.linalg.norm(direction)
    n = np.array([-d[1], d[0]])
    return start + local[:, :1] * d + local[:, 1:] * n


def _straight(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    m = max(2, int(np.ceil(np.linalg.norm(b - a) / SAMPLE_SPACING)) + 1)
    t = np.linspace(0.0, 1.0, m)[:, None]
    return a + t * (b - a)


def _grid_links(nx: int, ny: int) -> list[tuple[int, int]]:
    links = []
    for j in range(ny):
        for i in range(nx):
            n = j * nx + i
            if i + 1 < nx:
                links.append((n, n + 1))
            if j + 1 < ny:
                links.append((n, n + nx))
    return links


def _connected(num_nodes: int, links: list[tuple[int, int]]) -> bool:
    adj = [[] for _ in range(num_nodes)]
    for a, b in links:
        adj[a].append(b)
        adj[b].append(a)
    seen, stack = {0}, [0]
    while stack:
        for m in adj[stack.pop()]:
            if m not in seen:
                seen.add(m)
                stack.append(m)
    return len(seen) == num_nodes


def _remove_links(rng, num_nodes, links, fraction):
    links = list(links)
    target = int(round(fraction * len(links)))
    degree = np.zeros(num_nodes, int)
    for a, b in links:
        degree[a] += 1
        degree[b] += 1
    removed = 0
    for k in rng.permutation(len(links)):
        if removed >= target:
            break
        a, b = links[k] if links[k] is not None else (None, None)
        if a is None or degree[a] <= 2 or degree[b] <= 2:
            continue
        trial = [lk for lk in links if lk is not None and lk != (a, b)]
        if _connected(num_nodes, trial):
            links[k] = None
            degree[a] -= 1
            degree[b] -= 1
            removed += 1
    return [lk for lk in links if lk is not None]


def generate_town(seed: int, config: TownConfig | None = None) -> Town:
    """Generates a town deterministically from ``seed``.

    Args:
      seed: non-negative integer; different seeds give different towns.
      config: generator parameters (defaults: a 4 x 3 block town).
    Returns:
      The :class:`Town`.
    """
    config = config or TownConfig()
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"generate_town: seed must be a non-negative integer, got {seed!r}")
    rng = np.random.default_rng([int(seed), 7001])
    nx, ny = config.num_blocks_x + 1, config.num_blocks_y + 1
    xs = np.concatenate([[0.0], np.cumsum(rng.uniform(config.block_min, config.block_max, nx - 1))])
    ys = np.concatenate([[0.0], np.cumsum(rng.uniform(config.block_min, config.block_max, ny - 1))])
    gx, gy = np.meshgrid(xs, ys)
    nodes = np.stack([gx.ravel(), gy.ravel()], 1)
    links = _remove_links(rng, len(nodes), _grid_links(nx, ny), config.link_removal)
    lanes, road_lane_of_link, conflicts = _lane_graph(nodes, links, config)
    boxes, colors, kinds = _static_boxes(
        rng, nodes, links, xs, ys, lanes, road_lane_of_link, config
    )
    from cict_jax.sim import ground as ground_lib

    texture = ground_lib.render_ground(nodes, links, config, rng)
    return Town(
        config=config,
        seed=int(seed),
        nodes=nodes,
        links=np.asarray(links, np.int64).reshape(-1, 2),
        lanes=tuple(lanes),
        road_lane_of_link=road_lane_of_link,
        conflicts=conflicts,
        static_boxes=boxes,
        static_colors=colors,
        static_kinds=kinds,
        ground=texture,
    )


def _lane_graph(nodes, links, config):
    half = config.lane_width / 2
    stop = config.stop_offset
    raw = []  # (points, kind, link, node)
    road_lane_of_link = {}
    for a, b in links:
        for u, v in ((a, b), (b, a)):
            d = nodes[v] - nodes[u]
            d = d / np.linalg.norm(d)
            right = np.array([d[1], -d[0]])
            p0 = nodes[u] + d * stop + right * half
            p1 = nodes[v] - d * stop + right * half
            road_lane_of_link[(u, v)] = len(raw)
            raw.append((_straight(p0, p1), ROAD, (u, v), -1))
    num_road = len(raw)
    succ = [[] for _ in range(num_road)]
    connector_node = {}
    for (u, v), lin in list(road_lane_of_link.items()):
        d_in = nodes[v] - nodes[u]
        d_in = d_in / np.linalg.norm(d_in)
        for (v2, w), lout in road_lane_of_link.items():
            if v2 != v or w == u:
                continue
            d_out = nodes[w] - nodes[v]
            d_out = d_out / np.linalg.norm(d_out)
            cross = d_in[0] * d_out[1] - d_in[1] * d_out[0]
            start = raw[lin][0][-1]
            end = raw[lout][0][0]
            if abs(cross) < 1e-6:
                pts, kind = _straight(start, end), STRAIGHT
            elif cross > 0:
                pts, kind = turn_polyline(start, d_in, stop + half, left=True), LEFT
            else:
                pts, kind = turn_polyline(start, d_in, stop - half, left=False), RIGHT
            pts[-1] = end
            cid = len(raw)
            raw.append((pts, kind, (lin, lout), v))
            succ.append([lout])
            succ[lin].append(cid)
            connector_node[cid] = v
    lanes = [
        polyline_lane(pts, kind, link, node, successors=succ[i])
        for i, (pts, kind, link, node) in enumerate(raw)
    ]
    conflicts = {}
    for cid, v in connector_node.items():
        others = set()
        for oid, ov in connector_node.items():
            if oid == cid or ov != v:
                continue
            if lanes[oid].link[0] == lanes[cid].link[0]:
                continue  # same entry lane: ordered by car following, not by right of way
            if lanes[oid].link[1] == lanes[cid].link[1] or _paths_close(
                lanes[cid].points, lanes[oid].points, 2.5
            ):
                others.add(oid)
        conflicts[cid] = frozenset(others)
    return lanes, road_lane_of_link, conflicts


def _paths_close(p: np.ndarray, q: np.ndarray, distance: float) -> bool:
    d2 = ((p[:, None, :] - q[None, :, :]) ** 2).sum(-1)
    return bool(d2.min() < distance**2)


def _static_boxes(rng, nodes, links, xs, ys, lanes, road_lane_of_link, config):
    """Buildings around every block and parked cars in the kerbside parking strips."""
    boxes, colors, kinds = [], [], []
    # Buildings: fill the inner perimeter of every grid cell.
    inset = config.carriageway_half_width + config.sidewalk_width
    for j in range(len(ys) - 1):
        for i in range(len(xs) - 1):
            setback = rng.uniform(*config.building_setback)
            x0, x1 = xs[i] + inset + setback, xs[i + 1] - inset - setback
            y0, y1 = ys[j] + inset + setback, ys[j + 1] - inset - setback
            if x1 - x0 < 8 or y1 - y0 < 8:
                continue
            for b in _block_buildings(rng, x0, y0, x1, y1):
                boxes.append(b)
                colors.append(_building_color(rng))
                kinds.append(scene_lib.KIND_BUILDING)
    # Parked cars: slots along the kerb of every road lane, away from intersections.
    offset = config.lane_width + config.parking_width / 2
    for (u, v), lid in road_lane_of_link.items():
        lane = lanes[lid]
        d = nodes[v] - nodes[u]
        d = d / np.linalg.norm(d)
        right = np.array([d[1], -d[0]])
        centre_line = nodes[u] + d * (np.dot(lane.points[0] - nodes[u], d))
        length = lane.length
        for s in np.arange(6.0, length - 6.0, 6.5):
            if rng.random() >= config.parked_car_probability:
                continue
            car_len = rng.uniform(4.0, 4.9)
            c = (
                centre_line
                + d * (s + rng.uniform(-0.4, 0.4))
                + right * (offset + rng.uniform(-0.15, 0.15))
            )
            yaw = np.arctan2(d[1], d[0]) + rng.uniform(-0.04, 0.04)
            boxes.append(
                [c[0], c[1], 0.0, yaw, car_len, rng.uniform(1.75, 1.95), rng.uniform(1.4, 1.7)]
            )
            colors.append(_car_color(rng))
            kinds.append(scene_lib.KIND_PARKED_CAR)
    if not boxes:
        return np.zeros((0, 7)), np.zeros((0, 3), np.uint8), np.zeros((0,), np.int32)
    return np.asarray(boxes, np.float64), np.asarray(colors, np.uint8), np.asarray(kinds, np.int32)


def _block_buildings(rng, x0, y0, x1, y1):
    """Buildings along the four sides of the rectangle [x0, x1] x [y0, y1], facing out."""
    out = []
    depth_s = min(rng.uniform(8, 16), (y1 - y0) / 2)
    # South and north rows span the full width; west and east rows fill between them.
    for y_face, sign in ((y0, 1.0), (y1, -1.0)):
        x = x0
        while x < x1 - 5:
            front = min(rng.uniform(10, 26), x1 - x)
            if rng.random() > 0.15:
                depth = depth_s * rng.uniform(0.8, 1.0)
                cy = y_face + sign * depth / 2
                out.append([x + front / 2, cy, 0.0, 0.0, front, depth, rng.uniform(5, 24)])
            x += front + rng.uniform(0.0, 3.0)
    depth_w = min(rng.uniform(8, 16), (x1 - x0) / 2)
    for x_face, sign in ((x0, 1.0), (x1, -1.0)):
        y = y0 + depth_s + 1.0
        while y < y1 - depth_s - 6:
            front = min(rng.uniform(10, 26), y1 - depth_s - 1.0 - y)
            if rng.random() > 0.15:
                depth = depth_w * rng.uniform(0.8, 1.0)
                cx = x_face + sign * depth / 2
                out.append([cx, y + front / 2, 0.0, 0.0, depth, front, rng.uniform(5, 24)])
            y += front + rng.uniform(0.0, 3.0)
    return out


def _building_color(rng) -> list[int]:
    base = rng.choice(
        np.array(
            [
                [176, 160, 140],
                [150, 150, 155],
                [190, 120, 100],
                [210, 200, 170],
                [120, 110, 100],
                [160, 175, 190],
            ]
        )
    )
    return list(np.clip(base + rng.integers(-20, 21, 3), 0, 255).astype(int))


def _car_color(rng) -> list[int]:
    base = rng.choice(
        np.array(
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
    )
    return list(np.clip(base + rng.integers(-15, 16, 3), 0, 255).astype(int))
