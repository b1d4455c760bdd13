"""The latency study without a checkpoint: an ideal planner (the expert's own future) in a
dataset's training towns. (With a `cict train` checkpoint: tests/test_cli_train.py.)"""

import json

import pytest

from experiments import latency_study


def test_expert_plans_drive_a_straight_road_at_every_latency_with_both_trackers(tmp_path, capsys):
    out = tmp_path / "latency"
    assert latency_study.main([
        "--policy", "expert_plan", "--dataset", "synthetic_driving/tiny", "--out", str(out),
        "--episodes", "1", "--latencies", "0,300", "--suite", "carla", "--task", "straight",
        "--route-length", "31", "--batch-size", "1", "--preview-s", "0", "--no-progress",
    ]) == 0
    saved = json.loads((out / "latency.json").read_text())
    assert (saved["policy"], saved["dataset"], saved["preview_s"]) == (
        "expert_plan", "synthetic_driving/tiny", 0.0)
    assert saved["workdir"] is None and saved["step"] is None
    for tracker in ("async", "sync"):
        points = saved["curves"][tracker]
        assert [p["latency_ms"] for p in points] == [0.0, 300.0]
        assert all(p["success_rate"] == 100.0 for p in points)
    run = json.loads((out / "async_300ms" / "run.json").read_text())
    assert (run["policy"], run["tracker"], run["latency_ms"], run["preview_s"]) == (
        "expert_plan", "async", 300.0, 0.0)
    assert "async 0ms:100% 300ms:100%" in capsys.readouterr().out


def test_the_cict_model_needs_a_checkpoint_and_a_planner_is_needed(tmp_path):
    with pytest.raises(SystemExit):
        latency_study.main(["--out", str(tmp_path / "a")])  # neither --workdir nor --policy
    with pytest.raises(SystemExit):
        latency_study.main(["--policy", "cict", "--out", str(tmp_path / "b")])
    with pytest.raises(ValueError, match="checkpoint is needed"):
        latency_study.run_study(None, tmp_path / "c")
    from cict_jax.closed_loop import policies

    with pytest.raises(ValueError, match="needs a planner"):
        latency_study.run_study(None, tmp_path / "d", policy=policies.ExpertPolicy(),
                                dataset="synthetic_driving/tiny")
    with pytest.raises(ValueError, match="preview_s"):
        latency_study.run_study(None, tmp_path / "e", policy=policies.ExpertPlanPolicy(1),
                                dataset="synthetic_driving/tiny", preview_s=-0.1)
