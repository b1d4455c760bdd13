"""experiments.dwa_tuning: the grids, the --points parser, one grid point evaluated on a
hand-made batch, the table's order, and the refusal to tune on the test split."""

import argparse

import numpy as np
import pytest

from cict_jax import potential_map as pm
from cict_jax.baselines import kinematic
from experiments import dwa_tuning


def test_the_small_grid_starts_at_the_default_and_has_no_duplicates():
    points = dwa_tuning.grid("small")
    assert points[0] == {}
    configs = [dwa_tuning._config(p) for p in points]
    assert len(set(configs)) == len(configs)
    # Each weight value and each window of the axes is tried once (the default's are merged).
    for key, values in {**dwa_tuning.WEIGHT_AXES, "window_s": dwa_tuning.WINDOWS_S}.items():
        assert {getattr(c, key) for c in configs} == set(values) | {getattr(configs[0], key)}


def test_the_weights_grid_is_the_product_of_the_axes():
    points = dwa_tuning.grid("weights")
    assert len(points) == int(np.prod([len(v) for v in dwa_tuning.WEIGHT_AXES.values()]))
    assert len({tuple(sorted(p.items())) for p in points}) == len(points)
    with pytest.raises(ValueError, match="--grid: expected 'small' or 'weights'"):
        dwa_tuning.grid("huge")


def test_points_are_json_lists_of_valid_overrides():
    assert dwa_tuning.points_argument('[{"window_s": 0.1}]') == [{"window_s": 0.1}]
    with pytest.raises(argparse.ArgumentTypeError, match="not JSON"):
        dwa_tuning.points_argument("[{window_s: 0.1}]")
    with pytest.raises(argparse.ArgumentTypeError, match="expected a JSON list"):
        dwa_tuning.points_argument('{"window_s": 0.1}')
    with pytest.raises(argparse.ArgumentTypeError, match="DWAConfig.window_s"):
        dwa_tuning.points_argument('[{"window_s": -1}]')
    with pytest.raises(argparse.ArgumentTypeError, match="unexpected keyword"):
        dwa_tuning.points_argument('[{"windows": 1}]')


def test_a_grid_point_is_evaluated_and_the_table_is_sorted_by_ade():
    # A straight drive at 6 m/s on a straight intention: with max_speed 6 m/s the planner keeps
    # it, so the point's ADE is 0; the kinematic rows are computed on the same batch.
    t = np.linspace(0.0, 3.0, 31, dtype=np.float32)[None]
    label = kinematic.constant_velocity(np.array([6.0]), t)
    cmap = pm.render_potential_map(np.stack([np.linspace(0, 30, 61), np.zeros(61)], -1))
    batch = {"maps": cmap[None, None], "v0": np.array([6.0], np.float32), "times": t,
             "positions": label.position, "velocities": label.velocity,
             "accelerations": label.acceleration, "valid": np.ones((1, 31), bool)}
    point = {"max_speed": 6.0, "num_speeds": 3, "num_yaw_rates": 5, "num_arc_points": 31}
    (result,) = dwa_tuning.evaluate_grid([batch], [point], progress=False)
    assert result["metrics"]["ADE"] == pytest.approx(0.0, abs=1e-3)
    assert result["config"]["max_speed"] == 6.0
    baselines = dwa_tuning.kinematic_rows([batch])
    assert baselines["constant velocity"]["ADE"] == pytest.approx(0.0, abs=1e-5)
    worse = {"overrides": {"window_s": 1.0}, "metrics": {**result["metrics"], "ADE": 2.0}}
    table = dwa_tuning.markdown([worse, result], baselines).splitlines()
    assert table[2].startswith("| max_speed=6.0, num_speeds=3")
    assert table[3].startswith("| window_s=1.0 | 2.000")
    assert table[-1].startswith("| CTRA |")


def test_tuning_on_the_test_split_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        dwa_tuning.main(["--out", str(tmp_path), "--split", "test"])
    assert "tune on a validation split" in capsys.readouterr().err
