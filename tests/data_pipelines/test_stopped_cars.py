"""The stopped-car augmentation: where the car appears in the maps, how the label brakes for
it, when examples are left alone, and its reproducibility in the training stream."""

import dataclasses

import numpy as np
import pytest

from cict_jax import potential_map as pm
from cict_jax.config import ConfigError, StoppedCarConfig, TrajectoryConfig
from cict_jax.io import input_pipeline
from cict_jax.sim import expert as expert_lib
from data_pipelines import build
from data_pipelines import stopped_cars as augment

K = 10
DT = 0.1
FIXED = StoppedCarConfig(probability=1.0, gap=(10.0, 10.0), lateral=0.0,
                         length=(4.5, 4.5), width=(1.8, 1.8), height=(1.5, 1.5))


def _nearest_obstacle_x(cmap: np.ndarray, half_width_m: float = 0.5) -> float:
    """x (m) of the nearest obstacle pixel centre within ``half_width_m`` of y = 0."""
    cols = slice(int(200 - half_width_m * 8), int(200 + half_width_m * 8))
    rows = np.nonzero((cmap[:, cols] == pm.OBSTACLE).any(axis=1))[0]
    return (pm.MAP_HEIGHT - 0.5 - rows.max()) * pm.RESOLUTION


def test_emergency_stop_covers_v_squared_over_twice_the_brake():
    # 6 m/s with 3 m to the car needs 7.2 m/s^2 > MAX_DECEL: the emergency brake from the
    # first step, so the car stops after v^2 / (2 * 7) m, in v / 7 s.
    t, s, v, a = expert_lib.stopping_profile(expert_lib.DriverParams(), 6.0, 0.0, 3.0, 3.0)
    assert a[0] == -expert_lib.EMERGENCY_DECEL
    np.testing.assert_allclose(s[-1], 36.0 / 14.0, rtol=1e-9)
    assert v[-1] == 0.0 and t[np.argmax(v == 0)] == pytest.approx(6.0 / 7.0, abs=0.05)


def test_stopping_profile_stops_short_and_integrates_like_the_vehicle():
    driver = expert_lib.DriverParams()
    for v0, gap in [(6.0, 8.0), (4.0, 15.0), (7.0, 20.0), (0.0, 2.0)]:
        t, s, v, a = expert_lib.stopping_profile(driver, v0, 0.0, gap, 6.0)
        assert s[-1] < gap and v.min() >= 0
        moving = v[1:] > 0
        step = np.diff(s)[moving]
        expected = (v[:-1] * 0.05 + 0.5 * a[:-1] * 0.05**2)[moving]
        np.testing.assert_allclose(step, expected, atol=1e-12)
        np.testing.assert_allclose(np.diff(v)[moving], (a[:-1] * 0.05)[moving], atol=1e-12)
    # far from the car, the free-road IDM from rest: a = accel * (1 - 0) with the jerk limit
    _, _, _, a = expert_lib.stopping_profile(driver, 0.0, 0.0, 1e6, 1.0)
    assert a[1] == pytest.approx(min(driver.accel, 2 * driver.jerk * 0.05), rel=1e-6)


def test_the_car_is_where_the_lidar_sees_it_in_every_past_frame(drive_example):
    out = augment.add_stopped_car(drive_example(), np.random.default_rng(0), FIXED, DT)
    rear = augment.EGO_FRONT + 10.0
    for j in (K - 1, 5, 0):
        behind = 6.0 * DT * (K - 1 - j)
        # the rear face, dilated by the vehicle half-width, one pixel of rounding
        assert _nearest_obstacle_x(out["maps"][j]) == pytest.approx(
            rear + behind - pm.VEHICLE_HALF_WIDTH, abs=pm.RESOLUTION)
    free = out["maps"][-1] != pm.OBSTACLE
    assert free[:, :150].all() and free[:, 250:].all()  # nothing beyond |y| > 3.1 m


def test_the_label_brakes_to_a_stop_behind_the_car_along_its_path(drive_example):
    ex = drive_example()
    out = augment.add_stopped_car(ex, np.random.default_rng(0), FIXED, DT)
    x = out["positions"][:, 0]
    assert np.all(np.abs(out["positions"][:, 1]) < 1e-6)
    assert x[-1] + augment.EGO_FRONT < augment.EGO_FRONT + 10.0  # stops before the car
    assert out["velocities"][-1, 0] == pytest.approx(0.0, abs=1e-6)
    assert x[-1] < ex["positions"][-1, 0] - 5.0
    # velocities and accelerations are the derivatives of the positions
    np.testing.assert_allclose(np.gradient(x, DT)[1:-1], out["velocities"][1:-1, 0], atol=0.25)
    np.testing.assert_allclose(out["velocities"][0], [6.0, 0.0], atol=1e-6)
    # the input example is not modified
    assert (ex["maps"] == pm.FREE).all() and ex["positions"][-1, 0] == pytest.approx(18.0)


def test_on_a_curve_the_label_stays_on_the_circle_with_centripetal_acceleration(drive_example):
    radius = 25.0
    out = augment.add_stopped_car(drive_example(radius=radius), np.random.default_rng(1),
                                  FIXED, DT)
    pos = out["positions"].astype(np.float64)
    np.testing.assert_allclose(np.hypot(pos[:, 0], pos[:, 1] - radius), radius, atol=0.02)
    v = np.hypot(*out["velocities"].T)
    tangent = out["velocities"] / np.maximum(v, 1e-9)[:, None]
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], 1)
    centripetal = np.sum(out["accelerations"] * normal, axis=1)
    moving = v > 0.5
    np.testing.assert_allclose(centripetal[moving], v[moving] ** 2 / radius, rtol=0.05)


def test_examples_are_left_alone_off_probability_or_with_an_obstacle_on_the_path(drive_example):
    ex = drive_example()
    off = dataclasses.replace(FIXED, probability=0.0)
    assert augment.add_stopped_car(ex, np.random.default_rng(0), off, DT) is ex
    blocked = ex["maps"].copy()
    blocked[-1, 199 - 8 * 8, 198:202] = pm.OBSTACLE  # a car already 8 m ahead
    busy = {**ex, "maps": blocked}
    assert augment.add_stopped_car(busy, np.random.default_rng(0), FIXED, DT) is busy
    # too fast to stop within the largest gap: left alone
    close = dataclasses.replace(FIXED, gap=(1.0, 1.0))
    assert augment.add_stopped_car(ex, np.random.default_rng(0), close, DT) is ex


def test_past_poses_integrate_the_yaw_rates_backwards():
    history = np.zeros((K, 4))
    history[:, 3] = 0.2
    yaw = augment.past_poses(history, DT)[:, 2]
    np.testing.assert_allclose(yaw, -0.2 * DT * np.arange(K - 1, -1, -1), atol=1e-12)


def test_bad_settings_are_refused():
    with pytest.raises(ConfigError, match="probability"):
        StoppedCarConfig(probability=1.5)
    with pytest.raises(ConfigError, match="gap"):
        StoppedCarConfig(gap=(5.0, 2.0))


def test_the_augmented_stream_is_reproducible_and_resumable(synthetic_tiny_dir):
    src = build.data_source("synthetic_driving/tiny", "train", synthetic_tiny_dir)
    model = TrajectoryConfig()
    cars = augment.augment_for(StoppedCarConfig(probability=0.5), model)
    ds = input_pipeline.train_dataset(src, 4, seed=1, model=model, augment=cars)
    plain = input_pipeline.train_dataset(src, 4, seed=1, model=model)
    first = [ds[i] for i in range(3)]
    assert "motion_history" not in first[0]  # the model does not read it
    again = input_pipeline.train_iterator(src, 4, seed=1, model=model, augment=cars,
                                          start_step=1)
    for i in (1, 2):
        batch = next(again)
        np.testing.assert_array_equal(batch["maps"], first[i]["maps"])
        np.testing.assert_array_equal(batch["positions"], first[i]["positions"])
    changed = sum(int((first[i]["maps"] != plain[i]["maps"]).any(axis=(1, 2, 3)).sum())
                  for i in range(3))
    assert 0 < changed < 12
    assert augment.augment_for(StoppedCarConfig(), model) is None  # probability 0: none
    with pytest.raises(ValueError, match="model"):
        input_pipeline.train_dataset(src, 4, seed=1, augment=cars)
