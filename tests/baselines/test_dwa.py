import dataclasses

import cv2
import jax
import numpy as np
import pytest

from cict_jax import potential_map as pm
from cict_jax.baselines import dwa, kinematic
from cict_jax.config import ConfigError

# A fast config: few arcs; a window of 0.5 s: +1 m/s, -2 m/s, +-0.5 rad/s.
CONFIG = dwa.DWAConfig(num_speeds=5, num_yaw_rates=11, num_arc_points=31, window_s=0.5)


def straight_lane_map(obstacle_boxes=None) -> np.ndarray:
    path = np.stack([np.linspace(0.0, 30.0, 121), np.zeros(121)], -1)
    return pm.render_potential_map(path, obstacle_boxes)


def pixels_of(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The map pixels (row, col) holding ego points ``xy`` (N, 2), only those inside."""
    rc = np.floor(pm.ego_to_pixel(xy) + 0.5).astype(int)
    inside = ((rc[:, 0] >= 0) & (rc[:, 0] < pm.MAP_HEIGHT) & (rc[:, 1] >= 0)
              & (rc[:, 1] < pm.MAP_WIDTH))
    return rc[inside, 0], rc[inside, 1]


def test_free_road_goes_straight_at_the_highest_speed_of_the_window():
    cmap = straight_lane_map()
    speed, yaw_rate = dwa.plan(cmap, 5.0, CONFIG)
    # v0 + max_accel * window_s = 5 + 2 * 0.5
    assert float(speed) == pytest.approx(6.0, abs=1e-5)
    assert abs(float(yaw_rate)) < 1e-6


def test_a_wall_across_the_lane_sends_it_left_of_the_wall():
    # A wall across the lane 8 m ahead, from y = -12 m to y = 1 m (dilated: to y = 2 m); the
    # intention turns left around it on the arc of 5 m/s and 0.45 rad/s.
    wall = np.array([[8.5, -5.5, 0.0, 1.0, 13.0]])
    lane = kinematic.constant_turn_rate(np.array([5.0]), np.array([0.45]),
                                        np.linspace(0, 6, 200)[None]).position[0]
    cmap = pm.render_potential_map(lane, wall)
    assert cmap[pixels_of(np.array([[8.5, 0.0]]))][0] == pm.OBSTACLE
    speed, yaw_rate = dwa.plan(cmap, 5.0, CONFIG)
    assert float(yaw_rate) > 0.1
    t = np.linspace(0.0, CONFIG.horizon_s, 601)
    xy = dwa.trajectory(speed, yaw_rate, t).position
    rows, cols = pixels_of(xy)
    assert np.all(cmap[rows, cols] != pm.OBSTACLE)


def test_an_unavoidable_wall_makes_it_brake_as_hard_as_the_window_allows():
    # A wall across the whole map 5 m ahead (4 m after dilation): from 8 m/s the window's
    # lowest speed, 6 m/s, needs 4.5 m to stop at 4 m/s^2, so no arc is admissible.
    cmap = straight_lane_map(np.array([[5.5, 0.0, 0.0, 1.0, 60.0]]))
    arcs = dwa.score_arcs(*_unit(cmap), np.float32(8.0), np.float32(0.0), CONFIG)
    assert not np.any(np.asarray(arcs["admissible"]))
    speed, _ = dwa.plan(cmap, 8.0, CONFIG)
    assert float(speed) == pytest.approx(8.0 - CONFIG.max_decel * CONFIG.window_s, abs=1e-5)


def test_a_wall_it_can_stop_before_is_admissible_and_a_nearer_one_is_not():
    # The same wall 10 m ahead (9 m dilated): 6 m/s stops in 4.5 m, so slow arcs stay
    # admissible, and their free distance is the distance to the wall within one arc step.
    cmap = straight_lane_map(np.array([[10.5, 0.0, 0.0, 1.0, 60.0]]))
    arcs = jax.tree.map(np.asarray, dwa.score_arcs(*_unit(cmap), np.float32(8.0),
                                                    np.float32(0.0), CONFIG))
    straight = arcs["yaw_rate"].shape[1] // 2
    free = arcs["free_distance"][:, straight]
    step = arcs["speed"][:, straight] * CONFIG.horizon_s / (CONFIG.num_arc_points - 1)
    assert np.all(free <= 9.0) and np.all(free >= 9.0 - 2 * step - pm.RESOLUTION)
    expected = arcs["speed"] ** 2 <= 2 * CONFIG.max_decel * arcs["free_distance"]
    np.testing.assert_array_equal(arcs["admissible"], expected)
    assert arcs["admissible"].any() and not arcs["admissible"].all()


def test_the_clearance_term_steers_away_from_an_obstacle_beside_the_arc():
    # A thin obstacle 1.6 m right of the lane centre (dilated: 0.6 m from the straight arc): the
    # clearance term turns the choice left, away from it; without it DWA goes straight.
    cmap = straight_lane_map(np.array([[6.0, -1.8, 0.0, 4.0, 0.4]]))
    assert cmap[pixels_of(np.array([[6.0, -0.75]]))][0] == pm.OBSTACLE
    base = dataclasses.replace(CONFIG, w_intention=0.1, w_progress=0.1, w_smoothness=0.0)
    _, straight = dwa.plan(cmap, 5.0, dataclasses.replace(base, w_clearance=0.0))
    _, away = dwa.plan(cmap, 5.0, dataclasses.replace(base, w_clearance=1.0))
    assert abs(float(straight)) < 1e-6
    assert float(away) > 0.05


def _unit(cmap: np.ndarray):
    return pm.to_network_input(cmap), cmap < 64


@pytest.mark.parametrize("v0, yaw_rate0", [(0.3, 0.0), (4.0, 0.3), (9.8, -0.9), (12.0, 0.0)])
def test_the_choice_stays_in_the_dynamic_window(v0, yaw_rate0):
    cmap = straight_lane_map(np.array([[12.0, 3.0, 0.3, 4.0, 2.0]]))
    speed, yaw_rate = (float(x) for x in dwa.plan(cmap, v0, CONFIG, yaw_rate0))
    dt = CONFIG.window_s
    cap = max(CONFIG.max_speed, v0)
    low = min(max(v0 - CONFIG.max_decel * dt, 0.0), cap)
    high = min(v0 + CONFIG.max_accel * dt, cap)
    assert low - 1e-5 <= speed <= high + 1e-5
    assert abs(yaw_rate - yaw_rate0) <= CONFIG.max_yaw_accel * dt + 1e-5
    assert abs(yaw_rate) <= CONFIG.max_yaw_rate + 1e-6


@pytest.mark.parametrize("v0", [10.0, 14.0, 22.0])
def test_max_speed_caps_acceleration_only(v0):
    # From v0 >= max_speed (10 m/s) the window is [v0 - 2, v0] (0.5 s at 4 m/s^2): a car on an
    # open road may hold its speed and is not braked to the cap within one window.
    speeds, _ = dwa.dynamic_window(np.float32(v0), np.float32(0.0), CONFIG)
    np.testing.assert_allclose([speeds[0], speeds[-1]],
                               [v0 - CONFIG.max_decel * CONFIG.window_s, v0], atol=1e-5)
    speed, _ = dwa.plan(straight_lane_map(), v0, CONFIG)
    assert v0 - CONFIG.max_decel * CONFIG.window_s - 1e-5 <= float(speed) <= v0 + 1e-5
    below, _ = dwa.dynamic_window(np.float32(5.0), np.float32(0.0), CONFIG)
    np.testing.assert_allclose([below[0], below[-1]], [3.0, 6.0], atol=1e-5)


def test_float_maps_in_the_network_scale_plan_as_their_uint8_maps():
    cmap = straight_lane_map(np.array([[9.0, -1.0, 0.0, 1.0, 6.0]]))
    as_bytes = dwa.plan(cmap, 5.0, CONFIG, 0.1)
    as_unit = dwa.plan(pm.to_network_input(cmap), 5.0, CONFIG, 0.1)
    np.testing.assert_allclose(as_unit, as_bytes, atol=1e-6)


def test_plan_batch_and_vmap_of_plan_agree_with_single_plans():
    maps = np.stack([straight_lane_map(), straight_lane_map(np.array([[6.0, 0, 0, 1, 60]]))])
    v0 = np.array([5.0, 8.0], np.float32)
    batched = np.asarray(dwa.plan_batch(maps, v0, CONFIG))
    for sequential in (True, False):
        np.testing.assert_allclose(dwa.plan_batch(maps, v0, CONFIG, sequential=sequential),
                                   batched, atol=1e-6)
    vmapped = np.asarray(jax.vmap(lambda m, v: dwa.plan(m, v, CONFIG))(maps, v0))
    singles = np.array([[float(x) for x in dwa.plan(m, v, CONFIG)]
                        for m, v in zip(maps, v0, strict=True)]).T
    np.testing.assert_allclose(batched, singles, atol=1e-6)
    np.testing.assert_allclose(vmapped, singles, atol=1e-6)


def test_obstacle_distance_is_opencvs_euclidean_transform_capped():
    rng = np.random.default_rng(0)
    obstacles = np.zeros(pm.MAP_HEIGHT * pm.MAP_WIDTH, bool)
    obstacles[rng.choice(obstacles.size, 40, replace=False)] = True
    obstacles = obstacles.reshape(pm.MAP_HEIGHT, pm.MAP_WIDTH)
    obstacles[100:120, 50:90] = True
    cap = 12
    ours = np.asarray(dwa.obstacle_distance(obstacles, cap))
    reference = cv2.distanceTransform((~obstacles).astype(np.uint8), cv2.DIST_L2,
                                      cv2.DIST_MASK_PRECISE)
    np.testing.assert_allclose(ours, np.minimum(reference, cap), atol=1e-4)
    # Leading axes are a batch.
    batch = np.stack([obstacles, obstacles[::-1]])
    np.testing.assert_allclose(np.asarray(dwa.obstacle_distance(batch, cap))[1], ours[::-1])


def test_arc_positions_are_the_ctrv_arc():
    v, w = np.array([7.0, 3.0, 5.0]), np.array([0.4, -0.8, 0.0])
    t = np.tile(np.linspace(0, 3, 31), (3, 1))
    ours = np.asarray(dwa.arc_positions(v[:, None], w[:, None], t))
    np.testing.assert_allclose(ours, kinematic.constant_turn_rate(v, w, t).position, atol=1e-4)


def test_trajectory_velocity_is_the_finite_difference_of_its_positions():
    t = np.linspace(0.0, 3.0, 3001)
    kin = dwa.trajectory(np.array([6.0, 2.0]), np.array([0.35, -0.6]), t)
    dt = t[1] - t[0]
    for value, derivative in ((kin.position, kin.velocity), (kin.velocity, kin.acceleration),
                              (kin.acceleration, kin.jerk)):
        fd = np.gradient(value.astype(np.float64), dt, axis=1)
        np.testing.assert_allclose(fd[:, 5:-5], derivative[:, 5:-5], atol=2e-3)
    one = dwa.trajectory(6.0, 0.35, t)
    assert one.position.shape == (3001, 2)
    np.testing.assert_allclose(one.position, kin.position[0])


def test_bad_inputs_are_named():
    cmap = straight_lane_map()
    with pytest.raises(ValueError, match=r"potential_map: expected shape \(200, 400\)"):
        dwa.plan(cmap[:100], 5.0, CONFIG)
    with pytest.raises(ValueError, match=r"potential_map: a float map must be in \[-1, 1\].*uint8"):
        dwa.plan(cmap.astype(np.float32), 5.0, CONFIG)
    with pytest.raises(ValueError, match="potential_map: expected .* got dtype int32"):
        dwa.plan(cmap.astype(np.int32), 5.0, CONFIG)
    with pytest.raises(ValueError, match="v0: expected >= 0"):
        dwa.plan(cmap, -1.0, CONFIG)
    with pytest.raises(ValueError, match="v0: expected finite"):
        dwa.plan(cmap, float("nan"), CONFIG)
    with pytest.raises(ValueError, match=r"maps: expected shape \(B, 200, 400\)"):
        dwa.plan_batch(cmap, 5.0, CONFIG)
    with pytest.raises(ValueError, match=r"v0: expected shape \(2,\)"):
        dwa.plan_batch(np.stack([cmap, cmap]), np.ones(3), CONFIG)
    with pytest.raises(ConfigError, match="config: expected a DWAConfig"):
        dwa.plan(cmap, 5.0, {"horizon_s": 3.0})
    with pytest.raises(ValueError, match=r"t: expected \(2, N\)"):
        dwa.trajectory(np.ones(2), np.zeros(2), np.zeros((3, 4)))


@pytest.mark.parametrize("field, value, message", [
    ("horizon_s", 0.0, "DWAConfig.horizon_s: expected a positive number"),
    ("max_decel", -4.0, "DWAConfig.max_decel: expected a positive number"),
    ("w_progress", -1.0, "DWAConfig.w_progress: expected a weight >= 0"),
    ("num_yaw_rates", 20, "DWAConfig.num_yaw_rates: expected an odd count"),
    ("num_speeds", 0, "DWAConfig.num_speeds: expected >= 1"),
    ("num_arc_points", 11, r"DWAConfig.num_arc_points: .* num_arc_points >= 31"),
    ("window_s", "fast", "DWAConfig.window_s: expected a finite float"),
])
def test_bad_configs_name_the_field(field, value, message):
    with pytest.raises(ConfigError, match=message):
        dwa.DWAConfig(**{field: value})


def test_metrics_of_a_label_that_is_the_chosen_arc_are_near_zero():
    # The label is the arc of 5 m/s and 0.2 rad/s and the intention is that arc. The state at
    # t0 is the label's (a_y(0) = v0 w); with max_speed = v0 the window's fastest speed is v0
    # and the window's centre is the current yaw rate, so the arc is a candidate.
    v, w = 5.0, 0.2
    config = dataclasses.replace(CONFIG, max_speed=v)
    t = np.linspace(0.0, 3.0, 31, dtype=np.float32)[None]
    label = kinematic.constant_turn_rate(np.array([v]), np.array([w]), t)
    cmap = pm.render_potential_map(label.position[0])
    batch = {
        "maps": np.stack([cmap, cmap])[None],
        "v0": np.array([v], np.float32),
        "times": t,
        "positions": label.position,
        "velocities": label.velocity,
        "accelerations": label.acceleration,
        "valid": np.ones((1, 31), bool),
    }
    rows = dwa.dwa_metrics(batch, config)
    assert rows["valid"][0]
    assert rows["ADE"][0] < 0.05 and rows["FDE"][0] < 0.1 and rows["E_v"][0] < 1e-3
    np.testing.assert_allclose(rows["S"][0], v * w**2, rtol=1e-4)
