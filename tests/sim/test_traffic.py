"""Traffic cars and pedestrians: IDM, leader detection, right of way, densities."""

import numpy as np
import pytest

from cict_jax.sim import town as town_lib
from cict_jax.sim import traffic
from cict_jax.sim import world as world_lib


@pytest.fixture(scope="module")
def town():
    return town_lib.generate_town(11)


def test_unknown_density_is_a_clear_error(town):
    with pytest.raises(ValueError, match="density.*'rush'"):
        traffic.check_density("rush")
    with pytest.raises(ValueError, match="density"):
        world_lib.WorldConfig(density="rush")


def test_idm_hand_worked_values():
    kw = dict(a_max=1.5, b=2.0, headway=1.5, s0=2.0)
    assert traffic.idm_accel(8.0, 8.0, np.inf, 0.0, **kw) == pytest.approx(0.0)
    assert traffic.idm_accel(0.0, 8.0, np.inf, 0.0, **kw) == pytest.approx(1.5)
    # v = 4, leader at the same speed 20 m ahead: s* = 2 + 4 * 1.5 = 8.
    expected = 1.5 * (1 - (4 / 8) ** 4 - (8 / 20) ** 2)
    assert traffic.idm_accel(4.0, 8.0, 20.0, 4.0, **kw) == pytest.approx(expected)


def test_leader_gaps_constructed_case():
    d = np.arange(1.0, 51.0)
    path_x, path_y = d[None], np.zeros((1, 50))
    agents = np.array([[20.0, 0.5], [10.0, 5.0], [30.0, -0.2]])  # on path, beside, on path
    gap, v = traffic.leader_gaps(
        path_x,
        path_y,
        d,
        agents,
        np.array([3.0, 0.0, 1.0]),
        np.array([2.0, 2.0, 2.0]),
        np.full(3, 2.0),
    )
    # Nearest path point to (20, 0.5) is x = 20; minus the agent's half length 2.
    assert gap[0] == pytest.approx(20.0 - 2.0)
    assert v[0] == 3.0


def test_leader_search_refuses_mismatched_shapes():
    """The compiled search reads without bounds checks, so shapes are checked first."""
    d = np.arange(1.0, 51.0)
    path_x, path_y = d[None], np.zeros((1, 50))
    agents = np.zeros(3), np.ones(3), np.zeros(3), np.full(3, 2.0), np.full(3, 2.0)
    with pytest.raises(ValueError, match="exclude expected shape \\(1, 3\\)"):
        traffic.nearest_leaders(path_x, path_y, d, *agents, exclude=np.zeros((3, 1), bool))
    with pytest.raises(ValueError, match="path_d"):
        traffic.nearest_leaders(path_x, path_y, d[:10], *agents)
    with pytest.raises(ValueError, match="path_d"):
        traffic.nearest_leaders(path_x, path_y, np.zeros((2, 50)), *agents)
    with pytest.raises(ValueError, match="length M"):
        traffic.nearest_leaders(path_x, path_y, d, *agents[:4], np.full(2, 2.0))


def test_densities_scale_the_number_of_agents(town):
    table = traffic.LaneTable(town)
    counts = {}
    for density in ("empty", "regular", "dense"):
        cars, peds = traffic.spawn(town, table, density, np.random.default_rng(0))
        counts[density] = (len(cars), len(peds))
    assert counts["empty"] == (0, 0)
    assert 0 < counts["regular"][0] < counts["dense"][0]
    assert 0 < counts["regular"][1] < counts["dense"][1]


def test_lane_table_pose_matches_lane_polylines(town):
    table = traffic.LaneTable(town)
    lane = town.lanes[5]
    k = len(lane.points) // 2
    x, y, yaw, _ = table.pose(np.array([5]), np.array([lane.s[k]]))
    np.testing.assert_allclose([x[0], y[0]], lane.points[k], atol=1e-9)
    assert yaw[0] == pytest.approx(lane.heading[k], abs=1e-6)


def test_dense_traffic_never_overlaps_and_keeps_moving(town):
    config = world_lib.WorldConfig(density="dense", pedestrian_cross_rate=0.05)
    state = world_lib.reset(town, 5, config)
    table = state.static.table
    moving, crossings = [], 0
    was_crossing = state.pedestrians.crossing
    for _ in range(250):
        control, state = world_lib.expert_control(state)
        state = world_lib.step(state, control)
        boxes = traffic.car_boxes(table, state.cars)
        for i in range(len(boxes)):
            assert not world_lib.boxes_overlap(boxes[i], boxes[i + 1 :]).any()
        moving.append(np.mean(state.cars.v > 0.5))
        crossings += int(np.sum(state.pedestrians.crossing & ~was_crossing))
        was_crossing = state.pedestrians.crossing
    assert np.mean(moving) > 0.6  # no gridlock at the junctions
    assert crossings > 0


def test_pedestrians_stay_on_sidewalks_unless_crossing(town):
    state = world_lib.reset(town, 2, world_lib.WorldConfig(density="dense"))
    cfg = town.config
    for _ in range(100):
        state = world_lib.step(state, world_lib.expert_control(state)[0])
        peds = state.pedestrians
        walking = ~peds.crossing
        lat = np.abs(peds.lateral[walking])
        assert np.all(lat > cfg.carriageway_half_width)
        assert np.all(lat < cfg.carriageway_half_width + cfg.sidewalk_width)
