"""The expert driver: never collides, stays in lane, drives smoothly, stops when it must."""

import dataclasses

import numpy as np
import pytest

from cict_jax.sim import expert as expert_lib
from cict_jax.sim import town as town_lib
from cict_jax.sim import traffic
from cict_jax.sim import vehicle as vehicle_lib
from cict_jax.sim import world as world_lib

DT = 0.1


def _drive(state, steps):
    log = {"v": [], "a": [], "lat": [], "offset": [], "collided": [], "departed": []}
    for _ in range(steps):
        control, state = world_lib.expert_control(state)
        state = world_lib.step(state, control)
        log["v"].append(float(state.ego.v))
        log["a"].append(state.ego_accel)
        kappa = np.tan(state.ego_steer) / vehicle_lib.WHEELBASE
        log["lat"].append(float(state.ego.v) ** 2 * kappa)
        log["offset"].append(world_lib.route_offset(state))
        log["collided"].append(world_lib.collided(state))
        log["departed"].append(world_lib.lane_departure(state))
        if world_lib.route_completed(state):
            break
    return state, {k: np.array(v) for k, v in log.items()}


@pytest.mark.parametrize(
    "town_seed, world_seed, density, steps",
    [(21, 0, "regular", 700), (22, 1, "regular", 700), (23, 2, "dense", 450)],
)
def test_expert_is_safe_in_lane_and_comfortable(town_seed, world_seed, density, steps):
    town = town_lib.generate_town(town_seed)
    state = world_lib.reset(town, world_seed, world_lib.WorldConfig(density=density))
    state, log = _drive(state, steps)
    assert not log["collided"].any()
    assert not log["departed"].any()
    assert np.abs(log["offset"]).max() < 0.8
    assert log["v"].max() <= expert_lib.SPEED_LIMIT + 1e-6
    assert log["a"].max() <= expert_lib.MAX_ACCEL + 1e-6
    assert log["a"].min() >= -expert_lib.MAX_DECEL - 1e-6
    jerk = np.diff(log["a"]) / DT
    assert np.abs(jerk).max() <= expert_lib.MAX_JERK + 1e-6
    assert np.abs(log["lat"]).max() <= expert_lib.MAX_LATERAL_ACCEL
    assert state.expert.emergencies == 0
    assert state.route_s > 150.0  # it made progress


def test_drivers_differ_between_drives():
    town = town_lib.generate_town(21)
    a = world_lib.reset(town, 0).static.driver
    b = world_lib.reset(town, 1).static.driver
    assert a != b
    assert 0.8 * expert_lib.SPEED_LIMIT <= a.desired_speed <= expert_lib.SPEED_LIMIT


def _ego_lane_frame(state):
    """Road link, unit direction and start node of the ego's first road lane."""
    st = state.static
    lane = st.town.lanes[st.route.lanes[0]]
    a, b = lane.link
    d = st.town.nodes[b] - st.town.nodes[a]
    length = np.linalg.norm(d)
    link = int(np.nonzero((st.town.links == sorted((a, b))).all(1))[0][0])
    forward = st.town.links[link, 0] == a
    return link, forward, length


def _long_first_lane_world(town, density="empty"):
    for seed in range(50):
        state = world_lib.reset(town, seed, world_lib.WorldConfig(density=density))
        if state.static.town.lanes[state.static.route.lanes[0]].length > 70:
            return state
    raise AssertionError("no route starting on a long lane")


def test_stops_for_a_pedestrian_standing_in_its_lane():
    town = town_lib.generate_town(21)
    state = _long_first_lane_world(town)
    link, forward, _ = _ego_lane_frame(state)
    start_u = town.config.stop_offset + world_lib.EGO_START_S
    u = (
        start_u + 45.0
        if forward
        else np.linalg.norm(town.nodes[town.links[link, 1]] - town.nodes[town.links[link, 0]])
        - start_u
        - 45.0
    )
    lateral = -town.config.lane_width / 2 if forward else town.config.lane_width / 2
    peds = traffic.Pedestrians(
        link=np.array([link]),
        u=np.array([u]),
        side=np.array([1.0]),
        lateral=np.array([lateral]),
        speed=np.array([0.0]),
        direction=np.array([1.0]),
        crossing=np.array([True]),
    )
    state = dataclasses.replace(state, pedestrians=peds)
    state, log = _drive(state, 300)
    assert not log["collided"].any()
    assert log["v"][-20:].max() < 0.05  # standing
    px, py, _ = traffic.pedestrian_poses(town, peds)
    front = world_lib.ego_box(state)
    gap = np.hypot(px[0] - front[0], py[0] - front[1]) - front[4] / 2
    assert 0.3 < gap < 8.0
    assert log["a"].min() >= -expert_lib.MAX_DECEL - 1e-6


def test_queues_behind_a_stopped_car():
    town = town_lib.generate_town(21)
    state = _long_first_lane_world(town)
    st = state.static
    lane_id = st.route.lanes[0]
    s_car = st.table.length[lane_id] - 4.0
    cars = traffic.Cars(
        lane=np.array([lane_id]),
        s=np.array([s_car]),
        v=np.zeros(1),
        a=np.zeros(1),
        plan=np.array([[-1, -1, -1]]),
        granted=np.array([-1]),
        desired_speed=np.zeros(1),
        length=np.array([4.5]),
        width=np.array([1.8]),
        height=np.array([1.5]),
        color=np.zeros((1, 3), np.uint8),
    )
    state = dataclasses.replace(state, cars=cars)
    state, log = _drive(state, 300)
    assert not log["collided"].any()
    assert log["v"][-10:].max() < 0.05
    x, y, _ = traffic.car_poses(st.table, state.cars)
    box = world_lib.ego_box(state)
    gap = np.hypot(x[0] - box[0], y[0] - box[1]) - 4.5 / 2 - box[4] / 2
    assert st.driver.min_gap * 0.5 < gap < st.driver.min_gap + 3.0
