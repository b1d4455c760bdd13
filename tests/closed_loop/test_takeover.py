"""Expert takeovers: when the expert takes control, that the recorded log lines up with the
drive the runner made, that only expert-driven label windows become examples, the log files
(round trip, bad files) and the collection run on disk (resume, settings)."""

import dataclasses
import itertools
import json

import cv2
import numpy as np
import pytest

from cict_jax import intention
from cict_jax.closed_loop import episodes, policies, runner, takeover
from cict_jax.sim import routing, suites, takeover_log
from cict_jax.sim import town as town_lib
from data_pipelines.synthetic_driving import synthetic_driving_dataset_builder as sd

TOWN = sd.TINY_TOWN
TOWN_SEED = sd.SPLIT_TOWN_SEEDS["train"]  # the first training town of every config


def _specs(n=1, route_length=80.0, seed=1):
    # Straight routes in an empty town: the shortest drives that hold several takeovers.
    return suites.episode_specs("carla", "train", n, (TOWN_SEED,), seed=seed,
                                tasks=("straight",), route_length=route_length)


class BlindConstantVelocity(policies.ConstantVelocityPolicy):
    """Constant velocity sensing only the speed (rendering the camera would only cost time)."""

    @staticmethod
    def observe(state):
        return {"speed": float(state.ego.v)}


class DriftingPolicy(BlindConstantVelocity):
    """Constant velocity along a heading 0.1 rad left of the car's: it leaves its lane."""

    def query(self, plans, t):
        pos, vel, acc = super().query(plans, t)
        c, s = np.cos(0.1), np.sin(0.1)
        rot = np.array([[c, -s], [s, c]])
        return pos @ rot.T, vel @ rot.T, acc @ rot.T


def _drive(config=takeover.TakeoverConfig(), specs=None, policy=None):
    """Drives a policy (default: constant velocity) under takeovers; returns
    [(spec, log, info, record, path)]."""
    out, paths = [], {}

    def on_log(spec, log, info):
        out.append([spec, log, info])

    def on_done(record, slot):
        paths[slot.spec.episode_id] = (record, np.array(slot.path))

    recorder = takeover.TakeoverRecorder(config, 0.05, on_log)
    policy = policy or BlindConstantVelocity(1)
    episodes.run_episodes(specs or _specs(), policy, town_config=TOWN,
                          batch_size=1, supervisor=recorder, on_done=on_done)
    return [(s, log, info, *paths[s.episode_id]) for s, log, info in out]


@pytest.fixture(scope="module")
def driven():
    # Without random takeovers the expert only steps in when the car drifts or does not brake.
    return _drive(takeover.TakeoverConfig(random_gap=None), policy=DriftingPolicy(1))


def test_the_trigger_rules_by_hand():
    cfg = takeover.TakeoverConfig(max_offset=0.6, brake_trigger=2.0, brake_margin=1.5)
    assert takeover.takeover_trigger(cfg, 0.61, 0.0, 0.0) == "offset"
    assert takeover.takeover_trigger(cfg, -0.61, 0.0, 0.0) == "offset"
    assert takeover.takeover_trigger(cfg, 0.59, 0.0, 0.0) is None
    # The expert brakes at 3 m/s^2: a learner braking at 0.5 (2.5 less) is stopped ...
    assert takeover.takeover_trigger(cfg, 0.0, -3.0, -0.5) == "brake"
    # ... one braking at 2 (1 less, within the 1.5 margin) is not, nor mild expert braking.
    assert takeover.takeover_trigger(cfg, 0.0, -3.0, -2.0) is None
    assert takeover.takeover_trigger(cfg, 0.0, -1.9, 1.0) is None


@pytest.mark.parametrize("field, value, message", [
    ("max_offset", 0.0, "max_offset"),
    ("hold_s", -1.0, "hold_s"),
    ("random_gap", (3.0, 2.0), "random_gap"),
    ("random_gap", (0.0, 2.0), "random_gap"),
    ("min_speed", -0.5, "min_speed"),
])
def test_bad_settings_are_refused(field, value, message):
    with pytest.raises(ValueError, match=message):
        takeover.TakeoverConfig(**{field: value})


def test_the_frame_rate_must_divide_the_world_step():
    with pytest.raises(ValueError, match="must divide"):
        takeover.TakeoverRecorder(takeover.TakeoverConfig(), 0.03, lambda *a: None)


def test_the_log_is_the_drive_at_10_hz(driven):
    spec, log, info, record, path = driven[0]
    # The runner's path holds the pose after every 0.05 s step, starting at the reset pose:
    # every other one is a 10 Hz frame.
    n = len(log)
    assert info["frames"] == n and n == len(path) // 2  # frames at steps 0, 2, ...
    np.testing.assert_array_equal(log.poses[:, :2], path[: 2 * n : 2])
    np.testing.assert_allclose(np.diff(log.times), 0.1, atol=1e-9)
    assert log.times[0] == 0.0
    assert record["success"] == info["success"]


def test_takeovers_happen_and_the_flags_match_the_learner_share(driven):
    _, log, info, _, _ = driven[0]
    assert info["takeovers"]["offset"] >= 2
    assert info["takeovers"]["random"] == 0
    # A frame is flagged when either of its two steps was the learner's: the flagged share lies
    # between the learner's share of steps and twice it.
    share = log.perturbed.mean()
    assert info["learner_share"] - 1e-9 <= share <= 2 * info["learner_share"] + 1 / len(log)
    # The expert holds control for hold_s = 5 s: every unflagged run but the last is >= 49
    # frames (a takeover starting between two frames loses at most one).
    runs, count = [], 0
    for flagged in log.perturbed:
        if flagged:
            if count:
                runs.append(count)
            count = 0
        else:
            count += 1
    assert runs and min(runs) >= 49


def test_offsets_are_the_learner_minus_the_expert_and_zero_when_the_expert_drives(driven):
    _, log, _, _, _ = driven[0]
    assert np.all(log.steer_offset[~log.perturbed] == 0)
    assert np.all(log.accel_offset[~log.perturbed] == 0)
    assert np.any(log.steer_offset[log.perturbed] != 0)


def test_only_expert_label_windows_become_examples(driven):
    _, log, _, _, _ = driven[0]
    k = sd.ft.DEFAULT_NUM_FRAMES
    is_example, _ = sd.example_frames(log.perturbed, k)
    assert is_example.sum() > 10
    for i in np.flatnonzero(is_example):
        assert not log.perturbed[i : i + sd.HORIZON_FRAMES + 1].any()


def test_a_log_round_trips_through_its_file(driven, tmp_path):
    spec, log, _, _, _ = driven[0]
    path = tmp_path / takeover_log.log_file_name(spec.episode_id)
    takeover_log.save_log(path, spec, log)
    assert not list(tmp_path.glob("*.tmp"))
    spec2, log2 = takeover_log.load_log(path, TOWN)
    assert spec2 == spec
    for f in dataclasses.fields(log):
        a, b = getattr(log, f.name), getattr(log2, f.name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b, err_msg=f.name)
        elif isinstance(a, (int, float, str)):
            assert a == b, f.name
    assert log2.route.length == log.route.length


def test_a_bad_log_file_is_named(tmp_path):
    bad = tmp_path / "x.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="x.npz: not a takeover log"):
        takeover_log.load_log(bad, TOWN)
    other = tmp_path / "y.npz"
    np.savez(other, meta=np.array(json.dumps({"format": 99})))
    with pytest.raises(ValueError, match="y.npz: log format 99"):
        takeover_log.load_log(other, TOWN)


def _takeover_config():
    return sd.SyntheticDrivingConfig(
        name="takeover_test", town=TOWN, towns=(("train", 1), ("validation", 1), ("test", 1)),
        drives_per_town=1, examples_per_drive=12, warmup_frames=0, noise=sd.RECOVERY_NOISE,
        perturbed_fraction=0.0, workers=0, takeover_logs=True,
    )


def test_the_builder_makes_examples_of_the_expert_frames_only(driven, tmp_path):
    spec, log, _, _, _ = driven[0]
    path = tmp_path / "a.npz"
    takeover_log.save_log(path, spec, log)
    cfg = _takeover_config()
    # The first three examples (rendering all of them would only repeat the check).
    examples = list(itertools.islice(sd.drive_examples(sd.TakeoverTask("train", str(path), cfg)),
                                     3))
    is_example, _ = sd.example_frames(log.perturbed, cfg.num_frames)
    assert [ex["frame"] for _, ex in examples] == list(np.flatnonzero(is_example)[:3])
    key, ex = examples[0]
    assert key.startswith("train/takeover/carla_straight_train_000/")
    assert ex["perturbed_drive"] and ex["recovering"] >= 0 and ex["density"] == spec.density
    i = ex["frame"]
    np.testing.assert_allclose(ex["pose"], log.poses[i])
    np.testing.assert_allclose(ex["v0"], log.speeds[i], rtol=1e-6)
    # The label's end point is the pose recorded 3 s later, in the frame's ego frame.
    assert not ex["relabelled"]
    traj = ex["trajectory"]
    assert traj["times"][-1] == pytest.approx(3.0)
    x0, y0, yaw = log.poses[i]
    dx, dy = log.poses[i + 30, :2] - (x0, y0)
    expected = [np.cos(yaw) * dx + np.sin(yaw) * dy, -np.sin(yaw) * dx + np.cos(yaw) * dy]
    np.testing.assert_allclose(traj["positions"][-1], expected, atol=1e-4)


def test_a_log_from_another_town_is_refused(driven, tmp_path):
    spec, log, _, _, _ = driven[0]
    path = tmp_path / "b.npz"
    takeover_log.save_log(path, dataclasses.replace(spec, town_seed=TOWN_SEED + 5), log)
    with pytest.raises(ValueError, match="not a training town"):
        list(sd.drive_examples(sd.TakeoverTask("train", str(path), _takeover_config())))


def test_logs_in_subfolders_are_found_and_keyed_by_their_relative_path(driven, tmp_path):
    spec, log, _, _, _ = driven[0]
    # The same episode collected twice (two DAgger iterations) and one top-level log.
    for sub in ("iter1", "iter2"):
        (tmp_path / sub).mkdir()
        takeover_log.save_log(tmp_path / sub / "ep.npz", spec, log)
    takeover_log.save_log(tmp_path / "top.npz", spec, log)
    found = sd.takeover_log_files(tmp_path)
    assert [name for _, name in found] == ["iter1/ep", "iter2/ep", "top"]
    assert [path for path, _ in found] == [str(tmp_path / "iter1" / "ep.npz"),
                                         str(tmp_path / "iter2" / "ep.npz"),
                                         str(tmp_path / "top.npz")]
    cfg = _takeover_config()
    keys = [next(iter(sd.drive_examples(sd.TakeoverTask("train", path, cfg, name))))[0]
            for path, name in found[:2]]
    assert keys[0].startswith("train/takeover/iter1/ep/")
    assert keys[1].startswith("train/takeover/iter2/ep/")
    assert keys[0].split("/")[-1] == keys[1].split("/")[-1]


def test_a_manual_dir_without_logs_is_refused(tmp_path):
    with pytest.raises(FileNotFoundError, match="collect-takeovers"):
        sd.takeover_log_files(tmp_path)


def test_the_collection_run_resumes_and_checks_its_settings(tmp_path):
    out = tmp_path / "run"
    specs = _specs(n=2, route_length=35.0)
    kwargs = dict(town_config=TOWN, clock=episodes.ClockConfig(), batch_size=1,
                  config=takeover.TakeoverConfig(), progress=False)
    infos = takeover.collect_takeovers(out, specs[:1], BlindConstantVelocity(1),
                                       {"a": 1}, **kwargs)
    first = (out / "logs" / takeover_log.log_file_name(specs[0].episode_id)).stat().st_mtime_ns
    infos2 = takeover.collect_takeovers(out, specs, BlindConstantVelocity(1),
                                        {"a": 1}, **kwargs)
    assert infos2[0] == infos[0]
    assert sum(i["takeovers"]["random"] for i in infos2) >= 1
    log_path = out / "logs" / takeover_log.log_file_name(specs[0].episode_id)
    assert log_path.stat().st_mtime_ns == first
    assert len(runner.read_episodes(out / "takeovers.jsonl")) == 2
    with pytest.raises(runner.RunMismatchError):
        takeover.collect_takeovers(out, specs, BlindConstantVelocity(1), {"a": 2},
                                   **kwargs)


def test_a_supervisor_needs_a_planner_policy():
    recorder = takeover.TakeoverRecorder(takeover.TakeoverConfig(), 0.05, lambda *a: None)
    with pytest.raises(ValueError, match="planner policy"):
        episodes.run_episodes(_specs(), policies.ExpertPolicy(), town_config=TOWN,
                              batch_size=1, supervisor=recorder)


def test_the_town_config_is_the_builder_s(driven):
    # Logs are read back with the dataset's town generator settings: the tiny test town here.
    spec, log, _, _, _ = driven[0]
    assert log.town.seed == spec.town_seed
    assert town_lib.generate_town(spec.town_seed, TOWN).static_boxes.shape == \
        log.town.static_boxes.shape


# --- relabelling: the learner drives, every frame is labelled by an expert rollout ----------


def _relabel_drive(specs=None, policy=None):
    out, paths = [], {}

    def on_done(record, slot):
        paths[slot.spec.episode_id] = (record, np.array(slot.path))

    recorder = takeover.RelabelRecorder(0.05, lambda spec, log, info: out.append([spec, log, info]))
    episodes.run_episodes(specs or _specs(route_length=60.0), policy or DriftingPolicy(1),
                          town_config=TOWN, batch_size=1, supervisor=recorder, on_done=on_done)
    return [(s, log, info, *paths[s.episode_id]) for s, log, info in out]


@pytest.fixture(scope="module")
def relabelled():
    return _relabel_drive()


def test_the_learner_drives_every_step_under_relabelling(relabelled):
    spec, log, info, record, path = relabelled[0]
    assert info["learner_share"] == 1.0 and "takeovers" not in info
    # The same drive without a supervisor: the recorder changes nothing the car does.
    alone = {}
    episodes.run_episodes([spec], DriftingPolicy(1), town_config=TOWN, batch_size=1,
                          on_done=lambda rec, slot: alone.update(path=np.array(slot.path)))
    np.testing.assert_array_equal(path, alone["path"])
    n = len(log)
    np.testing.assert_array_equal(log.poses[:, :2], path[: 2 * n : 2])
    assert log.perturbed.all()
    assert np.any(log.steer_offset != 0)


def test_the_info_says_which_side_of_the_lane_the_frames_lie_on(relabelled):
    _, log, info, _, _ = relabelled[0]
    route = log.route
    offsets = np.array([
        routing.project(route.points, route.heading, route.s, pose[:2], s_hint=float(s))[1]
        for pose, s in zip(log.poses, log.route_s, strict=True)
    ])
    # The drifting policy leaves its lane to the left.
    assert info["frames_left_1m"] == (offsets > 1.0).sum() > 0
    assert info["frames_right_1m"] == (offsets < -1.0).sum() == 0
    assert info["lane_offset_median_m"] == pytest.approx(np.median(offsets), abs=1e-6)


def test_each_frame_s_rollout_starts_at_the_frame_and_returns_to_the_lane(relabelled):
    _, log, info, _, _ = relabelled[0]
    rollouts = log.expert_rollouts
    assert rollouts.shape == (len(log), 61, len(sd.drive_lib.rollout_lib.TRACK_COLUMNS))
    np.testing.assert_array_equal(rollouts[:, 0, 1:4], log.poses)
    np.testing.assert_allclose(np.hypot(*rollouts[:, 0, 4:6].T), log.speeds)
    complete = sd.drive_lib.complete_rollouts(log)
    assert info["complete_rollouts"] == complete.sum() > 0.8 * len(log)
    # The learner drifts left of the lane; from every frame more than 0.5 m off, the expert
    # comes back towards the lane centre within the 3 s (the recovery the labels teach).
    route = log.route
    def offset(xy):
        d = np.linalg.norm(route.points[None] - xy[:, None], axis=-1)
        return d.min(axis=1)
    start = offset(log.poses[:, :2])
    end = offset(rollouts[:, -1, 1:3][complete])
    far = start[complete] > 0.5
    assert far.sum() >= 5
    assert np.all(end[far] < start[complete][far])


def test_a_relabelled_log_round_trips_and_labels_from_its_rollouts(relabelled, tmp_path):
    spec, log, _, _, _ = relabelled[0]
    path = tmp_path / "r.npz"
    takeover_log.save_log(path, spec, log)
    _, log2 = takeover_log.load_log(path, TOWN)
    np.testing.assert_array_equal(log2.expert_rollouts, log.expert_rollouts)
    i = int(np.flatnonzero(sd.drive_lib.complete_rollouts(log))[20])
    free = np.full((200, 400), 255, np.uint8)  # no obstacle: no causal-stop relabelling
    lab, relabelled_stop = sd.drive_lib.frame_labels(log, i, free)
    assert not relabelled_stop and lab["valid"].all()
    # The label's end point is the rollout's pose 3 s on, carried into the frame's ego frame
    # by hand; its start velocity is the frame's speed straight ahead.
    x0, y0, yaw = log.poses[i]
    dx, dy = log.expert_rollouts[i, -1, 1:3] - (x0, y0)
    expected = [np.cos(yaw) * dx + np.sin(yaw) * dy, -np.sin(yaw) * dx + np.cos(yaw) * dy]
    np.testing.assert_allclose(lab["positions"][-1], expected, atol=1e-6)
    np.testing.assert_allclose(lab["velocities"][0], [log.speeds[i], 0.0], atol=1e-9)
    # It is not the learner's own future, which drifts on.
    assert np.abs(lab["positions"][-1] - sd.drive_lib.labels.trajectory_labels(
        log.times, log.poses[:, :2], log.poses[:, 2], i)["positions"][-1]).max() > 0.1


def test_an_incomplete_rollout_gives_a_partial_label_and_no_example(relabelled):
    _, log, _, _, _ = relabelled[0]
    rollouts = log.expert_rollouts.copy()
    cut = 12
    rollouts[cut, 31:] = np.nan  # as if the expert collided after 1.5 s
    short = dataclasses.replace(log, expert_rollouts=rollouts)
    assert not sd.drive_lib.complete_rollouts(short)[cut]
    lab, _ = sd.drive_lib.frame_labels(short, cut, np.full((200, 400), 255, np.uint8))
    assert lab["valid"][:16].all() and not lab["valid"][16:].any()
    k = sd.ft.DEFAULT_NUM_FRAMES
    is_example, needed = sd.example_frames(short.perturbed, k,
                                           sd.drive_lib.complete_rollouts(short))
    assert not is_example[cut] and not is_example[: k - 1].any()
    assert is_example[k - 1 :].sum() == sd.drive_lib.complete_rollouts(short)[k - 1 :].sum()
    # The frames of a relabelled drive's last 3 s are examples too: their labels are rollouts.
    assert is_example[-1] == sd.drive_lib.complete_rollouts(short)[-1]
    assert needed[is_example].all()


def _relabel_config():
    return dataclasses.replace(_takeover_config(), name="relabel_test", relabelled_logs=True)


def test_the_builder_makes_examples_labelled_by_the_rollouts(relabelled, tmp_path):
    spec, log, _, _, _ = relabelled[0]
    path = tmp_path / "a.npz"
    takeover_log.save_log(path, spec, log)
    cfg = _relabel_config()
    examples = list(itertools.islice(
        sd.drive_examples(sd.TakeoverTask("train", str(path), cfg)), 2))
    is_example, _ = sd.example_frames(log.perturbed, cfg.num_frames,
                                      sd.drive_lib.complete_rollouts(log))
    assert [ex["frame"] for _, ex in examples] == list(np.flatnonzero(is_example)[:2])
    key, ex = examples[0]
    assert key.startswith("train/relabel/carla_straight_train_000/")
    assert ex["perturbed_drive"] and ex["recovering"] == -1.0
    lab, _ = sd.drive_lib.frame_labels(log, ex["frame"], np.full((200, 400), 255, np.uint8))
    np.testing.assert_allclose(ex["trajectory"]["positions"], lab["positions"], atol=1e-4)
    # I_gt is drawn along the expert's path, not the learner's drive.
    rig = sd.drive_lib.SensorRig()
    path = intention.path_ahead(log.expert_path_world(ex["frame"], rig.intention_length),
                                log.poses[ex["frame"]], rig.intention_length)
    want = intention.intention_mask(path, rig.camera, length=rig.intention_length)
    got = cv2.imdecode(np.frombuffer(ex["intention"], np.uint8), cv2.IMREAD_GRAYSCALE)
    np.testing.assert_array_equal(got, want)


def test_a_log_of_the_other_kind_is_refused(relabelled, driven, tmp_path):
    spec, log, _, _, _ = relabelled[0]
    takeover_log.save_log(tmp_path / "r.npz", spec, log)
    with pytest.raises(ValueError, match="r.npz: a relabelled log; .* reads takeover logs"):
        list(sd.drive_examples(sd.TakeoverTask("train", str(tmp_path / "r.npz"),
                                               _takeover_config())))
    spec, log, _, _, _ = driven[0]
    takeover_log.save_log(tmp_path / "t.npz", spec, log)
    with pytest.raises(ValueError, match=r"t.npz: a takeover log; .* reads relabelled logs "
                                         r"\(`cict collect-takeovers --relabel`\)"):
        list(sd.drive_examples(sd.TakeoverTask("train", str(tmp_path / "t.npz"),
                                               _relabel_config())))
    with pytest.raises(ValueError, match="relabelled_logs needs takeover_logs"):
        dataclasses.replace(_takeover_config(), takeover_logs=False, relabelled_logs=True)
    with pytest.raises(ValueError, match=r"expert_rollouts: expected shape \(\d+, K, 8\)"):
        dataclasses.replace(log, expert_rollouts=np.zeros((3, 61, 8)))


def _lane_offset(log, xy):
    return np.linalg.norm(log.route.points[None] - xy[:, None], axis=-1).min(axis=1)


def test_the_intention_of_an_on_policy_frame_is_the_expert_s_path(relabelled, driven):
    # I_gt of a frame that another driver recorded is drawn along the expert's path: in a
    # relabelled log the frame's rollout, then the route's lane centre; the learner's own future
    # drifts on out of the lane.
    _, log, _, _, _ = relabelled[0]
    complete = np.flatnonzero(sd.drive_lib.complete_rollouts(log))
    far = [i for i in complete if _lane_offset(log, log.poses[i : i + 1, :2])[0] > 1.0]
    assert len(far) >= 3
    for i in far[:3]:
        expert = log.expert_path_world(i, 30.0)
        rollout = log.expert_rollouts[i, :, 1:3]
        np.testing.assert_array_equal(expert[: len(rollout)], rollout)
        assert np.linalg.norm(np.diff(expert, axis=0), axis=1).sum() >= 30.0
        # Beyond the rollout it follows the lane centre; the driven future does not.
        assert _lane_offset(log, expert[len(rollout):]).max() < 1e-9
        start = _lane_offset(log, log.poses[i : i + 1, :2])[0]
        assert _lane_offset(log, rollout[-1:])[0] < start
        sensors = sd.drive_lib.frame_sensors(log, i, sd.drive_lib.SensorRig(),
                                             np.random.default_rng(0), on_policy=True)
        np.testing.assert_allclose(sensors["path"][0], [0.0, 0.0], atol=1e-9)
        end = intention.path_ahead(expert, log.poses[i], 30.0)[-1]
        np.testing.assert_allclose(sensors["path"][-1], end, atol=1e-9)
        own = intention.path_ahead(log.future_path_world(i, 30.0), log.poses[i], 30.0)
        assert np.abs(own[-1] - end).max() > 0.5  # the learner's own future goes elsewhere
    # A takeover log: the positions the expert drove, up to the first frame the learner
    # commanded after it, then the lane centre.
    _, tlog, _, _, _ = driven[0]
    i = int(np.flatnonzero(sd.example_frames(tlog.perturbed, 10)[0])[0])
    stop = i + int(np.flatnonzero(tlog.perturbed[i:])[0])
    path = tlog.expert_path_world(i, 60.0)
    np.testing.assert_array_equal(path[: stop - i + 1], tlog.poses[i : stop + 1, :2])
    assert _lane_offset(tlog, path[stop - i + 1 :]).max() < 1e-9
