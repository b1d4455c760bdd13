import jax
import numpy as np
import pytest

from cict_jax import metrics
from cict_jax.datatypes import Kinematics, TrajectoryLabels

T = np.linspace(0.0, 3.0, 31)


def straight(speed):
    pos = np.stack([speed * T, np.zeros_like(T)], -1)[None]
    vel = np.stack([np.full_like(T, speed), np.zeros_like(T)], -1)[None]
    return pos, vel


def test_straight_line_10_vs_9_mps():
    pred_pos, pred_vel = straight(10.0)
    true_pos, true_vel = straight(9.0)
    valid = np.ones((1, 31), bool)
    labels = TrajectoryLabels(T[None], true_pos, true_vel, np.zeros_like(true_pos), valid)
    jerk = np.zeros_like(pred_pos)
    jerk[..., 1] = 2.0
    out = metrics.trajectory_metrics(Kinematics(pred_pos, pred_vel, None, jerk), labels)
    assert float(out["ADE"][0]) == pytest.approx(T.mean())  # |10t - 9t| = t
    assert float(out["FDE"][0]) == pytest.approx(3.0)
    assert float(out["E_x"][0]) == pytest.approx(1.5)
    assert float(out["E_y"][0]) == pytest.approx(0.0)
    assert float(out["E_v"][0]) == pytest.approx(1.0)
    assert float(out["S"][0]) == pytest.approx(2.0)


def test_padding_is_masked_and_fde_uses_the_last_valid_time():
    pred_pos, pred_vel = straight(10.0)
    true_pos, true_vel = straight(9.0)
    valid = np.zeros((1, 31), bool)
    valid[0, :11] = True  # only 0 .. 1 s recorded
    true_pos[0, 11:] = 1e6  # garbage in the padding
    out = metrics.displacement_errors(pred_pos, true_pos, valid)
    assert float(out["FDE"][0]) == pytest.approx(1.0)
    assert float(out["ADE"][0]) == pytest.approx(T[:11].mean())
    lateral = pred_pos.copy()
    lateral[..., 1] += 0.5
    assert float(metrics.displacement_errors(lateral, pred_pos, valid)["E_y"][0]) == pytest.approx(
        0.5
    )


def test_signed_lateral_bias_tells_an_offset_from_scatter():
    """B_y: a plan 0.3 m right of the labels at every time has B_y = -0.3 and E_y = 0.3; one
    that alternates 0.3 m either side has B_y = 0 and the same E_y."""
    true_pos, _ = straight(9.0)
    valid = np.ones((1, 31), bool)
    right = true_pos.copy()
    right[..., 1] -= 0.3
    out = metrics.displacement_errors(right, true_pos, valid)
    assert float(out["B_y"][0]) == pytest.approx(-0.3)
    assert float(out["E_y"][0]) == pytest.approx(0.3)
    scatter = true_pos.copy()
    scatter[0, :30, 1] += 0.3 * np.where(np.arange(30) % 2, 1.0, -1.0)  # 15 left, 15 right
    valid[0, 30] = False
    scatter[0, 30, 1] = 50.0  # padding does not count
    out = metrics.displacement_errors(scatter, true_pos, valid)
    assert float(out["B_y"][0]) == pytest.approx(0.0, abs=1e-6)
    assert float(out["E_y"][0]) == pytest.approx(0.3)
    # the dataset's B_y averages the samples' signed values: offsets either side cancel
    left = true_pos.copy()
    left[..., 1] += 0.3
    both = metrics.displacement_errors(np.concatenate([right, left]),
                                       np.concatenate([true_pos, true_pos]),
                                       np.ones((2, 31), bool))
    agg = metrics.aggregate(both)
    assert agg["B_y"] == pytest.approx(0.0, abs=1e-6) and agg["E_y"] == pytest.approx(0.3)


def test_aggregate_skips_samples_without_labels():
    per = {"ADE": np.array([1.0, 3.0, 100.0]), "valid": np.array([True, True, False])}
    agg = metrics.aggregate([per])
    assert agg["ADE"] == pytest.approx(2.0) and agg["num_samples"] == 2


def test_finite_difference_jerk_of_a_cubic():
    t = np.linspace(0, 3, 31)
    pos = np.stack([t**3, 2 * t], -1)
    jerk = metrics.finite_difference_jerk(pos, t)
    np.testing.assert_allclose(jerk[:, 0], 6.0, rtol=1e-6)
    np.testing.assert_allclose(jerk[:, 1], 0.0, atol=1e-6)


def test_metrics_jit_equal_eager():
    pred_pos, pred_vel = straight(10.0)
    true_pos, true_vel = straight(9.0)
    valid = np.ones((1, 31), bool)
    eager = metrics.displacement_errors(pred_pos, true_pos, valid)
    jitted = jax.jit(metrics.displacement_errors)(pred_pos, true_pos, valid)
    for k in eager:
        np.testing.assert_allclose(eager[k], jitted[k], rtol=1e-6)


def test_markdown_table():
    table = metrics.markdown_table({"CICT": {n: 1.0 for n in metrics.METRIC_NAMES}})
    assert table.splitlines()[0].startswith("| method | ADE")
    assert "| CICT | 1.000" in table
