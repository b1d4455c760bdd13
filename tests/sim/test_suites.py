"""Suites: task routes have the kind they claim, new towns and weather are outside the dataset's,
episode specs are deterministic, bad names are named."""

import math

import numpy as np
import pytest

from cict_jax.sim import camera as camera_lib
from cict_jax.sim import gnss as gnss_lib
from cict_jax.sim import suites
from cict_jax.sim import town as town_lib
from cict_jax.sim import world as world_lib

TOWN = town_lib.TownConfig(num_blocks_x=2, num_blocks_y=2, link_removal=0.0)


@pytest.fixture(scope="module")
def town():
    return town_lib.generate_town(7, TOWN)


def _turns(town, route):
    return sum(town.lanes[i].kind in (town_lib.LEFT, town_lib.RIGHT) for i in route.lanes)


@pytest.mark.parametrize("kind,check", [
    ("straight", lambda n: n == 0),
    ("one_turn", lambda n: n == 1),
    ("navigation", lambda n: n >= 2),
])
def test_task_routes_have_the_number_of_turns_of_their_kind(town, kind, check):
    for seed in range(5):
        route = suites.task_route(town, kind, 150.0, np.random.default_rng(seed))
        assert route.length >= 150.0
        assert check(_turns(town, route))
        assert town.lanes[route.lanes[-1]].kind == town_lib.ROAD
        for a, b in zip(route.lanes[:-1], route.lanes[1:], strict=False):
            assert b in town.lanes[a].successors


def test_unknown_route_kind_and_impossible_length_are_errors(town):
    with pytest.raises(ValueError, match="route_kind"):
        suites.task_route(town, "zigzag", 100.0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="no straight route"):
        suites.task_route(town, "straight", 50_000.0, np.random.default_rng(0), max_tries=3)


def test_episode_specs_cover_every_task_and_are_deterministic():
    a = suites.episode_specs("nocrash", "train", 3, (100, 101))
    b = suites.episode_specs("nocrash", "train", 3, (100, 101))
    assert a == b
    assert [s.task for s in a] == ["empty"] * 3 + ["regular"] * 3 + ["dense"] * 3
    assert {s.town_seed for s in a} == {100, 101}
    assert len({s.seed for s in a}) == len(a)
    assert [s.density for s in a[::3]] == ["empty", "regular", "dense"]
    other = suites.episode_specs("nocrash", "train", 3, (100, 101), seed=1)
    assert {s.seed for s in other}.isdisjoint({s.seed for s in a})
    carla = suites.episode_specs("carla", "new", 1, (100,))
    assert [s.task for s in carla] == ["straight", "one_turn", "navigation", "navigation_dynamic"]
    assert all(s.town_seed >= suites.NEW_TOWN_SEED for s in carla)


def test_a_subset_of_tasks_draws_the_episodes_of_the_whole_suite():
    """An episode id names one episode: run alone, a task's episodes are the whole suite's."""
    for suite, condition in (("nocrash", "train"), ("carla", "new")):
        whole = {s.episode_id: s for s in suites.episode_specs(suite, condition, 3, (100, 101))}
        names = [t.name for t in suites.check_suite(suite)]
        for subset in ([names[-1]], names[1:], [names[2], names[0]]):
            for spec in suites.episode_specs(suite, condition, 3, (100, 101),
                                             tasks=tuple(subset)):
                assert spec == whole[spec.episode_id]


def test_bad_suite_condition_tasks_and_counts_are_named():
    with pytest.raises(ValueError, match="suite: expected one of"):
        suites.episode_specs("nocrsh", "train", 1, (1,))
    with pytest.raises(ValueError, match="towns: expected one of"):
        suites.episode_specs("nocrash", "test", 1, (1,))
    with pytest.raises(ValueError, match="episodes"):
        suites.episode_specs("nocrash", "train", 0, (1,))
    with pytest.raises(ValueError, match=r"\['foggy'\] not in suite"):
        suites.episode_specs("nocrash", "train", 1, (1,), tasks=("foggy",))


def test_training_weather_is_the_datasets_and_new_weather_is_outside_it():
    rng = np.random.default_rng(0)
    assert all(suites.is_training_weather(camera_lib.random_lighting(rng)) for _ in range(500))
    assert not any(suites.is_training_weather(suites.new_weather_lighting(rng))
                   for _ in range(500))


def test_check_new_conditions_verifies_the_split():
    dataset_towns = {100, 101, 200, 300}
    train = suites.episode_specs("nocrash", "train", 2, (100, 101))
    new = suites.episode_specs("nocrash", "new", 2, (100, 101))
    suites.check_new_conditions(train + new, dataset_towns)
    with pytest.raises(ValueError, match="is a town of the dataset"):
        suites.check_new_conditions(new, dataset_towns | {suites.NEW_TOWN_SEED})
    with pytest.raises(ValueError, match="not a town of the dataset"):
        suites.check_new_conditions(train, {200})


def test_time_limit_is_the_route_at_10_kmh_plus_10_s():
    assert suites.time_limit(100.0) == pytest.approx(100.0 / (10 / 3.6) + 10.0)


def test_make_world_uses_the_episode_route_density_and_weather(town):
    spec = suites.episode_specs("carla", "new", 1, (7,), tasks=("one_turn",))[0]
    state = suites.make_world(spec, TOWN, town=town_lib.generate_town(spec.town_seed, TOWN))
    assert state.static.config.density == "empty" and len(state.cars) == 0
    assert state.static.config.dt == pytest.approx(0.05)
    assert not suites.is_training_weather(state.static.lighting)
    assert _turns(state.static.town, state.static.route) == 1
    again = suites.make_world(spec, TOWN)
    np.testing.assert_array_equal(again.static.route.points, state.static.route.points)


def test_make_world_with_exact_gnss_changes_only_the_gps(town):
    spec = suites.episode_specs("nocrash", "train", 1, (7,), tasks=("regular",))[0]
    town = town_lib.generate_town(spec.town_seed, TOWN)
    noisy = suites.make_world(spec, TOWN, town=town)
    exact = suites.make_world(spec, TOWN, town=town, gnss=gnss_lib.scaled(gnss_lib.GnssConfig(),
                                                                          0.0))
    np.testing.assert_array_equal(exact.static.route.points, noisy.static.route.points)
    np.testing.assert_array_equal(exact.cars.s, noisy.cars.s)
    np.testing.assert_array_equal(exact.gnss.position_error, 0.0)
    assert np.abs(noisy.gnss.position_error).max() > 0
    obs = world_lib.observe(exact)
    np.testing.assert_array_equal(obs["gps"], exact.ego_pose[:2])
    assert math.remainder(obs["imu_yaw"] - exact.ego_pose[2], 2 * math.pi) == pytest.approx(
        0.0, abs=1e-12)
