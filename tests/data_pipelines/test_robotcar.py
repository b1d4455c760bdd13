"""robotcar builder on fixture traversals (VO relative poses and Bayer stereo images)."""

import cv2
import numpy as np
import pytest

from cict_jax.io import robotcar as rc
from data_pipelines import build
from data_pipelines import features as ft

SPEED, RADIUS, RATE = 8.0, 25.0, 16.0
COLOUR = (200, 100, 30)


def bayer_gbrg(rgb):
    raw = np.zeros(rgb.shape[:2], np.uint8)
    raw[0::2, 0::2] = rgb[0::2, 0::2, 1]
    raw[0::2, 1::2] = rgb[0::2, 1::2, 2]
    raw[1::2, 0::2] = rgb[1::2, 0::2, 0]
    raw[1::2, 1::2] = rgb[1::2, 1::2, 1]
    return raw


def write_traversal(folder, n=80, glitches=()):
    """A left turn at constant speed, as VO rows (RobotCar axes: y right, yaw clockwise)."""
    stamps = 1400000000000000 + np.round(np.arange(n) * 1e6 / RATE).astype(np.int64)
    dpsi = SPEED / RATE / RADIUS
    rel = [RADIUS * np.sin(dpsi), -RADIUS * (1 - np.cos(dpsi)), 0.0, 0.0, 0.0, -dpsi]
    rows = ["source_timestamp,destination_timestamp,x,y,z,roll,pitch,yaw"]
    for k in range(n):
        values = [float("nan")] * 6 if ("nan_row" in glitches and k == 60) else rel
        fields = [str(stamps[k]), str(stamps[k] - 62500)] + [repr(float(v)) for v in values]
        rows.append(",".join(fields))
    if "bad_row" in glitches:
        rows[11] = rows[11].rsplit(",", 2)[0]
    (folder / "vo").mkdir(parents=True)
    (folder / "vo" / "vo.csv").write_text("\n".join(rows) + "\n")
    (folder / "stereo" / "centre").mkdir(parents=True)
    (folder / "stereo.timestamps").write_text("".join(f"{s} 1\n" for s in stamps))
    raw = bayer_gbrg(np.full((96, 128, 3), COLOUR, np.uint8))
    for k, s in enumerate(stamps):
        if "missing_image" in glitches and k == 30:
            continue
        cv2.imwrite(str(folder / "stereo" / "centre" / f"{s}.png"), raw)


def read_train(data_dir):
    src = build.data_source("robotcar/all_train", "train", data_dir)
    return sorted((src[i] for i in range(len(src))), key=lambda e: e["frame"])


def test_traversal_builds_with_labels_in_the_ego_convention(tmp_path):
    write_traversal(tmp_path / "manual" / "2014-05-06-12-54-54")
    build.build("robotcar/all_train", tmp_path / "data", tmp_path / "manual")
    examples = read_train(tmp_path / "data")
    # 16 Hz: 10 maps every 2nd frame need 19 frames; >= 1 s (16 frames) of future after t0.
    assert [e["frame"] for e in examples] == list(range(18, 64))
    e = examples[10]
    assert len(e["past_maps"]) == 10 and e["image"].shape == (128, 256, 3)
    np.testing.assert_allclose(e["image"][40:80, 100:150].reshape(-1, 3).mean(0), COLOUR, atol=1)
    assert e["v0"] == pytest.approx(SPEED, rel=1e-3)
    pos = e["trajectory"]["positions"][e["trajectory"]["valid"]]
    # A left turn: on the circle of radius 25 m centred at (0, +25) of the ego frame.
    np.testing.assert_allclose(np.linalg.norm(pos - [0.0, RADIUS], axis=-1), RADIUS, atol=1e-3)
    assert np.all(pos[1:, 1] > 0)
    np.testing.assert_allclose(e["trajectory"]["accelerations"][0], [0, SPEED**2 / RADIUS],
                               atol=0.02)
    # 25.5 m of drive left after frame 28: 1.0 rad to the left.
    assert ft.COMMANDS[e["command"]] == "left"
    # ``timestamp``: seconds since the traversal's first frame (tfds keeps float32); the
    # exact source time is ``source_time_us``.
    assert examples[0]["source_time_us"] == 1400000000000000 + round(18 * 1e6 / RATE)
    assert examples[0]["timestamp"] == pytest.approx(18 / RATE, abs=1e-6)
    np.testing.assert_allclose(np.diff([x["timestamp"] for x in examples]), 1 / RATE, atol=1e-6)


def test_glitches_follow_the_documented_rules(tmp_path, capsys):
    write_traversal(tmp_path / "manual" / "t", glitches=("nan_row", "missing_image"))
    build.build("robotcar/all_train", tmp_path / "data", tmp_path / "manual")
    out = capsys.readouterr().out
    assert "frame outside the odometry or in a gap over 1 s: 20" in out  # frames 60-79
    assert "missing stereo/centre image: 1" in out
    frames = [e["frame"] for e in read_train(tmp_path / "data")]
    # Poses end at frame 59 (the NaN row): examples up to 1 s before, frame 30 has no image.
    assert frames == [f for f in range(18, 44) if f != 30]


def test_malformed_odometry_fails_cleanly(tmp_path):
    write_traversal(tmp_path / "manual" / "t", glitches=("bad_row",))
    with pytest.raises(rc.RobotCarFormatError, match=r"vo\.csv:12: expected at least 8"):
        build.build("robotcar/all_train", tmp_path / "data", tmp_path / "manual")
    assert not build.is_built("robotcar/all_train", tmp_path / "data")


def test_chaining_and_axes_match_the_sdk_convention():
    rel = np.array([[1.0, 0.0, 0.0, 0.0, 0.0, -np.pi / 2], [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
    poses = rc.chain_relative_poses(rel)
    # Forward 1 m, turn 90 degrees to the left (negative yaw with z down), forward 1 m.
    np.testing.assert_allclose(poses[1][:3, 3], [1.0, -1.0, 0.0], atol=1e-12)
    xy, yaw = rc.planar(poses)
    np.testing.assert_allclose(xy, [[1.0, 0.0], [1.0, 1.0]], atol=1e-12)
    np.testing.assert_allclose(yaw, [np.pi / 2, np.pi / 2], atol=1e-12)
    # R = R_z(yaw) R_y(pitch) R_x(roll), checked against OpenCV's Rodrigues of each axis.
    r, p, y = 0.1, -0.2, 0.3
    expected = (cv2.Rodrigues(np.array([0, 0, y]))[0] @ cv2.Rodrigues(np.array([0, p, 0]))[0]
                @ cv2.Rodrigues(np.array([r, 0, 0]))[0])
    np.testing.assert_allclose(rc.se3_from_xyzrpy(np.array([0, 0, 0, r, p, y]))[:3, :3],
                               expected, atol=1e-12)


def test_demosaic_recovers_a_flat_colour():
    raw = bayer_gbrg(np.full((16, 16, 3), COLOUR, np.uint8))
    np.testing.assert_array_equal(rc.demosaic(raw)[4:12, 4:12], np.full((8, 8, 3), COLOUR))
    with pytest.raises(ValueError, match="Bayer"):
        rc.demosaic(np.zeros((4, 4, 3), np.uint8))


def test_radar_rate_poses_are_interpolated_to_camera_frames():
    from data_pipelines.robotcar import robotcar_dataset_builder as rb

    pose_t = np.array([0.0, 0.25, 0.5, 0.75, 2.5, 2.75])  # 4 Hz radar odometry, a 1.75 s hole
    xy = np.stack([10.0 * pose_t, np.zeros(6)], -1)
    yaw = 0.2 * pose_t
    query = np.array([0.0, 0.125, 0.6, 1.0, 2.6, 3.0])
    out_xy, out_yaw, ok = rb.interpolate_poses(pose_t, xy, yaw, query)
    np.testing.assert_array_equal(ok, [True, True, True, False, True, False])
    np.testing.assert_allclose(out_xy[ok, 0], 10.0 * query[ok])
    np.testing.assert_allclose(out_yaw[ok], 0.2 * query[ok])
