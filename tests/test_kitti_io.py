"""KITTI parsers: the real files of ../shared/data, hand-built poses, and malformed files."""

import os

import numpy as np
import pytest

from cict_jax.io import kitti

RAW_DAY = ("kitti_raw", "2011_09_26")
RAW_DRIVE = RAW_DAY + ("2011_09_26_drive_0001_sync",)


def test_real_oxts_record_parses_to_documented_values(shared_data):
    path = os.path.join(shared_data, *RAW_DRIVE, "oxts", "data", "0000000000.txt")
    rec = kitti.read_oxts(path)
    assert rec.shape == (30,)
    named = dict(zip(kitti.OXTS_FIELDS, rec, strict=True))
    assert named["lat"] == 49.015003823272
    assert named["lon"] == 8.4342971002335
    assert named["alt"] == 116.43032836914
    assert named["yaw"] == -2.6087069803847
    assert named["vf"] == 13.172716663769
    assert named["af"] == -0.34030092211055
    assert (named["navstat"], named["numsats"], named["orimode"]) == (4, 11, 6)
    # The planar speed of (vf, vl) equals that of (vn, ve), and the rotated vehicle-frame
    # velocity points where (ve, vn) does, to the vehicle's side slip (about 1 degree here).
    vel, acc = kitti.oxts_world_kinematics(rec[None])
    assert abs(np.hypot(*vel[0]) - np.hypot(named["vn"], named["ve"])) < 0.01
    np.testing.assert_allclose(vel[0], [named["ve"], named["vn"]], atol=0.3)
    assert abs(np.hypot(*acc[0]) - np.hypot(named["af"], named["al"])) < 1e-12
    xy, yaw = kitti.oxts_to_planar(rec[None])
    np.testing.assert_array_equal(xy, [[0.0, 0.0]])
    assert yaw[0] == named["yaw"]


def test_mercator_poses_match_the_devkit_scale(shared_data):
    rec = kitti.read_oxts(os.path.join(shared_data, *RAW_DRIVE, "oxts", "data", "0000000000.txt"))
    moved = np.stack([rec, rec, rec])
    moved[1, 0] += 1e-4  # north by 1e-4 degree of latitude
    moved[2, 1] += 1e-4  # east by 1e-4 degree of longitude
    xy, _ = kitti.oxts_to_planar(moved)
    metres_per_rad = kitti.EARTH_RADIUS
    # Mercator with the scale of the first latitude: north distance = R * dlat exactly to
    # first order (the scale cancels 1 / cos(lat)), east distance = R cos(lat0) dlon.
    np.testing.assert_allclose(xy[1], [0.0, metres_per_rad * np.deg2rad(1e-4)], atol=1e-3)
    east = metres_per_rad * np.cos(np.deg2rad(rec[0])) * np.deg2rad(1e-4)
    np.testing.assert_allclose(xy[2], [east, 0.0], atol=1e-9)


def test_real_calibration_parses(shared_data):
    day = os.path.join(shared_data, *RAW_DAY)
    cam = kitti.read_cam_to_cam(os.path.join(day, "calib_cam_to_cam.txt"), camera=2)
    assert cam.K[0, 0] == 721.5377 and cam.K[1, 1] == 721.5377
    np.testing.assert_array_equal(cam.K[:, 2], [609.5593, 172.854, 1.0])
    assert cam.P[0, 3] == 44.85728
    assert cam.image_size == (1242, 375)
    np.testing.assert_allclose(cam.R_rect @ cam.R_rect.T, np.eye(3), atol=1e-5)
    velo = kitti.read_rigid(os.path.join(day, "calib_velo_to_cam.txt"))
    np.testing.assert_array_equal(velo.t, [-0.004069766, -0.07631618, -0.2717806])
    np.testing.assert_allclose(velo.R @ velo.R.T, np.eye(3), atol=1e-5)
    # The LiDAR's x (forward) axis is the camera's z (forward) axis.
    np.testing.assert_allclose(velo.R @ [1.0, 0, 0], [0, 0, 1.0], atol=0.02)
    imu = kitti.read_rigid(os.path.join(day, "calib_imu_to_velo.txt"))
    np.testing.assert_array_equal(imu.t, [-0.8086759, 0.3195559, -0.7997231])
    assert imu.matrix().shape == (4, 4) and imu.matrix()[3, 3] == 1.0


@pytest.mark.parametrize("stream", ["oxts", "image_02", "velodyne_points"])
def test_real_timestamps_are_a_10_hz_series(shared_data, stream):
    stamps = kitti.read_timestamps(os.path.join(shared_data, *RAW_DRIVE, stream, "timestamps.txt"))
    assert stamps.shape == (108,)
    dt = np.diff(stamps)
    assert np.all(dt > 0.09) and np.all(dt < 0.12)
    assert abs(np.median(dt) - 0.1) < 0.005 and abs(dt.mean() - 0.1) < 0.005
    # 2011-09-26 13:02:25 UTC is 1317042145 s after the epoch.
    assert 1317042145.0 < stamps[0] < 1317042146.0


def test_timestamp_keeps_nanosecond_digits():
    a = kitti.parse_timestamp("2011-09-26 13:02:25.964389445")
    b = kitti.parse_timestamp("2011-09-26 13:02:26.074347616")
    assert abs((b - a) - 0.109958171) < 1e-6


def planar_pose(x, y, yaw):
    """Camera-0 pose of a vehicle at ego-convention (x, y, yaw) with the camera at the origin."""
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])
    return np.concatenate([rot, [[-y], [0.0], [x]]], axis=1)


def test_odometry_to_planar_ego_convention():
    poses = np.stack([planar_pose(0, 0, 0), planar_pose(10, 2, 0.5), planar_pose(-3, -4, -2.5)])
    xy, yaw = kitti.odometry_to_planar(poses, ahead_of_rear_axle=0.0)
    np.testing.assert_allclose(xy, [[0, 0], [10, 2], [-3, -4]], atol=1e-12)
    np.testing.assert_allclose(yaw, [0.0, 0.5, -2.5], atol=1e-12)
    xy_axle, _ = kitti.odometry_to_planar(poses)
    back = kitti.CAMERA0_AHEAD_OF_REAR_AXLE * np.stack([np.cos(yaw), np.sin(yaw)], -1)
    np.testing.assert_allclose(xy_axle, xy - back, atol=1e-12)


def test_real_odometry_sequence_04_drives_forward(shared_data):
    root = os.path.join(shared_data, "kitti_odometry")
    poses = kitti.read_odometry_poses(os.path.join(root, "poses", "04.txt"))
    times = kitti.read_times(os.path.join(root, "sequences", "04", "times.txt"))
    assert poses.shape == (271, 3, 4) and times.shape == (271,)
    xy, yaw = kitti.odometry_to_planar(poses)
    assert xy[-1, 0] - xy[0, 0] > 350  # ~390 m of straight road along +x
    assert np.abs(xy[:, 1]).max() < 0.05 * (xy[-1, 0] - xy[0, 0])
    assert np.abs(yaw).max() < 0.1


@pytest.mark.parametrize(
    "text, match",
    [
        ("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n", r"poses\.txt:2: expected 12 numbers"),
        ("1 0 0 0 0 1 0 0 0 0 1 nan\n", r"poses\.txt:1: non-finite"),
        ("2 0 0 0 0 1 0 0 0 0 1 0\n", r"poses\.txt:1: the 3x3 rotation is not orthonormal"),
        ("1 0 0 0 0 1 0 0 0 0 1 x\n", r"poses\.txt:1: expected numbers"),
        ("", r"poses\.txt: no poses"),
    ],
)
def test_malformed_odometry_poses(tmp_path, text, match):
    path = tmp_path / "poses.txt"
    path.write_text(text)
    with pytest.raises(kitti.KittiFormatError, match=match):
        kitti.read_odometry_poses(path)


def test_malformed_oxts_times_calibration_and_scans(tmp_path):
    oxts = tmp_path / "0000000007.txt"
    oxts.write_text(" ".join(["1.0"] * 29) + "\n")
    with pytest.raises(kitti.KittiFormatError, match=r"0000000007\.txt:1: expected 30 numbers"):
        kitti.read_oxts(oxts)
    stamps = tmp_path / "timestamps.txt"
    stamps.write_text("2011-09-26 13:02:25.964389445\n2011-09-26 13:02:xx\n")
    with pytest.raises(kitti.KittiFormatError, match=r"timestamps\.txt:2: expected 'YYYY"):
        kitti.read_timestamps(stamps)
    times = tmp_path / "times.txt"
    times.write_text("0.0\n0.1 0.2\n")
    with pytest.raises(kitti.KittiFormatError, match=r"times\.txt:2: expected 1 numbers"):
        kitti.read_times(times)
    calib = tmp_path / "calib_velo_to_cam.txt"
    calib.write_text("calib_time: 15-Mar-2012 11:37:16\nR: 1 0 0 0 1 0 0 0 1\n")
    with pytest.raises(kitti.KittiFormatError, match="missing 'T'"):
        kitti.read_rigid(calib)
    scan = tmp_path / "0000000000.bin"
    points = np.arange(12, dtype=np.float32).reshape(3, 4)
    scan.write_bytes(points.tobytes())
    np.testing.assert_array_equal(kitti.read_velodyne(scan), points)
    scan.write_bytes(points.tobytes()[:-3])
    with pytest.raises(kitti.KittiFormatError, match="truncated"):
        kitti.read_velodyne(scan)


def test_ego_camera_matches_the_devkit_projection(shared_data):
    from cict_jax import geometry

    day = os.path.join(shared_data, *RAW_DAY)
    cam = kitti.read_cam_to_cam(os.path.join(day, "calib_cam_to_cam.txt"), camera=2)
    velo = kitti.read_rigid(os.path.join(day, "calib_velo_to_cam.txt"))
    imu = kitti.read_rigid(os.path.join(day, "calib_imu_to_velo.txt"))
    camera = kitti.ego_camera(cam, velo, imu)
    points_velo = np.array([[10.0, 0.0, -1.7, 0.0], [25.0, 4.0, -1.0, 0.0], [6.0, -3.0, 0.5, 0.0]])
    # KITTI devkit: x_img = P_rect_02 @ R_rect_00 @ Tr_velo_to_cam @ x_velo.
    rect = np.eye(4)
    rect[:3, :3] = cam.R_rect
    homog = np.concatenate([points_velo[:, :3], np.ones((3, 1))], 1)
    uvw = (cam.P @ rect @ velo.matrix() @ homog.T).T
    expected = uvw[:, :2] / uvw[:, 2:]
    ego = kitti.velodyne_to_ego(points_velo, imu)
    uv, depth = geometry.project_points(camera, ego[:, :3].astype(np.float64))
    np.testing.assert_allclose(uv, expected, atol=0.05)  # float32 points, re-orthonormalised R
    assert np.all(depth > 0)
    # The ego origin is on the ground under the OXTS unit: the camera is ~1.65 m up, ~1.08 m
    # ahead of it; the Velodyne's own origin is 1.73 m up.
    assert abs(camera.position_ego[2] - 1.65) < 0.03 and abs(camera.position_ego[0] - 1.08) < 0.01
    origin = kitti.velodyne_to_ego(np.zeros((1, 4)), imu)[0]
    np.testing.assert_allclose(origin[:3], -imu.R.T @ imu.t + [0.0, 0.0, 0.93], atol=1e-5)
    assert abs(origin[2] - 1.73) < 0.01  # KITTI's setup: the Velodyne 1.73 m above the ground
