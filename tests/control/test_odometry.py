"""Dead reckoning against the exact motion of the world's bicycle model, and its drift under the
world's IMU yaw noise over a plan's horizon."""

import math

import numpy as np
import pytest

from cict_jax import geometry
from cict_jax.control import odometry
from cict_jax.sim import gnss, vehicle

DT = 0.05


def _drive_circle(steps, steer=0.12, accel=0.0, v0=8.0):
    state = vehicle.VehicleState(x=np.float64(3.0), y=np.float64(-4.0), yaw=np.float64(2.9),
                                 v=np.float64(v0))
    states = [state]
    for _ in range(steps):
        state = vehicle.step(state, steer, accel, DT)
        states.append(state)
    return states


def _pose(state):
    return np.array([float(state.x), float(state.y), float(state.yaw)])


@pytest.mark.parametrize("accel", [0.0, 0.4])
def test_exact_readings_reproduce_the_bicycle_model_motion(accel):
    """Under constant steering and acceleration the car moves on a circular arc by
    (v0 + v1) / 2 dt per step: the odometry is exact, to rounding, even over 25 s."""
    states = _drive_circle(500, accel=accel, v0=4.0)
    odo = odometry.init_odometry(states[0].yaw, states[0].v)
    for st in states[1:]:
        odo = odometry.update_odometry(odo, st.v, st.yaw, DT)
    # The odometry frame starts at the origin with the world's yaw: compare the displacement.
    truth = _pose(states[-1])
    displacement = truth[:2] - _pose(states[0])[:2]
    np.testing.assert_allclose(odo.pose[:2], displacement, atol=1e-9)
    assert float(odo.pose[2]) == pytest.approx(truth[2], abs=1e-12)


def test_drift_over_a_plan_horizon_is_bounded_under_the_world_yaw_noise():
    """The relative pose between two instants 3 s apart (what the tracker needs) from true speed
    and the world's noisy IMU yaw. A constant yaw bias cancels; what is left is the change of the
    Gauss-Markov bias over the interval and the white noise of the two readings:
    sigma_dyaw^2 = 2 sigma^2 (1 - exp(-T / tau)) + 2 sigma_white^2. The relative yaw error stays
    within 4 sigma_dyaw (T = 3 s), and the position error within the path length times that."""
    cfg = gnss.GnssConfig()
    rng = np.random.default_rng(7)
    steps, window = 2400, 60  # 120 s of driving, 3 s windows
    states = _drive_circle(steps)
    noise = gnss.init_gnss(rng, cfg)
    readings = []
    for st in states:
        noise, reading = gnss.measure(noise, _pose(st), DT, rng, cfg)
        readings.append(reading.yaw)
    odo = odometry.init_odometry(readings[0], states[0].v)
    poses = [odo.pose]
    for st, yaw in zip(states[1:], readings[1:], strict=True):
        odo = odometry.update_odometry(odo, st.v, yaw, DT)
        poses.append(odo.pose)
    sigma = math.sqrt(2 * cfg.yaw_sigma**2 * (1 - math.exp(-window * DT / cfg.yaw_tau))
                      + 2 * cfg.yaw_white**2)
    for span in (10, window):  # 0.5 s (a typical plan age) and 3 s (the horizon)
        path = 8.0 * span * DT
        yaw_err, pos_err = [], []
        for i in range(0, steps - span, 10):
            true_rel = geometry.relative_pose(_pose(states[i]), _pose(states[i + span]))
            odo_rel = geometry.relative_pose(poses[i], poses[i + span])
            pos_err.append(np.hypot(*(odo_rel[:2] - true_rel[:2])))
            yaw_err.append(abs(float(geometry.wrap_angle(odo_rel[2] - true_rel[2]))))
        assert max(yaw_err) < 4 * sigma
        assert max(pos_err) < path * 4 * sigma
        # On average the white noise of the first reading, which turns the whole displacement,
        # dominates: the error is about path x yaw_white.
        assert np.mean(pos_err) < 2 * path * cfg.yaw_white


def test_gps_fusion_pulls_towards_the_reading_and_bad_inputs():
    odo = odometry.init_odometry(np.zeros(2), position=np.zeros((2, 2)))
    moved = odometry.update_odometry(odo, np.array([2.0, 2.0]), 0.0, 0.5,
                                     gps=np.array([[1.0, 1.0], [1.0, 1.0]]), gps_gain=0.5)
    # Dead reckoning: 0.5 (0 + 2) 0.5 = 0.5 m ahead; half way to (1, 1).
    np.testing.assert_allclose(moved.pose[:, :2], [[0.75, 0.5], [0.75, 0.5]])
    with pytest.raises(ValueError, match="dt"):
        odometry.update_odometry(odo, 1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="speed"):
        odometry.update_odometry(odo, -1.0, 0.0, 0.1)
    with pytest.raises(ValueError, match="imu_yaw"):
        odometry.update_odometry(odo, 1.0, np.nan, 0.1)
    with pytest.raises(ValueError, match="gps_gain"):
        odometry.update_odometry(odo, 1.0, 0.0, 0.1, gps_gain=2.0)
