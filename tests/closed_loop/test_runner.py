"""The benchmark run on disk: the files it writes, resume after a kill without re-running
finished episodes, the same JSON from the same seed, and a clear error for other settings."""

import json

import numpy as np
import pytest

from cict_jax.closed_loop import episodes, policies, runner
from cict_jax.sim import suites
from cict_jax.sim import town as town_lib

TOWN = town_lib.TownConfig(num_blocks_x=2, num_blocks_y=2, link_removal=0.0)
SETTINGS = {"suite": "carla", "towns": "train", "policy": "constant_velocity",
            "tracker": "async", "latency_ms": 0.0}


class CountingPolicy(policies.ConstantVelocityPolicy):
    def __init__(self, batch_size):
        super().__init__(batch_size)
        self.episodes_started = 0

    def reset_slot(self, slot):
        self.episodes_started += 1


def _specs():
    return suites.episode_specs("carla", "train", 2, (11, 12), tasks=("straight", "one_turn"),
                                route_length=40.0)


def _run(out, policy=None, videos=0, settings=SETTINGS):
    policy = policy or CountingPolicy(2)
    summary = runner.run_benchmark(out, _specs(), policy, settings, town_config=TOWN,
                                   clock=episodes.ClockConfig(), batch_size=2, videos=videos,
                                   max_failed_videos=0, progress=False)
    return summary, policy


def test_run_writes_records_summary_report_and_a_video(tmp_path):
    summary, policy = _run(tmp_path / "run", videos=1)
    out = tmp_path / "run"
    recs = runner.read_episodes(out / "episodes.jsonl")
    assert sorted(r["episode_id"] for r in recs) == sorted(s.episode_id for s in _specs())
    assert json.loads((out / "summary.json").read_text()) == json.loads(json.dumps(summary))
    assert set(summary["tasks"]) == {"straight", "one_turn"}
    assert summary["episodes"] == 4
    assert "| straight |" in (out / "summary.md").read_text()
    videos = list((out / "videos").iterdir())
    assert len(videos) == 1 and videos[0].stat().st_size > 1000
    html = (out / "report.html").read_text()
    assert "<video" in html or "<img" in html
    timing = json.loads((out / "timing.json").read_text())
    assert timing["episodes_run"] == 4 and timing["simulated_s"] > 0


def test_resume_does_not_rerun_finished_episodes_and_gives_the_same_summary(tmp_path):
    first, policy = _run(tmp_path / "a")
    assert policy.episodes_started == 4
    jsonl = tmp_path / "a" / "episodes.jsonl"
    lines = jsonl.read_text().splitlines(keepends=True)
    # A kill during the last write leaves a cut line: that episode runs again, the rest not.
    jsonl.write_text("".join(lines[:-1]) + lines[-1][: len(lines[-1]) // 2])
    timing = json.loads((tmp_path / "a" / "timing.json").read_text())
    again, policy = _run(tmp_path / "a")
    assert policy.episodes_started == 1
    assert again == first
    # Nothing to do: no episode runs.
    _, policy = _run(tmp_path / "a")
    assert policy.episodes_started == 0
    # timing.json sums the three calls: the first one's 4 episodes and wall time are kept.
    total = json.loads((tmp_path / "a" / "timing.json").read_text())
    assert total["calls"] == 3 and total["episodes_run"] == 4 + 1 + 0
    assert total["drive_wall_s"] > timing["drive_wall_s"] > 0
    assert total["last_call"]["episodes_run"] == 0 and total["last_call"]["simulated_s"] == 0.0
    assert total["real_time_factor"] == pytest.approx(total["simulated_s"]
                                                      / total["drive_wall_s"])


def test_the_same_seed_gives_the_same_json(tmp_path):
    _run(tmp_path / "a")
    _run(tmp_path / "b")
    for name in ("summary.json", "summary.md"):
        assert (tmp_path / "a" / name).read_text() == (tmp_path / "b" / name).read_text()
    a = sorted((tmp_path / "a" / "episodes.jsonl").read_text().splitlines())
    b = sorted((tmp_path / "b" / "episodes.jsonl").read_text().splitlines())
    assert a == b


def test_resuming_with_other_settings_is_an_error(tmp_path):
    _run(tmp_path / "a")
    with pytest.raises(runner.RunMismatchError, match="latency_ms"):
        _run(tmp_path / "a", settings={**SETTINGS, "latency_ms": 100.0})


def test_a_run_records_how_stops_are_held_and_with_latency_how_plans_made_at_rest_are_read():
    from cict_jax.control import controller

    def settings(**clock):
        return runner.run_settings("nocrash", "train", "cict", episodes.ClockConfig(**clock),
                                   tasks=None, episodes_per_task=1, seed=0, dataset="d",
                                   route_length=None)

    assert settings(latency_ms=300.0)["rest_speed_m_s"] == 0.05
    paper = settings(latency_ms=300.0, controller=controller.ControllerConfig(rest_speed=0.0))
    assert paper["rest_speed_m_s"] == 0.0  # so one cannot resume the other
    # Without latency (or with the point tracker) a plan is never late for a standing car.
    assert "rest_speed_m_s" not in settings(latency_ms=0.0)
    assert "rest_speed_m_s" not in settings(latency_ms=300.0, tracker="sync")
    # The hold of a stopping car matters to every run.
    assert settings(latency_ms=0.0)["stop_time_s"] == 0.5
    original = settings(controller=controller.ControllerConfig(stop_time=0.0))
    assert original["stop_time_s"] == 0.0


def test_a_run_of_a_subset_of_tasks_records_how_its_episodes_are_seeded(tmp_path):
    def settings(tasks):
        return runner.run_settings("nocrash", "train", "expert", episodes.ClockConfig(),
                                   tasks=tasks, episodes_per_task=1, seed=0, dataset="d",
                                   route_length=None)

    subset = settings(("regular",))
    assert subset["episode_seeds"] == "suite"
    assert "episode_seeds" not in settings(None)  # whole-suite runs drew the same seeds before
    # A subset run written before (without the key) is not resumed.
    old = {k: v for k, v in subset.items() if k != "episode_seeds"}
    runner.check_settings(tmp_path, old)
    with pytest.raises(runner.RunMismatchError, match="episode_seeds"):
        runner.check_settings(tmp_path, subset)


def test_a_corrupt_line_before_the_end_is_named(tmp_path):
    path = tmp_path / "episodes.jsonl"
    path.write_text('{"episode_id": "a"}\nnot json\n{"episode_id": "b"}\n')
    with pytest.raises(ValueError, match="line 2 is not JSON"):
        runner.read_episodes(path)


def test_frame_fn_draws_the_plan_in_the_top_view():
    spec = _specs()[0]
    slot = episodes._new_slot(spec, TOWN, episodes.ClockConfig(), {})
    from cict_jax.sim import world

    obs = world.observe(slot.state)
    plan = policies.ConstantVelocityPolicy(1).plan([obs])[0]
    frame = runner.make_frame_fn()(slot, obs, plan)
    without = runner.make_frame_fn()(slot, obs, None)
    assert frame.shape == without.shape and frame.dtype == np.uint8
    assert np.any(frame != without)


def test_frame_fn_renders_the_camera_for_a_policy_that_senses_the_state():
    spec = _specs()[0]
    slot = episodes._new_slot(spec, TOWN, episodes.ClockConfig(), {})
    from cict_jax.sim import world

    sensed = runner.make_frame_fn()(slot, policies.ExpertPlanPolicy.observe(slot.state), None)
    camera = runner.make_frame_fn()(slot, world.observe(slot.state), None)
    np.testing.assert_array_equal(sensed, camera)
