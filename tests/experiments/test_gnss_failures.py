"""The GPS error at a run's failures: the trailing maximum and the shares by hand, and the
errors read back from a finished run against the ones its traces recorded while it drove."""

import json

import numpy as np
import pytest

from cict_jax import cli
from experiments import gnss_failures


def test_trailing_max_hand_worked():
    np.testing.assert_array_equal(gnss_failures.trailing_max(np.array([1, 3, 2, 0, 5.0]), 2),
                                  [1, 3, 3, 2, 5])
    np.testing.assert_array_equal(gnss_failures.trailing_max(np.array([1, 3, 2.0]), 1),
                                  [1, 3, 2])
    with pytest.raises(ValueError, match="window: expected >= 1"):
        gnss_failures.trailing_max(np.ones(3), 0)


def test_analyse_compares_the_failures_with_every_window():
    # 20 steps of 0..19 m and 20 steps of 100 m: the 90th percentile of the 40 values is
    # 100 m, which only the second episode's windows reach (all 20 of 40).
    records = [
        {"episode_id": "a", "success": False, "failure": "timeout", "collision_detail": None},
        {"episode_id": "b", "success": False, "failure": "collision_vehicle",
         "collision_detail": {"type": "stopped_car"}},
        {"episode_id": "c", "success": True, "failure": None},
    ]
    norms = {"a": np.arange(20.0), "b": np.full(20, 100.0), "c": np.array([0.0])}
    result = gnss_failures.analyse(records, norms, window=3)
    assert result["threshold_m"] == pytest.approx(np.percentile(
        np.concatenate([np.arange(20.0), np.full(20, 100.0), [0.0]]), 90))
    assert result["threshold_m"] == 100.0
    assert [f["episode_id"] for f in result["failures"]] == ["a", "b"]
    assert result["failures"][0]["error_at_end_m"] == 19.0
    assert result["failures"][0]["window_max_m"] == 19.0
    assert result["failures"][1]["collision_type"] == "stopped_car"
    assert result["failures_reaching_threshold"] == 1
    assert result["failure_share_reaching_threshold"] == 0.5
    assert result["window_share_reaching_threshold"] == pytest.approx(20 / 41)
    assert "1 of 2 failures (50 %)" in gnss_failures.markdown(result, 0.15)


def test_a_finished_run_gives_back_the_errors_its_traces_recorded(tmp_path, capsys):
    run = tmp_path / "run"
    assert cli.main(["drive", "--policy", "expert", "--suite", "carla", "--tasks", "straight",
                     "--episodes", "1", "--route-length", "40", "--dataset",
                     "synthetic_driving/tiny", "--no-progress", "--videos", "0", "--traces",
                     "--out", str(run)]) == 0
    record = json.loads((run / "episodes.jsonl").read_text().splitlines()[0])
    rows = [json.loads(line) for line in next((run / "traces").iterdir()).open()]
    from cict_jax.commands.drive import dataset_towns
    from cict_jax.sim import suites

    train, _, town_config = dataset_towns("synthetic_driving/tiny")
    spec = suites.episode_specs("carla", "train", 1, train, tasks=("straight",),
                                route_length=40.0)[0]
    norms = gnss_failures.episode_error_norms(spec, town_config, record["time_s"])
    assert len(norms) == len(rows) + 1
    np.testing.assert_allclose(norms[:-1], [np.hypot(*r["gnss_error_m"]) for r in rows],
                               atol=2e-3)
    assert norms.max() > 0.1
    capsys.readouterr()
    out = tmp_path / "analysis"
    assert gnss_failures.main(["--run", str(run), "--out", str(out)]) == 0
    saved = json.loads((out / "summary.json").read_text())
    assert saved["episodes"] == 1 and saved["failures"] == []
    assert saved["median_error_m"] == pytest.approx(float(np.median(norms)))
    assert "0 of 0 failures" in capsys.readouterr().out
    assert (out / "summary.md").read_text().startswith("GPS error over 1 episodes")


def test_a_run_with_exact_gps_reaches_nothing():
    records = [{"episode_id": "a", "success": False, "failure": "timeout"}]
    result = gnss_failures.analyse(records, {"a": np.zeros(30)}, window=5)
    assert result["threshold_m"] == 0.0 and result["failures_reaching_threshold"] == 0
    assert result["window_share_reaching_threshold"] == 0.0
    assert "The run's GPS was exact." in gnss_failures.markdown(result, 0.25)


def test_a_directory_without_a_run_is_named(tmp_path, capsys):
    with pytest.raises(SystemExit):
        gnss_failures.main(["--run", str(tmp_path)])
    assert "no run.json" in capsys.readouterr().err
