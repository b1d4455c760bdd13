"""experiments.variance and `cict experiment variance`: end points and spreads against
hand-worked values, and the experiment end to end on synthetic_driving/tiny."""

import json

import numpy as np
import pytest

from cict_jax import cli
from experiments import variance


def test_end_points_are_at_each_trajectorys_last_valid_time():
    positions = np.array([[[1, 0], [2, 0], [3, 0]], [[1, 1], [2, 2], [9, 9]]], float)
    velocities = np.array([[[1, 0], [1, 0], [1, 1]], [[0, 1], [0, 1], [5, 5]]], float)
    valid = np.array([[True, True, True], [True, True, False]])
    ends, headings = variance.end_points(positions, velocities, valid)
    np.testing.assert_array_equal(ends, [[3, 0], [2, 2]])
    np.testing.assert_allclose(headings, [np.pi / 4, np.pi / 2])


def test_spread_is_the_root_of_the_summed_variances_and_the_error_is_mean_distance():
    ends = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 4.0], [2.0, 4.0]])
    stats = variance.spread_stats(ends, np.zeros(4), truth=ends + [3.0, 4.0])
    assert stats["spread"] == pytest.approx(np.sqrt(1.0 + 4.0))  # var x 1, var y 4
    assert (stats["end_x_mean"], stats["end_y_std"]) == (1.0, 2.0)
    assert stats["end_error"] == pytest.approx(5.0) and stats["num_samples"] == 4
    assert "end_error" not in variance.spread_stats(ends, np.zeros(4))


def test_variance_runs_end_to_end_on_tiny(tmp_path, synthetic_tiny_dir, capsys):
    from cict_jax.io.input_pipeline import decode_trajectory_example
    from data_pipelines import build

    out = tmp_path / "variance"
    assert cli.main(["experiment", "variance", "--budget", "tiny", "--out", str(out),
                     "--data-dir", str(synthetic_tiny_dir), "--command", "right",
                     "--no-progress"]) == 0
    saved = json.loads((out / "variance.json").read_text())
    assert list(saved["rows"]) == ["dataset", "DI+CT", "CI+CT"]
    test = build.data_source("synthetic_driving/tiny", "test", synthetic_tiny_dir)
    right = [i for i in range(len(test)) if int(np.asarray(test[i]["command"])) == 2]
    assert saved["num_samples"] == len(right) > 0
    last_x = []
    for i in right:
        ex = decode_trajectory_example(test[i])
        last_x.append(np.asarray(ex["positions"])[np.asarray(ex["valid"], bool)][-1, 0])
    assert saved["rows"]["dataset"]["end_x_mean"] == pytest.approx(np.mean(last_x), rel=1e-5)
    runs = json.loads((out / "results.json").read_text())["runs"]
    assert [r["model"] for r in runs] == ["CI+CT", "DI+CT"]
    assert runs[1]["config"]["model"]["branches"] == "command"
    assert (out / "variance.png").read_bytes()[:4] == b"\x89PNG"
    assert "| dataset |" in capsys.readouterr().out

    # The tiny test split has no left turn: a clear error, after the (finished) runs.
    assert cli.main(["experiment", "variance", "--budget", "tiny", "--out", str(out),
                     "--data-dir", str(synthetic_tiny_dir), "--no-progress"]) == 2
    assert "no example with the route command 'left'" in capsys.readouterr().err


def test_variance_refuses_models_and_other_experiments_refuse_command(tmp_path, capsys):
    assert cli.main(["experiment", "variance", "--out", str(tmp_path / "v"), "--models",
                     "CI+CT"]) == 2
    assert "--models: variance always trains CI+CT and DI+CT" in capsys.readouterr().err
    assert cli.main(["experiment", "table3", "--out", str(tmp_path / "t"), "--command",
                     "left"]) == 2
    assert "--command: only variance" in capsys.readouterr().err
