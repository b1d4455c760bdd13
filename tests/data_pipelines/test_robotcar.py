"""robotcar builder on fixture traversals (VO relative poses, Bayer stereo images, SDK camera
models and velodyne_left scans)."""

import cv2
import numpy as np
import pytest

from cict_jax import geometry
from cict_jax import potential_map as pm
from cict_jax.io import robotcar as rc
from data_pipelines import build
from data_pipelines import features as ft
from data_pipelines.robotcar import robotcar_dataset_builder as rb

SPEED, RADIUS, RATE = 8.0, 25.0, 16.0
COLOUR = (200, 100, 30)


def bayer_gbrg(rgb):
    raw = np.zeros(rgb.shape[:2], np.uint8)
    raw[0::2, 0::2] = rgb[0::2, 0::2, 1]
    raw[0::2, 1::2] = rgb[0::2, 1::2, 2]
    raw[1::2, 0::2] = rgb[1::2, 0::2, 0]
    raw[1::2, 1::2] = rgb[1::2, 1::2, 1]
    return raw


def write_traversal(folder, n=80, glitches=(), raw=None, scan=None):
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
    if raw is None:
        raw = bayer_gbrg(np.full((96, 128, 3), COLOUR, np.uint8))
    if scan is not None:
        # One sweep 10 ms after every frame, in the SDK layout (float32 rows x, y, z, i).
        (folder / "velodyne_left").mkdir()
        scan_stamps = stamps + 10000
        listed = [s for k, s in enumerate(scan_stamps) if not ("scan_gap" in glitches and k == 75)]
        (folder / "velodyne_left.timestamps").write_text("".join(f"{s} 1\n" for s in listed))
        for k, s in enumerate(scan_stamps):
            if "missing_scan" in glitches and k == 70:
                continue
            points = scan.copy()
            if "nan_point" in glitches and k == 20:
                points[0, 1] = np.nan
            data = np.ascontiguousarray(points.T, np.float32).tobytes()
            if "truncated_scan" in glitches and k == 40:
                data = data[:-6]
            if "scrambled_scan" in glitches and k == 25:
                data = data[:-16]  # one point short: still a multiple of 16 bytes
            if "empty_scan" in glitches and k == 50:
                data = b""
            (folder / "velodyne_left" / f"{s}.bin").write_bytes(data)
    for k, s in enumerate(stamps):
        if "missing_image" in glitches and k == 30:
            continue
        image = raw[::2, ::2] if ("wrong_size_image" in glitches and k == 46) else raw
        cv2.imwrite(str(folder / "stereo" / "centre" / f"{s}.png"), image)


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
    assert "images not undistorted (no camera model in" in out
    assert "velodyne_left (maps without obstacles): 1" in out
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


# --------------------------------------------------------------------------------------------
# Camera models: intrinsics, distortion LUT, undistortion
# --------------------------------------------------------------------------------------------

INTRINSICS = "40.0 41.0 64.5 48.25\n0 0 1 0\n1 0 0 0\n0 1 0 0\n0 0 0 1\n"


def pixel_grid(h, w):
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float64)
    return cols, rows


def write_models(models, shift_px=0, shape=(96, 128)):
    """Centre-camera model whose LUT reads each pixel ``shift_px`` columns to its left."""
    models.mkdir(parents=True)
    (models / "stereo_narrow_left.txt").write_text(INTRINSICS)
    cols, rows = pixel_grid(*shape)
    rc.write_distortion_lut(models / "stereo_narrow_left_distortion_lut.bin", cols - shift_px, rows)


def test_lut_round_trips_and_checks_its_size(tmp_path):
    rng = np.random.default_rng(0)
    map_x, map_y = rng.uniform(0, 40, (2, 6, 10))
    path = tmp_path / "stereo_narrow_left_distortion_lut.bin"
    rc.write_distortion_lut(path, map_x, map_y)
    # The SDK layout: 2 x (H*W) float64, all u (row-major) then all v.
    raw = np.fromfile(path, np.float64)
    np.testing.assert_array_equal(raw, np.concatenate([map_x.ravel(), map_y.ravel()]))
    got_x, got_y = rc.read_distortion_lut(path, (6, 10))
    np.testing.assert_allclose(got_x, map_x, rtol=1e-6)
    np.testing.assert_allclose(got_y, map_y, rtol=1e-6)
    with pytest.raises(rc.RobotCarFormatError, match=r"distortion_lut\.bin: 960 bytes; expected "
                       r"2 x 6 x 11"):
        rc.read_distortion_lut(path, (6, 11))


def test_undistort_identity_keeps_and_shift_lut_shifts_the_image():
    rng = np.random.default_rng(1)
    image = rng.integers(0, 256, (12, 20, 3), dtype=np.uint8)
    cols, rows = pixel_grid(12, 20)
    same = rc.undistort(image, cols.astype(np.float32), rows.astype(np.float32))
    np.testing.assert_array_equal(same, image)
    shifted = rc.undistort(image, (cols - 3).astype(np.float32), rows.astype(np.float32))
    np.testing.assert_array_equal(shifted[:, 3:], np.roll(image, 3, axis=1)[:, 3:])
    np.testing.assert_array_equal(shifted[:, :3], 0)
    # A half-pixel shift is the bilinear mean of neighbours (OpenCV's fixed-point weights).
    half = rc.undistort(image, (cols + 0.5).astype(np.float32), rows.astype(np.float32))
    mean = (image[:, :-1].astype(float) + image[:, 1:]) / 2
    np.testing.assert_allclose(half[:, :-1], mean, atol=1)


def test_malformed_intrinsics_name_the_file_and_line(tmp_path):
    path = tmp_path / "stereo_narrow_left.txt"
    path.write_text(INTRINSICS)
    model = rc.read_intrinsics(path)
    assert (model.fx, model.fy, model.cx, model.cy) == (40.0, 41.0, 64.5, 48.25)
    np.testing.assert_array_equal(model.G_camera_image[0], [0, 0, 1, 0])
    # Halving the image: focal lengths halve, pixel centres map (u + 0.5) / 2 - 0.5.
    camera = rc.ego_camera(model, (96, 128), stereo_height=1.5).resized(48, 64)
    np.testing.assert_allclose(camera.K, [[20, 0, 32.0], [0, 20.5, 23.875], [0, 0, 1]])
    # A point 10 m ahead at the camera's height is on the optical axis; one 1 m to the left
    # and on the ground is left of and below it by f * 1 / 10 and f * 1.5 / 10.
    uv, depth = geometry.project_points(camera, np.array([[10.0, 0.0, 1.5], [10.0, 1.0, 0.0]]))
    np.testing.assert_allclose(depth, 10.0)
    np.testing.assert_allclose(uv, [[32.0, 23.875], [32.0 - 2.0, 23.875 + 3.075]], atol=1e-9)
    path.write_text("400.0 410.0 64.5\n" + INTRINSICS.split("\n", 1)[1])
    with pytest.raises(rc.RobotCarFormatError, match=r"stereo_narrow_left\.txt:1: expected "
                       r"'fx fy cx cy'"):
        rc.read_intrinsics(path)
    path.write_text("\n".join(INTRINSICS.splitlines()[:4]))
    with pytest.raises(rc.RobotCarFormatError, match=r"stereo_narrow_left\.txt:5: missing"):
        rc.read_intrinsics(path)
    path.write_text(INTRINSICS.replace("0 1 0 0", "0 1 x 0"))
    with pytest.raises(rc.RobotCarFormatError, match=r"stereo_narrow_left\.txt:4: expected 4"):
        rc.read_intrinsics(path)


# --------------------------------------------------------------------------------------------
# velodyne_left
# --------------------------------------------------------------------------------------------

STEREO_HEIGHT = 1.5  # the config default
BOX = (10.0, 10.6, 1.7, 2.5)  # x0, x1, y0, y1 in the ego frame: on the left turn's path


def ego_to_sensor(ego, extrinsics=rc.DEFAULT_VELODYNE_LEFT_EXTRINSICS):
    """Inverse of the documented chain: ego -> stereo (y right, z down) -> sensor."""
    stereo = np.stack([ego[:, 0], -ego[:, 1], STEREO_HEIGHT - ego[:, 2]], -1)
    g = np.linalg.inv(rc.se3_from_xyzrpy(np.asarray(extrinsics)))
    return stereo @ g[:3, :3].T + g[:3, 3]


def box_scan():
    """(N, 4) sensor-frame points: a box 0.5-1.5 m high on the path, and flat ground."""
    x, y, z = np.meshgrid(np.linspace(BOX[0], BOX[1], 5), np.linspace(BOX[2], BOX[3], 6),
                          np.linspace(0.5, 1.5, 4), indexing="ij")
    box = np.stack([x.ravel(), y.ravel(), z.ravel()], -1)
    gx, gy = np.meshgrid(np.arange(2.0, 24.0, 0.5), np.arange(-8.0, 8.0, 0.5), indexing="ij")
    ground = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], -1)
    ego = np.concatenate([box, ground])
    return np.concatenate([ego_to_sensor(ego), np.full((len(ego), 1), 7.0)], 1), ego


def test_velodyne_parses_the_sdk_layout_and_rejects_truncated_files(tmp_path):
    points = np.arange(20, dtype=np.float32).reshape(5, 4)
    path = tmp_path / "1400000000000000.bin"
    points.T.astype("<f4").tofile(path)  # rows x, y, z, intensity
    np.testing.assert_array_equal(rc.read_velodyne(path), points)
    path.write_bytes(path.read_bytes()[:-3])
    with pytest.raises(rc.RobotCarFormatError, match=r"0000\.bin: 77 bytes .*truncated"):
        rc.read_velodyne(path)
    (tmp_path / "velodyne_left.txt").write_text("1 2 3 0.1 0.2\n")
    with pytest.raises(rc.RobotCarFormatError, match=r"velodyne_left\.txt:1: expected 6"):
        rc.read_extrinsics(tmp_path / "velodyne_left.txt")


def test_velodyne_values_are_checked_against_the_sensor(tmp_path):
    scan, _ = box_scan()
    assert rc.velodyne_problems(scan.astype(np.float32)) == []
    bad = scan.astype(np.float32)
    bad[0, :3] = [0.0, 200.0, 0.0]  # 200 m: the SDK's 2 mm uint16 ranges end at 131 m
    bad[1, 3], bad[2, 3], bad[3, 3] = -1.0, 256.0, 7.5  # 8-bit reflectivity
    bad[4, 0] = np.nan  # not judged here: the builder removes non-finite returns
    assert rc.velodyne_problems(bad) == [
        "1 returns farther than 150 m from the sensor",
        "3 intensities not integers in 0..255",
    ]
    # A scan cut short by whole points still reshapes into 4 rows, but the intensity row now
    # starts with z values of the last points (and each row with the tail of the one before).
    path = tmp_path / "1400000000000000.bin"
    path.write_bytes(np.ascontiguousarray(scan.T, np.float32).tobytes()[:-16])
    scrambled = rc.read_velodyne(path)
    assert scrambled.shape == (len(scan) - 1, 4)
    assert rc.velodyne_problems(scrambled) == ["3 intensities not integers in 0..255"]


def build_glitched(tmp_path, capsys, glitches) -> str:
    """Builds a traversal of the box scan with ``glitches``; returns what the build printed."""
    scan, _ = box_scan()
    write_traversal(tmp_path / "manual" / "t", scan=scan, glitches=glitches)
    build.build("robotcar/all_train", tmp_path / "data", tmp_path / "manual")
    return capsys.readouterr().out


def test_impossible_and_empty_scans_and_odd_images_are_dropped(tmp_path, capsys):
    out = build_glitched(tmp_path, capsys, ("scrambled_scan", "empty_scan", "wrong_size_image"))
    assert "velodyne_left scan out of the sensor's range: 1" in out
    assert "empty velodyne_left scan: 1" in out
    assert "stereo/centre image of another size: 1" in out
    assert "3 intensities not integers in 0..255" in out
    assert "1400000002875000.png is 64 x 48, the traversal's images 128 x 96" in out
    frames = [e["frame"] for e in read_train(tmp_path / "data")]
    # Frames 25 and 50 have no map: the history restarts after each (t0 = 44 is the next
    # with 10 maps; after 50, 69 has less than 1 s of future); frame 46's image is not
    # resized into the others.
    assert frames == list(range(18, 25)) + [44, 45, 47, 48, 49]


def test_velodyne_to_ego_inverts_the_documented_chain():
    sensor, ego = box_scan()
    got = rc.velodyne_to_ego(sensor, rc.DEFAULT_VELODYNE_LEFT_EXTRINSICS, STEREO_HEIGHT)
    np.testing.assert_allclose(got[:, :3], ego, atol=1e-4)
    np.testing.assert_array_equal(got[:, 3], 7.0)
    # The SDK mounts the left Velodyne facing backwards: a point 5 m ahead of the car is at
    # about x = -5 m in the sensor frame.
    ahead = ego_to_sensor(np.array([[5.0, 0.0, STEREO_HEIGHT]]))
    assert ahead[0, 0] == pytest.approx(-5.6, abs=0.1)
    np.testing.assert_array_equal(
        rc.nearest_within(np.array([0, 45, 100, 171]), np.array([10, 50, 160]), 12), [0, 1, -1, 2]
    )


def test_box_ahead_is_an_obstacle_and_relabels(tmp_path, capsys):
    out = build_glitched(tmp_path, capsys, ("truncated_scan", "missing_scan", "scan_gap",
                                            "nan_point"))
    assert "truncated velodyne_left scan: 1" in out
    assert "missing velodyne_left scan: 1" in out
    # Frame 75's neighbours are 52.5 ms and 72.5 ms away from it.
    assert "no velodyne_left scan within 0.05 s: 1" in out
    assert "removing 1 non-finite returns" in out
    assert "velodyne_left (maps without obstacles): 0" in out
    examples = read_train(tmp_path / "data")
    frames = [e["frame"] for e in examples]
    # Frame 40's map is dropped, so the history restarts: t0 = 41 + 18 = 59 is the next.
    assert 40 not in frames and frames[0] == 18 and 59 in frames and 58 not in frames
    e = examples[5]
    cmap = e["past_maps"][-1][..., 0]  # the map of t0
    centre = np.array([[(BOX[0] + BOX[1]) / 2, (BOX[2] + BOX[3]) / 2]])
    (row, col), = np.round(pm.ego_to_pixel(centre)).astype(int)
    assert cmap[row, col] == 0
    # Ground returns are no obstacles: free space and the intention elsewhere.
    (frow, fcol), = np.round(pm.ego_to_pixel(np.array([[20.0, -6.0]]))).astype(int)
    assert cmap[frow, fcol] == pm.FREE
    assert np.all(cmap[195:, 195:205] > 200)  # the path at the car
    zero = np.argwhere(cmap == 0)
    xy = pm.pixel_to_ego(zero)
    assert xy[:, 0].min() > BOX[0] - 1.3 and xy[:, 0].max() < BOX[1] + 1.3
    assert xy[:, 1].min() > BOX[2] - 1.3 and xy[:, 1].max() < BOX[3] + 1.3
    # The recorded left turn runs into the box 10 m ahead at 8 m/s: labels stop before it,
    # except the last frames, whose recorded future (< 1.2 s, < 9.5 m) ends before the grown
    # box (from x = 9 m).
    relabelled = {x["frame"]: x["relabelled"] for x in examples}
    assert all(relabelled[f] for f in frames if f <= 59)
    assert not any(relabelled[f] for f in frames if f >= 60)
    assert f"{sum(relabelled.values())} relabelled" in out
    stop = examples[0]["trajectory"]
    assert stop["positions"][stop["valid"]][:, 0].max() < BOX[0] - 1.0


def test_models_undistort_and_lidar_is_stored(tmp_path, capsys):
    rgb = np.zeros((96, 128, 3), np.uint8)
    rgb[:, :64] = COLOUR
    rgb[:, 64:] = (20, 220, 60)
    scan, ego = box_scan()
    write_traversal(tmp_path / "manual" / "t", raw=bayer_gbrg(rgb), scan=scan)
    write_models(tmp_path / "manual" / "models", shift_px=16)
    config = rb.RobotCarConfig(
        name="lidar_all_train", blocks=(("train", 1.0),), with_lidar=True, with_intention=True
    )
    builder = rb.Builder(config=config, data_dir=tmp_path / "data", file_format="array_record")
    builder.download_and_prepare(
        download_config=build.tfds.download.DownloadConfig(manual_dir=str(tmp_path / "manual"))
    )
    out = capsys.readouterr().out
    assert "undistorted with " in out and "stereo_narrow_left_distortion_lut.bin: 46" in out
    src = builder.as_data_source()["train"]
    e = src[0]
    # The LUT reads 16 px to the left: the edge moves from column 64 to 80 (160 of 256), and
    # the first 16 columns (32 of 256) read outside the image (black).
    np.testing.assert_allclose(e["image"][20:100, 140:150].reshape(-1, 3).mean(0), COLOUR,
                               atol=1)
    np.testing.assert_allclose(e["image"][20:100, 170:250].reshape(-1, 3).mean(0),
                               (20, 220, 60), atol=1)
    assert e["image"][20:100, :30].max() == 0
    np.testing.assert_allclose(e["lidar"][:, :3], ego, atol=1e-4)
    # I_gt with the model camera resized to 256 x 128: fx = 80, fy = 41 * 4 / 3, principal
    # point ((64.5 + 0.5) 2 - 0.5, (48.25 + 0.5) 4 / 3 - 0.5); the camera 1.5 m high.
    fx, fy, cx, cy = 80.0, 41.0 * 4 / 3, 129.5, 64.5

    def pixel(x, y):  # a ground point of the ego frame
        return int(round(fy * 1.5 / x + cy)), int(round(cx - fx * y / x))

    on_path = RADIUS - np.sqrt(RADIUS**2 - 5.0**2)  # the left turn 5 m ahead
    mask = e["intention"][..., 0]
    assert mask[pixel(5.0, on_path)] == 255
    assert mask[pixel(5.0, on_path - 2.0)] == 0 and mask[pixel(5.0, on_path + 2.0)] == 0
    assert mask[: int(cy)].max() == 0  # nothing above the horizon
    # The example and the builder metadata carry that camera (the planner checks it).
    camera = ft.example_camera(e)
    np.testing.assert_allclose(camera.K, [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], rtol=1e-6)
    np.testing.assert_allclose(camera.position_ego, [0.0, 0.0, 1.5], atol=1e-6)
    recorded = build.metadata_camera(builder.info.metadata, "robotcar/lidar_all_train")
    np.testing.assert_allclose(recorded.to_camera().K, camera.K, rtol=1e-6)
    assert (recorded.height, recorded.width) == (128, 256)


def test_with_intention_needs_the_camera_models(tmp_path):
    write_traversal(tmp_path / "manual" / "t")
    with pytest.raises(FileNotFoundError, match=r"stereo_narrow_left\.txt.*with_intention"):
        build.build("robotcar/with_intention", tmp_path / "data", tmp_path / "manual")


def test_lut_of_the_wrong_size_fails_the_build(tmp_path):
    write_traversal(tmp_path / "manual" / "t")
    write_models(tmp_path / "manual" / "models", shape=(96, 120))
    with pytest.raises(rc.RobotCarFormatError,
                       match=r"stereo_narrow_left_distortion_lut\.bin: .* 96 x 128"):
        build.build("robotcar/all_train", tmp_path / "data", tmp_path / "manual")
    assert not build.is_built("robotcar/all_train", tmp_path / "data")
