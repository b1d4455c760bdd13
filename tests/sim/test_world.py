"""The steppable world: determinism, purity, scene contents and the closed-loop checks."""

import dataclasses

import cv2
import numpy as np
import pytest

from cict_jax.sim import expert as expert_lib
from cict_jax.sim import scene as scene_lib
from cict_jax.sim import town as town_lib
from cict_jax.sim import vehicle as vehicle_lib
from cict_jax.sim import world as world_lib
from cict_jax.sim.lidar import LidarConfig

SENSOR = np.array(LidarConfig().position)  # LiDAR origin in the ego frame


@pytest.fixture(scope="module")
def town():
    return town_lib.generate_town(31)


def _run(state, steps):
    poses = []
    for _ in range(steps):
        control, state = world_lib.expert_control(state)
        state = world_lib.step(state, control)
        poses.append(state.ego_pose)
    return state, np.array(poses)


def test_same_seed_same_run_different_seed_different_run(town):
    config = world_lib.WorldConfig(density="regular")
    a, pa = _run(world_lib.reset(town, 4, config), 80)
    b, pb = _run(world_lib.reset(town, 4, config), 80)
    np.testing.assert_array_equal(pa, pb)
    np.testing.assert_array_equal(a.cars.s, b.cars.s)
    np.testing.assert_array_equal(a.pedestrians.u, b.pedestrians.u)
    c, pc = _run(world_lib.reset(town, 5, config), 80)
    assert not np.allclose(pa[-1], pc[-1])


def test_step_does_not_modify_its_input(town):
    state = world_lib.reset(town, 0)
    before = (state.cars.s.copy(), state.pedestrians.u.copy(), state.ego_pose.copy())
    world_lib.step(state, expert_lib.Control(steer=0.1, accel=1.0))
    np.testing.assert_array_equal(state.cars.s, before[0])
    np.testing.assert_array_equal(state.pedestrians.u, before[1])
    np.testing.assert_array_equal(state.ego_pose, before[2])
    assert state.step_index == 0


def test_ego_follows_the_bicycle_model_under_a_given_control(town):
    state = world_lib.reset(town, 0, world_lib.WorldConfig(density="empty"))
    ego = dataclasses.replace(state.ego, v=5.0)
    state = dataclasses.replace(state, ego=ego)
    nxt = world_lib.step(state, expert_lib.Control(steer=0.2, accel=-1.0), dt=0.2)
    want = vehicle_lib.step(ego, 0.2, -1.0, 0.2, state.static.config.vehicle)
    np.testing.assert_allclose(nxt.ego_pose, [want.x, want.y, want.yaw])
    assert nxt.time == pytest.approx(0.2)
    assert nxt.ego_accel == pytest.approx(-1.0)


def test_scene_holds_static_boxes_cars_and_pedestrians_not_the_ego(town):
    state = world_lib.reset(town, 0, world_lib.WorldConfig(density="regular"))
    sc = world_lib.scene(state)
    n_static = len(town.static_boxes)
    assert len(sc.boxes) == n_static + len(state.cars) + len(state.pedestrians)
    assert np.sum(sc.kinds == scene_lib.KIND_CAR) == len(state.cars)
    assert np.sum(sc.kinds == scene_lib.KIND_PEDESTRIAN) == len(state.pedestrians)
    ego = world_lib.ego_box(state)
    assert not world_lib.boxes_overlap(ego, sc.boxes).any()


def test_boxes_overlap_matches_opencv():
    rng = np.random.default_rng(0)
    for _ in range(200):
        a = np.array([0, 0, 0, rng.uniform(-3, 3), rng.uniform(1, 5), rng.uniform(1, 3), 1.0])
        b = np.array(
            [
                *rng.uniform(-5, 5, 2),
                0,
                rng.uniform(-3, 3),
                rng.uniform(1, 5),
                rng.uniform(1, 3),
                1.0,
            ]
        )
        rect = lambda x: ((x[0], x[1]), (x[4], x[5]), np.degrees(x[3]))  # noqa: E731
        kind, region = cv2.rotatedRectangleIntersection(rect(a), rect(b))
        area = 0.0 if region is None else cv2.contourArea(cv2.convexHull(region))
        ours = bool(world_lib.boxes_overlap(a, b[None])[0])
        if area > 1e-3:
            assert ours
        elif kind == cv2.INTERSECT_NONE:
            assert not ours


def test_collision_lane_departure_and_route_completion(town):
    state = world_lib.reset(town, 0, world_lib.WorldConfig(density="empty"))
    assert not world_lib.collided(state)
    assert not world_lib.lane_departure(state)
    assert not world_lib.route_completed(state)
    # Put the ego's body onto a parked car.
    parked = town.static_boxes[town.static_kinds == scene_lib.KIND_PARKED_CAR][0]
    c = state.static.config.vehicle.centre_offset
    ego = vehicle_lib.VehicleState(
        x=parked[0] - c * np.cos(parked[3]),
        y=parked[1] - c * np.sin(parked[3]),
        yaw=parked[3],
        v=0.0,
    )
    assert world_lib.collided(dataclasses.replace(state, ego=ego))
    # Two metres to the left of the lane centre: the other lane.
    yaw = float(state.ego.yaw)
    shifted = dataclasses.replace(
        state.ego, x=state.ego.x - 2 * np.sin(yaw), y=state.ego.y + 2 * np.cos(yaw)
    )
    assert world_lib.lane_departure(dataclasses.replace(state, ego=shifted))
    end = state.static.route.length - 1.0
    assert world_lib.route_completed(dataclasses.replace(state, route_s=end))


def test_expert_completes_a_short_route(town):
    config = world_lib.WorldConfig(density="empty", route_min_length=120.0)
    state = world_lib.reset(town, 7, config)
    for _ in range(1200):
        control, state = world_lib.expert_control(state)
        state = world_lib.step(state, control)
        if world_lib.route_completed(state):
            break
    assert world_lib.route_completed(state)


def test_observe_returns_the_sensors_deterministically(town):
    state = world_lib.reset(town, 3, world_lib.WorldConfig(density="regular"))
    for _ in range(20):
        control, state = world_lib.expert_control(state)
        state = world_lib.step(state, control)
    obs = world_lib.observe(state)
    again = world_lib.observe(state)
    assert obs["camera"].shape == (128, 256, 3) and obs["camera"].dtype == np.uint8
    assert obs["route_map"].shape == (128, 256, 3) and (obs["route_map"] == 255).any()
    assert obs["lidar"].ndim == 2 and obs["lidar"].shape[1] == 4
    assert obs["lidar"].dtype == np.float32
    assert np.linalg.norm(obs["lidar"][:, :3] - SENSOR, axis=1).max() <= 50.2
    np.testing.assert_array_equal(obs["camera"], again["camera"])
    np.testing.assert_array_equal(obs["lidar"], again["lidar"])
    assert np.linalg.norm(obs["gps"] - state.ego_pose[:2]) < 10.0
    assert abs(obs["imu_yaw"] - state.ego_pose[2]) < 0.2
    assert obs["speed"] == pytest.approx(float(state.ego.v))


def test_gnss_error_ego_is_the_world_error_rotated_into_the_ego_frame(town):
    state = world_lib.reset(town, 3, world_lib.WorldConfig(density="empty"))
    # Heading north (+y): a world error of (1, 2) m is 2 m ahead and 1 m to the right.
    state = dataclasses.replace(
        state, ego=dataclasses.replace(state.ego, yaw=np.pi / 2),
        gnss=dataclasses.replace(state.gnss, position_error=np.array([1.0, 2.0])))
    np.testing.assert_allclose(world_lib.gnss_error_ego(state), [2.0, -1.0], atol=1e-12)
    # What the GPS reads, minus its white noise, is that far from the true position.
    obs = world_lib.observe(state)
    sigma = state.static.config.sensors.gnss.position_white
    assert np.linalg.norm(obs["gps"] - state.ego_pose[:2] - [1.0, 2.0]) < 5 * sigma


def test_gnss_error_track_is_the_error_the_world_steps_whatever_the_driving(town):
    start = world_lib.reset(town, 8, world_lib.WorldConfig(density="regular", dt=0.05))
    for _ in range(3):
        control, start = world_lib.expert_control(start)
        start = world_lib.step(start, control)
    track = world_lib.gnss_error_track(start, 40)
    driven, parked = start, start
    for k in range(40):
        control, driven = world_lib.expert_control(driven)
        driven = world_lib.step(driven, control)
        parked = world_lib.step(parked, expert_lib.Control(steer=0.3, accel=0.0))
        np.testing.assert_array_equal(track[k + 1], driven.gnss.position_error)
        np.testing.assert_array_equal(track[k + 1], parked.gnss.position_error)
    np.testing.assert_array_equal(track[0], start.gnss.position_error)
    assert not np.allclose(driven.ego_pose, parked.ego_pose)
    with pytest.raises(ValueError, match="steps: expected >= 0"):
        world_lib.gnss_error_track(start, -1)


def _iou(a, b):
    a, b = a > 127, b > 127
    return (a & b).sum() / max((a | b).sum(), 1)


def test_route_intention_is_the_lane_centre_ahead_drawn_as_i_gt(town):
    from cict_jax import intention

    state = world_lib.reset(town, 0, world_lib.WorldConfig(density="empty"))
    mask = world_lib.route_intention(state)
    rig = state.static.config.sensors
    assert mask.shape == (rig.camera.height, rig.camera.width) and mask.dtype == np.uint8
    # The car starts on the lane centre, so the mask is I_gt of the centreline itself.
    route = state.static.route
    ahead = route.points[route.s >= state.route_s]
    centreline = intention.path_ahead(ahead, state.ego_pose, rig.intention_length)
    expected = intention.intention_mask(centreline, rig.camera, length=rig.intention_length)
    assert _iou(mask, expected) > 0.9
    np.testing.assert_array_equal(world_lib.observe_with_intention(state)["intention"], mask)


def test_route_intention_of_a_car_off_the_lane_leads_back_to_it(town):
    state = world_lib.reset(town, 0, world_lib.WorldConfig(density="empty"))
    yaw = float(state.ego.yaw)
    left = dataclasses.replace(state.ego, x=state.ego.x - 2 * np.sin(yaw),
                               y=state.ego.y + 2 * np.cos(yaw))
    shifted = dataclasses.replace(state, ego=left)  # a fresh state: no cached projection
    mask = world_lib.route_intention(shifted) > 127
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.arange(mask.shape[1])
    centre = lambda r: (mask[r] * cols).sum() / mask[r].sum()  # noqa: E731
    # It starts under the car (the image's centre column) and ends to the right of it, 2 m
    # to the right of the car where the lane centre is.
    assert abs(centre(rows.max()) - mask.shape[1] / 2) < 0.1 * mask.shape[1]
    assert centre(rows.min()) > mask.shape[1] / 2 + 5
    with pytest.raises(ValueError, match="join must be >= 0"):
        world_lib.route_intention(state, join=-1.0)


def test_ego_in_junction_reads_the_route_lane_and_its_right_of_way(town):
    state = world_lib.reset(town, 4, world_lib.WorldConfig(density="empty"))
    st = state.static
    connectors = np.nonzero(st.connector_route_index)[0]
    roads = np.nonzero(~np.asarray(st.connector_route_index))[0]
    assert len(connectors) >= 2 and len(roads)
    j, other, r = int(connectors[0]), int(connectors[1]), int(roads[0])

    def at(lane_index, granted):
        s = st.route_lane_start_list[lane_index] + 0.5
        return world_lib.ego_in_junction(dataclasses.replace(state, route_s=s,
                                                             ego_granted=granted))

    assert at(j, -1) == (True, False)
    assert at(j, j) == (True, True)
    assert at(j, other) == (True, False)  # holding another junction's right of way
    assert at(r, -1) == (False, False)
