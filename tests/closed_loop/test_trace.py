"""Per-step traces of closed-loop episodes: one row per world step with the world's own lane
offset, the heading error against the route, the executed command, and where each plan aims
(checked against the flat-road geometry of a hand-worked plan), written per episode by the
runner."""

import json
import math

import numpy as np
import pytest

from cict_jax.closed_loop import episodes, policies, runner, trace
from cict_jax.sim import suites
from cict_jax.sim import town as town_lib
from cict_jax.sim import world as world_lib

TOWN = town_lib.TownConfig(num_blocks_x=2, num_blocks_y=2, link_removal=0.0)
TRAIN = (11, 12)
LATERAL_SPEED = 0.5  # m/s: the scripted plan drifts left at this rate while going 5 m/s ahead


class DriftingPlanPolicy:
    """Plans (5 t, 0.5 t) in the ego frame: straight ahead, drifting to the left."""

    kind = "planner"
    name = "drifting"
    horizon = 3.0

    def __init__(self, batch_size):
        self.batch_size = batch_size

    def reset_slot(self, slot):
        pass

    @staticmethod
    def _kinematics(t):
        t = np.asarray(t, float)
        pos = np.stack([5.0 * t, LATERAL_SPEED * t], -1)
        vel = np.stack([5.0 + 0 * t, LATERAL_SPEED + 0 * t], -1)
        return pos, vel, np.zeros(t.shape + (2,))

    def plan(self, observations):
        pos, _, _ = self._kinematics(policies.DRAW_TIMES)
        return [None if obs is None else policies.PlanRecord(None, self.horizon, True, pos)
                for obs in observations]

    def query(self, plans, t):
        return self._kinematics(t)


class Recorder:
    """A supervisor that keeps the world state of every step (to check the rows against)."""

    def __init__(self):
        self.states = []

    def start(self, i, slot):
        pass

    def command(self, i, slot, control):
        self.states.append(slot.state)
        return control

    def finish(self, i, slot, record):
        pass


def _drive(policy, tasks=("straight",), length=40.0):
    specs = suites.episode_specs("carla", "train", 1, TRAIN, tasks=tasks, route_length=length)
    traces, recorder = [], Recorder()
    records = episodes.run_episodes(
        specs, policy, town_config=TOWN, batch_size=1, trace=True,
        supervisor=recorder if policy.kind == "planner" else None,
        on_done=lambda rec, slot: traces.append(slot.trace),
    )
    return records[0], traces[0], recorder.states


def test_a_row_per_world_step_with_the_worlds_offset_heading_and_command():
    record, rows, states = _drive(DriftingPlanPolicy(1))
    assert len(rows) == len(states) == round(record["time_s"] / 0.05)
    np.testing.assert_allclose([r["t"] for r in rows], 0.05 * np.arange(len(rows)), atol=1e-9)
    for row, state in zip(rows, states, strict=True):
        assert row["lane_offset_m"] == world_lib.route_offset(state)
        assert row["speed"] == float(state.ego.v)
    # The route of the straight task runs along one direction: the heading error is the yaw
    # change since the start (the car starts aligned with its lane).
    yaw0 = float(states[0].ego.yaw)
    for row, state in zip(rows[:40], states[:40], strict=True):
        want = math.degrees(float(state.ego.yaw) - yaw0)
        assert row["heading_error_deg"] == pytest.approx(want, abs=0.05)
    # The plan pulls left: the car steers left, and the trace says so.
    assert max(r["steer"] for r in rows) > 0 and rows[-1]["lane_offset_m"] > 0.3


def test_the_record_says_which_side_of_the_lane_the_moving_car_kept():
    specs = suites.episode_specs("carla", "train", 1, TRAIN, tasks=("straight",),
                                 route_length=40.0)
    recorder, final = Recorder(), []
    (record,) = episodes.run_episodes(specs, DriftingPlanPolicy(1), town_config=TOWN,
                                      batch_size=1, supervisor=recorder,
                                      on_done=lambda rec, slot: final.append(slot.state))
    after = recorder.states[1:] + final  # the state after each world step
    offsets = np.array([world_lib.route_offset(s) for s in after])
    moving = np.array([float(s.ego.v) > episodes.MOVING_SPEED for s in after])
    dt = 0.05
    assert record["moving_time_s"] == pytest.approx(dt * moving.sum())
    assert record["left_of_lane_s"] == pytest.approx(dt * (moving & (offsets > 0.5)).sum())
    assert record["left_of_lane_s"] > 1.0  # the plans pull left
    assert record["right_of_lane_s"] == pytest.approx(dt * (moving & (offsets < -0.5)).sum())
    assert record["lane_offset_mean_m"] == pytest.approx(offsets[moving].mean())


def test_plan_rows_come_at_every_planning_tick_and_aim_where_the_plan_goes():
    _, rows, _ = _drive(DriftingPlanPolicy(1))
    planned = [i for i, r in enumerate(rows) if "plan_lane_offset_m" in r]
    assert planned == list(range(0, len(rows), 2))  # 10 Hz plans, 20 Hz world
    assert [rows[i]["plan_age_s"] for i in (0, 1, 2)] == [0.0, 0.05, 0.0]
    for i in planned[:30]:
        r = rows[i]
        e = math.radians(r["heading_error_deg"])
        for t, offset in zip(trace.PLAN_OFFSET_TIMES, r["plan_lane_offset_m"], strict=True):
            # On a straight lane, a point (x, y) of the ego frame lies at offset + x sin(e)
            # + y cos(e) from the lane centre.
            want = r["lane_offset_m"] + 5.0 * t * math.sin(e) + LATERAL_SPEED * t * math.cos(e)
            assert offset == pytest.approx(want, abs=0.02), (i, t)


def test_the_expert_has_rows_without_plans():
    _, rows, _ = _drive(policies.ExpertPolicy())
    assert rows and all(r["plan_age_s"] is None and "plan_lane_offset_m" not in r for r in rows)
    assert max(abs(r["lane_offset_m"]) for r in rows) < 0.5


@pytest.mark.parametrize(("radians", "degrees"), [(0.0, 0.0), (math.pi, 180.0),
                                                   (-math.pi, 180.0), (math.radians(190), -170.0),
                                                   (math.radians(-350), 10.0)])
def test_heading_errors_are_wrapped_to_a_half_open_circle(radians, degrees):
    assert trace.wrap_degrees(radians) == pytest.approx(degrees)


def test_the_runner_writes_one_trace_file_per_episode_driven(tmp_path):
    specs = suites.episode_specs("carla", "train", 1, TRAIN, tasks=("straight", "one_turn"),
                                 route_length=40.0)
    settings = {"suite": "carla", "towns": "train", "policy": "constant_velocity",
                "tracker": "async", "latency_ms": 0.0}
    kwargs = dict(town_config=TOWN, clock=episodes.ClockConfig(), batch_size=2, videos=0,
                  max_failed_videos=0, progress=False)
    runner.run_benchmark(tmp_path / "plain", specs, policies.ConstantVelocityPolicy(2),
                         settings, **kwargs)
    assert not (tmp_path / "plain" / "traces").exists()
    out = tmp_path / "traced"
    runner.run_benchmark(out, specs, policies.ConstantVelocityPolicy(2), settings, traces=True,
                         **kwargs)
    records = {r["episode_id"]: r for r in runner.read_episodes(out / "episodes.jsonl")}
    files = sorted(p.name for p in (out / "traces").iterdir())
    assert files == sorted(runner.trace_name(e) for e in records)
    for episode_id, record in records.items():
        lines = (out / "traces" / runner.trace_name(episode_id)).read_text().splitlines()
        rows = [json.loads(line) for line in lines]
        assert len(rows) == round(record["time_s"] / 0.05)
        assert all(set(r) >= {"t", "lane_offset_m", "heading_error_deg", "speed", "steer",
                              "accel", "plan_age_s", "gnss_error_m"} for r in rows)


def _plan_row(offset, heading_deg, speed, aim_3s):
    return {"t": 0.0, "lane_offset_m": offset, "heading_error_deg": heading_deg, "speed": speed,
            "steer": 0.0, "accel": 0.0, "plan_age_s": 0.0,
            "plan_lane_offset_m": [None, None, aim_3s]}


def test_outward_drift_recovery_is_zero_straight_ahead_and_one_back_at_the_centre():
    # 0.5 m left, heading 6 deg further left at 6 m/s: straight ahead ends at
    # 0.5 + 18 sin(6 deg) = 2.3815 m.
    straight = 0.5 + 18.0 * math.sin(math.radians(6.0))
    rows = [
        _plan_row(0.5, 6.0, 6.0, straight),      # goes straight ahead: 0
        _plan_row(0.5, 6.0, 6.0, 0.0),           # aims at the centre: 1
        _plan_row(0.5, 6.0, 6.0, straight / 2),  # takes half of it back
        _plan_row(0.5, 6.0, 6.0, straight + 1),  # turns further out: < 0
        _plan_row(0.5, 6.0, 2.0, 0.0),           # too slow: left out
        _plan_row(0.5, 2.0, 6.0, 0.0),           # heading error under 4 deg: left out
        _plan_row(2.0, -6.0, 6.0, 0.0),          # heading back towards the centre: left out
        _plan_row(0.5, 6.0, 6.0, 9.0),           # a plan into a turn: left out
        {k: v for k, v in _plan_row(0.5, 6.0, 6.0, 0.0).items() if k != "plan_lane_offset_m"},
    ]
    np.testing.assert_allclose(trace.outward_drift_recovery(rows),
                               [0.0, 1.0, 0.5, -1.0 / straight], atol=1e-12)


def test_drifting_outwards_on_arrays_hand_worked():
    # (offset m, heading error deg, speed m/s): straight ahead in 3 s ends at
    # o + 3 v sin(e); 1 + 24 sin(5 deg) = 3.092 m, -1.5 + 24 sin(-5 deg) = -3.592 m.
    offset = np.array([1.0, -1.5, 1.5, 1.0, 0.0, 0.2, 1.0])
    error = np.array([5.0, -5.0, -5.0, 20.0, 5.0, 4.0, 5.0])
    speed = np.array([8.0, 8.0, 8.0, 8.0, 8.0, 3.0, 2.9])
    np.testing.assert_allclose(
        trace.straight_ahead_offset(offset[:2], error[:2], speed[:2]),
        [1 + 24 * math.sin(math.radians(5)), -1.5 - 24 * math.sin(math.radians(5))],
        atol=1e-12,
    )
    # Out / out on the right / back towards the centre (1.5 - 2.09 m) / a turn's heading error /
    # from the centre (2.09 m) / 0.2 + 9 sin(4 deg) = 0.83 m < 1 m / too slow.
    assert trace.drifting_outwards(offset, error, speed).tolist() == [
        True, True, False, False, True, False, False,
    ]
    assert trace.drifting_outwards(1.0, 5.0, 8.0, min_drift_m=3.5) == np.False_
