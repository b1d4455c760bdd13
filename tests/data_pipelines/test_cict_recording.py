"""cict_recording builder on fixture drives written in the original CICT layout."""

import cv2
import numpy as np
import pytest

from cict_jax import potential_map as pm
from cict_jax.io import cict_recording as rec
from data_pipelines import build
from data_pipelines import features as ft

SPEED = 5.0
RADIUS = 20.0


def carla_right_turn(t):
    """A right turn in CARLA's left-handed world: yaw (degrees) grows clockwise from above."""
    psi = SPEED / RADIUS * t
    x, y = RADIUS * np.sin(psi), RADIUS * (1 - np.cos(psi))
    vel = SPEED * np.stack([np.cos(psi), np.sin(psi)], -1)
    acc = SPEED**2 / RADIUS * np.stack([-np.sin(psi), np.cos(psi)], -1)
    return np.stack([x, y], -1), np.rad2deg(psi), vel, acc


def carla_straight_north(t):
    """Straight along CARLA +y (yaw 90 degrees)."""
    xy = np.stack([np.full_like(t, 3.0), SPEED * t], -1)
    vel = np.tile([0.0, SPEED], (len(t), 1))
    return xy, np.full_like(t, 90.0), vel, np.zeros_like(vel)


def original_map(obstacle_boxes=None):
    """A map as the original stores it: this project's map mirrored left-right."""
    path = np.stack([np.linspace(0, 30, 31), np.zeros(31)], -1)
    return pm.render_potential_map(path, obstacle_boxes)[:, ::-1]


def write_drive(folder, motion, n=60, cmap=None, glitches=()):
    t = 1000.0 + 0.1 * np.arange(n)
    xy, yaw_deg, vel, acc = motion(t - t[0])
    stamps = [f"{v:.6f}" for v in t]
    pos_rows = [
        f"{s}\t{x}\t{y}\t0.0\t0.0\t{a}\t0.0"
        for s, (x, y), a in zip(stamps, xy, yaw_deg, strict=True)
    ]
    if "nan_pose" in glitches:
        pos_rows[20] = f"{stamps[20]}\tnan\t0.0\t0.0\t0.0\t0.0\t0.0"
    if "duplicate" in glitches:
        pos_rows.insert(31, pos_rows[30])
    if "no_attitude" in glitches:
        pos_rows = ["\t".join(row.split("\t")[:4]) for row in pos_rows]
    (folder / "state").mkdir(parents=True)
    (folder / "state" / "pos.txt").write_text("\n".join(pos_rows) + "\n")
    for name, values in (("vel", vel), ("acc", acc)):
        rows = [f"{s}\t{a}\t{b}\t0.0" for s, (a, b) in zip(stamps, values, strict=True)]
        (folder / "state" / f"{name}.txt").write_text("\n".join(rows) + "\n")
    rng = np.random.default_rng(0)
    cmap = original_map() if cmap is None else cmap
    for sub in rec.IMAGE_FOLDERS:
        (folder / sub).mkdir()
    for i, s in enumerate(stamps):
        cv2.imwrite(str(folder / "ipm" / f"{s}.png"), cmap)
        if not ("missing_img" in glitches and i == 40):
            camera = rng.integers(0, 255, (64, 128, 3), np.uint8)
            cv2.imwrite(str(folder / "img" / f"{s}.png"), camera)
        cv2.imwrite(str(folder / "nav" / f"{s}.png"), np.full((64, 128, 3), 200, np.uint8))
        cv2.imwrite(str(folder / "pm" / f"{s}.png"), np.full((64, 128), 255, np.uint8))
    if "undecodable" in glitches:
        (folder / "ipm" / f"{stamps[50]}.png").write_bytes(b"not a png")
    return stamps


def read_all(dataset, split, data_dir):
    src = build.data_source(dataset, split, data_dir)
    return sorted((src[i] for i in range(len(src))), key=lambda e: (e["drive"], e["frame"]))


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("cict")
    manual = root / "manual"
    write_drive(manual / "1", carla_right_turn)
    car_ahead = original_map(np.array([[8.0, 0.0, 0.0, 4.5, 1.8]]))
    write_drive(manual / "2", carla_straight_north, cmap=car_ahead)
    write_drive(manual / "3", carla_straight_north,
                glitches=("nan_pose", "duplicate", "missing_img", "undecodable"))
    build.build("cict_recording/all_train", root / "data", manual)
    return read_all("cict_recording/all_train", "train", root / "data")


def by_drive(examples, name):
    return [e for e in examples if e["drive"] == name]


def test_left_handed_world_becomes_the_ego_convention(built):
    turn = by_drive(built, b"1")
    # 60 frames: 9 of history, the last 10 have < 1 s future.
    assert [e["frame"] for e in turn] == list(range(9, 50))
    e = turn[10]
    pos = e["trajectory"]["positions"]
    # A right turn: the path bends to -y, on the circle of radius 20 m centred at (0, -20).
    assert np.all(pos[1:, 1] < 0)
    np.testing.assert_allclose(np.linalg.norm(pos - [0.0, -RADIUS], axis=-1), RADIUS, atol=1e-3)
    np.testing.assert_allclose(e["trajectory"]["velocities"][0], [SPEED, 0.0], atol=1e-4)
    np.testing.assert_allclose(e["trajectory"]["accelerations"][0], [0, -SPEED**2 / RADIUS],
                               atol=1e-4)
    assert ft.COMMANDS[e["command"]] == "right"
    # Frame 19 of a drive whose first record is at 1000.0 s (the state files' clock).
    assert e["timestamp"] == pytest.approx(1.9, abs=1e-6)
    assert e["source_time_us"] == 1_001_900_000
    assert e["v0"] == pytest.approx(SPEED)
    assert not e["relabelled"]
    assert e["image"].shape == (128, 256, 3) and e["route"].shape == (128, 256, 3)
    assert e["intention"].shape == (128, 256, 1) and np.all(e["intention"] == 255)
    np.testing.assert_array_equal(e["route"], 200)


def test_maps_are_mirrored_and_queues_relabelled(built):
    queue = by_drive(built, b"2")
    assert len(queue) == 41 and all(e["relabelled"] for e in queue)
    expected = pm.render_potential_map(
        np.stack([np.linspace(0, 30, 31), np.zeros(31)], -1),
        np.array([[8.0, 0.0, 0.0, 4.5, 1.8]]),
    )
    np.testing.assert_array_equal(queue[0]["past_maps"][-1][..., 0], expected)
    pos = queue[0]["trajectory"]["positions"]
    # The car's dilated rear is at 8 - 2.25 - 1 = 4.75 m: stop 1 m before it, from 5 m/s.
    assert 3.5 < pos[-1, 0] < 3.9
    np.testing.assert_allclose(pos[:, 1], 0.0, atol=1e-6)
    assert np.all(np.diff(pos[:, 0]) >= -1e-6)
    np.testing.assert_allclose(queue[0]["trajectory"]["velocities"][-1], 0.0)


def test_glitches_follow_the_documented_rules(built, capsys):
    glitchy = by_drive(built, b"3")
    frames = [e["frame"] for e in glitchy]
    # Frame 20 lost its pose (NaN): it is dropped and restarts the history, so frames 21-29
    # lack 10 consecutive maps; frame 40 has no camera image; frame 50 no decodable map (from
    # 50 on the future is < 1 s anyway). The duplicated state line is dropped.
    assert frames == [f for f in range(9, 50) if not (20 <= f <= 29) and f != 40]
    assert all(e["trajectory"]["valid"].sum() >= 10 for e in glitchy)


def test_summary_counts_and_failures(tmp_path, capsys):
    manual = tmp_path / "manual"
    write_drive(manual / "7", carla_straight_north, n=52, glitches=("duplicate", "undecodable"))
    build.build("cict_recording/all_train", tmp_path / "data", manual)
    out = capsys.readouterr().out
    assert "state record: duplicate timestamp: 1" in out
    assert "warning: dropping the frame of" in out
    # A malformed state line fails the build, naming the file and line; nothing looks built.
    pos = manual / "7" / "state" / "pos.txt"
    lines = pos.read_text().splitlines()
    lines[4] = "1000.4\t1.0\t2.0"
    pos.write_text("\n".join(lines) + "\n")
    with pytest.raises(rec.RecordingFormatError, match=r"7/state/pos\.txt:5: expected"):
        build.build("cict_recording/default", tmp_path / "data2", manual)
    assert not build.is_built("cict_recording/default", tmp_path / "data2")


def test_default_config_splits_in_time_blocks(tmp_path):
    manual = tmp_path / "manual"
    write_drive(manual / "1", carla_straight_north, n=200)
    builder = build.build("cict_recording/default", tmp_path / "data", manual)
    ranges = {"train": (0, 140), "validation": (140, 160), "test": (160, 200)}
    for split, (lo, hi) in ranges.items():
        frames = [e["frame"] for e in read_all("cict_recording/default", split, tmp_path / "data")]
        assert frames == list(range(lo + 9, hi - 10)), split
    assert builder.info.splits["train"].num_examples == 121


def test_the_camera_travels_in_the_metadata(tmp_path):
    from cict_jax import config as config_lib
    from cict_jax import geometry
    from data_pipelines.cict_recording import cict_recording_dataset_builder as cr

    manual = tmp_path / "manual"
    write_drive(manual / "1", carla_straight_north, n=30)
    build.build("cict_recording/all_train", tmp_path / "data", manual)
    # The default: the CARLA rig of the original's collection, what the synthetic world renders.
    recorded = build.dataset_camera("cict_recording/all_train", tmp_path / "data")
    carla = geometry.carla_camera()
    np.testing.assert_allclose(recorded.to_camera().K, carla.K, rtol=1e-9)
    np.testing.assert_allclose(recorded.to_camera().position_ego, carla.position_ego, atol=1e-9)
    # A recording of another camera names its own, and the build records that one.
    other = config_lib.CameraConfig(height=128, width=256, intrinsics=(100.0, 0, 128.0, 0, 100.0,
                                    64.0, 0, 0, 1), ipm_supersample=1)
    config = cr.CictRecordingConfig(name="own_camera", blocks=(("train", 1.0),), camera=other)
    builder = cr.Builder(config=config, data_dir=str(tmp_path / "own"), file_format="array_record")
    builder.download_and_prepare(
        download_config=build.tfds.download.DownloadConfig(manual_dir=str(manual))
    )
    reread = cr.Builder(config=config, data_dir=str(tmp_path / "own"), file_format="array_record")
    assert build.metadata_camera(reread.info.metadata, "cict_recording/own_camera") == other


def test_state_parser_errors(tmp_path):
    path = tmp_path / "vel.txt"
    path.write_text("1.0 1 2 3\n1.1 1 2 x\n")
    with pytest.raises(rec.RecordingFormatError, match=r"vel\.txt:2: expected numbers"):
        rec.read_state(path, "vel")
    path.write_text("1.0 1 2 3 4\n")
    with pytest.raises(rec.RecordingFormatError, match=r"vel\.txt:1: expected timestamp vx"):
        rec.read_state(path, "vel")
    (tmp_path / "img").mkdir()
    (tmp_path / "img" / "frame_a.png").write_bytes(b"")
    with pytest.raises(rec.RecordingFormatError, match="file name to be the frame's timestamp"):
        rec.frame_files(tmp_path / "img")
    np.testing.assert_array_equal(
        rec.match_times(np.array([0.0, 0.1004, 0.25]), np.array([0.0, 0.1, 0.2]), 1e-3), [0, 1, -1]
    )


def test_yaw_from_motion_without_attitude(tmp_path):
    manual = tmp_path / "manual"
    write_drive(manual / "1", carla_right_turn, glitches=("no_attitude",))
    assert len((manual / "1" / "state" / "pos.txt").read_text().splitlines()[0].split()) == 4
    build.build("cict_recording/all_train", tmp_path / "data", manual)
    e = read_all("cict_recording/all_train", "train", tmp_path / "data")[10]
    # The heading comes from the direction of motion: the same right turn as with attitude.
    pos = e["trajectory"]["positions"]
    np.testing.assert_allclose(np.linalg.norm(pos - [0.0, -RADIUS], axis=-1), RADIUS, atol=0.02)
    np.testing.assert_allclose(e["world_pose"][2], -SPEED / RADIUS * 1.9, atol=2e-3)


def keep_state_lines(path, keep):
    """Rewrites a state file with only the lines whose 0-based index ``keep`` accepts."""
    lines = path.read_text().splitlines()
    path.write_text("\n".join(line for i, line in enumerate(lines) if keep(i)) + "\n")


def test_state_records_beyond_vel_and_acc_are_dropped_not_held(tmp_path, capsys):
    manual = tmp_path / "manual"
    stamps = write_drive(manual / "1", carla_right_turn)
    state = manual / "1" / "state"
    # vel.txt ends at frame 39 of 60 (a recorder killed early); acc.txt runs 2 s longer than
    # pos.txt, which is harmless: only the pose times need velocities and accelerations.
    keep_state_lines(state / "vel.txt", lambda i: i < 40)
    t_extra = 1000.0 + 0.1 * np.arange(60, 80)
    _, _, _, acc_extra = carla_right_turn(t_extra - 1000.0)
    with open(state / "acc.txt", "a") as f:
        f.writelines(f"{t:.6f}\t{a}\t{b}\t0.0\n" for t, (a, b) in zip(t_extra, acc_extra,
                                                                        strict=True))
    build.build("cict_recording/all_train", tmp_path / "data", manual)
    out = capsys.readouterr().out
    assert f"{state / 'vel.txt'} has 40 lines and {state / 'pos.txt'} 60" in out
    assert "state record: not covered by vel.txt and acc.txt: 20" in out
    turn = read_all("cict_recording/all_train", "train", tmp_path / "data")
    # Poses end at frame 39: the last example with 1 s of future is frame 29.
    assert [e["frame"] for e in turn] == list(range(9, 30))
    for e in turn:
        # Velocities from vel.txt at every labelled time: the turn's, never a held value.
        t0 = float(stamps[e["frame"]]) - 1000.0
        times = t0 + e["trajectory"]["times"][e["trajectory"]["valid"]]
        _, psi, _, _ = carla_right_turn(times)
        speed_dir = np.stack([np.cos(np.deg2rad(psi - psi[0])),
                              -np.sin(np.deg2rad(psi - psi[0]))], -1)
        np.testing.assert_allclose(e["trajectory"]["velocities"][e["trajectory"]["valid"]],
                                   SPEED * speed_dir, atol=1e-3)


def test_a_hole_in_vel_splits_the_drive(tmp_path, capsys):
    manual = tmp_path / "manual"
    write_drive(manual / "1", carla_straight_north, n=80)
    keep_state_lines(manual / "1" / "state" / "vel.txt", lambda i: not 30 <= i < 40)
    build.build("cict_recording/all_train", tmp_path / "data", manual)
    out = capsys.readouterr().out
    assert "state record: not covered by vel.txt and acc.txt: 10" in out
    assert "split at state record: gap: 1" in out
    frames = [e["frame"] for e in read_all("cict_recording/all_train", "train",
                                            tmp_path / "data")]
    # Frames 0-29 and 40-79 are two drives: examples 9-19 and 49-69.
    assert frames == list(range(9, 20)) + list(range(49, 70))


def test_time_coverage_hand_worked():
    reference = np.array([0.0, 0.1, 0.2, 1.0, 1.1])
    query = np.array([-0.01, -0.0005, 0.05, 0.2, 0.6, 1.0, 1.1004, 1.2])
    np.testing.assert_array_equal(
        rec.covered_times(query, reference, max_gap=0.5, tolerance=1e-3),
        [False, True, True, True, False, True, True, False],
    )
    assert not rec.covered_times(np.array([0.0]), np.zeros(0), 0.5, 1e-3).any()
