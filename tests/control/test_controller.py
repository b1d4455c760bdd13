"""Controller laws: reference from the exact derivatives, frames, errors, the steering and speed
laws against hand-worked values, config validation and batching."""

import math

import numpy as np
import pytest
from scipy import special

from cict_jax import geometry
from cict_jax.control import controller as ctl


def _clothoid(t, a_param, s0, v0, acc):
    """Analytic clothoid k(s) = s / A^2 driven with s(t) = s0 + v0 t + acc t^2 / 2."""
    s = s0 + v0 * t + 0.5 * acc * t**2
    s_dot = v0 + acc * t
    scale = a_param * math.sqrt(math.pi)
    fs, fc = special.fresnel(s / scale)
    heading = s**2 / (2 * a_param**2)
    tangent = np.stack([np.cos(heading), np.sin(heading)], -1)
    normal = np.stack([-np.sin(heading), np.cos(heading)], -1)
    kappa = s / a_param**2
    position = scale * np.stack([fc, fs], -1)
    velocity = s_dot[..., None] * tangent
    acceleration = acc * tangent + (s_dot**2 * kappa)[..., None] * normal
    return position, velocity, acceleration, s, heading, s_dot


def test_clothoid_curvature_from_derivatives_is_s_over_a_squared():
    t = np.linspace(0.0, 4.0, 41)
    pos, vel, acc, s, heading, s_dot = _clothoid(t, a_param=12.0, s0=2.0, v0=3.0, acc=1.5)
    ref = ctl.reference_from_kinematics(pos, vel, acc)
    np.testing.assert_allclose(ref.curvature, s / 12.0**2, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(ref.heading, geometry.wrap_angle(heading), atol=1e-12)
    np.testing.assert_allclose(ref.speed, s_dot, rtol=1e-12)
    np.testing.assert_allclose(ref.accel, 1.5, rtol=1e-12)
    # The clothoid's position is the integral of its velocity (checks the test's own formulas).
    h = 1e-5
    ahead = _clothoid(t + h, 12.0, 2.0, 3.0, 1.5)
    behind = _clothoid(t - h, 12.0, 2.0, 3.0, 1.5)
    np.testing.assert_allclose((ahead[0] - behind[0]) / (2 * h), vel, atol=1e-6)
    np.testing.assert_allclose((ahead[1] - behind[1]) / (2 * h), acc, atol=1e-6)


def test_standing_reference_takes_the_heading_from_the_folded_acceleration():
    zeros = np.zeros((3, 2))
    acc = np.array([[1.0, 1.0], [-2.0, 0.0], [0.0, 0.0]])  # start to the left, a stop, rest
    ref = ctl.reference_from_kinematics(zeros, zeros, acc)
    np.testing.assert_allclose(ref.heading, [math.pi / 4, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(ref.curvature, 0.0)
    np.testing.assert_allclose(ref.accel, [math.sqrt(2.0), -2.0, 0.0], atol=1e-15)


def test_to_current_frame_matches_world_round_trip():
    rng = np.random.default_rng(3)
    origin = np.array([4.0, -2.0, 0.7])
    current = np.array([9.0, 1.5, -2.5])
    pos = rng.normal(size=(5, 2)) * 10
    vel = rng.normal(size=(5, 2)) * 5
    acc = rng.normal(size=(5, 2))
    p_now, v_now, a_now = ctl.to_current_frame(pos, vel, acc, origin, current)
    expected_p = geometry.world_to_ego(geometry.ego_to_world(pos, origin), current)
    np.testing.assert_allclose(p_now, expected_p, atol=1e-12)
    # A vector is the difference of two points.
    for vec, vec_now in ((vel, v_now), (acc, a_now)):
        tip = geometry.world_to_ego(geometry.ego_to_world(pos + vec, origin), current)
        np.testing.assert_allclose(vec_now, tip - expected_p, atol=1e-12)


def test_to_current_frame_broadcasts_poses_per_car():
    pos = np.arange(12.0).reshape(2, 3, 2)
    origin = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 0.3]])
    current = np.array([[1.0, 0.0, 0.5], [0.0, 0.0, -0.3]])
    p_batch, _, _ = ctl.to_current_frame(pos, pos, pos, origin[:, None], current[:, None])
    for i in range(2):
        p_one, _, _ = ctl.to_current_frame(pos[i], pos[i], pos[i], origin[i], current[i])
        np.testing.assert_allclose(p_batch[i], p_one, atol=1e-12)
    with pytest.raises(ValueError, match="plan_origin"):
        ctl.to_current_frame(pos, pos, pos, origin, current)  # (2, 3) poses vs (2, 3) batch


def _reference(px, py, heading, speed, curvature, accel=0.0):
    return ctl.Reference(position=np.array([px, py]), heading=np.array(heading),
                         speed=np.array(speed), curvature=np.array(curvature),
                         accel=np.array(accel))


def test_tracking_errors_hand_worked():
    # Reference at (2, -1), heading +90 deg. In the reference's frame (x along its heading =
    # current +y, y to its left = current -x) the car at the origin sits at (1, 2): 1 m ahead
    # of the reference point and 2 m to its left.
    ref = _reference(2.0, -1.0, math.pi / 2, 1.0, 0.0)
    lateral, heading_error, longitudinal = ctl.tracking_errors(ref)
    assert lateral == pytest.approx(2.0)
    assert heading_error == pytest.approx(-math.pi / 2)
    assert longitudinal == pytest.approx(-1.0)


def test_steering_law_hand_worked():
    cfg = ctl.ControllerConfig()
    # Reference 0.5 m to the right of the car, heading -0.1 rad, v_r 5 m/s, k_r 0.02 1/m.
    ref = _reference(0.0, -0.5, -0.1, 5.0, 0.02)
    e = 0.0 * math.sin(-0.1) + 0.5 * math.cos(-0.1)  # car left of the reference
    th = 0.1
    omega = cfg.yaw_rate_gain * (
        cfg.k_k * 5.0 * 0.02 * math.cos(th) / (1 - 0.02 * e)
        - cfg.k_theta * 5.0 * th
        - cfg.k_e * 5.0 * math.sin(th) / th * e
    )
    expected = math.atan(omega * cfg.wheelbase / 4.0)
    assert float(ctl.rear_wheel_feedback_steer(ref, 4.0, cfg)) == pytest.approx(expected, 1e-12)
    # At v = 0 the law divides by min_speed instead: finite and clipped.
    steer0 = float(ctl.rear_wheel_feedback_steer(ref, 0.0, cfg))
    assert steer0 == pytest.approx(
        float(np.clip(math.atan(omega * cfg.wheelbase / cfg.min_speed), -0.7, 0.7)))
    # Zero heading error: sin(x)/x -> 1.
    ref0 = _reference(0.0, -0.5, 0.0, 5.0, 0.0)
    omega0 = cfg.yaw_rate_gain * (-cfg.k_e * 5.0 * 0.5)
    assert float(ctl.rear_wheel_feedback_steer(ref0, 5.0, cfg)) == pytest.approx(
        math.atan(omega0 * cfg.wheelbase / 5.0), 1e-12)


def test_speed_law_hand_worked():
    cfg = ctl.ControllerConfig(k_d=0.3, k_v=0.8)
    ref = _reference(2.0, 0.0, 0.0, 6.0, 0.0, accel=0.5)
    assert float(ctl.longitudinal_accel(ref, 5.0, cfg)) == pytest.approx(0.3 * 2 + 0.8 + 0.5)
    assert float(ctl.longitudinal_accel(ref, 5.0, cfg, distance_error=-1.0)) == pytest.approx(
        -0.3 + 0.8 + 0.5)
    assert float(ctl.longitudinal_accel(ref, 30.0, cfg)) == -cfg.max_brake
    assert float(ctl.longitudinal_accel(ref, 0.0, cfg)) == cfg.max_accel


def test_standstill_hold_and_start():
    cfg = ctl.ControllerConfig()
    standing = _reference(0.0, 0.3, 0.0, 0.0, 0.0, accel=0.0)
    held = ctl.control(standing, 0.1, cfg)
    # Rolling at 0.1 m/s: braked with v / stop_time; at rest (below HOLD_SPEED): stop_decel.
    assert float(held.steer) == 0.0 and float(held.accel) == pytest.approx(-0.1 / cfg.stop_time)
    assert float(ctl.control(standing, 0.005, cfg).accel) == -cfg.stop_decel
    original = ctl.ControllerConfig(stop_time=0.0)
    assert float(ctl.control(standing, 0.1, original).accel) == -cfg.stop_decel
    np.testing.assert_allclose(ctl.hold_decel(np.array([0.0, 0.05, 0.25, 3.0]), cfg),
                               [4.0, 0.1, 0.5, 4.0])
    starting = _reference(0.0, 0.3, 0.0, 0.0, 0.0, accel=1.5)
    go = ctl.control(starting, 0.0, cfg)
    assert float(go.accel) == pytest.approx(1.5)
    assert np.isfinite(go.steer) and abs(float(go.steer)) <= cfg.max_steer


def test_a_car_braking_to_a_standing_reference_stops_without_a_jolt():
    # The law brakes a car at 0.6 m/s towards a reference at rest; the hold takes over at
    # 0.3 m/s. With the default stop_time the deceleration changes by at most 0.6 m/s^2 per
    # 0.05 s step (the hold starts at 0.3 / 0.5 = 0.6 m/s^2, the law's own value there); the
    # original's immediate stop_decel jumps by over 3 m/s^2 in one step.
    def stop(cfg):
        standing = _reference(0.0, 0.0, 0.0, 0.0, 0.0, accel=0.0)
        v, dt, realised = 0.6, 0.05, []
        for _ in range(80):
            a = float(ctl.control(standing, v, cfg).accel)
            v_next = max(v + a * dt, 0.0)
            realised.append((v_next - v) / dt)
            v = v_next
        return v, np.abs(np.diff(realised)).max()

    v_end, largest_step = stop(ctl.ControllerConfig())
    assert v_end == 0.0 and largest_step <= 0.6 + 1e-9
    v_end, largest_step = stop(ctl.ControllerConfig(stop_time=0.0))
    assert v_end == 0.0 and largest_step > 3.0


def test_batched_law_equals_per_car_loop():
    rng = np.random.default_rng(0)
    shape = (3, 4)
    pos = rng.normal(size=shape + (2,)) * 3
    vel = rng.normal(size=shape + (2,)) * 4
    acc = rng.normal(size=shape + (2,))
    v = rng.uniform(0, 8, size=shape)
    cfg = ctl.ControllerConfig(k_d=0.2)
    batch = ctl.control(ctl.reference_from_kinematics(pos, vel, acc), v, cfg)
    for idx in np.ndindex(shape):
        one = ctl.control(ctl.reference_from_kinematics(pos[idx], vel[idx], acc[idx]), v[idx], cfg)
        assert batch.steer[idx] == pytest.approx(float(one.steer), abs=1e-14)
        assert batch.accel[idx] == pytest.approx(float(one.accel), abs=1e-14)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"wheelbase": 0.0}, "ControllerConfig.wheelbase"),
        ({"k_e": -0.1}, "ControllerConfig.k_e"),
        ({"max_steer": 1.0 * math.pi}, "ControllerConfig.max_steer"),
        ({"min_speed": float("nan")}, "ControllerConfig.min_speed"),
        ({"stop_decel": 9.0}, "ControllerConfig.stop_decel"),
        ({"k_v": "1"}, "ControllerConfig.k_v"),
    ],
)
def test_bad_config_is_rejected_by_name(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        ctl.ControllerConfig(**kwargs)


def test_bad_reference_shapes_are_rejected():
    with pytest.raises(ValueError, match="Reference.speed"):
        ctl.Reference(position=np.zeros((3, 2)), heading=np.zeros(3), speed=np.zeros(2),
                      curvature=np.zeros(3), accel=np.zeros(3))
    with pytest.raises(ValueError, match="velocity"):
        ctl.reference_from_kinematics(np.zeros((3, 2)), np.zeros((3, 3)), np.zeros((3, 2)))


def test_feed_forward_denominator_is_bounded_at_the_centre_of_curvature():
    cfg = ctl.ControllerConfig(k_theta=0.0, k_e=0.0, yaw_rate_gain=1.0, k_k=1.0)
    # Reference heading 0 at (0, -3): the car is 3 m to its left, beyond the 2 m radius of a
    # left turn (k_r = 0.5), where 1 - k_r e = -0.5 would flip the feed-forward.
    ref = _reference(0.0, -3.0, 0.0, 4.0, 0.5)
    omega = float(ctl.yaw_rate_command(ref, cfg))
    assert omega == pytest.approx(4.0 * 0.5 / ctl.MIN_CURVATURE_DENOMINATOR)
    ref_near = _reference(0.0, -1.0, 0.0, 4.0, 0.5)  # 1 - 0.5 * 1 = 0.5: the exact law
    assert float(ctl.yaw_rate_command(ref_near, cfg)) == pytest.approx(4.0 * 0.5 / 0.5)
