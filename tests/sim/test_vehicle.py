"""Kinematic bicycle against its closed forms."""

import numpy as np
import pytest

from cict_jax.sim import vehicle as vehicle_lib

L = vehicle_lib.WHEELBASE


def _run(state, steer, accel, dt, n):
    out = [state]
    for _ in range(n):
        state = vehicle_lib.step(state, steer, accel, dt)
        out.append(state)
    return out


@pytest.mark.parametrize("steer", [0.05, -0.2, 0.5])
def test_constant_steer_drives_a_circle_of_radius_L_over_tan_delta(steer):
    x0, y0, yaw0, v = 3.0, -2.0, 0.7, 5.0
    states = _run(vehicle_lib.VehicleState(x0, y0, yaw0, v), steer, 0.0, 0.1, 200)
    radius = L / np.tan(steer)
    centre = np.array([x0 - radius * np.sin(yaw0), y0 + radius * np.cos(yaw0)])
    xy = np.array([[s.x, s.y] for s in states])
    np.testing.assert_allclose(np.linalg.norm(xy - centre, axis=1), abs(radius), rtol=1e-9)
    # Heading advances by (distance / radius).
    t = np.arange(len(states)) * 0.1
    yaw = np.unwrap([s.yaw for s in states])
    np.testing.assert_allclose(yaw, yaw0 + v * t / radius, atol=1e-9)


def test_straight_line_with_constant_acceleration():
    states = _run(vehicle_lib.VehicleState(0.0, 0.0, np.pi / 2, 2.0), 0.0, 1.5, 0.1, 30)
    t = 3.0
    assert states[-1].y == pytest.approx(2.0 * t + 0.5 * 1.5 * t**2)
    assert states[-1].x == pytest.approx(0.0, abs=1e-12)
    assert states[-1].v == pytest.approx(2.0 + 1.5 * t)


def test_step_size_does_not_matter_for_constant_inputs():
    s0 = vehicle_lib.VehicleState(1.0, 1.0, -0.3, 4.0)
    one = vehicle_lib.step(s0, 0.3, -0.5, 2.0)
    many = _run(s0, 0.3, -0.5, 0.05, 40)[-1]
    for a, b in ((one.x, many.x), (one.y, many.y), (one.yaw, many.yaw), (one.v, many.v)):
        assert a == pytest.approx(b, abs=1e-9)


def test_braking_stops_without_reversing():
    s = vehicle_lib.step(vehicle_lib.VehicleState(0.0, 0.0, 0.0, 3.0), 0.0, -6.0, 1.0)
    assert s.v == 0.0
    assert s.x == pytest.approx(3.0**2 / (2 * 6.0))


def test_vectorised_over_vehicles_and_bad_dt():
    s = vehicle_lib.VehicleState(np.zeros(3), np.zeros(3), np.zeros(3), np.full(3, 5.0))
    out = vehicle_lib.step(s, np.array([0.0, 0.1, -0.1]), np.zeros(3), 0.5)
    assert out.x.shape == (3,)
    assert out.y[1] == pytest.approx(-out.y[2])
    with pytest.raises(ValueError, match="dt"):
        vehicle_lib.step(s, 0.0, 0.0, 0.0)


def test_steer_for_curvature_inverts_the_model():
    kappa = 0.1
    steer = vehicle_lib.steer_for_curvature(kappa)
    assert np.tan(steer) / L == pytest.approx(kappa)
