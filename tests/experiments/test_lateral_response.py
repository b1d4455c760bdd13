"""experiments.lateral_response: the map shift against the map's pixel convention, the
statistics against hand-worked values, the shift gain of a model whose plan follows the lit
cells of its maps by a known factor, and a run on the tiny trained model."""

import json

import numpy as np
import pytest

from cict_jax import potential_map as pm
from experiments import lateral_response as lr


def _lit(points_xy) -> np.ndarray:
    """A (1, H, W) map with the cells of ego points ``points_xy`` (m) set to 1."""
    m = np.zeros((1, pm.MAP_HEIGHT, pm.MAP_WIDTH), np.float32)
    for rc in np.round(pm.ego_to_pixel(np.asarray(points_xy, np.float64))).astype(int):
        m[0, rc[0], rc[1]] = 1.0
    return m


def test_shift_moves_the_map_sideways_in_ego_metres():
    before = _lit([(5.0, 0.0), (10.0, -2.0)])
    left = lr.shift_maps_sideways(before, 0.5)
    np.testing.assert_array_equal(left, _lit([(5.0, 0.5), (10.0, -1.5)]))
    right = lr.shift_maps_sideways(before, -1.25)
    np.testing.assert_array_equal(right, _lit([(5.0, -1.25), (10.0, -3.25)]))
    # what leaves the map is gone and the uncovered strip is no-go (0)
    full = np.ones((2, pm.MAP_HEIGHT, pm.MAP_WIDTH), np.float32)
    moved = lr.shift_maps_sideways(full, 1.0)
    assert moved[..., :8].max() == 0.0 and moved[..., 8:].min() == 1.0
    assert lr.shift_maps_sideways(full, -60.0).max() == 0.0
    with pytest.raises(ValueError, match="multiple of the map's 0.125 m cells"):
        lr.shift_maps_sideways(full, 0.3)
    with pytest.raises(ValueError, match="maps: expected"):
        lr.shift_maps_sideways(np.zeros((4, 5)), 0.5)


def test_lateral_statistics_hand_worked():
    label = np.array([[0.0, 1.0], [1.0, 2.0], [2.0, 0.0], [-1.0, 1.0]])
    plan = 0.5 * label + 0.2  # pulls back halfway, and 0.2 m to the left
    stats = lr.lateral_statistics(plan, label, times=(1.0, 2.0))
    for j, t in enumerate(("1", "2")):
        error = plan[:, j] - label[:, j]
        assert stats[t]["bias"] == pytest.approx(error.mean())
        assert stats[t]["abs_error"] == pytest.approx(np.abs(error).mean())
        assert stats[t]["follow_slope"] == pytest.approx(0.5)
    assert stats["1"]["bias"] == pytest.approx(0.2 - 0.5 * 0.5)  # mean label 0.5
    with pytest.raises(ValueError, match="expected both"):
        lr.lateral_statistics(plan[:, :1], label, times=(1.0, 2.0))


def test_turn_statistics_are_signed_along_each_turn():
    # a left and a right turn, each planned 0.3 m further into the turn at 1 s and 0.5 m
    # short of it at 3 s; a straight example is left out
    label = np.array([[1.0, 4.0], [-1.0, -6.0], [0.1, 0.5]])
    plan = label + np.array([[0.3, -0.5], [-0.3, 0.5], [2.0, 2.0]])
    turns = lr.turn_statistics(plan, label, (1.0, 3.0), min_offset=2.0)
    assert turns["examples"] == 2
    assert turns["1"] == {"label": pytest.approx(1.0), "plan": pytest.approx(1.3),
                          "into_turn": pytest.approx(0.3)}
    assert turns["3"] == {"label": pytest.approx(5.0), "plan": pytest.approx(4.5),
                          "into_turn": pytest.approx(-0.5)}
    none = lr.turn_statistics(plan, label, (1.0, 3.0), min_offset=10.0)
    assert none["examples"] == 0 and np.isnan(none["1"]["into_turn"])


def test_labels_are_interpolated_and_short_ones_left_out():
    times = np.tile(np.arange(0.0, 3.01, 0.5), (2, 1))
    positions = np.zeros(times.shape + (2,))
    positions[..., 1] = 0.4 * times  # drifting left at 0.4 m/s
    valid = np.ones(times.shape, bool)
    valid[1, 5:] = False  # the second ends at 2 s
    y, keep = lr.label_lateral({"times": times, "positions": positions, "valid": valid},
                               (0.75, 3.0))
    assert keep.tolist() == [True, False]
    np.testing.assert_allclose(y[0], [0.3, 1.2])


def _batch(centres_y, rows=4):
    """Host batch of maps with one lit stripe per example at lateral offset centres_y (m)."""
    n = len(centres_y)
    maps = np.zeros((n, rows, pm.MAP_HEIGHT, pm.MAP_WIDTH), np.float32)
    for b, y in enumerate(centres_y):
        # 8 columns, 4 either side of the cell boundary at y: their mean lateral position is y
        col = int(round(pm.ego_to_pixel(np.array([5.0, y]))[1] + 0.5))
        maps[b, :, 100:180, col - 4:col + 4] = 1.0
    times = np.tile(np.arange(0.0, 3.01, 0.1), (n, 1))
    positions = np.zeros(times.shape + (2,))
    positions[..., 1] = np.asarray(centres_y)[:, None] * times / 3.0
    return {"maps": maps, "times": times, "positions": positions,
            "valid": np.ones(times.shape, bool)}


def _stripe_follower(gain, probe):
    """A stand-in model: its plan heads for the lit cells' mean lateral position, reaching
    ``gain`` times it at 3 s."""
    cols = pm.pixel_to_ego(np.stack(np.meshgrid(np.arange(pm.MAP_HEIGHT),
                                                np.arange(pm.MAP_WIDTH), indexing="ij"),
                                    -1).astype(np.float64))[..., 1]

    def plan_y(batch):
        latest = np.asarray(batch["maps"])[:, -1]
        centre = (latest * cols).sum((1, 2)) / latest.sum((1, 2))
        return gain * centre[:, None] * np.asarray(probe)[None] / 3.0

    return plan_y


def test_measure_recovers_the_gain_of_a_model_that_follows_its_maps():
    probe = (1.0, 3.0)
    centres = [-1.0, 0.0, 0.5, 2.0]
    summary = lr.measure(_stripe_follower(0.6, probe), [_batch(centres[:2]), _batch(centres[2:])],
                         times=probe, shifts=(-0.5, 0.25, 1.0), turn_offset=1.5)
    assert summary["examples"] == 4 and summary["times"] == [1.0, 3.0]
    for t, fraction in (("1", 1 / 3), ("3", 1.0)):
        assert summary["shift"][t]["gain"] == pytest.approx(0.6 * fraction, rel=1e-6)
        assert summary["shift"][t]["median"]["-0.5"] == pytest.approx(-0.3 * fraction, rel=1e-6)
        # labels move to the stripe's centre: the plans reach 0.6 of them
        assert summary["lateral"][t]["follow_slope"] == pytest.approx(0.6, rel=1e-6)
    assert summary["lateral"]["3"]["bias"] == pytest.approx(-0.4 * np.mean(centres), rel=1e-6)
    table = lr.markdown(summary)
    # one turn (the stripe 2 m left, beyond 1.5 m): its plan reaches 0.6 of the label
    assert summary["turns"]["examples"] == 1
    assert summary["turns"]["3"]["into_turn"] == pytest.approx(-0.8, rel=1e-6)
    assert "| 3 | +2.000 | +1.200 | -0.800 |" in lr.markdown(summary)
    assert "| 3 | -0.150 | 0.350 | 0.60 | 0.60 |" in table
    assert "| 1 | -0.100 | +0.050 | +0.200 |" in table
    with pytest.raises(ValueError, match="non-zero shifts"):
        lr.shift_response({0.0: np.zeros((2, 2))})


def test_a_run_on_the_tiny_model(tiny_cict_workdir, synthetic_tiny_dir, tmp_path, capsys):
    out = tmp_path / "lateral"
    rc = lr.main(["--workdir", str(tiny_cict_workdir), "--data-dir", str(synthetic_tiny_dir),
                  "--limit", "6", "--batch-size", "4", "--shifts=-0.5,0.5", "--out", str(out)])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["split"] == "validation" and summary["step"] == 4
    assert 0 < summary["examples"] <= 6
    assert set(summary["shift"]["3"]["median"]) == {"-0.5", "0.5"}
    assert "| t (s) | bias |" in capsys.readouterr().out
    assert (out / "summary.md").read_text().startswith(f"{summary['examples']} examples")
    with pytest.raises(SystemExit):
        lr.main(["--workdir", str(tiny_cict_workdir), "--shifts", "0.3"])
    assert "multiple of the map's 0.125 m cells" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        lr.main(["--workdir", str(tiny_cict_workdir), "--shifts", "0,0.5"])
    assert "0 is the unshifted plan" in capsys.readouterr().err
