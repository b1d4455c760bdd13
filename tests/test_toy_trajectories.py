import numpy as np
import pytest

from cict_jax import potential_map as pm
from cict_jax.io.input_pipeline import decode_trajectory_example
from data_pipelines import build
from data_pipelines.toy_trajectories import toy_world


def test_builds_and_decodes(toy_data_dir):
    sources = {
        s: build.data_source("toy_trajectories/tiny", s, toy_data_dir)
        for s in ("train", "validation", "test")
    }
    assert {s: len(v) for s, v in sources.items()} == {"train": 48, "validation": 16, "test": 16}
    ex = decode_trajectory_example(sources["train"][0])
    assert ex["maps"].shape == (10, pm.MAP_HEIGHT, pm.MAP_WIDTH) and ex["maps"].dtype == np.uint8
    assert ex["positions"].shape == (31, 2) and ex["valid"].all()
    values = np.unique(ex["maps"])
    assert set(values.tolist()) <= {0} | set(range(127, 256))
    assert 255 in values or values.max() > 200  # the intention is drawn


@pytest.mark.parametrize("seed", range(12))
def test_labels_are_consistent_kinematics(seed):
    s = toy_world.sample(np.random.default_rng(seed))
    t = s.times.astype(np.float64)
    # positions integrate velocities (trapezoid), velocities integrate accelerations
    dt = np.diff(t)[:, None]
    pos_int = np.concatenate(
        [[[0, 0]], np.cumsum(0.5 * (s.velocities[1:] + s.velocities[:-1]) * dt, 0)]
    )
    np.testing.assert_allclose(s.positions, pos_int, atol=0.08 + 0.01 * np.abs(s.positions).max())
    vel_int = s.velocities[0] + np.concatenate(
        [[[0, 0]], np.cumsum(0.5 * (s.accelerations[1:] + s.accelerations[:-1]) * dt, 0)]
    )
    np.testing.assert_allclose(s.velocities, vel_int, atol=0.25)
    assert np.linalg.norm(s.velocities[0]) == pytest.approx(s.v0, rel=1e-5)
    assert 0.0 <= s.v0 <= 12.0
    np.testing.assert_allclose(s.positions[0], 0.0, atol=1e-6)
    assert s.velocities[0, 1] == pytest.approx(0.0, abs=1e-5)  # heading of t0 is +x


def test_deterministic_and_splits_differ(toy_data_dir):
    a = toy_world.sample(np.random.default_rng([1000, 3]))
    b = toy_world.sample(np.random.default_rng([1000, 3]))
    np.testing.assert_array_equal(a.maps, b.maps)
    np.testing.assert_array_equal(a.positions, b.positions)
    train = build.data_source("toy_trajectories/tiny", "train", toy_data_dir)
    test = build.data_source("toy_trajectories/tiny", "test", toy_data_dir)
    v_train = {round(float(train[i]["v0"]), 5) for i in range(len(train))}
    v_test = {round(float(test[i]["v0"]), 5) for i in range(len(test))}
    assert not v_train & v_test


def test_unknown_dataset_or_config(tmp_path):
    with pytest.raises(ValueError, match="unknown dataset"):
        build.get_builder("toys/tiny", tmp_path)
    with pytest.raises(ValueError, match="unknown config 'huge'"):
        build.get_builder("toy_trajectories/huge", tmp_path)
    with pytest.raises(FileNotFoundError, match="not built"):
        build.data_source("toy_trajectories/tiny", "train", tmp_path)
