"""kitti_raw builder on fixture drives in the KITTI raw layout (synthetic images and scans)."""

import numpy as np
import pytest
import tensorflow_datasets as tfds

from cict_jax import geometry
from cict_jax import potential_map as pm
from cict_jax.io import kitti
from data_pipelines import build
from data_pipelines.kitti_raw import fixture
from data_pipelines.kitti_raw import kitti_raw_dataset_builder as kr

SPEED = 8.0
CAR_AHEAD = 25.0  # metres from the start to the centre of the stopped car


def read_all(dataset, split, data_dir):
    src = build.data_source(dataset, split, data_dir)
    return sorted((src[i] for i in range(len(src))), key=lambda e: (e["drive"], e["frame"]))


def build_config(data_dir, manual, **config):
    """Builds with a config object (not a registered name), e.g. LiDAR with every frame in
    train; returns the sorted train examples."""
    builder = kr.Builder(
        config=kr.KittiRawConfig(name="test", **config), data_dir=str(data_dir),
        file_format="array_record",
    )
    builder.download_and_prepare(
        download_config=tfds.download.DownloadConfig(manual_dir=str(manual))
    )
    src = builder.as_data_source()["train"]
    return sorted((src[i] for i in range(len(src))), key=lambda e: (e["drive"], e["frame"]))


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("kitti_raw")
    fixture.write_drive(root / "manual", frames=40, speed=SPEED, car_ahead=CAR_AHEAD)
    train = build_config(root / "data", root / "manual", with_lidar=True, blocks=(("train", 1.0),))
    return root, train


def test_fixture_builds_end_to_end(built):
    root, train = built
    # 40 frames: examples from the 10th frame (9) to 1 s before the end (29).
    assert [e["frame"] for e in train] == list(range(9, 30))
    assert {e["drive"] for e in train} == {b"2011_09_26_drive_0001_sync"}
    e = train[0]
    assert e["image"].shape == (128, 256, 3) and e["route"].shape == (128, 256, 3)
    assert e["intention"].shape == (128, 256, 1) and len(e["past_maps"]) == 10
    assert e["lidar"].dtype == np.float32 and e["lidar"].shape[1] == 4
    # Frame 9 is 0.9 s after the drive's first record, which was 2011-09-26 13:02:25 UTC.
    assert e["timestamp"] == pytest.approx(0.9, abs=1e-6)
    assert e["source_time_us"] == 1317042145_900000
    # The fixture's image is a left-to-right gradient: resized, it still grows along u.
    assert np.all(np.diff(e["image"][64, ::16, 0].astype(int)) > 0)


def test_labels_come_from_the_oxts_fields(built):
    _, train = built
    for e in train:
        assert e["v0"] == pytest.approx(SPEED)
        traj = e["trajectory"]
        np.testing.assert_allclose(traj["velocities"][0], [SPEED, 0.0], atol=1e-4)
        np.testing.assert_allclose(traj["positions"][:, 1], 0.0, atol=1e-3)
        np.testing.assert_allclose(e["world_pose"][2], 0.5)


def test_lidar_obstacles_make_the_map_and_the_causal_stop(built):
    _, train = built
    e = train[0]  # frame 9: the OXTS unit has driven 7.2 m, the car's rear is 15.55 m ahead
    cmap = e["past_maps"][-1][..., 0]
    rear = CAR_AHEAD - 2.25 - SPEED * 0.9
    row, col = np.floor(pm.ego_to_pixel(np.array([rear + 0.5, 0.0])) + 0.5).astype(int)
    assert cmap[row, col] == pm.OBSTACLE
    row, col = np.floor(pm.ego_to_pixel(np.array([10.0, 8.0])) + 0.5).astype(int)
    assert cmap[row, col] == pm.FREE
    # The intention (IPM of I_gt) is on the road ahead, and nowhere to the side.
    row, col = np.floor(pm.ego_to_pixel(np.array([10.0, 0.0])) + 0.5).astype(int)
    assert cmap[row, col] > 200
    assert e["relabelled"]
    pos = e["trajectory"]["positions"]
    # Stopped in front of the dilated car (1 m margin), at rest.
    assert rear - pm.VEHICLE_HALF_WIDTH - 1.2 < pos[-1, 0] < rear - pm.VEHICLE_HALF_WIDTH - 0.8
    np.testing.assert_allclose(e["trajectory"]["velocities"][-1], 0.0)


def test_intention_is_the_projected_future_path(built):
    root, train = built
    day = root / "manual" / fixture.DATE
    cam = kitti.ego_camera(
        kitti.read_cam_to_cam(day / "calib_cam_to_cam.txt", 2),
        kitti.read_rigid(day / "calib_velo_to_cam.txt"),
        kitti.read_rigid(day / "calib_imu_to_velo.txt"),
    ).resized(128, 256)
    mask = train[0]["intention"][..., 0]  # frame 9: 24 m of recorded path remain
    for x, y, inside in ((12.0, 0.0, True), (20.0, 0.5, True), (12.0, 3.0, False)):
        u, v = geometry.project_points(cam, np.array([[x, y, 0.0]]))[0][0]
        # On the path ahead: in the band; 3 m to the left: outside the 1 m half-width.
        assert (mask[int(round(v)), int(round(u))] == 255) == inside


def test_lidar_feature_is_in_the_ego_frame(built):
    _, train = built
    points = train[0]["lidar"]
    ground = points[np.abs(points[:, 2]) < 0.05]
    assert len(ground) == 56 * 40  # the fixture's ground grid, at z = 0 in the ego frame
    above = points[points[:, 2] > 0.2]
    # The car's returns: inside its footprint 15.55-20.05 m ahead, |y| <= 0.9 m.
    assert len(above) > 100
    assert above[:, 0].min() > 15.5 and above[:, 0].max() < 20.1
    assert np.abs(above[:, 1]).max() < 0.91


def test_malformed_frames_are_dropped_and_counted(tmp_path, capsys):
    glitches = {"bad_oxts": 12, "truncated_bin": 15, "undecodable_png": 10, "missing_bin": 21,
                "repeated_time": 24, "backward_time": 26}
    fixture.write_drive(tmp_path / "manual", frames=30, car_ahead=None, glitches=glitches)
    build.build("kitti_raw/all_train", tmp_path / "data", tmp_path / "manual")
    out = capsys.readouterr().out
    for reason in ("OXTS record with the wrong field count: 1", "truncated point cloud: 1",
                   "undecodable camera image: 1", "missing point cloud: 1",
                   "duplicate timestamp: 1", "timestamp out of order: 1"):
        assert reason in out
    assert "0000000012.txt:1: expected 30 numbers" in out
    frames = [e["frame"] for e in read_all("kitti_raw/all_train", "train", tmp_path / "data")]
    # Frame 10 has no decodable image; frame 12 no pose, so frames 13-21 lack consecutive
    # history; 15 and 21 have no scan (restarting it again); frames >= 20 have < 1 s future.
    assert frames == [9, 11]


def test_empty_scans_and_images_of_another_size_are_dropped_and_counted(tmp_path, capsys):
    glitches = {"empty_bin": 5, "wrong_size_png": 17}
    folder = fixture.write_drive(tmp_path / "manual", frames=30, car_ahead=None,
                                 glitches=glitches)
    # The calibration's S_rect_02 is the 1242 x 375 that the fixture's other images have.
    calib = kitti.read_cam_to_cam(folder.parent / "calib_cam_to_cam.txt")
    assert calib.image_size == (1242, 375)
    assert (folder / "velodyne_points" / "data" / "0000000005.bin").stat().st_size == 0
    build.build("kitti_raw/all_train", tmp_path / "data", tmp_path / "manual")
    out = capsys.readouterr().out
    assert "empty point cloud: 1" in out
    assert "camera image of another size than S_rect_02: 1" in out
    assert "0000000005.bin: 0 bytes" in out
    assert "0000000017.png is 621 x 188" in out and "S_rect_02 1242 x 375" in out
    frames = [e["frame"] for e in read_all("kitti_raw/all_train", "train", tmp_path / "data")]
    # An empty sweep is no sweep: frame 5 has no map, so the history restarts at 6 and the
    # first example is 15; frame 17's image is not resized into one; >= 20: < 1 s future.
    assert frames == [15, 16, 18, 19]


def test_non_finite_velocities_and_points_are_dropped_and_counted(tmp_path, capsys):
    # Each used to abort the whole build with an error naming no file.
    glitches = {"nan_velocity": 3, "nan_point": 14}
    fixture.write_drive(tmp_path / "manual", frames=30, car_ahead=None, glitches=glitches)
    build.build("kitti_raw/all_train", tmp_path / "data", tmp_path / "manual")
    out = capsys.readouterr().out
    assert "OXTS record with non-finite values: 1" in out
    assert "point cloud with non-finite values: 1" in out
    assert "oxts/data/0000000003.txt: non-finite vf" in out
    assert "velodyne_points/data/0000000014.bin: 1 of " in out and "(first row 3)" in out
    examples = read_all("kitti_raw/all_train", "train", tmp_path / "data")
    # Frame 3 has no pose: the history restarts at 4 (first example 13); frame 14 has no
    # map: it restarts at 15, whose 10th frame is 24, past the last with 1 s of future (19).
    assert [e["frame"] for e in examples] == [13]
    for e in examples:
        assert all(np.all(np.isfinite(v)) for v in e["trajectory"].values())


def test_a_split_without_examples_is_a_clear_error(tmp_path):
    fixture.write_drive(tmp_path / "manual", frames=40, car_ahead=None)
    # 70 / 10 / 20 % of 40 frames leaves 4 frames for validation: fewer than K = 10.
    with pytest.raises(ValueError, match="split 'validation' has no examples"):
        build.build("kitti_raw/default", tmp_path / "data", tmp_path / "manual")
    assert not build.is_built("kitti_raw/default", tmp_path / "data")


def test_timestamp_file_shorter_than_the_data_fails_cleanly(tmp_path):
    folder = fixture.write_drive(tmp_path / "manual", frames=20, car_ahead=None)
    stamps = folder / "oxts" / "timestamps.txt"
    stamps.write_text("\n".join(stamps.read_text().splitlines()[:15]) + "\n")
    with pytest.raises(kitti.KittiFormatError, match=r"timestamps\.txt has 15 lines"):
        build.build("kitti_raw/default", tmp_path / "data", tmp_path / "manual")
    assert not build.is_built("kitti_raw/default", tmp_path / "data")


def test_route_map_is_the_drive_path_heading_up(built):
    _, train = built
    route = train[0]["route"][..., 0]
    # A straight drive: a vertical band at the centre, 2.5 m of the 25 m crop (25.6 px) wide.
    cols = np.nonzero(route[64] > 128)[0]
    assert abs(cols.mean() - 127.5) < 1.5 and 22 <= len(cols) <= 30
    assert np.all(route[:, :90] == 0) and np.all(route[:, 166:] == 0)


def _day_camera(day):
    return kitti.ego_camera(
        kitti.read_cam_to_cam(day / "calib_cam_to_cam.txt", 2),
        kitti.read_rigid(day / "calib_velo_to_cam.txt"),
        kitti.read_rigid(day / "calib_imu_to_velo.txt"),
    ).resized(128, 256)


def _assert_same_camera(a: geometry.Camera, b: geometry.Camera):
    np.testing.assert_allclose(a.K, b.K, rtol=1e-6)
    np.testing.assert_allclose(a.R, b.R, atol=1e-6)
    np.testing.assert_allclose(a.t, b.t, atol=1e-6)
    assert (a.height, a.width) == (b.height, b.width)


def test_examples_and_metadata_record_the_days_camera(built):
    root, train = built
    from data_pipelines import features as ft

    expected = _day_camera(root / "manual" / fixture.DATE)
    for e in (train[0], train[-1]):
        _assert_same_camera(ft.example_camera(e), expected)
    metadata = kr.Builder(
        config=kr.KittiRawConfig(name="test", with_lidar=True, blocks=(("train", 1.0),)),
        data_dir=str(root / "data"), file_format="array_record",
    ).info.metadata
    camera = build.metadata_camera(metadata, "kitti_raw/test")
    _assert_same_camera(camera.to_camera(), expected)
    assert camera.ipm_supersample == pm.DEFAULT_SUPERSAMPLE


def test_two_calibration_days_give_each_example_its_own_camera(tmp_path):
    from data_pipelines import features as ft

    manual = tmp_path / "manual"
    fixture.write_drive(manual, drive=1, frames=24, car_ahead=None)
    fixture.write_drive(manual, drive=2, frames=24, car_ahead=None, date="2011_09_29",
                        focal=650.0)
    builder = kr.Builder(config=kr.KittiRawConfig(name="test", blocks=(("train", 1.0),)),
                         data_dir=str(tmp_path / "data"), file_format="array_record")
    builder.download_and_prepare(
        download_config=tfds.download.DownloadConfig(manual_dir=str(manual))
    )
    src = builder.as_data_source()["train"]
    by_day = {}
    for i in range(len(src)):
        e = src[i]
        by_day.setdefault(e["drive"].decode()[:10], ft.example_camera(e))
    assert sorted(by_day) == ["2011_09_26", "2011_09_29"]
    for day, camera in by_day.items():
        _assert_same_camera(camera, _day_camera(manual / day))
    # 650 px at 1242 wide is 650 * 256 / 1242 px at 256 wide.
    assert by_day["2011_09_29"].K[0, 0] == pytest.approx(650.0 * 256 / 1242, rel=1e-5)
    # One model cannot project with both: the dataset camera is refused, naming why.
    reread = kr.Builder(config=kr.KittiRawConfig(name="test", blocks=(("train", 1.0),)),
                        data_dir=str(tmp_path / "data"), file_format="array_record")
    assert len(reread.info.metadata["cameras"]) == 2
    with pytest.raises(ValueError, match="2 different cameras"):
        build.metadata_camera(reread.info.metadata, "kitti_raw/test")
