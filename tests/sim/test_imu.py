"""The IMU accelerometer: the bicycle model's acceleration in the ego frame (against a hand
computation and against second differences of the driven path), with a constant bias per
world and white noise per reading, deterministic given the seed."""

import dataclasses

import numpy as np
import pytest

from cict_jax.sim import imu as imu_lib
from cict_jax.sim import town as town_lib
from cict_jax.sim import world as world_lib

DT = 0.05


@pytest.fixture(scope="module")
def town():
    return town_lib.generate_town(7)


def _config(imu: imu_lib.ImuConfig, density: str = "empty") -> world_lib.WorldConfig:
    return world_lib.WorldConfig(density=density, dt=DT,
                                 sensors=world_lib.SensorRig(imu=imu))


def _drive(town, config, steps, seed=2):
    """The expert's drive: every state, oldest first."""
    state = world_lib.reset(town, seed, config)
    states = [state]
    for _ in range(steps):
        control, state = world_lib.expert_control(state)
        state = world_lib.step(state, control)
        states.append(state)
    return states


def test_true_acceleration_by_hand():
    # tan(steer) / L = 0.04 1/m at 5 m/s: 25 x 0.04 = 1 m/s^2 to the left.
    steer = np.arctan(0.04 * 2.405)
    np.testing.assert_allclose(imu_lib.true_acceleration(5.0, -0.5, steer, 2.405),
                               [-0.5, 1.0], rtol=1e-12)
    np.testing.assert_allclose(imu_lib.true_acceleration(5.0, 0.0, -steer, 2.405), [0, -1.0])
    with pytest.raises(ValueError, match="wheelbase"):
        imu_lib.true_acceleration(1.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match=r"ImuConfig.accel_white.*>= 0"):
        imu_lib.ImuConfig(accel_white=-0.1)


def test_a_noiseless_reading_is_the_acceleration_of_the_driven_path(town):
    exact = _config(imu_lib.ImuConfig(accel_bias_sigma=0.0, accel_white=0.0))
    states = _drive(town, exact, 400, seed=3)  # a turn from about 14 s
    readings = np.array([world_lib.imu_acceleration(s) for s in states])
    np.testing.assert_array_equal(world_lib.observe(states[300])["imu_accel"], readings[300])
    for s, r in zip(states, readings, strict=True):
        np.testing.assert_allclose(r, imu_lib.true_acceleration(
            s.ego.v, s.ego_accel, s.ego_steer, exact.vehicle.wheelbase), atol=1e-12)
    # Independent: the second difference of the rear axle's world positions, rotated into the
    # ego frame (the reading at step k is the acceleration over the step before it).
    xy = np.array([[s.ego.x, s.ego.y] for s in states])
    yaw = np.array([s.ego.yaw for s in states])
    fd = (xy[2:] - 2 * xy[1:-1] + xy[:-2]) / DT**2  # centred on states[1:-1]
    c, s = np.cos(yaw[1:-1]), np.sin(yaw[1:-1])
    fd_ego = np.stack([c * fd[:, 0] + s * fd[:, 1], -s * fd[:, 0] + c * fd[:, 1]], -1)
    moving = np.array([st.ego.v > 1.0 for st in states[1:-1]])
    between = 0.5 * (readings[1:-1] + readings[2:])  # the steps before and after the centre
    err = np.abs(fd_ego - between)[moving]
    assert moving.sum() > 200
    assert np.abs(readings[:, 1]).max() > 0.5  # the drive turns
    assert np.abs(readings[:, 0]).max() > 0.5  # and speeds up or brakes
    assert np.median(err) < 0.02 and err.max() < 0.3


def test_noise_is_a_constant_bias_per_world_plus_white_noise(town):
    imu = imu_lib.ImuConfig(accel_bias_sigma=0.2, accel_white=0.05)
    states = _drive(town, _config(imu), 300, seed=5)
    errors = np.array([
        world_lib.imu_acceleration(s) - imu_lib.true_acceleration(
            s.ego.v, s.ego_accel, s.ego_steer, s.static.config.vehicle.wheelbase)
        for s in states
    ])
    bias = states[0].static.imu_accel_bias
    np.testing.assert_allclose(errors.mean(0), bias, atol=4 * 0.05 / np.sqrt(len(errors)))
    np.testing.assert_allclose(errors.std(0), 0.05, rtol=0.2)
    assert np.abs(bias).max() > 1e-3
    # Deterministic given the seed; another world has another bias.
    again = _drive(town, _config(imu), 3, seed=5)[3]
    np.testing.assert_array_equal(world_lib.observe(again)["imu_accel"],
                                  world_lib.observe(states[3])["imu_accel"])
    other = world_lib.reset(town, 6, _config(imu))
    assert np.abs(other.static.imu_accel_bias - bias).max() > 1e-3


def test_reading_the_accelerometer_changes_no_other_sensor(town):
    config = _config(imu_lib.ImuConfig())
    quiet = dataclasses.replace(
        config, sensors=dataclasses.replace(config.sensors, imu=imu_lib.ImuConfig(0.0, 0.0)))
    a = _drive(town, config, 10)[-1]
    b = _drive(town, quiet, 10)[-1]
    obs_a, obs_b = world_lib.observe(a), world_lib.observe(b)
    for key in ("camera", "lidar", "gps", "route_map"):
        np.testing.assert_array_equal(obs_a[key], obs_b[key])
    assert obs_a["imu_yaw"] == obs_b["imu_yaw"]
    assert not np.array_equal(obs_a["imu_accel"], obs_b["imu_accel"])
