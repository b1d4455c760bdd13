import numpy as np
import pytest

from cict_jax.baselines import kinematic

T = np.linspace(0.0, 3.0, 31)[None]


def finite_difference(values: np.ndarray, dt: float) -> np.ndarray:
    return np.gradient(values, dt, axis=1)


def test_constant_velocity_is_v0_t_straight_ahead():
    kin = kinematic.constant_velocity(np.array([6.0]), T)
    np.testing.assert_allclose(kin.position[0, :, 0], 6.0 * T[0], rtol=1e-6)
    np.testing.assert_array_equal(kin.position[..., 1], 0.0)
    np.testing.assert_allclose(kin.velocity[0, :, 0], 6.0)
    np.testing.assert_array_equal(kin.jerk, 0.0)


def test_constant_acceleration_speeds_up_by_a0_t():
    kin = kinematic.constant_acceleration(np.array([4.0]), np.array([1.5]), T)
    np.testing.assert_allclose(kin.position[0, :, 0], 4.0 * T[0] + 0.75 * T[0] ** 2, rtol=1e-6)
    np.testing.assert_allclose(kin.velocity[0, -1, 0], 4.0 + 1.5 * 3.0, rtol=1e-6)
    np.testing.assert_allclose(kin.acceleration[0, :, 0], 1.5)


def test_constant_acceleration_brakes_to_a_stand_and_never_reverses():
    # 5 m/s braking at 4 m/s^2 stops after 1.25 s, 3.125 m on.
    kin = kinematic.constant_acceleration(np.array([5.0]), np.array([-4.0]), T)
    x = kin.position[0, :, 0]
    assert np.all(np.diff(x) >= -1e-6)
    np.testing.assert_allclose(x[T[0] >= 1.25], 3.125, rtol=1e-6)
    np.testing.assert_allclose(kin.velocity[0, T[0] >= 1.3, 0], 0.0)
    np.testing.assert_allclose(kin.acceleration[0, T[0] >= 1.3, 0], 0.0)
    np.testing.assert_allclose(kin.velocity[0, 10, 0], 5.0 - 4.0 * 1.0, rtol=1e-6)


def test_ctrv_stays_on_the_circle_of_radius_v_over_omega():
    v, w = 8.0, 0.4  # radius 20 m, centre (0, 20) for a left turn
    kin = kinematic.constant_turn_rate(np.array([v]), np.array([w]), T)
    x, y = kin.position[0, :, 0], kin.position[0, :, 1]
    np.testing.assert_allclose(np.hypot(x, y - 20.0), 20.0, rtol=1e-5)
    # arc length v t: the chord to the point at angle w t is 2 R sin(w t / 2)
    np.testing.assert_allclose(np.hypot(x, y), 40.0 * np.sin(w * T[0] / 2), atol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(kin.velocity[0], axis=-1), v, rtol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(kin.acceleration[0], axis=-1), v * w, rtol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(kin.jerk[0], axis=-1), v * w**2, rtol=1e-5)


def test_ctrv_derivatives_match_finite_differences():
    t = np.linspace(0.0, 3.0, 3001)[None]
    dt = t[0, 1]
    kin = kinematic.constant_turn_rate(np.array([7.0]), np.array([-0.3]), t)
    inner = slice(5, -5)
    for value, derivative in ((kin.position, kin.velocity), (kin.velocity, kin.acceleration),
                              (kin.acceleration, kin.jerk)):
        fd = finite_difference(value.astype(np.float64), dt)
        np.testing.assert_allclose(fd[0, inner], derivative[0, inner], atol=2e-3)


def test_ctrv_with_zero_yaw_rate_is_constant_velocity():
    ctrv = kinematic.constant_turn_rate(np.array([6.0]), np.array([0.0]), T)
    cv = kinematic.constant_velocity(np.array([6.0]), T)
    np.testing.assert_allclose(ctrv.position, cv.position, atol=1e-6)
    np.testing.assert_allclose(ctrv.velocity, cv.velocity, atol=1e-6)
    # and it is continuous in the yaw rate near 0 (no 0 / 0)
    tiny = kinematic.constant_turn_rate(np.array([6.0]), np.array([1e-9]), T)
    np.testing.assert_allclose(tiny.position, cv.position, atol=1e-6)


def batch_on_circle(v: float, w: float) -> dict:
    """Labels of a car that drives the CTRV arc exactly."""
    kin = kinematic.constant_turn_rate(np.array([v]), np.array([w]), T)
    return {"v0": np.array([v], np.float32), "times": T.astype(np.float32),
            "positions": kin.position, "velocities": kin.velocity,
            "accelerations": kin.acceleration, "valid": np.ones(T.shape, bool)}


def test_initial_state_reads_the_yaw_rate_from_the_centripetal_acceleration():
    v0, a0, yaw_rate = kinematic.initial_state(batch_on_circle(8.0, 0.25))
    assert v0[0] == pytest.approx(8.0)
    assert a0[0] == pytest.approx(0.0, abs=1e-6)
    assert yaw_rate[0] == pytest.approx(0.25, rel=1e-5)


def test_initial_state_ignores_the_yaw_rate_of_a_standing_car():
    batch = batch_on_circle(8.0, 0.25)
    batch["v0"] = np.array([0.1], np.float32)
    assert kinematic.initial_state(batch)[2][0] == 0.0


def test_initial_state_refuses_labels_that_do_not_start_at_t0():
    batch = batch_on_circle(8.0, 0.25)
    batch["times"] = batch["times"] + 0.1
    with pytest.raises(ValueError, match="starting at t = 0"):
        kinematic.initial_state(batch)


def test_ctrv_is_exact_on_a_car_that_drives_its_arc_and_cv_is_not():
    rows = kinematic.kinematic_metrics(batch_on_circle(8.0, 0.25))
    assert set(rows) == {"constant velocity", "constant acceleration", "CTRV", "CTRA"}
    assert float(rows["CTRV"]["ADE"][0]) < 1e-4
    assert float(rows["CTRA"]["ADE"][0]) < 1e-4  # a0 = 0: CTRA is CTRV
    assert float(rows["CTRV"]["S"][0]) == pytest.approx(8.0 * 0.25**2, rel=1e-4)
    # constant velocity misses by the arc's lateral offset: 8 * 3 = 24 m of arc at R = 32 m
    fde_cv = float(rows["constant velocity"]["FDE"][0])
    end = batch_on_circle(8.0, 0.25)["positions"][0, -1]
    assert fde_cv == pytest.approx(np.hypot(end[0] - 24.0, end[1]), rel=1e-4)


def integrated_path(v0: float, a0: float, w: float, t: np.ndarray) -> np.ndarray:
    """The CTRA path by numerical integration of speed x (cos, sin)(heading) on a fine grid,
    the car standing once its speed reaches zero."""
    fine = np.linspace(0.0, t.max(), 300001)
    speed = np.maximum(v0 + a0 * fine, 0.0)
    heading = w * np.minimum(fine, -v0 / a0 if a0 < 0 else np.inf)
    steps = np.diff(fine)
    vx, vy = speed * np.cos(heading), speed * np.sin(heading)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (vx[1:] + vx[:-1]) * steps)])
    y = np.concatenate([[0.0], np.cumsum(0.5 * (vy[1:] + vy[:-1]) * steps)])
    return np.stack([np.interp(t, fine, x), np.interp(t, fine, y)], -1)


@pytest.mark.parametrize("v0, a0, w", [(6.0, 1.2, 0.3), (9.0, -4.0, -0.35), (5.0, 0.8, 0.0)])
def test_ctra_position_is_the_integral_of_its_speed_along_its_heading(v0, a0, w):
    kin = kinematic.constant_turn_rate_acceleration(np.array([v0]), np.array([a0]),
                                                    np.array([w]), T)
    np.testing.assert_allclose(kin.position[0], integrated_path(v0, a0, w, T[0]), atol=1e-4)
    speed = np.maximum(v0 + a0 * T[0], 0.0)
    np.testing.assert_allclose(np.linalg.norm(kin.velocity[0], axis=-1), speed, atol=1e-5)


def test_ctra_derivatives_match_finite_differences():
    t = np.linspace(0.0, 3.0, 3001)[None]
    dt = t[0, 1]
    kin = kinematic.constant_turn_rate_acceleration(np.array([7.0]), np.array([1.5]),
                                                    np.array([-0.3]), t)
    inner = slice(5, -5)
    for value, derivative in ((kin.position, kin.velocity), (kin.velocity, kin.acceleration),
                              (kin.acceleration, kin.jerk)):
        fd = finite_difference(value.astype(np.float64), dt)
        np.testing.assert_allclose(fd[0, inner], derivative[0, inner], atol=2e-3)
    # by hand at t = 0: a = (a0, v0 w), jerk = (-v0 w^2, 2 a0 w)
    np.testing.assert_allclose(kin.acceleration[0, 0], [1.5, 7.0 * -0.3], rtol=1e-6)
    np.testing.assert_allclose(kin.jerk[0, 0], [-7.0 * 0.09, 2 * 1.5 * -0.3], rtol=1e-5)


def test_ctra_reduces_to_constant_acceleration_and_to_ctrv():
    v0, a0 = np.array([5.0, 8.0]), np.array([-4.0, 1.0])
    ca = kinematic.constant_acceleration(v0, a0, np.repeat(T, 2, 0))
    for w in (0.0, 1e-9):
        ctra = kinematic.constant_turn_rate_acceleration(v0, a0, np.full(2, w), np.repeat(T, 2, 0))
        for field in ("position", "velocity", "acceleration", "jerk"):
            np.testing.assert_allclose(getattr(ctra, field), getattr(ca, field), atol=1e-6)
    ctrv = kinematic.constant_turn_rate(np.array([8.0]), np.array([0.25]), T)
    ctra = kinematic.constant_turn_rate_acceleration(np.array([8.0]), np.array([0.0]),
                                                     np.array([0.25]), T)
    for field in ("position", "velocity", "acceleration", "jerk"):
        np.testing.assert_allclose(getattr(ctra, field), getattr(ctrv, field), atol=1e-5)


def test_ctra_is_exact_on_a_car_that_speeds_up_through_a_turn():
    kin = kinematic.constant_turn_rate_acceleration(np.array([6.0]), np.array([1.0]),
                                                    np.array([0.2]), T)
    batch = {"v0": np.array([6.0], np.float32), "times": T.astype(np.float32),
             "positions": kin.position, "velocities": kin.velocity,
             "accelerations": kin.acceleration, "valid": np.ones(T.shape, bool)}
    rows = kinematic.kinematic_metrics(batch)
    assert float(rows["CTRA"]["ADE"][0]) < 1e-4
    assert float(rows["CTRV"]["ADE"][0]) > 0.5  # misses the speed-up
    assert float(rows["constant acceleration"]["E_y"][0]) > 1.0  # misses the turn
