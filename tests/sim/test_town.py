"""Town generator: determinism, layout invariants, lane graph, parameter errors."""

import numpy as np
import pytest

from cict_jax.sim import routing
from cict_jax.sim import town as town_lib


@pytest.fixture(scope="module")
def town():
    return town_lib.generate_town(3)


def test_same_seed_same_town_different_seed_different_town(town):
    again = town_lib.generate_town(3)
    np.testing.assert_array_equal(again.nodes, town.nodes)
    np.testing.assert_array_equal(again.static_boxes, town.static_boxes)
    np.testing.assert_array_equal(again.ground.image, town.ground.image)
    other = town_lib.generate_town(4)
    assert other.nodes.shape != town.nodes.shape or not np.allclose(other.nodes, town.nodes)


def test_block_sizes_and_degrees(town):
    cfg = town.config
    xs, ys = np.unique(town.nodes[:, 0]), np.unique(town.nodes[:, 1])
    assert len(xs) == cfg.num_blocks_x + 1 and len(ys) == cfg.num_blocks_y + 1
    for d in (np.diff(xs), np.diff(ys)):
        assert np.all((d >= cfg.block_min) & (d <= cfg.block_max))
    degree = np.bincount(town.links.ravel(), minlength=len(town.nodes))
    assert degree.min() >= 2
    # Some junctions are T junctions (3 links) after link removal, some are 4-way.
    assert (degree == 3).any() and (degree == 4).any()


def _reachable(town, start, forward=True):
    succ = [lane.successors for lane in town.lanes]
    if not forward:
        pred = [[] for _ in town.lanes]
        for i, s in enumerate(succ):
            for j in s:
                pred[j].append(i)
        succ = pred
    seen, stack = {start}, [start]
    while stack:
        for j in succ[stack.pop()]:
            if j not in seen:
                seen.add(j)
                stack.append(j)
    return seen


def test_lane_graph_strongly_connected(town):
    everything = set(range(len(town.lanes)))
    assert _reachable(town, 0) == everything
    assert _reachable(town, 0, forward=False) == everything


def test_road_lanes_right_of_centreline(town):
    cfg = town.config
    for (a, b), lid in town.road_lane_of_link.items():
        lane = town.lanes[lid]
        d = town.nodes[b] - town.nodes[a]
        d /= np.linalg.norm(d)
        rel = lane.points - town.nodes[a]
        left_offset = d[0] * rel[:, 1] - d[1] * rel[:, 0]
        np.testing.assert_allclose(left_offset, -cfg.lane_width / 2, atol=1e-9)
        np.testing.assert_allclose(
            lane.points[0],
            town.nodes[a] + d * cfg.stop_offset + np.array([d[1], -d[0]]) * cfg.lane_width / 2,
            atol=1e-9,
        )


def test_turn_connectors_are_smooth_quarter_turns(town):
    for lane in town.lanes:
        if lane.kind in (town_lib.LEFT, town_lib.RIGHT):
            turn = np.unwrap(lane.heading)
            total = turn[-1] - turn[0]
            expected = np.pi / 2 if lane.kind == town_lib.LEFT else -np.pi / 2
            assert abs(total - expected) < 0.05
            # Curvature starts and ends near zero: no steering jump entering or leaving.
            assert abs(lane.curvature[0]) < 0.03 and abs(lane.curvature[-1]) < 0.03
            assert np.abs(lane.curvature).max() < 0.25
            # Successor starts where the connector ends.
            nxt = town.lanes[lane.successors[0]]
            np.testing.assert_allclose(nxt.points[0], lane.points[-1], atol=1e-9)


def _distance_to_segments(points, a, b):
    ab = b - a
    t = np.clip(((points[:, None] - a) * ab).sum(-1) / (ab**2).sum(-1), 0, 1)
    foot = a + t[..., None] * ab
    return np.linalg.norm(points[:, None] - foot, axis=-1).min(1)


def test_buildings_off_the_road_parked_cars_in_the_parking_strip(town):
    from cict_jax.sim import scene as scene_lib

    cfg = town.config
    a, b = town.nodes[town.links[:, 0]], town.nodes[town.links[:, 1]]
    boxes, kinds = town.static_boxes, town.static_kinds
    buildings = boxes[kinds == scene_lib.KIND_BUILDING]
    parked = boxes[kinds == scene_lib.KIND_PARKED_CAR]
    assert len(buildings) > 10 and len(parked) > 5
    corners = []
    for bx in buildings:
        c, s = np.cos(bx[3]), np.sin(bx[3])
        for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1)):
            corners.append(
                bx[:2]
                + [sx * bx[4] / 2 * c - sy * bx[5] / 2 * s, sx * bx[4] / 2 * s + sy * bx[5] / 2 * c]
            )
    d = _distance_to_segments(np.array(corners), a, b)
    assert d.min() >= cfg.carriageway_half_width + cfg.sidewalk_width - 1e-6
    d_park = _distance_to_segments(parked[:, :2], a, b)
    lo = cfg.lane_width + parked[:, 5].max() / 2 - 0.3
    assert np.all((d_park > lo) & (d_park < cfg.carriageway_half_width))


def test_ground_texture_asphalt_on_roads_grass_far_away(town):
    g = town.ground

    def pixel(xy):
        c = np.round((np.asarray(xy) - g.origin) / g.resolution).astype(int)
        return g.image[c[1], c[0]].astype(int)

    lane = town.lanes[town.road_lanes[0]]
    road_px = pixel(lane.points[len(lane.points) // 3])
    grass_px = pixel(np.array(g.origin) + 3.0)  # in the margin around the network
    assert road_px.std() < 12 and road_px.mean() < 110  # grey asphalt
    assert grass_px[1] > grass_px[0] and grass_px[1] > grass_px[2]  # green


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"block_min": 30.0}, "block_min"),
        ({"block_max": 200.0}, "block_max"),
        ({"block_min": 110.0, "block_max": 60.0}, "block_min"),
        ({"num_blocks_x": 1, "num_blocks_y": 1}, "num_blocks_x * num_blocks_y"),
        ({"num_blocks_x": 0}, "num_blocks_x"),
        ({"num_blocks_y": 2.5}, "num_blocks_y"),
        ({"link_removal": 0.9}, "link_removal"),
        ({"stop_offset": 3.0}, "stop_offset"),
        ({"building_setback": (5.0, 1.0)}, "building_setback"),
    ],
)
def test_impossible_parameters_raise_naming_the_parameter(kwargs, name):
    with pytest.raises(ValueError, match=name.replace("*", r"\*")):
        town_lib.TownConfig(**kwargs)


def test_bad_seed():
    with pytest.raises(ValueError, match="seed"):
        town_lib.generate_town(-1)


def test_astar_is_shortest_and_commands_follow_manoeuvres(town):
    import heapq

    rng = np.random.default_rng(0)
    road = town.road_lanes
    for _ in range(5):
        s, g = (int(v) for v in rng.choice(road, 2, replace=False))
        path = routing.astar(town, s, g)
        cost = sum(town.lanes[i].length for i in path[:-1])
        # Independent Dijkstra on the same costs.
        dist, heap = {s: 0.0}, [(0.0, s)]
        while heap:
            d, u = heapq.heappop(heap)
            if d > dist[u]:
                continue
            for v in town.lanes[u].successors:
                nd = d + town.lanes[u].length
                if nd < dist.get(v, np.inf):
                    dist[v] = nd
                    heapq.heappush(heap, (nd, v))
        assert cost == pytest.approx(dist[g])
        route = routing.make_route(town, path)
        for k, lid in enumerate(path):
            kind = town.lanes[lid].kind
            on = route.commands[route.lane_index == k]
            expected = {"left": 0, "straight": 1, "right": 2, "road": None}[kind]
            if expected is not None:
                assert np.all(on == expected)
    with pytest.raises(ValueError, match="start_lane"):
        routing.astar(town, -1, 0)
