"""Tracking by time in closed loop with the world's bicycle model at 20 Hz (straight line,
circle, speed step), the plan interface, the edge cases and the synchronous baseline."""

import math
import warnings

import numpy as np
import pytest
from scipy import optimize

from cict_jax.control import controller as ctl
from cict_jax.control import tracking
from cict_jax.sim import vehicle

DT = 0.05  # 20 Hz
WORLD = np.zeros(3)  # world-fixed references: the "plan frame" is the world frame


def _pose(state):
    return np.stack([state.x, state.y, state.yaw], -1)


def _drive(reference_at, state, steps, config):
    """Closes the loop: at step k the reference is the world-frame kinematics at t = k DT."""
    log = []
    for k in range(steps):
        pos, vel, acc = reference_at(k * DT)
        command, status = tracking.track(pos, vel, acc, WORLD, _pose(state), state.v, 0.0, 3.0,
                                         config)
        assert np.all(status == tracking.TrackStatus.OK)
        state = vehicle.step(state, command.steer, command.accel, DT)
        log.append((state, command))
    return state, log


def _state(x, y, yaw, v):
    return vehicle.VehicleState(x=np.float64(x), y=np.float64(y), yaw=np.float64(yaw),
                                v=np.float64(v))


def test_straight_line_small_error_follows_the_linearised_law():
    """On a straight reference at constant speed the lateral error obeys, per metre s travelled,
    e'' + g k_theta e' + g k_e e = 0 (linearising the law: e' = theta_e, theta_e' = omega / v).
    The closed loop matches its analytic solution and settles at e = theta_e = 0."""
    cfg = ctl.ControllerConfig()
    v = 8.0
    e0 = 0.02
    line = lambda t: (np.array([v * t, 0.0]), np.array([v, 0.0]), np.zeros(2))
    state, log = _drive(line, _state(0.0, e0, 0.0, v), 200, cfg)
    g = cfg.yaw_rate_gain
    b, c = g * cfg.k_theta, g * cfg.k_e
    # Underdamped here: roots -b/2 +- i w.
    w = math.sqrt(c - b**2 / 4)
    s = v * DT * np.arange(1, 201)
    expected = e0 * np.exp(-b / 2 * s) * (np.cos(w * s) + b / (2 * w) * np.sin(w * s))
    lateral = np.array([st.y for st, _ in log])
    # The zero-order hold at 20 Hz acts like a delay of half a step (0.2 m of travel here), a
    # few percent of the response.
    assert np.max(np.abs(lateral - expected)) < 0.05 * e0
    assert abs(state.y) < 1e-5 and abs(state.yaw) < 1e-5 and abs(state.v - v) < 1e-9


def test_straight_line_large_offset_converges():
    cfg = ctl.ControllerConfig()
    line = lambda t: (np.array([8.0 * t, 0.0]), np.array([8.0, 0.0]), np.zeros(2))
    state, log = _drive(line, _state(0.0, -1.5, 0.2, 6.0), 400, cfg)
    assert abs(state.y) < 1e-3 and abs(state.yaw) < 1e-3 and abs(state.v - 8.0) < 1e-3
    assert max(abs(c.steer) for _, c in log) <= cfg.max_steer


def _circle(radius, speed):
    rate = speed / radius

    def at(t):
        a = rate * t
        return (np.array([radius * math.sin(a), radius - radius * math.cos(a)]),
                speed * np.array([math.cos(a), math.sin(a)]),
                speed * rate * np.array([-math.sin(a), math.cos(a)]))

    return at


def _circle_steady_state(cfg, radius, speed):
    """The equilibrium (car radius R_c, phase lead phi) solved from the law's formula: the car
    runs on a concentric circle at the reference's angular rate with omega = v_r / R and zero
    acceleration. In the reference's frame the car sits at (R_c sin phi, R - R_c cos phi) with
    heading phi."""
    g = cfg.yaw_rate_gain

    def equations(z):
        rc, phi = z
        e = radius - rc * math.cos(phi)
        omega = g * (cfg.k_k * speed / radius * math.cos(phi) / (1 - e / radius)
                     - cfg.k_theta * speed * phi - cfg.k_e * speed * np.sinc(phi / math.pi) * e)
        e_d = -rc * math.sin(phi)
        return [omega - speed / radius, cfg.k_d * e_d + cfg.k_v * (speed - speed / radius * rc)]

    return optimize.fsolve(equations, [radius, 0.0], xtol=1e-13)


@pytest.mark.parametrize("k_d", [0.5, 0.0])
def test_circle_of_known_radius_reaches_the_analytic_steady_state(k_d):
    cfg = ctl.ControllerConfig(k_d=k_d)
    radius, speed = 20.0, 6.0
    steps = 800 if k_d > 0 else 1600  # without k_d the along-track mode settles slowly
    start = (0.0, -1.0, 0.1, 3.0) if k_d > 0 else (0.0, -0.2, 0.0, 6.0)
    state, _ = _drive(_circle(radius, speed), _state(*start), steps, cfg)
    rc_expected, phi_expected = _circle_steady_state(cfg, radius, speed)
    rc = math.hypot(state.x, state.y - radius)
    phase = math.atan2(state.x, radius - state.y)
    phi = (phase - speed / radius * steps * DT + math.pi) % (2 * math.pi) - math.pi
    tol = 1e-8 if k_d > 0 else 1e-4
    assert rc == pytest.approx(rc_expected, abs=tol)
    assert phi * radius == pytest.approx(phi_expected * radius, abs=tol * 10)
    # The steady state itself: a bounded error, a few mm to cm.
    assert abs(rc_expected - radius) < 0.01 and abs(phi_expected * radius) < 0.05


def test_speed_step_follows_the_discrete_p_law():
    """Reference speed steps 5 -> 10 m/s at t = 1 s. The car's speed obeys
    v[k+1] = v[k] + DT clip(k_v (v_r - v[k]), -max_brake, max_accel): first a ramp at
    max_accel, then a geometric decay of the error by (1 - k_v DT) per step."""
    cfg = ctl.ControllerConfig()
    t_step = 1.0

    def profile(t):
        x = 5.0 * t if t < t_step else 5.0 * t_step + 10.0 * (t - t_step)
        return np.array([x, 0.0]), np.array([5.0 if t < t_step else 10.0, 0.0]), np.zeros(2)

    state, log = _drive(profile, _state(0.0, 0.0, 0.0, 5.0), 300, cfg)
    speeds = np.array([5.0] + [st.v for st, _ in log])
    k_step = round(t_step / DT)
    # Ramp: v = 5 + max_accel DT j while the error exceeds max_accel / k_v.
    expected = [5.0] * (k_step + 1)
    while 10.0 - expected[-1] > cfg.max_accel / cfg.k_v:
        expected.append(expected[-1] + cfg.max_accel * DT)
    error0 = 10.0 - expected[-1]
    n = len(speeds) - len(expected)
    expected += list(10.0 - error0 * (1 - cfg.k_v * DT) ** np.arange(1, n + 1))
    np.testing.assert_allclose(speeds, expected, atol=1e-9)
    assert abs(state.v - 10.0) < 1e-3  # steady state
    assert all(c.steer == 0.0 for _, c in log)


class _RecordingPlan:
    """A plan whose position encodes its query time: p(t) = (t, 0)."""

    def __init__(self, t_start, origin):
        self.t_start = t_start
        self.origin = origin
        self.horizon = 3.0
        self.queries = []

    def kinematics(self, t):
        self.queries.append(np.array(t))
        t = np.asarray(t, dtype=np.float64)
        return np.stack([t, 0 * t], -1), np.stack([1 + 0 * t, 0 * t], -1), np.zeros(t.shape + (2,))


def test_plan_is_queried_at_t_now_minus_t_start():
    plan = _RecordingPlan(t_start=np.array([10.0, 6.0]), origin=np.zeros((2, 3)))
    assert isinstance(plan, tracking.Plan)
    _, status = tracking.track_plan(plan, np.zeros((2, 3)), np.ones(2), 10.4)
    # The second plan is 4.4 s old: queried at its 3 s horizon, and flagged.
    np.testing.assert_allclose(plan.queries[-1], [0.4, 3.0])
    np.testing.assert_array_equal(status, [tracking.TrackStatus.OK,
                                           tracking.TrackStatus.BEYOND_HORIZON])
    # ... which tracking sees: with the car at the plan's origin the reference lies at (t, 0).
    sampled = tracking.SampledPlan(times=np.array([0.0, 1.0, 3.0]),
                                   positions=np.array([[0.0, 0.0], [1.0, 0.0], [3.0, 0.0]]),
                                   t_start=7.0)
    pos, vel, _ = sampled.kinematics(np.array([9.5 - 7.0]))
    np.testing.assert_allclose(pos, [[2.5, 0.0]])
    np.testing.assert_allclose(vel, [[1.0, 0.0]])
    assert isinstance(sampled, tracking.Plan)
    ref = tracking.plan_reference(plan, np.zeros((2, 3)), 10.4)
    np.testing.assert_allclose(ref.position, [[0.4, 0.0], [3.0, 0.0]])
    # The SE(2) carry: the car has moved 0.4 m along the plan: the reference is at the car.
    plan = _RecordingPlan(t_start=5.0, origin=np.array([3.0, 1.0, 0.5]))
    car = np.array([3.0 + 0.4 * math.cos(0.5), 1.0 + 0.4 * math.sin(0.5), 0.5])
    command, status = tracking.track_plan(plan, car, 1.0, 5.4, ctl.ControllerConfig())
    assert status == tracking.TrackStatus.OK
    assert float(command.steer) == pytest.approx(0.0, abs=1e-12)
    assert float(command.accel) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(tracking.plan_reference(plan, car, 5.4).position, 0.0,
                               atol=1e-12)


def test_preview_reads_the_plan_ahead_of_the_present():
    plan = _RecordingPlan(t_start=np.array([10.0, 7.5]), origin=np.zeros((2, 3)))
    config = ctl.ControllerConfig(preview=0.3)
    _, status = tracking.track_plan(plan, np.zeros((2, 3)), np.ones(2), 10.4, config)
    # 0.4 + 0.3 s; the second plan (2.9 s old) is read at its horizon but not yet beyond it.
    np.testing.assert_allclose(plan.queries[-1], [0.7, 3.0])
    np.testing.assert_array_equal(status, tracking.TrackStatus.OK)
    ref = tracking.plan_reference(plan, np.zeros((2, 3)), 10.4, preview=0.3)
    np.testing.assert_allclose(ref.position, [[0.7, 0.0], [3.0, 0.0]])
    np.testing.assert_allclose(tracking.query_time(np.array([0.0, 1.0]), 3.0, 0.25),
                               [0.25, 1.25])
    with pytest.raises(ValueError, match="preview"):
        tracking.query_time(0.0, 3.0, -0.1)
    with pytest.raises(ValueError, match="preview"):
        ctl.ControllerConfig(preview=1.5)
    with pytest.raises(ValueError, match="preview"):
        ctl.ControllerConfig(preview=-0.1)


def test_a_plan_made_at_rest_is_read_from_when_the_car_set_off():
    rest = 0.05
    # Made while moving: its own start, whatever the car did since.
    assert tracking.plan_time_origin(2.0, 3.0, 2.4, rest) == 2.0
    # Made at rest, the car still standing when it arrives (last rest = now, 2.4 s): from now.
    assert tracking.plan_time_origin(2.0, 0.0, 2.4, rest) == 2.4
    # Made at rest at 2.1 s, the car set off at 2.4 s on an earlier plan: from 2.4 s, as that
    # plan was; a car that stood before the plan was made (last rest 1.0 s) changes nothing.
    np.testing.assert_array_equal(
        tracking.plan_time_origin(np.array([2.1, 2.1]), 0.0, np.array([2.4, 1.0]), rest),
        [2.4, 2.1])
    # Never stood (last rest -inf), or the rule off (rest speed 0): t_start.
    assert tracking.plan_time_origin(2.0, 0.0, -np.inf, rest) == 2.0
    assert tracking.plan_time_origin(2.0, 0.0, 2.4, 0.0) == 2.0
    with pytest.raises(ValueError, match="rest_speed"):
        tracking.plan_time_origin(2.0, 0.0, 2.4, -1.0)
    with pytest.raises(ValueError, match="rest_speed"):
        ctl.ControllerConfig(rest_speed=-0.1)
    assert ctl.ControllerConfig().rest_speed == 0.05


def test_sampled_plan_batched_interpolation_and_derivatives():
    times = np.linspace(0.0, 3.0, 31)
    cars = np.array([1.0, 2.0])[:, None, None]
    positions = cars * np.stack([times**2, times], -1)  # (2, K, 2)
    plan = tracking.SampledPlan(times=times, positions=positions, t_start=np.zeros(2),
                                origin=np.zeros((2, 3)))
    pos, vel, acc = plan.kinematics(np.array([1.05, 2.0]))
    np.testing.assert_allclose(pos, [[1.05**2 + 0.0025, 1.05], [8.0, 4.0]], atol=1e-12)
    np.testing.assert_allclose(vel, [[2.1, 1.0], [8.0, 2.0]], atol=1e-9)
    np.testing.assert_allclose(acc[:, 0], [2.0, 4.0], atol=1e-9)
    with pytest.raises(ValueError, match="SampledPlan.times"):
        tracking.SampledPlan(times=np.array([0.0, 0.0]), positions=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="SampledPlan.positions"):
        tracking.SampledPlan(times=times, positions=np.zeros((30, 2)))


def test_sampled_plan_curvature_at_its_start_is_the_circle_s():
    """A tracker re-planning at 10 Hz reads each plan in its first tenth of a second."""
    radius, speed = 10.0, 5.0
    times = np.linspace(0.0, 3.0, 61)  # 0.05 s, a rollout's world steps
    angle = speed / radius * times
    positions = radius * np.stack([np.sin(angle), 1 - np.cos(angle)], -1)
    plan = tracking.SampledPlan(times=times, positions=positions)
    for t in (0.0, 0.05, 0.1):
        ref = ctl.reference_from_kinematics(*plan.kinematics(t))
        assert float(ref.curvature) == pytest.approx(1 / radius, rel=0.01)
        assert float(ref.speed) == pytest.approx(speed, rel=0.01)


def test_standing_start_and_stop():
    cfg = ctl.ControllerConfig()
    # The plan starts from rest with 1.5 m/s^2, its path 0.5 m to the left of the car.
    plan = tracking.SampledPlan(
        times=np.linspace(0.0, 3.0, 31),
        positions=np.stack([0.75 * np.linspace(0, 3, 31) ** 2, 0.5 + 0 * np.linspace(0, 3, 31)],
                           -1),
        velocities=np.stack([1.5 * np.linspace(0, 3, 31), np.zeros(31)], -1),
        accelerations=np.tile([1.5, 0.0], (31, 1)),
    )
    command, status = tracking.track_plan(plan, np.zeros(3), 0.0, 0.0, cfg)
    assert status == tracking.TrackStatus.OK
    assert float(command.accel) == pytest.approx(1.5)  # throttle: the reference moves
    assert float(command.steer) == 0.0  # omega ~ v_r = 0: no blow-up at v = 0
    state = _state(0.0, 0.0, 0.0, 0.0)
    for k in range(60):
        command, _ = tracking.track_plan(plan, _pose(state), state.v, k * DT, cfg)
        assert np.isfinite(command.steer) and abs(command.steer) <= cfg.max_steer
        state = vehicle.step(state, command.steer, command.accel, DT)
    assert state.v == pytest.approx(1.5 * 3.0, abs=0.3) and 0.05 < state.y < 0.6
    # A standing plan: the car brakes (0.1 m/s over stop_time 0.5 s) and is held with straight
    # wheels; at rest with stop_decel.
    rest = tracking.ConstantVelocityPlan(speed=0.0)
    command, status = tracking.track_plan(rest, np.zeros(3), 0.1, 0.2, cfg)
    assert status == tracking.TrackStatus.OK
    assert float(command.accel) == pytest.approx(-0.2) and float(command.steer) == 0.0
    command, _ = tracking.track_plan(rest, np.zeros(3), 0.0, 0.2, cfg)
    assert float(command.accel) == -cfg.stop_decel


def test_beyond_horizon_stops_smoothly_on_the_plan_end_state():
    cfg = ctl.ControllerConfig()
    plan = tracking.ConstantVelocityPlan(speed=8.0, t_start=0.0, horizon=3.0)
    state = _state(0.0, 0.3, 0.0, 8.0)
    statuses, accels = [], []
    for k in range(200):
        command, status = tracking.track_plan(plan, _pose(state), state.v, k * DT, cfg)
        statuses.append(int(status))
        accels.append(float(command.accel))
        state = vehicle.step(state, command.steer, command.accel, DT)
    statuses = np.array(statuses)
    k_end = round(3.0 / DT)
    assert np.all(statuses[: k_end + 1] == tracking.TrackStatus.OK)
    assert np.all(statuses[k_end + 1:] == tracking.TrackStatus.BEYOND_HORIZON)
    # Smooth: exactly the comfort deceleration until it stands, 8 / 2 = 4 s after the horizon.
    np.testing.assert_allclose(accels[k_end + 1: k_end + 80], -cfg.comfort_decel)
    assert state.v == 0.0
    assert abs(state.y) < 0.1 and abs(state.yaw) < 0.05  # still steering onto the line


def test_stale_and_nan_plans_stop_straight_without_warnings():
    cfg = ctl.ControllerConfig()
    kin = np.tile([[5.0, 1.0]], (3, 1))
    pos = np.array([[5.0, 1.0], [np.nan, 0.0], [5.0, 1.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        command, status = tracking.track(pos, kin, np.zeros((3, 2)), WORLD, WORLD, 5.0, 0.5,
                                         3.0, cfg, age_on_arrival=np.array([0.2, 0.2, 3.5]))
    np.testing.assert_array_equal(status, [tracking.TrackStatus.OK, tracking.TrackStatus.NAN,
                                           tracking.TrackStatus.STALE])
    np.testing.assert_array_equal(command.steer[1:], 0.0)
    np.testing.assert_array_equal(command.accel[1:], -cfg.stop_decel)
    one, _ = tracking.track(pos[0], kin[0], np.zeros(2), WORLD, WORLD, 5.0, 0.5, 3.0, cfg)
    assert command.steer[0] == pytest.approx(float(one.steer)) and command.steer[0] != 0.0
    # Non-finite pose or speed: the same.
    _, status = tracking.track(kin, kin, np.zeros((3, 2)), WORLD,
                               np.array([[0, 0, 0], [0, np.inf, 0], [0, 0, 0]]),
                               np.array([1.0, 1.0, np.nan]), 0.5, 3.0, cfg)
    np.testing.assert_array_equal(status, [0, tracking.TrackStatus.NAN, tracking.TrackStatus.NAN])


def test_batched_track_equals_per_car_loop():
    rng = np.random.default_rng(1)
    n = 9
    pos, vel, acc = (rng.normal(size=(n, 2)) * s for s in (4.0, 5.0, 1.0))
    origin = rng.normal(size=(n, 3))
    current = origin + rng.normal(size=(n, 3)) * 0.5
    v = rng.uniform(0, 10, n)
    t = rng.uniform(0, 4.0, n)  # some beyond the 3 s horizon
    cfg = ctl.ControllerConfig(k_d=0.3)
    batch, status = tracking.track(pos, vel, acc, origin, current, v, t, 3.0, cfg)
    assert np.any(status == tracking.TrackStatus.BEYOND_HORIZON)
    for i in range(n):
        one, one_status = tracking.track(pos[i], vel[i], acc[i], origin[i], current[i], v[i],
                                         t[i], 3.0, cfg)
        assert int(one_status) == status[i]
        assert batch.steer[i] == pytest.approx(float(one.steer), abs=1e-14)
        assert batch.accel[i] == pytest.approx(float(one.accel), abs=1e-14)


def test_bad_track_inputs_are_named():
    z = np.zeros(2)
    with pytest.raises(ValueError, match="horizon"):
        tracking.track(z, z, z, WORLD, WORLD, 1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="t_since_plan"):
        tracking.track(z, z, z, WORLD, WORLD, 1.0, -0.5, 3.0)
    with pytest.raises(ValueError, match="kin_vel"):
        tracking.track(z, np.zeros(3), z, WORLD, WORLD, 1.0, 0.0, 3.0)
    with pytest.raises(ValueError, match="current_pose"):
        tracking.track(z, z, z, WORLD, np.zeros(2), 1.0, 0.0, 3.0)
    with pytest.raises(ValueError, match="lookahead_time"):
        tracking.lookahead_point(tracking.ConstantVelocityPlan(speed=1.0), 4.0)


def test_point_tracking_reaches_its_point_on_the_pure_pursuit_arc():
    cfg = ctl.ControllerConfig()
    command = tracking.point_tracking_control(np.array([[10.0, 0.0], [5.0, 5.0]]),
                                              np.array([6.0, 6.0]), 4.0, cfg)
    assert command.steer[0] == 0.0
    # The circle through the origin tangent to the heading and through (5, 5): radius 5.
    assert command.steer[1] == pytest.approx(math.atan(cfg.wheelbase / 5.0))
    np.testing.assert_allclose(command.accel, cfg.k_v * 2.0)
    # Holding that steering for a quarter circle at constant speed ends on the point.
    state = _state(0.0, 0.0, 0.0, 5.0 * math.pi / 2)
    state = vehicle.step(state, command.steer[1], 0.0, 1.0)
    assert (state.x, state.y) == (pytest.approx(5.0), pytest.approx(5.0))
    # The look-ahead point of a plan, and the safe stop on a broken point.
    point, speed = tracking.lookahead_point(tracking.ConstantVelocityPlan(speed=4.0), 1.0)
    np.testing.assert_allclose(point, [4.0, 0.0])
    assert float(speed) == 4.0
    stop = tracking.point_tracking_control(np.array([np.nan, 1.0]), 5.0, 5.0, cfg)
    assert float(stop.steer) == 0.0 and float(stop.accel) == -cfg.stop_decel


class _WorldCurvePlan:
    """A perfect planner's output: the world-fixed reference from t_start on, expressed in the
    ego frame the car had at t_start (``world_pose``), filed under its odometry pose."""

    def __init__(self, curve, t_start, world_pose, odometry_pose):
        self.curve, self.t_start, self.horizon = curve, t_start, 3.0
        self.world_pose = world_pose
        self.origin = odometry_pose

    def kinematics(self, t):
        p, v, a = self.curve(self.t_start + float(t))
        # World -> ego frame of t_start: the same SE(2) carry, from the world "odometry".
        return ctl.to_current_frame(p, v, a, WORLD, self.world_pose)


@pytest.mark.parametrize("latency", [0.0, 0.3])
def test_time_indexed_tracking_with_odometry_cancels_planning_latency(latency):
    """Re-planned at 10 Hz, each plan usable ``latency`` s after its inputs were taken, tracked
    at 20 Hz from the odometry (not the true pose): the car drives exactly as if it tracked the
    world-fixed reference directly, whatever the latency."""
    from cict_jax.control import odometry

    cfg = ctl.ControllerConfig()
    curve = _circle(25.0, 7.0)
    start = _state(0.0, -0.5, 0.05, 5.0)
    direct, _ = _drive(curve, start, 120, cfg)

    state = start
    odo = odometry.init_odometry(state.yaw, state.v)
    made = [_WorldCurvePlan(curve, 0.0, _pose(state), odo.pose)]  # bootstrap plan
    usable = made[0]
    lag = round(latency / DT)
    for k in range(120):
        if k % 2 == 0 and k > 0:  # 10 Hz planning from the sensors of now
            made.append(_WorldCurvePlan(curve, k * DT, _pose(state), odo.pose))
        ready = [p for p in made if round(p.t_start / DT) + lag <= k]
        if ready:
            usable = ready[-1]
        command, status = tracking.track_plan(usable, odo.pose, state.v, k * DT, cfg)
        assert status == tracking.TrackStatus.OK
        state = vehicle.step(state, command.steer, command.accel, DT)
        odo = odometry.update_odometry(odo, state.v, state.yaw, DT)
    np.testing.assert_allclose(_pose(state), _pose(direct), atol=1e-8)
