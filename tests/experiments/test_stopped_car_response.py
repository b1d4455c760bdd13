"""experiments.stopped_car_response: distances along a path hand-worked, the measurement of a
planner that ignores the car against one that stops before the first obstacle on its maps, and
a run on the tiny trained model."""

import json

import numpy as np
import pytest

from cict_jax import potential_map as pm
from data_pipelines import stopped_cars as augment
from experiments import stopped_car_response as scr

TIMES = np.arange(1, 31) * scr.QUERY_DT


def test_travelled_is_the_length_along_the_polyline():
    pts = np.array([[[0.0, 0.0], [3.0, 4.0], [3.0, 10.0]]])
    np.testing.assert_allclose(scr.travelled(pts), [[0.0, 5.0, 11.0]])


def _constant_speed(batch):
    v0 = np.asarray(batch["v0"], np.float64)
    return np.stack([v0[:, None] * TIMES, np.zeros((len(v0), len(TIMES)))], -1)


def _stops_before_first_obstacle(batch):
    """Drives at v0 but never past 0.5 m short of the nearest obstacle pixel ahead (|y| < 1
    m) in the newest map, with the front bumper."""
    plans = _constant_speed(batch)
    for b, maps in enumerate(np.asarray(batch["maps"])):
        band = maps[-1][:, 192:208] == pm.OBSTACLE
        rows = np.nonzero(band.any(axis=1))[0]
        if rows.size:
            nearest = (pm.MAP_HEIGHT - 0.5 - rows.max()) * pm.RESOLUTION + pm.VEHICLE_HALF_WIDTH
            plans[b, :, 0] = np.minimum(plans[b, :, 0], nearest - augment.EGO_FRONT - 0.5)
    return plans


def test_a_planner_that_ignores_the_car_drives_into_it_and_one_that_sees_it_does_not(
        drive_example):
    # the 1 m/s example is left out (slower than --min-speed)
    examples = [drive_example(v0) for v0 in (4.0, 6.0, 7.0)] + [drive_example(1.0)]
    blind = scr.measure(_constant_speed, examples, gaps=(6.0, 15.0), batch_size=2)
    assert blind["examples"] == 3
    six = blind["gaps"]["6"]
    assert six["examples"] == 3 and six["into_car"] == 1.0
    # without the car and with it, the blind plans are the same: 3 s at v0
    assert six["travelled"]["with_car"] == pytest.approx(np.mean([12.0, 18.0, 21.0]), abs=1e-4)
    assert six["travelled"]["without_car"] == six["travelled"]["with_car"]
    assert six["speed_1s"]["with_car"] == pytest.approx(17.0 / 3, abs=1e-4)
    assert six["travelled"]["expert"] < 6.0
    # 15 m: the 4 m/s plan ends at 12 m, short of the car
    assert blind["gaps"]["15"]["into_car"] == pytest.approx(2 / 3)
    seeing = scr.measure(_stops_before_first_obstacle, examples, gaps=(6.0, 15.0),
                         batch_size=2)
    assert seeing["gaps"]["6"]["into_car"] == 0.0 and seeing["gaps"]["15"]["into_car"] == 0.0
    assert seeing["gaps"]["6"]["travelled"]["with_car"] < 6.0
    with pytest.raises(ValueError, match="faster than"):
        scr.measure(_constant_speed, [drive_example(1.0)])


def test_a_run_on_the_tiny_model(tiny_cict_workdir, synthetic_tiny_dir, tmp_path, capsys):
    out = tmp_path / "stopped"
    rc = scr.main(["--workdir", str(tiny_cict_workdir), "--data-dir", str(synthetic_tiny_dir),
                   "--limit", "8", "--batch-size", "4", "--gaps", "6,12", "--min-speed", "0.5",
                   "--out", str(out)])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["split"] == "validation" and summary["step"] == 4
    assert set(summary["gaps"]) == {"6", "12"}
    assert "plans into the car" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        scr.main(["--workdir", str(tiny_cict_workdir), "--gaps", "0,5"])
    assert "--gaps" in capsys.readouterr().err
