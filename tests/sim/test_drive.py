"""Action noise in recorded drives: the schedule is deterministic and bounded, offsets have the
documented triangular shape and gating, the recording is reproducible and flags exactly the
perturbed commands, the expert recovers, and label windows / recovery times are cut right."""

import dataclasses

import numpy as np
import pytest

from cict_jax.sim import drive as drive_lib
from cict_jax.sim import expert as expert_lib
from cict_jax.sim import routing
from cict_jax.sim import town as town_lib
from cict_jax.sim import world as world_lib

NOISE = drive_lib.ActionNoise()


def test_schedule_is_deterministic_and_bounded():
    length = 600.0
    a = drive_lib.noise_schedule(NOISE, 7, length)
    b = drive_lib.noise_schedule(NOISE, 7, length)
    c = drive_lib.noise_schedule(NOISE, 8, length)
    for field in ("starts", "durations", "steer", "accel"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert not np.array_equal(a.starts[: len(c)], c.starts[: len(a)])
    # 600 s with a pause of 5-15 s and an episode of 0.5-1.5 s: 37 to 109 episodes.
    assert 37 <= len(a) <= 109
    ends = a.starts + a.durations
    pauses = np.diff(np.concatenate([[0.0], a.starts])) - np.concatenate([[0.0], a.durations[:-1]])
    assert np.all((pauses >= NOISE.gap[0]) & (pauses <= NOISE.gap[1]))
    assert np.all((a.durations >= NOISE.duration[0]) & (a.durations <= NOISE.duration[1]))
    assert np.all(a.starts < length) and np.all(ends[:-1] < a.starts[1:])
    mag = np.abs(a.steer)
    assert np.all((mag >= NOISE.steer[0]) & (mag <= NOISE.steer[1]))
    both_signs = (a.steer > 0).any() and (a.steer < 0).any()
    assert both_signs
    acc = np.abs(a.accel[a.accel != 0])
    assert np.all((acc >= NOISE.accel[0]) & (acc <= NOISE.accel[1]))
    # About half the episodes perturb the acceleration too.
    assert 0.25 < np.mean(a.accel != 0) < 0.75


def test_offsets_ramp_up_and_down_within_an_episode():
    sched = drive_lib.NoiseSchedule(
        starts=np.array([2.0, 10.0]),
        durations=np.array([1.0, 0.5]),
        steer=np.array([0.08, -0.05]),
        accel=np.array([1.0, 0.0]),
    )
    # Triangle: 0 at the start, half at a quarter, the peak halfway, 0 at the end.
    assert sched.offsets(1.99) == (0.0, 0.0, False)
    assert sched.offsets(2.0) == (0.0, 0.0, True)
    steer, accel, active = sched.offsets(2.25)
    assert active and steer == pytest.approx(0.04) and accel == pytest.approx(0.5)
    steer, accel, _ = sched.offsets(2.5)
    assert steer == pytest.approx(0.08) and accel == pytest.approx(1.0)
    steer, _, _ = sched.offsets(2.9)
    assert steer == pytest.approx(0.08 * 0.2)
    assert sched.offsets(3.0) == (0.0, 0.0, False)
    steer, accel, active = sched.offsets(10.25)
    assert active and steer == pytest.approx(-0.05) and accel == 0.0
    assert sched.offsets(20.0) == (0.0, 0.0, False)


def test_perturb_control_gating():
    sched = drive_lib.NoiseSchedule(
        starts=np.array([0.0]),
        durations=np.array([2.0]),
        steer=np.array([0.1]),
        accel=np.array([1.0]),
    )
    cruise = expert_lib.Control(steer=0.01, accel=0.2)
    executed, ds, da, perturbed = drive_lib.perturb_control(cruise, sched, 1.0, 5.0, NOISE)
    assert perturbed and ds == pytest.approx(0.1) and da == pytest.approx(1.0)
    assert executed.steer == pytest.approx(0.11) and executed.accel == pytest.approx(1.2)
    # Standing (below min_speed): nothing is added, nothing counts as perturbed.
    assert drive_lib.perturb_control(cruise, sched, 1.0, 1.0, NOISE) == (cruise, 0.0, 0.0, False)
    # The expert brakes: the throttle offset is dropped, the steering offset stays.
    braking = expert_lib.Control(steer=0.0, accel=-2.0)
    executed, ds, da, perturbed = drive_lib.perturb_control(braking, sched, 1.0, 5.0, NOISE)
    assert perturbed and da == 0.0 and executed.accel == -2.0 and executed.steer == 0.1
    brake_sched = dataclasses.replace(sched, accel=np.array([-1.0]))
    executed, _, da, _ = drive_lib.perturb_control(braking, brake_sched, 1.0, 5.0, NOISE)
    assert da == pytest.approx(-1.0) and executed.accel == pytest.approx(-3.0)


def test_bad_noise_settings_are_clear_errors():
    with pytest.raises(ValueError, match="ActionNoise.steer"):
        drive_lib.ActionNoise(steer=(0.2, 0.1))
    with pytest.raises(ValueError, match="gap and duration"):
        drive_lib.ActionNoise(gap=(0.0, 1.0))
    with pytest.raises(ValueError, match="accel_probability"):
        drive_lib.ActionNoise(accel_probability=1.5)
    with pytest.raises(ValueError, match="length"):
        drive_lib.noise_schedule(NOISE, 0, -1.0)


def test_label_window_and_recovery_time_hand_worked():
    perturbed = np.array([0, 0, 0, 1, 1, 0, 0, 0, 0, 1, 0, 0], bool)
    # Frame i's window is i .. i + 2.
    expected = np.array([0, 1, 1, 1, 1, 0, 0, 1, 1, 1, 0, 0], bool)
    np.testing.assert_array_equal(drive_lib.label_overlaps_perturbation(perturbed, 2), expected)
    np.testing.assert_array_equal(drive_lib.label_overlaps_perturbation(perturbed, 0), perturbed)
    times = 0.1 * np.arange(12)
    since = drive_lib.seconds_since_perturbation(times, perturbed)
    expected_since = [-1, -1, -1, -1, -1, 0.0, 0.1, 0.2, 0.3, -1, 0.0, 0.1]
    np.testing.assert_allclose(since, expected_since, atol=1e-12)
    with pytest.raises(ValueError, match="horizon_frames"):
        drive_lib.label_overlaps_perturbation(perturbed, -1)


@pytest.fixture(scope="module")
def town():
    return town_lib.generate_town(21)


def _offsets(log):
    r = log.route
    return np.array(
        [
            routing.project(r.points, r.heading, r.s, p[:2], s_hint=s)[1]
            for p, s in zip(log.poses, log.route_s, strict=True)
        ]
    )


def test_noisy_recording_is_reproducible_and_flags_the_perturbed_commands(town):
    cfg = world_lib.WorldConfig(density="regular")
    args = (town, 3, 250, cfg)
    a = drive_lib.record_drive(*args, warmup_frames=50, noise=NOISE)
    b = drive_lib.record_drive(*args, warmup_frames=50, noise=NOISE)
    clean = drive_lib.record_drive(*args, warmup_frames=50)
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.perturbed, b.perturbed)
    assert not clean.perturbed.any() and not clean.steer_offset.any()
    assert a.perturbed.any()
    # Offsets only on perturbed frames; each perturbed frame is inside a scheduled episode and
    # the car is moving; the world executed expert + offset (the expert's own command is the
    # clean drive's up to the first perturbation).
    assert not a.steer_offset[~a.perturbed].any() and not a.accel_offset[~a.perturbed].any()
    sched = drive_lib.noise_schedule(NOISE, 3, 250 * cfg.dt)
    rel = a.times - a.times[0]
    for i in np.flatnonzero(a.perturbed):
        steer, _, active = sched.offsets(rel[i])
        assert active and a.speeds[i] >= NOISE.min_speed
        assert a.steer_offset[i] == pytest.approx(steer)
    first = int(np.argmax(a.perturbed))
    np.testing.assert_array_equal(a.poses[: first + 1], clean.poses[: first + 1])
    assert a.steer[first] == pytest.approx(clean.steer[first] + a.steer_offset[first])
    assert not np.allclose(a.poses[first + 2 :, :2], clean.poses[first + 2 : len(a), :2])
    # The default noise is safe: no collision, no lane departure, no emergency braking.
    assert a.collisions == 0 and a.lane_departures == 0 and a.emergencies == 0


def test_expert_recovers_after_each_perturbation_in_an_empty_world(town):
    strong = drive_lib.ActionNoise(
        gap=(5.0, 5.0), duration=(1.5, 1.5), steer=(0.1, 0.1), accel=(0.0, 0.0)
    )
    cfg = world_lib.WorldConfig(density="empty")
    seed = 1
    state = world_lib.reset(town, seed, cfg)
    assert state.static.driver.wander_sigma < 0.1  # its own wander stays well under 0.3 m
    log = drive_lib.record_drive(town, seed, 400, cfg, warmup_frames=50, noise=strong)
    clean = drive_lib.record_drive(town, seed, 400, cfg, warmup_frames=50)
    n = min(len(log), len(clean))
    offsets = _offsets(log)
    # The clean drive has the same route and wander: the difference is what the noise did.
    deviation = np.abs(offsets[:n] - _offsets(clean)[:n])
    curvature = np.abs(np.interp(log.route_s, log.route.s, log.route.curvature))
    ends = np.flatnonzero(log.seconds_since_perturbation()[:n] == 0.0)
    assert len(ends) >= 5
    for j, e in enumerate(ends):
        start = e - int(np.sum(log.perturbed[:e][::-1].cumprod()))
        assert e - start >= 10
        if log.speeds[start] >= 5.0:
            # The perturbation pushed the car well off the expert's own path ...
            assert deviation[start : e + 20].max() > 0.3
        # ... within 3 s of its end the expert is back on it, and stays there.
        back = np.flatnonzero(deviation[e:] < 0.3)
        assert len(back) and back[0] <= 30
        next_start = ends[j + 1] - 15 if j + 1 < len(ends) else n
        assert np.all(deviation[e + 40 : next_start] < 0.1)
        if curvature[start : e + 40].max() < 0.01:
            # On a straight road that means under 0.3 m from the lane centre within 4 s.
            assert np.abs(offsets[e : e + 40]).min() < 0.3
    assert log.collisions == 0 and log.lane_departures == 0


def test_lateral_offsets_rise_over_an_episode_and_are_released_at_its_end():
    sched = drive_lib.NoiseSchedule(
        starts=np.array([2.0]), durations=np.array([2.0]), steer=np.array([0.0]),
        accel=np.array([0.0]), lateral=np.array([-1.6]),
    )
    assert sched.lateral_offset(1.9) == 0.0
    assert sched.lateral_offset(2.5) == pytest.approx(-0.4)
    assert sched.lateral_offset(3.9) == pytest.approx(-1.52)
    assert sched.lateral_offset(4.0) == 0.0
    assert dataclasses.replace(sched, lateral=None).lateral_offset(3.0) == 0.0


def test_lateral_draws_leave_the_other_draws_unchanged():
    plain = drive_lib.noise_schedule(NOISE, 5, 300.0)
    lateral = drive_lib.noise_schedule(dataclasses.replace(NOISE, lateral=(1.0, 2.5)), 5, 300.0)
    assert plain.lateral is None
    for field in ("starts", "durations", "steer", "accel"):
        np.testing.assert_array_equal(getattr(plain, field), getattr(lateral, field))
    mag = np.abs(lateral.lateral)
    assert np.all((mag >= 1.0) & (mag <= 2.5))
    assert (lateral.lateral > 0).any() and (lateral.lateral < 0).any()
    with pytest.raises(ValueError, match="lateral"):
        drive_lib.ActionNoise(lateral=(2.0, 1.0))


def test_expert_steers_for_a_moved_lane_centre(town):
    state = world_lib.reset(town, 1, world_lib.WorldConfig(density="empty"))
    for _ in range(200):
        control, state = world_lib.expert_control(state, 1.2)
        state = world_lib.step(state, control)
    _, lateral, _, _ = world_lib._ego_projection(state)
    assert lateral == pytest.approx(1.2, abs=0.3)


def test_lateral_perturbations_give_recoveries_from_metres_off_the_lane(town):
    noise = drive_lib.ActionNoise(gap=(4.0, 4.0), duration=(2.5, 2.5), steer=(0.0, 0.0),
                                  accel=(0.0, 0.0), lateral=(2.0, 2.0))
    cfg = world_lib.WorldConfig(density="empty")
    log = drive_lib.record_drive(town, 1, 300, cfg, warmup_frames=50, noise=noise)
    offsets = _offsets(log)
    ends = np.flatnonzero(log.seconds_since_perturbation() == 0.0)
    assert len(ends) >= 3
    # The first clean frame after each episode is well off the lane centre, and the expert
    # is back within half a metre of it 3 s later.
    assert np.median(np.abs(offsets[ends])) > 1.0
    for e in ends[ends + 30 < len(log)]:
        assert abs(offsets[e + 30]) < 0.5
    # Frames steered for a moved lane centre count as perturbed (no label window holds them).
    sched = drive_lib.noise_schedule(noise, 1, 300 * cfg.dt)
    rel = log.times - log.times[0]
    moved = np.array([sched.lateral_offset(t) != 0.0 for t in rel]) & (log.speeds >= 2.0)
    assert np.all(log.perturbed[moved])


DRIFT = dataclasses.replace(NOISE, lateral=(1.0, 2.5), drift=(0.015, 0.035), drift_probability=0.75)


def test_drift_draws_leave_the_other_draws_unchanged():
    plain = drive_lib.noise_schedule(dataclasses.replace(DRIFT, drift=(0.0, 0.0)), 5, 600.0)
    drift = drive_lib.noise_schedule(DRIFT, 5, 600.0)
    assert plain.drift is None
    for field in ("starts", "durations", "accel"):
        np.testing.assert_array_equal(getattr(plain, field), getattr(drift, field))
    is_drift = drift.drift != 0
    # A drift episode replaces the episode's steering and lane-centre offsets; the others
    # keep the draws of a schedule without drift.
    assert not drift.steer[is_drift].any() and not drift.lateral[is_drift].any()
    np.testing.assert_array_equal(plain.steer[~is_drift], drift.steer[~is_drift])
    np.testing.assert_array_equal(plain.lateral[~is_drift], drift.lateral[~is_drift])
    mag = np.abs(drift.drift[is_drift])
    assert np.all((mag >= 0.015) & (mag <= 0.035))
    assert (drift.drift > 0).any() and (drift.drift < 0).any()
    # 600 s at 5-15 s a pause: >= 37 episodes, three of four drifts.
    assert 0.55 < is_drift.mean() < 0.95
    assert drift.drift_offset(drift.starts[is_drift][0]) == drift.drift[is_drift][0]
    assert drift.drift_offset(drift.starts[0] - 0.01) == 0.0


def test_perturb_control_holds_the_steering_of_a_drift_episode():
    sched = drive_lib.NoiseSchedule(
        starts=np.array([0.0]), durations=np.array([2.0]), steer=np.array([0.0]),
        accel=np.array([0.0]), drift=np.array([0.02]),
    )
    command = expert_lib.Control(steer=-0.03, accel=0.2)
    # The first step holds the expert's own command: executed = command + drift.
    executed, ds, _, perturbed = drive_lib.perturb_control(command, sched, 0.5, 5.0, DRIFT)
    assert perturbed and executed.steer == pytest.approx(-0.01) and ds == pytest.approx(0.02)
    # Later steps execute the held command + drift whatever the expert now commands; the
    # offset is executed minus commanded.
    executed, ds, _, _ = drive_lib.perturb_control(command, sched, 1.0, 5.0, DRIFT, 0.05)
    assert executed.steer == pytest.approx(0.07) and ds == pytest.approx(0.10)
    assert executed.accel == 0.2
    assert drive_lib.perturb_control(command, sched, 2.0, 5.0, DRIFT, 0.05) == (
        command, 0.0, 0.0, False
    )


def _drift_only(**kw) -> drive_lib.ActionNoise:
    return drive_lib.ActionNoise(
        gap=(5.0, 5.0), steer=(0.0, 0.0), accel=(0.0, 0.0), drift_probability=1.0, **kw
    )


def test_drift_episodes_turn_the_car_away_and_the_expert_brings_it_back(town):
    noise = _drift_only(duration=(2.0, 2.0), drift=(0.02, 0.02))
    cfg = world_lib.WorldConfig(density="empty")
    log = drive_lib.record_drive(town, 1, 400, cfg, warmup_frames=50, noise=noise)
    assert log.collisions == 0
    sched = drive_lib.noise_schedule(noise, 1, 400 * cfg.dt)
    offsets = _offsets(log)
    curvature = np.abs(np.interp(log.route_s, log.route.s, log.route.curvature))
    ends = np.flatnonzero(log.seconds_since_perturbation() == 0.0)
    checked = 0
    for e in ends[ends + 40 < len(log)]:
        start = e - int(np.sum(log.perturbed[:e][::-1].cumprod()))
        drift = sched.drift_offset(log.times[start] - log.times[0])
        # The executed steering is constant over the episode (the expert's feedback is off):
        # its command at the first step plus the drift.
        np.testing.assert_allclose(log.steer[start:e], log.steer[start], atol=1e-12)
        assert log.steer_offset[start] == pytest.approx(drift)
        if curvature[start - 20 : e + 40].max() < 0.01 and log.speeds[start] >= 4.0:
            # On a straight road the car left its lane centre on the drift's side ...
            moved = offsets[e] - offsets[start]
            assert np.sign(moved) == np.sign(drift) and abs(moved) > 0.5
            # ... and the expert has it back within half a metre 4 s after the release.
            assert abs(offsets[e + 40]) < 0.5
            checked += 1
    assert checked >= 2


def test_drift_is_released_once_the_car_is_far_enough_off(town):
    noise = _drift_only(duration=(4.0, 4.0), drift=(0.06, 0.06), drift_release_offset=0.8)
    cfg = world_lib.WorldConfig(density="empty")
    log = drive_lib.record_drive(town, 1, 300, cfg, warmup_frames=50, noise=noise)
    offsets = _offsets(log)
    ends = np.flatnonzero(log.seconds_since_perturbation() == 0.0)
    assert len(ends) >= 2
    for e in ends:
        start = e - int(np.sum(log.perturbed[:e][::-1].cumprod()))
        # Released well before the scheduled 4 s, at the first step past 0.8 m.
        assert (e - start) * cfg.dt < 3.5
        assert 0.8 <= abs(offsets[e]) < 1.3
        assert np.all(np.abs(offsets[start:e]) < 0.8 + 1e-9)


def test_bad_drift_settings_are_clear_errors():
    with pytest.raises(ValueError, match="ActionNoise.drift"):
        drive_lib.ActionNoise(drift=(0.05, 0.01))
    with pytest.raises(ValueError, match="drift_probability"):
        drive_lib.ActionNoise(drift_probability=-0.1)
    with pytest.raises(ValueError, match="drift_release_offset"):
        drive_lib.ActionNoise(drift_release_offset=0.0)
