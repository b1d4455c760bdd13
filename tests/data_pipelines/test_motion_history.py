"""The ``motion_history`` feature (the VTGNet-style baseline's input): hand-worked values of
``features.motion_history``, synthetic_driving's against the world log recorded again,
kitti_odometry's against a constant-rate circle, and the builds of 1.0.0 (without it): still
readable, with a clear error naming the dataset, the feature and the rebuild for a model that
needs it."""

import shutil
from pathlib import Path

import numpy as np
import pytest
import tensorflow_datasets as tfds

from cict_jax import config as config_lib
from cict_jax import geometry
from cict_jax.io import input_pipeline, kitti
from cict_jax.sim import drive as drive_lib
from cict_jax.sim import world as world_lib
from data_pipelines import build
from data_pipelines import features as ft
from data_pipelines.synthetic_driving import synthetic_driving_dataset_builder as sd
from experiments import comparative, table1

NAME = "synthetic_driving/tiny"


def test_motion_history_hand_worked():
    # A drive at 10 Hz: straight along +x at 2 m/s, then turning left at 0.5 rad/s.
    times = np.array([0.0, 0.1, 0.2, 0.3])
    xy = np.array([[0.0, 0.0], [0.2, 0.0], [0.4, 0.0], [0.6, 0.01]])
    yaw = np.array([0.0, 0.0, 0.05, 0.10])
    speeds = np.array([2.0, 2.0, 2.1, 2.2])
    out = ft.motion_history(times, xy, yaw, speeds, [0, 1, 2, 3])
    # The ego frame of pose 3 (x = 0.6, y = 0.01, yaw 0.1): pose 1 is 0.4 m behind and 0.01 m
    # right in the world, rotated by -0.1 rad.
    np.testing.assert_allclose(out["positions"][1], [-0.39900, 0.02998], atol=1e-5)
    np.testing.assert_allclose(out["positions"][3], [0.0, 0.0], atol=1e-7)
    np.testing.assert_allclose(out["speeds"], speeds, rtol=1e-6)
    # Backward differences: 0 (pose 1), 0.05 / 0.1 and 0.05 / 0.1; pose 0 takes (0, 1].
    np.testing.assert_allclose(out["yaw_rates"], [0.0, 0.0, 0.5, 0.5], atol=1e-5)
    for name, shape in (("positions", (4, 2)), ("speeds", (4,)), ("yaw_rates", (4,))):
        assert out[name].shape == shape and out[name].dtype == np.float32
    # Crossing +-pi is a small turn, not a 2 pi jump.
    wrapped = ft.motion_history([0.0, 0.5], [[0, 0], [1, 0]], [3.1, -3.1], [1.0, 1.0], [0, 1])
    assert wrapped["yaw_rates"][1] == pytest.approx((2 * np.pi - 6.2) / 0.5, rel=1e-5)
    with pytest.raises(ValueError, match="frames: expected"):
        ft.motion_history(times, xy, yaw, speeds, [2, 4])


def _record(cfg, split):
    """The tiny config's drive of ``split`` recorded again (the builder's seeds and length)."""
    town_seed = sd.split_town_seeds(split, 1)[0]
    seed = sd.drive_seed(town_seed, 0)
    rng = np.random.default_rng([seed, 17])
    names = [d for d, _ in cfg.densities]
    weights = np.array([w for _, w in cfg.densities], np.float64)
    density = names[int(rng.choice(len(names), p=weights / weights.sum()))]
    return drive_lib.record_drive(
        sd._town(town_seed, cfg.town), seed,
        cfg.examples_per_drive + cfg.num_frames - 1 + sd.HORIZON_FRAMES,
        world_lib.WorldConfig(density=density), warmup_frames=cfg.warmup_frames)


def test_synthetic_history_is_the_logged_motion_of_the_past_frames(synthetic_tiny_dir):
    builder = build.get_builder(NAME, synthetic_tiny_dir)
    assert str(builder.version) == build.current_version(NAME) == "1.1.0"
    cfg = builder.builder_config
    k = cfg.num_frames
    log = _record(cfg, "test")
    source = build.data_source(NAME, "test", synthetic_tiny_dir)
    assert len(source) == cfg.examples_per_drive
    for index in range(len(source)):
        ex = source[index]
        i = int(ex["frame"])
        np.testing.assert_allclose(ex["pose"], log.poses[i], atol=1e-3)  # the same drive
        m = ex["motion_history"]
        past = np.arange(i - k + 1, i + 1)
        # Independently: the world-to-ego transform of geometry, unwrapped yaw differences.
        want_xy = geometry.world_to_ego(log.poses[past, :2], log.poses[i])
        np.testing.assert_allclose(m["positions"], want_xy, atol=1e-4)
        np.testing.assert_allclose(m["speeds"], log.speeds[past], rtol=1e-5, atol=1e-6)
        assert m["speeds"][-1] == pytest.approx(float(ex["v0"]), abs=1e-6)
        unwrapped = np.unwrap(log.poses[:, 2])
        # The interval that ends at each frame; the first frame of the log takes the next one.
        ends = np.maximum(past, 1)
        want_rate = ((unwrapped[ends] - unwrapped[ends - 1])
                     / (log.times[ends] - log.times[ends - 1]))
        np.testing.assert_allclose(m["yaw_rates"], want_rate, atol=1e-4)
        decoded = input_pipeline.decode_motion_history(ex, k)
        np.testing.assert_array_equal(decoded[:, 2], m["speeds"])


def _write_odometry(root, times, xy, yaw):
    """The KITTI odometry files (sequence 04) of a rear-axle drive: camera 0 poses, 1.08 m
    ahead of the rear axle, as 3 x 4 row-major camera-to-world matrices."""
    xy = xy + kitti.CAMERA0_AHEAD_OF_REAR_AXLE * np.stack([np.cos(yaw), np.sin(yaw)], -1)
    (root / "poses").mkdir(parents=True)
    (root / "sequences" / "04").mkdir(parents=True)
    rows = []
    for (x, y), a in zip(xy, yaw, strict=True):
        c, s = np.cos(a), np.sin(a)
        pose = np.array([[c, 0.0, -s, -y], [0.0, 1.0, 0.0, 0.0], [s, 0.0, c, x]])
        rows.append(" ".join(f"{v:.9e}" for v in pose.ravel()))
    (root / "poses" / "04.txt").write_text("\n".join(rows) + "\n")
    (root / "sequences" / "04" / "times.txt").write_text(
        "\n".join(f"{v:.6e}" for v in times) + "\n")


def test_kitti_odometry_history_of_a_constant_turn(tmp_path):
    # 8 m/s on a 20 m circle to the left: yaw rate 0.4 rad/s, the past on the same circle.
    n, radius, speed = 80, 20.0, 8.0
    t = np.arange(n) * 0.1
    theta = speed / radius * t
    xy = radius * np.stack([np.sin(theta), 1 - np.cos(theta)], -1)
    _write_odometry(tmp_path / "manual", t, xy, theta)
    build.build("kitti_odometry/seq04", tmp_path / "data", tmp_path / "manual")
    source = build.data_source("kitti_odometry/seq04", "test", tmp_path / "data")
    assert len(source) > 10
    for index in range(len(source)):
        m = source[index]["motion_history"]
        tau = np.arange(9, -1, -1) * 0.1  # seconds before t0 of the K = 10 past frames
        want = np.stack([-radius * np.sin(speed / radius * tau),
                         radius * (1 - np.cos(speed / radius * tau))], -1)
        np.testing.assert_allclose(m["positions"], want, atol=2e-4)
        np.testing.assert_allclose(m["yaw_rates"], speed / radius, rtol=1e-3)
        np.testing.assert_allclose(m["speeds"], speed, rtol=1e-2)
        assert m["speeds"][-1] == pytest.approx(float(source[index]["v0"]), abs=1e-6)


def _vtgnet(dataset):
    return comparative.run_config(table1.MODELS["VTGNet"], comparative.BUDGETS["tiny"],
                                  dataset, 0).model


def test_a_build_of_1_0_0_stays_readable_and_vtgnet_is_told_to_rebuild(
        tmp_path, synthetic_tiny_dir, monkeypatch):
    # A build made by the previous release (version 1.0.0, no motion_history).
    with monkeypatch.context() as patch:
        patch.setattr(sd.Builder, "VERSION", tfds.core.Version("1.0.0"))
        patch.setattr(sd.Builder, "SUPPORTED_VERSIONS", [])
        build.build(NAME, tmp_path)
    assert (tmp_path / "synthetic_driving" / "tiny" / "1.0.0" / "dataset_info.json").exists()
    builder = build.get_builder(NAME, tmp_path)
    assert str(builder.version) == "1.0.0" and build.is_built(NAME, tmp_path)
    features = set(builder.info.features.keys())
    assert "motion_history" not in features and "past_images" in features
    # The models that do not need it read it as before.
    source = build.data_source(NAME, "train", tmp_path)
    di_ct = comparative.run_config(table1.MODELS["DI+CT"], comparative.BUDGETS["tiny"], NAME,
                                   0).model
    input_pipeline.check_dataset_features(NAME, features, di_ct)
    assert input_pipeline.decode_model_example(source[0], di_ct)["past_images"].shape[0] == 10
    # The one that does is told which dataset lacks what, and how to get it.
    with pytest.raises(ValueError) as err:
        input_pipeline.check_dataset_features(NAME, features, _vtgnet(NAME))
    message = str(err.value)
    for part in ("'synthetic_driving/tiny'", "'motion_history'", "1.1.0",
                 "cict build-dataset synthetic_driving --config tiny"):
        assert part in message, message
    with pytest.raises(input_pipeline.ExampleError, match="rebuild"):
        input_pipeline.decode_model_example(source[0], _vtgnet(NAME))
    chosen, skipped = comparative.select_models("table1", table1.MODELS, None, NAME, features)
    assert "VTGNet" not in chosen and "DI+CT" in chosen
    assert "motion_history" in skipped["VTGNet"] and "rebuild" in skipped["VTGNet"]
    # Building now writes the current version beside it (copied here from the session's
    # build instead of generated again), which is then the one read.
    current = Path(build.get_builder(NAME, synthetic_tiny_dir).data_dir)
    shutil.copytree(current, tmp_path / "synthetic_driving" / "tiny" / current.name)
    assert str(build.get_builder(NAME, tmp_path).version) == "1.1.0"
    assert str(build.build(NAME, tmp_path).version) == "1.1.0"
    assert "motion_history" in build.get_builder(NAME, tmp_path).info.features


def test_build_targets_the_current_version_even_when_an_old_one_is_built(tmp_path):
    builder = build.get_builder(NAME, tmp_path, version=build.current_version(NAME))
    assert str(builder.version) == "1.1.0"
    assert str(build.get_builder(NAME, tmp_path, version="1.0.0").version) == "1.0.0"
    assert config_lib.TrajectoryConfig().motion_input == "v0"



def test_the_rebuild_table_names_versions_the_builders_have_reached():
    for feature, builders in input_pipeline.REBUILD_FEATURES.items():
        for name, since in builders.items():
            current = tuple(int(x) for x in build.current_version(name).split("."))
            assert current >= tuple(int(x) for x in since.split(".")), (feature, name)
