"""kitti_odometry builder: the real sequence 04, time-block splits, glitchy fixture drives."""

import os

import numpy as np
import pytest

from cict_jax import labels as lb
from cict_jax import potential_map as pm
from cict_jax.io import kitti
from data_pipelines import build
from data_pipelines import features as ft


def read_split(dataset, split, data_dir):
    src = build.data_source(dataset, split, data_dir)
    return sorted((src[i] for i in range(len(src))), key=lambda e: (e["drive"], e["frame"]))


@pytest.fixture(scope="module")
def seq04(shared_data, tmp_path_factory):
    data_dir = tmp_path_factory.mktemp("kitti_odometry")
    manual = os.path.join(shared_data, "kitti_odometry")
    build.build("kitti_odometry/seq04", data_dir, manual)
    return read_split("kitti_odometry/seq04", "test", data_dir), manual


def test_seq04_frames_and_timestamps(seq04):
    examples, manual = seq04
    times = kitti.read_times(os.path.join(manual, "sequences", "04", "times.txt"))
    frames = [e["frame"] for e in examples]
    # 271 frames: the first 9 only give history, the last 10 have < 1 s of future.
    assert frames == list(range(9, 261))
    np.testing.assert_allclose([e["timestamp"] for e in examples], times[9:261])
    assert {e["drive"] for e in examples} == {b"04"}
    assert not any(e["relabelled"] for e in examples)
    assert all(ft.COMMANDS[e["command"]] == "follow" for e in examples)  # a straight road


def test_seq04_labels_are_consistent_with_the_recording(seq04):
    examples, manual = seq04
    poses = kitti.read_odometry_poses(os.path.join(manual, "poses", "04.txt"))
    times = kitti.read_times(os.path.join(manual, "sequences", "04", "times.txt"))
    cam_xy = np.stack([poses[:, 2, 3], -poses[:, 0, 3]], -1)  # independent of the builder
    for e in examples:
        traj = e["trajectory"]
        valid = traj["valid"]
        remaining = times[-1] - e["timestamp"]  # >= 1 s for every kept frame
        np.testing.assert_array_equal(valid, traj["times"] <= remaining + 1e-5)
        assert valid.sum() >= 10
        t, pos, vel, acc = (traj[k][valid] for k in ("times", "positions", "velocities",
                                                      "accelerations"))
        np.testing.assert_allclose(pos[0], 0.0, atol=1e-5)
        # Positions integrate the velocities (trapezoid rule) to 10 cm over the horizon.
        steps = 0.5 * (vel[1:] + vel[:-1]) * np.diff(t)[:, None]
        integral = np.concatenate([[[0.0, 0.0]], np.cumsum(steps, axis=0)])
        np.testing.assert_allclose(pos, integral, atol=0.1)
        # Forward motion is +x; the road is straight.
        assert np.all(np.diff(pos[:, 0]) > 1.0) and np.abs(pos[:, 1]).max() < 1.0
        assert np.all(vel[:, 0] > 12.0) and np.abs(acc).max() < 3.0
        # v0 is the speed at t0: compare with central differences of the raw camera poses.
        i = e["frame"]
        raw = np.linalg.norm(cam_xy[i + 1] - cam_xy[i - 1]) / (times[i + 1] - times[i - 1])
        assert abs(e["v0"] - raw) < 0.3
        np.testing.assert_allclose(np.linalg.norm(vel[0]), e["v0"], rtol=1e-5)
    v0 = np.array([e["v0"] for e in examples])
    assert 12.4 < v0.min() and v0.max() < 15.9
    assert abs(np.median(v0) - 13.7) < 0.15


def test_seq04_maps_hold_the_30_m_future_path(seq04):
    examples, manual = seq04
    poses = kitti.read_odometry_poses(os.path.join(manual, "poses", "04.txt"))
    xy, yaw = kitti.odometry_to_planar(poses)
    e = examples[100]
    maps = np.stack(e["past_maps"])
    assert maps.shape == (10, pm.MAP_HEIGHT, pm.MAP_WIDTH, 1) and maps.dtype == np.uint8
    for k, frame in enumerate(range(e["frame"] - 9, e["frame"] + 1)):
        expected = pm.render_potential_map(lb.future_path(xy, yaw, frame))
        np.testing.assert_array_equal(maps[k, ..., 0], expected)
    # The intention runs straight ahead through the whole 25 m map; no obstacles.
    assert np.all(maps[-1, :, pm.MAP_WIDTH // 2, 0] > 200)
    assert maps.min() >= pm.FREE
    np.testing.assert_allclose(e["world_pose"], [xy[e["frame"], 0], xy[e["frame"], 1],
                                                 yaw[e["frame"]]])


def test_tiny_time_blocks_are_contiguous_and_disjoint(shared_data, tmp_path):
    manual = os.path.join(shared_data, "kitti_odometry")
    builder = build.build("kitti_odometry/tiny", tmp_path, manual)
    assert set(builder.info.splits) == {"train", "validation", "test"}
    blocks = {"train": (0, 190), "validation": (190, 217), "test": (217, 271)}
    for split, (lo, hi) in blocks.items():
        examples = read_split("kitti_odometry/tiny", split, tmp_path)
        frames = [e["frame"] for e in examples]
        # Each block is its own drive: 9 history frames at its start, >= 1 s future at its end.
        assert frames == list(range(lo + 9, hi - 10)), split
        assert {e["drive"] for e in examples} == {f"04[{lo}:{hi}]".encode()}


def planar_pose(x, y, yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, 0.0, -s, -y], [0.0, 1.0, 0.0, 0.0], [s, 0.0, c, x]])


def write_sequence(root, times, xy, yaw, sequence="04"):
    """Writes the odometry files of a rear-axle drive (camera 0 is 1.08 m ahead of it)."""
    heading = np.stack([np.cos(yaw), np.sin(yaw)], -1)
    xy = xy + kitti.CAMERA0_AHEAD_OF_REAR_AXLE * heading
    (root / "poses").mkdir(parents=True, exist_ok=True)
    (root / "sequences" / sequence).mkdir(parents=True, exist_ok=True)
    poses = [planar_pose(x, y, a) for x, y, a in zip(xy[:, 0], xy[:, 1], yaw, strict=True)]
    rows = [" ".join(f"{v:.9e}" for v in pose.ravel()) for pose in poses]
    (root / "poses" / f"{sequence}.txt").write_text("\n".join(rows) + "\n")
    (root / "sequences" / sequence / "times.txt").write_text(
        "\n".join(f"{t:.6e}" for t in times) + "\n"
    )


def circle(n=80, radius=20.0, speed=8.0):
    t = np.arange(n) * 0.1
    theta = speed / radius * t
    xy = radius * np.stack([np.sin(theta), 1 - np.cos(theta)], -1)
    return t, xy, theta


def test_duplicate_times_and_gaps_follow_the_documented_rules(tmp_path, capsys):
    t, xy, yaw = circle()
    t[30] = t[29]  # duplicated timestamp: frame 30 is dropped
    t[50:] += 1.0  # a 1.1 s gap: the drive splits into frames 0-49 and 50-79
    write_sequence(tmp_path / "manual", t, xy, yaw)
    build.build("kitti_odometry/seq04", tmp_path / "data", tmp_path / "manual")
    summary = capsys.readouterr().out
    assert "[test] " in summary and "duplicate timestamp: 1" in summary and "gap: 1" in summary
    examples = read_split("kitti_odometry/seq04", "test", tmp_path / "data")
    by_drive = {}
    for e in examples:
        by_drive.setdefault(e["drive"], []).append(e["frame"])
    # Piece 0: 49 frames (30 dropped), examples from its 10th frame (frame 9) to 1 s before
    # its end (frame 39); piece 1: frames 50-79, examples 59-69.
    assert by_drive[b"04#0"] == list(range(9, 30)) + list(range(31, 40))
    assert by_drive[b"04#1"] == list(range(59, 70))
    # A constant left turn of 1.5 rad over 30 m at 8 m/s.
    e = next(e for e in examples if e["frame"] == 20)
    assert ft.COMMANDS[e["command"]] == "left"
    np.testing.assert_allclose(e["v0"], 8.0, rtol=2e-3)
    acc = e["trajectory"]["accelerations"]
    np.testing.assert_allclose(acc[0], [0.0, 8.0**2 / 20.0], atol=0.02)
    pos = e["trajectory"]["positions"]
    np.testing.assert_allclose(np.linalg.norm(pos - [0.0, 20.0], axis=-1), 20.0, atol=1e-3)


@pytest.mark.parametrize("defect", ["count", "line"])
def test_a_failing_build_leaves_nothing_that_looks_built(tmp_path, defect):
    t, xy, yaw = circle()
    write_sequence(tmp_path / "manual", t, xy, yaw)
    if defect == "count":
        times = tmp_path / "manual" / "sequences" / "04" / "times.txt"
        times.write_text("\n".join(times.read_text().splitlines()[:-1]) + "\n")
        match = r"04\.txt has 80 poses but .*times\.txt has 79 times"
    else:
        poses = tmp_path / "manual" / "poses" / "04.txt"
        lines = poses.read_text().splitlines()
        lines[41] = lines[41].rsplit(" ", 1)[0]
        poses.write_text("\n".join(lines) + "\n")
        match = r"04\.txt:42: expected 12 numbers"
    with pytest.raises(kitti.KittiFormatError, match=match):
        build.build("kitti_odometry/seq04", tmp_path / "data", tmp_path / "manual")
    assert not build.is_built("kitti_odometry/seq04", tmp_path / "data")
    with pytest.raises(FileNotFoundError):
        build.data_source("kitti_odometry/seq04", "test", tmp_path / "data")


def test_missing_files_name_the_expected_layout(tmp_path):
    (tmp_path / "manual" / "poses").mkdir(parents=True)
    (tmp_path / "manual" / "poses" / "README").write_text("empty\n")
    with pytest.raises(FileNotFoundError, match=r"(?s)poses/04\.txt not found.*MANUAL_DIR/poses"):
        build.build("kitti_odometry/seq04", tmp_path / "data", tmp_path / "manual")


def test_splits_larger_than_the_shuffle_buffer_spill_to_disk(shared_data, tmp_path, monkeypatch):
    from tensorflow_datasets.core import shuffle as tfds_shuffle

    monkeypatch.setattr(tfds_shuffle, "MAX_MEM_BUFFER_SIZE", 100_000)  # ~5 examples
    manual = os.path.join(shared_data, "kitti_odometry")
    build.build("kitti_odometry/seq04", tmp_path, manual)
    examples = read_split("kitti_odometry/seq04", "test", tmp_path)
    assert [e["frame"] for e in examples] == list(range(9, 261))
    assert not list(tmp_path.rglob("bucket_*.tmp"))  # the spilled buckets are cleaned up
