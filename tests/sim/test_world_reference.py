"""The world's behaviour is pinned: episode records and world states recorded from the
straightforward implementation must be reproduced exactly (floats within 1e-9), so that speed
work on the world, traffic, expert and runner cannot change what the simulation does."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cict_jax.closed_loop import episodes, policies
from cict_jax.sim import scene as scene_lib
from cict_jax.sim import suites
from cict_jax.sim import town as town_lib
from cict_jax.sim import traffic as traffic_lib
from cict_jax.sim import world as world_lib

TRAIN_TOWNS = (100_000,)


STRAIGHT_EXPERT = [{'collision_detail': None,
  'collisions': {'pedestrian': 0, 'static': 0, 'vehicle': 0},
  'density': 'empty',
  'distance_m': 112.4687449400327,
  'driving_score': 100.0,
  'episode_id': 'carla/straight/train/000',
  'failure': None,
  'infraction_score': 1.0,
  'lane_departures': 0,
  'lane_offset_mean_m': 0.08719058269703638,
  'left_of_lane_s': 0.0,
  'moving_time_s': 19.200000000000138,
  'right_of_lane_s': 0.0,
  'latency_ms': 0.0,
  'max_abs_jerk': 2.045972198190471,
  'max_abs_lateral_accel': 0.3252457668235055,
  'nan_plans': 0,
  'plans': 0,
  'policy': 'expert',
  'route_completion': 100.0,
  'route_length_m': 126.86756576103743,
  'seed': 0,
  'stale_ticks': 0,
  'success': True,
  'suite': 'carla',
  'task': 'straight',
  'time_limit_s': 54.05415353853958,
  'time_s': 20.15,
  'town_seed': 100000,
  'towns': 'train',
  'tracker': 'async'}]

STRAIGHT_CV = [{'collision_detail': None,
  'collisions': {'pedestrian': 0, 'static': 0, 'vehicle': 0},
  'density': 'empty',
  'distance_m': 112.40749888319834,
  'driving_score': 100.0,
  'episode_id': 'carla/straight/train/000',
  'failure': None,
  'infraction_score': 1.0,
  'lane_departures': 0,
  'lane_offset_mean_m': -0.2125514269428712,
  'left_of_lane_s': 0.0,
  'moving_time_s': 23.300000000000196,
  'right_of_lane_s': 2.6999999999999984,
  'latency_ms': 0.0,
  'max_abs_jerk': 2.8999999999999915,
  'max_abs_lateral_accel': 0.20026547133218175,
  'nan_plans': 0,
  'plans': 236,
  'policy': 'constant_velocity',
  'route_completion': 100.0,
  'route_length_m': 126.86756576103743,
  'seed': 0,
  'stale_ticks': 0,
  'success': True,
  'suite': 'carla',
  'task': 'straight',
  'time_limit_s': 54.05415353853958,
  'time_s': 23.6,
  'town_seed': 100000,
  'towns': 'train',
  'tracker': 'async'}]

EXPERT_RECORDS = [{'collision_detail': None,
  'collisions': {'pedestrian': 0, 'static': 0, 'vehicle': 0},
  'density': 'dense',
  'distance_m': 339.10611022903294,
  'driving_score': 100.0,
  'episode_id': 'nocrash/dense/train/000',
  'failure': None,
  'infraction_score': 1.0,
  'lane_departures': 0,
  'lane_offset_mean_m': 0.03419307512491021,
  'left_of_lane_s': 0.0,
  'moving_time_s': 56.14999999999895,
  'right_of_lane_s': 0.0,
  'latency_ms': 0.0,
  'max_abs_jerk': 2.045972198190782,
  'max_abs_lateral_accel': 2.1830260735930858,
  'nan_plans': 0,
  'plans': 0,
  'policy': 'expert',
  'route_completion': 100.0,
  'route_length_m': 354.22386968204734,
  'seed': 0,
  'stale_ticks': 0,
  'success': True,
  'suite': 'nocrash',
  'task': 'dense',
  'time_limit_s': 135.90242295010316,
  'time_s': 57.1,
  'town_seed': 100000,
  'towns': 'train',
  'tracker': 'async'},
 {'collision_detail': None,
  'collisions': {'pedestrian': 0, 'static': 0, 'vehicle': 0},
  'density': 'regular',
  'distance_m': 394.7411720669504,
  'driving_score': 100.0,
  'episode_id': 'nocrash/regular/new/000',
  'failure': None,
  'infraction_score': 1.0,
  'lane_departures': 0,
  'lane_offset_mean_m': 0.00455512117368901,
  'left_of_lane_s': 0.0,
  'moving_time_s': 69.3999999999982,
  'right_of_lane_s': 0.0,
  'latency_ms': 0.0,
  'max_abs_jerk': 2.0459721981906043,
  'max_abs_lateral_accel': 2.069813166679986,
  'nan_plans': 0,
  'plans': 0,
  'policy': 'expert',
  'route_completion': 100.0,
  'route_length_m': 409.48662184315447,
  'seed': 0,
  'stale_ticks': 0,
  'success': True,
  'suite': 'nocrash',
  'task': 'regular',
  'time_limit_s': 155.815434671166,
  'time_s': 76.25,
  'town_seed': 900000,
  'towns': 'new',
  'tracker': 'async'},
 {'collision_detail': None,
  'collisions': {'pedestrian': 0, 'static': 0, 'vehicle': 0},
  'density': 'empty',
  'distance_m': 81.22541694183585,
  'driving_score': 100.0,
  'episode_id': 'carla/one_turn/train/000',
  'failure': None,
  'infraction_score': 1.0,
  'lane_departures': 0,
  'lane_offset_mean_m': 0.05568700881316249,
  'left_of_lane_s': 0.0,
  'moving_time_s': 16.800000000000104,
  'right_of_lane_s': 0.0,
  'latency_ms': 0.0,
  'max_abs_jerk': 2.045972198190782,
  'max_abs_lateral_accel': 2.0954873419519395,
  'nan_plans': 0,
  'plans': 0,
  'policy': 'expert',
  'route_completion': 100.0,
  'route_length_m': 95.88310906469563,
  'seed': 0,
  'stale_ticks': 0,
  'success': True,
  'suite': 'carla',
  'task': 'one_turn',
  'time_limit_s': 42.89974912785653,
  'time_s': 17.75,
  'town_seed': 100000,
  'towns': 'train',
  'tracker': 'async'}]

CV_RECORDS = [{'collision_detail': None,
  'collisions': {'pedestrian': 0, 'static': 0, 'vehicle': 0},
  'density': 'regular',
  'distance_m': 147.4074985784419,
  'driving_score': 34.31099036245309,
  'episode_id': 'nocrash/regular/train/000',
  'failure': 'off_route',
  'infraction_score': 1.0,
  'lane_departures': 1,
  'lane_offset_mean_m': -1.1253860228960764,
  'left_of_lane_s': 0.0,
  'moving_time_s': 30.300000000000296,
  'right_of_lane_s': 8.249999999999982,
  'latency_ms': 0.0,
  'max_abs_jerk': 2.8999999999999915,
  'max_abs_lateral_accel': 0.20079430737788836,
  'nan_plans': 0,
  'plans': 306,
  'policy': 'constant_velocity',
  'route_completion': 34.31099036245309,
  'route_length_m': 354.22386968204734,
  'seed': 0,
  'stale_ticks': 0,
  'success': False,
  'suite': 'nocrash',
  'task': 'regular',
  'time_limit_s': 135.90242295010316,
  'time_s': 30.6,
  'town_seed': 100000,
  'towns': 'train',
  'tracker': 'async'}]

DENSE_TRACE = [(229.40035931741323,
  102.65589282260257,
  1.5703961407291693,
  1.0060311813786667,
  4.855960227885973,
  1766.5701499492584,
  314.94935536573075,
  62995.0,
  667.0,
  2774.3881367441745,
  -70.0,
  0.0,
  -3.947900017919892e-05,
  1.5537582195093744,
  -0.04301616984605566),
 (229.39979344921403,
  104.44433796990842,
  1.5726484736699344,
  2.566989238555748,
  6.644405375191823,
  1801.0031179346558,
  309.73322807636697,
  78314.0,
  1150.0,
  2769.8568124614203,
  -70.0,
  0.0,
  0.0005263891990239244,
  1.5666189891002311,
  0.09199255677954066),
 (229.39976878188483,
  107.76729564340647,
  1.5664041624583014,
  4.056605748035136,
  9.967363048689876,
  1834.168302532859,
  302.05054547792184,
  89019.0,
  1549.0,
  2767.731190698086,
  -70.0,
  0.0,
  0.0005510565282236257,
  1.565996877515654,
  -0.10457605405703017),
 (229.41694133957597,
  112.48163283967006,
  1.5720962953048776,
  5.3184663024458905,
  14.681700244953461,
  1743.5334462457738,
  293.8650897786321,
  90256.0,
  2170.0,
  2765.6055689347504,
  -70.0,
  0.0,
  -0.016621501162916275,
  1.5538190421048688,
  0.012799630975528806),
 (229.38329712306518,
  118.2740148334496,
  1.5798906057817383,
  6.196959285255176,
  20.474082238733004,
  1856.492931432322,
  282.1573754880886,
  84612.0,
  1796.0,
  2765.397055229757,
  -70.0,
  0.0,
  0.017022715347877693,
  1.5859717763746763,
  0.0798950394164637),
 (229.33538065021003,
  124.74561757186744,
  1.5782636155826495,
  6.691664544670318,
  26.945684977150847,
  1694.82327970887,
  259.5837714260445,
  76193.0,
  1708.0,
  2765.8422503948655,
  -70.0,
  0.0,
  0.06493918820302724,
  1.5582749326568477,
  0.1271853881441773),
 (229.28430239771302,
  131.5712546297384,
  1.5757284276045258,
  6.928934815649088,
  33.77132203502181,
  1859.0364696390566,
  258.7436618544804,
  67799.0,
  1239.0,
  2764.8103359453216,
  -70.0,
  0.0,
  0.11601744070003406,
  1.5528874371181018,
  0.09652465796326173),
 (229.32081963367014,
  138.55917540064513,
  1.5616774054871225,
  7.032619955431253,
  40.75924280592854,
  1640.2259394751616,
  265.9011624651271,
  72279.0,
  1167.0,
  2763.5744328838473,
  -70.0,
  0.0,
  0.07950020474291364,
  1.5372701476089112,
  0.007782921145921967)]


def _assert_same(ours, reference, where="record"):
    if isinstance(reference, dict):
        assert sorted(ours) == sorted(reference), where
        for key in reference:
            _assert_same(ours[key], reference[key], f"{where}.{key}")
    elif isinstance(reference, (list, tuple)):
        assert len(ours) == len(reference), where
        for i, (a, b) in enumerate(zip(ours, reference, strict=True)):
            _assert_same(a, b, f"{where}[{i}]")
    elif isinstance(reference, float) and not isinstance(reference, bool):
        assert abs(ours - reference) <= 1e-9, (where, ours, reference)
    else:
        assert ours == reference, (where, ours, reference)


def _pinned(specs):
    """The recorded episodes: the seeds their tasks drew when the records were made (episode i
    of a task run alone had seed i), whatever the task's place in its suite now."""
    return [dataclasses.replace(s, seed=int(s.episode_id.rsplit("/", 1)[1])) for s in specs]


def _straight_specs():
    return _pinned(suites.episode_specs("carla", "train", 1, TRAIN_TOWNS, tasks=("straight",),
                                route_length=80.0))


def test_expert_episode_record_is_reproduced():
    recs = episodes.run_episodes(_straight_specs(), policies.ExpertPolicy(),
                                 town_config=town_lib.TownConfig(), batch_size=1)
    _assert_same(recs, STRAIGHT_EXPERT)


def test_constant_velocity_episode_record_is_reproduced():
    recs = episodes.run_episodes(_straight_specs(), policies.ConstantVelocityPolicy(1),
                                 town_config=town_lib.TownConfig(), batch_size=1)
    _assert_same(recs, STRAIGHT_CV)


def test_dense_traffic_world_states_are_reproduced():
    spec = _pinned(suites.episode_specs("nocrash", "train", 1, TRAIN_TOWNS, tasks=("dense",),
                                route_length=80.0))[0]
    state = suites.make_world(spec, town_lib.TownConfig())
    digest = []
    for k in range(160):
        control, state = world_lib.expert_control(state)
        state = world_lib.step(state, control)
        if k % 20 == 19:
            c, p = state.cars, state.pedestrians
            digest.append(tuple(float(v) for v in (
                state.ego.x, state.ego.y, state.ego.yaw, state.ego.v, state.route_s,
                c.s.sum(), c.v.sum(), (c.lane * np.arange(1, len(c) + 1)).sum(), c.granted.sum(),
                p.u.sum(), p.lateral.sum(), p.crossing.sum(), world_lib.route_offset(state),
                world_lib.measure(state)["imu_yaw"], state.expert.wander)))
    _assert_same(digest, DENSE_TRACE, "trace")


@pytest.mark.slow
def test_long_episode_records_are_reproduced():
    tc = town_lib.TownConfig()
    specs = (
        _pinned(suites.episode_specs("nocrash", "train", 1, TRAIN_TOWNS, tasks=("dense",),
                             route_length=80.0))
        + _pinned(suites.episode_specs("nocrash", "new", 1, TRAIN_TOWNS, tasks=("regular",),
                               route_length=80.0, num_new_towns=1))
        + _pinned(suites.episode_specs("carla", "train", 1, TRAIN_TOWNS, tasks=("one_turn",),
                               route_length=80.0))
    )
    recs = episodes.run_episodes(specs, policies.ExpertPolicy(), town_config=tc, batch_size=2)
    _assert_same(recs, EXPERT_RECORDS)
    cv = episodes.run_episodes(
        _pinned(suites.episode_specs("nocrash", "train", 1, TRAIN_TOWNS, tasks=("regular",),
                             route_length=80.0)),
        policies.ConstantVelocityPolicy(1), town_config=tc, batch_size=1)
    _assert_same(cv, CV_RECORDS)


def _collision_kinds_via_scene(state):
    """The straightforward collision test: every scene box against the ego body."""
    sc = world_lib.scene(state)
    box = world_lib.ego_box(state)
    near = np.hypot(sc.boxes[:, 0] - box[0], sc.boxes[:, 1] - box[1]) < 0.5 * (
        np.hypot(sc.boxes[:, 4], sc.boxes[:, 5]) + np.hypot(box[4], box[5])
    )
    hit = world_lib.boxes_overlap(box, sc.boxes[near])
    return sc.kinds[near][hit].astype(np.int32)


def test_collision_kinds_equals_the_scene_wide_test():
    spec = _pinned(suites.episode_specs("nocrash", "train", 1, TRAIN_TOWNS, tasks=("dense",),
                                route_length=80.0))[0]
    state = suites.make_world(spec, town_lib.TownConfig())
    sc = world_lib.scene(state)
    rng = np.random.default_rng(0)
    # The ego dropped onto traffic cars, pedestrians and buildings (hits of every kind, and
    # several at once), slightly off each box, and at random places.
    targets = np.concatenate([sc.boxes[:, :2], rng.uniform(sc.boxes[:, :2].min(0),
                                                           sc.boxes[:, :2].max(0), (50, 2))])
    kinds_seen = set()
    for x, y in targets[::3]:
        for dx in (0.0, 2.4):
            ego = dataclasses.replace(state.ego, x=float(x + dx), y=float(y),
                                      yaw=float(rng.uniform(-np.pi, np.pi)))
            probe = dataclasses.replace(state, ego=ego)
            ours = world_lib.collision_kinds(probe)
            np.testing.assert_array_equal(ours, _collision_kinds_via_scene(probe))
            kinds_seen.update(ours.tolist())
    assert len(kinds_seen) >= 3  # static, car and pedestrian hits were all exercised


def test_collisions_give_the_speed_of_the_car_hit():
    spec = _pinned(suites.episode_specs("nocrash", "train", 1, TRAIN_TOWNS, tasks=("dense",),
                                route_length=80.0))[0]
    state = suites.make_world(spec, town_lib.TownConfig())
    cars = state.cars
    x, y, yaw = traffic_lib.car_poses(state.static.table, cars)
    moving = np.nonzero(cars.v > 1.0)[0]
    assert len(moving)
    for i in moving[:5]:
        # The ego's body centre dropped onto car i, turned across it.
        c = state.static.config.vehicle.centre_offset
        ego = dataclasses.replace(state.ego, x=float(x[i] - c), y=float(y[i]), yaw=0.0)
        hits = world_lib.collisions(dataclasses.replace(state, ego=ego))
        car_hits = hits.kinds == scene_lib.KIND_CAR
        match = np.nonzero(car_hits & np.isclose(hits.boxes[:, 0], x[i])
                           & np.isclose(hits.boxes[:, 1], y[i]))[0]
        assert len(match) == 1
        assert hits.speeds[match[0]] == pytest.approx(float(cars.v[i]))
        np.testing.assert_array_equal(hits.kinds, world_lib.collision_kinds(
            dataclasses.replace(state, ego=ego)))


@pytest.mark.parametrize("seed", [0, 7, 1_000_003, 2**32 - 1, 2**40 + 5])
def test_step_generators_are_the_seeded_streams(seed):
    for step_index in (-1, 0, 41):
        for tag in range(7):
            ours = world_lib._rng(seed, step_index, tag).normal(size=4)
            reference = np.random.default_rng([seed, step_index + 1, tag]).normal(size=4)
            np.testing.assert_array_equal(ours, reference)
    deferred = world_lib._DeferredRng(seed, 3, 1)
    np.testing.assert_array_equal(
        deferred.choice(10, 5), np.random.default_rng([seed, 4, 1]).choice(10, 5)
    )
