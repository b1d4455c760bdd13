"""The synthetic_driving builder: builds `tiny`, decodes with the documented shapes, is
deterministic, splits by town, rejects bad configs, and leaves nothing complete-looking when
interrupted."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from cict_jax import potential_map as pm
from cict_jax.sim.lidar import LidarConfig
from data_pipelines import build
from data_pipelines.synthetic_driving import synthetic_driving_dataset_builder as sd

NAME = "synthetic_driving/tiny"
SENSOR = np.array(LidarConfig().position)  # LiDAR origin in the ego frame


@pytest.fixture(scope="module")
def data_dir(synthetic_tiny_dir):
    return synthetic_tiny_dir


def _examples(data_dir, split):
    src = build.data_source(NAME, split, data_dir)
    return [src[i] for i in range(len(src))]


def test_tiny_builds_with_documented_features(data_dir):
    assert build.is_built(NAME, data_dir)
    builder = build.get_builder(NAME, data_dir)
    cfg = builder.builder_config
    for split in ("train", "validation", "test"):
        assert builder.info.splits[split].num_examples == cfg.examples_per_drive
    ex = _examples(data_dir, "train")[0]
    k = cfg.num_frames
    assert ex["image"].shape == (128, 256, 3) and ex["image"].dtype == np.uint8
    assert ex["route_map"].shape == (128, 256, 3)
    assert ex["intention"].shape == (128, 256, 1)
    assert len(ex["past_maps"]) == k and ex["past_maps"][0].shape == (200, 400, 1)
    assert len(ex["past_images"]) == k and ex["past_images"][0].shape == (128, 256, 3)
    assert ex["lidar"].ndim == 2 and ex["lidar"].shape[1] == 4 and ex["lidar"].dtype == np.float32
    assert np.linalg.norm(ex["lidar"][:, :3] - SENSOR, axis=1).max() <= 50.0 + 0.2
    assert ex["gps"].shape == (2,) and ex["pose"].shape == (3,)
    traj = ex["trajectory"]
    assert traj["positions"].shape == (31, 2) and traj["valid"].all()
    np.testing.assert_allclose(traj["times"], np.linspace(0, 3, 31), atol=1e-6)
    np.testing.assert_allclose(traj["positions"][0], 0.0, atol=1e-5)
    assert np.linalg.norm(traj["velocities"][0]) == pytest.approx(ex["v0"], abs=1e-4)
    # GPS within a few metres of the truth; the route map shows the route.
    assert np.linalg.norm(ex["gps"] - ex["pose"][:2]) < 10.0
    assert (ex["route_map"] == 255).any()


def test_maps_images_and_labels_are_consistent(data_dir):
    by_frame = {int(ex["frame"]): ex for ex in _examples(data_dir, "train")}
    frames = sorted(by_frame)
    assert frames == list(range(frames[0], frames[0] + len(frames)))
    for f in frames:
        ex = by_frame[f]
        cmap = ex["past_maps"][-1][..., 0]
        values = np.unique(cmap)
        assert np.all((values == pm.OBSTACLE) | (values >= pm.FREE))
        assert (cmap >= 200).any()  # the intention shows in the map
        assert (ex["intention"] == 255).any()
        # The last past image is the current image (JPEG vs PNG of the same render).
        diff = np.abs(ex["past_images"][-1].astype(int) - ex["image"].astype(int)).mean()
        assert diff < 4.0
        if f - 1 in by_frame:
            prev = by_frame[f - 1]
            np.testing.assert_array_equal(ex["past_maps"][-2], prev["past_maps"][-1])
            np.testing.assert_array_equal(ex["past_images"][-2], prev["past_images"][-1])
            assert ex["timestamp"] == pytest.approx(prev["timestamp"] + 0.1, abs=1e-4)


def test_regenerating_a_drive_gives_identical_examples(data_dir):
    builder = build.get_builder(NAME, data_dir)
    cfg = builder.builder_config
    stored = {int(ex["frame"]): ex for ex in _examples(data_dir, "validation")}
    town_seed = sd.split_town_seeds("validation", 1)[0]
    fresh = dict(sd.drive_examples(sd.DriveTask("validation", town_seed, 0, cfg)))
    assert len(fresh) == len(stored)
    for key, ex in fresh.items():
        frame = int(key.rsplit("/", 1)[1])
        old = stored[frame]
        image = cv2.imdecode(np.frombuffer(ex["image"], np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
        np.testing.assert_array_equal(image, old["image"])
        np.testing.assert_array_equal(ex["lidar"], old["lidar"])
        np.testing.assert_allclose(ex["trajectory"]["positions"], old["trajectory"]["positions"])
        assert ex["relabelled"] == old["relabelled"]


def test_splits_use_disjoint_towns(data_dir):
    towns = {
        split: {int(ex["town"]) for ex in _examples(data_dir, split)}
        for split in ("train", "validation", "test")
    }
    assert not towns["train"] & towns["validation"]
    assert not towns["train"] & towns["test"]
    assert not towns["validation"] & towns["test"]
    seeds = [set(sd.split_town_seeds(s, 50)) for s in sd.SPLIT_TOWN_SEEDS]
    assert not (seeds[0] & seeds[1]) and not (seeds[0] & seeds[2]) and not (seeds[1] & seeds[2])
    train = _examples(data_dir, "train")[0]["image"]
    test = _examples(data_dir, "test")[0]["image"]
    assert not np.array_equal(train, test)


def test_unknown_config_and_bad_settings_are_clear_errors():
    with pytest.raises(ValueError, match="unknown config 'huge'"):
        build.get_builder("synthetic_driving/huge")
    with pytest.raises(ValueError, match="density"):
        sd.SyntheticDrivingConfig(name="x", densities=(("rush", 1.0),))
    with pytest.raises(ValueError, match="split"):
        sd.SyntheticDrivingConfig(name="x", towns=(("holdout", 1),))


def test_interrupted_build_leaves_no_complete_looking_dataset(tmp_path, monkeypatch):
    real = sd.drive_examples

    def failing(task, rig=None, stats=None):
        if task.split == "test":
            raise RuntimeError("interrupted")
        yield from real(task, rig, stats)

    monkeypatch.setattr(sd, "drive_examples", failing)
    with pytest.raises(RuntimeError, match="interrupted"):
        build.build(NAME, tmp_path)
    assert not build.is_built(NAME, tmp_path)
    assert not list(Path(tmp_path).rglob("dataset_info.json"))
    with pytest.raises(FileNotFoundError, match="not built"):
        build.data_source(NAME, "train", tmp_path)


def test_show_sample_writes_a_panel(data_dir, tmp_path, capsys):
    from cict_jax import cli

    out = tmp_path / "panel.png"
    args = [
        "show-sample",
        "--dataset",
        NAME,
        "--split",
        "train",
        "--index",
        "2",
        "--out",
        str(out),
        "--data-dir",
        str(data_dir),
    ]
    assert cli.main(args) == 0
    panel = cv2.imread(str(out))
    assert panel is not None and panel.shape[0] >= 200 and panel.shape[1] > 3 * 390
    # The magenta intention tint is on the camera cell.
    rgb = panel[..., ::-1].astype(int)
    magenta = (rgb[..., 0] > 120) & (rgb[..., 2] > 120) & (rgb[..., 1] < 90)
    assert magenta.sum() > 200
    bad = [
        "show-sample",
        "--dataset",
        NAME,
        "--split",
        "train",
        "--index",
        "999",
        "--out",
        str(tmp_path / "x.png"),
        "--data-dir",
        str(data_dir),
    ]
    assert cli.main(bad) == 2
    assert "--index 999" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_drive_stats_count_a_clean_expert_drive():
    cfg = build.get_builder(NAME).builder_config
    stats = sd.DriveStats()
    task = sd.DriveTask("train", sd.split_town_seeds("train", 1)[0], 0, cfg)
    n = sum(1 for _ in sd.drive_examples(task, stats=stats))
    assert stats.drives == 1 and stats.examples == n == cfg.examples_per_drive
    assert stats.frames == n + cfg.num_frames - 1 + sd.HORIZON_FRAMES
    assert stats.collisions == 0 and stats.lane_departures == 0 and stats.emergencies == 0


def test_splits_larger_than_the_memory_buffer_spill_to_disk_without_tensorflow(
    data_dir, tmp_path, monkeypatch
):
    # A 10 kB buffer makes every split spill into tfds' bucket files.
    monkeypatch.setattr(sd, "SHUFFLE_BUFFER_BYTES", 10_000)
    build.build(NAME, tmp_path)
    assert build.is_built(NAME, tmp_path)
    spilled = build.data_source(NAME, "test", tmp_path)
    reference = build.data_source(NAME, "test", data_dir)
    assert len(spilled) == len(reference)
    for i in range(len(reference)):
        a, b = spilled[i], reference[i]
        assert a["frame"] == b["frame"]
        np.testing.assert_array_equal(a["image"], b["image"])
    assert not list(Path(tmp_path).rglob("bucket_*.tmp"))


def test_grain_training_batches_from_the_data_source(data_dir):
    from cict_jax.io import input_pipeline

    source = build.data_source(NAME, "train", data_dir)
    batches = input_pipeline.train_iterator(source, 4, seed=0)
    batch = next(batches)
    assert batch["maps"].shape == (4, 10, 200, 400) and batch["maps"].dtype == np.uint8
    assert batch["positions"].shape == (4, 31, 2)
    again = next(input_pipeline.train_iterator(source, 4, seed=0))
    np.testing.assert_array_equal(batch["positions"], again["positions"])
