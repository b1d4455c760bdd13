"""Trajectory labels against closed forms: circles, straight lines, cubics, drive ends."""

import numpy as np
import pytest

from cict_jax import labels


def circle_drive(radius=40.0, speed=10.0, duration=20.0, rate=10.0, theta0=0.3):
    """Counter-clockwise circle around the origin at constant speed."""
    t = np.arange(0.0, duration, 1.0 / rate)
    theta = theta0 + speed / radius * t
    xy = radius * np.stack([np.cos(theta), np.sin(theta)], -1)
    yaw = theta + np.pi / 2
    vel = speed * np.stack([-np.sin(theta), np.cos(theta)], -1)
    acc = -(speed**2 / radius) * np.stack([np.cos(theta), np.sin(theta)], -1)
    return t, xy, yaw, vel, acc


def circle_ego(t, radius, speed):
    w = speed / radius
    pos = np.stack([radius * np.sin(w * t), radius * (1 - np.cos(w * t))], -1)
    vel = speed * np.stack([np.cos(w * t), np.sin(w * t)], -1)
    acc = speed * w * np.stack([-np.sin(w * t), np.cos(w * t)], -1)
    return pos, vel, acc


@pytest.mark.parametrize("given", [False, True])
def test_circle_matches_closed_form(given):
    radius, speed = 40.0, 10.0
    t, xy, yaw, vel, acc = circle_drive(radius, speed)
    kwargs = dict(velocities=vel, accelerations=acc) if given else {}
    out = labels.trajectory_labels(t, xy, yaw, 50, **kwargs)
    pos_ref, vel_ref, acc_ref = circle_ego(out["times"], radius, speed)
    assert out["valid"].all()
    np.testing.assert_allclose(out["times"], np.linspace(0, 3, 31))
    np.testing.assert_allclose(out["positions"], pos_ref, atol=2e-3)
    np.testing.assert_allclose(out["velocities"], vel_ref, atol=5e-3 if given else 2e-2)
    # Centripetal acceleration v^2 / r = 2.5 m/s^2, pointing left (+y) at t = 0.
    np.testing.assert_allclose(out["accelerations"], acc_ref, atol=5e-3 if given else 2e-2)
    assert abs(np.linalg.norm(out["accelerations"][0]) - speed**2 / radius) < 2e-2
    assert out["accelerations"][0, 1] > 2.4


def test_straight_line_10_mps_rotated_world():
    heading = 2.0
    t = np.arange(0, 10, 0.1)
    xy = np.array([100.0, -50.0]) + 10.0 * t[:, None] * [np.cos(heading), np.sin(heading)]
    yaw = np.full_like(t, heading)
    out = labels.trajectory_labels(t, xy, yaw, 10)
    np.testing.assert_allclose(out["positions"][:, 0], 10.0 * out["times"], atol=1e-9)
    np.testing.assert_allclose(out["positions"][:, 1], 0.0, atol=1e-9)
    np.testing.assert_allclose(out["velocities"], np.tile([10.0, 0.0], (31, 1)), atol=1e-8)
    np.testing.assert_allclose(out["accelerations"], 0.0, atol=1e-7)


def test_cubic_in_time_reproduced_exactly_with_nonuniform_times():
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.09, 0.11, 120))
    x = 2.0 + 5.0 * t + 0.4 * t**2 - 0.02 * t**3
    xy = np.stack([x, np.zeros_like(x)], -1)
    vel, acc = labels.smooth_derivatives(t, xy)
    np.testing.assert_allclose(vel[:, 0], 5.0 + 0.8 * t - 0.06 * t**2, atol=1e-7)
    np.testing.assert_allclose(acc[:, 0], 0.8 - 0.12 * t, atol=1e-6)


def test_smoothing_removes_pose_noise():
    t, xy, yaw, vel, acc = circle_drive()
    noisy = xy + np.random.default_rng(1).normal(0, 0.01, xy.shape)
    _, acc_smooth = labels.smooth_derivatives(t, noisy)
    raw = np.diff(noisy, 2, axis=0) / 0.01
    rms = lambda e: np.sqrt(np.mean(np.sum(e**2, axis=-1)))
    # 1 cm pose noise: raw second differences err by ~3.5 m/s^2 RMS, the 1 s cubic fit by ~0.1.
    assert rms(acc_smooth - acc) < 0.2
    assert rms(raw - acc[1:-1]) > 10 * rms(acc_smooth - acc)


def test_padding_past_the_end_of_the_drive():
    t = np.arange(0, 5, 0.1)  # last record at 4.9 s
    xy = np.stack([10 * t, np.zeros_like(t)], -1)
    yaw = np.zeros_like(t)
    out = labels.trajectory_labels(t, xy, yaw, 30)  # t0 = 3.0 s: 1.9 s of future remain
    expected_valid = out["times"] <= 1.9 + 1e-6
    np.testing.assert_array_equal(out["valid"], expected_valid)
    assert out["valid"].sum() == 20
    np.testing.assert_allclose(out["positions"][~out["valid"], 0], 19.0, atol=1e-9)
    last = labels.trajectory_labels(t, xy, yaw, len(t) - 1)
    assert last["valid"].tolist() == [True] + [False] * 30


@pytest.mark.parametrize(
    "times, xy, yaw, match",
    [
        (np.array([0.0, 0.1, 0.1, 0.3]), np.zeros((4, 2)), np.zeros(4), "strictly increasing"),
        (np.array([0.0, 0.2, 0.1, 0.3]), np.zeros((4, 2)), np.zeros(4), "strictly increasing"),
        (np.arange(4.0), np.array([[0, 0], [1, np.nan], [2, 0], [3, 0.0]]), np.zeros(4), "xy"),
        (np.arange(4.0), np.zeros((4, 2)), np.array([0, 0, np.inf, 0.0]), "yaw"),
        (np.arange(4.0), np.zeros((4, 3)), np.zeros(4), r"xy: expected shape \(4, 2\)"),
        (np.arange(4.0), np.zeros((4, 2)), np.zeros(3), "yaw: expected shape"),
        (np.zeros((4, 1)), np.zeros((4, 2)), np.zeros(4), "times: expected shape"),
    ],
)
def test_bad_input_is_named(times, xy, yaw, match):
    with pytest.raises(ValueError, match=match):
        labels.trajectory_labels(times, xy, yaw, 0)


def test_bad_index_and_derivative_shapes():
    t, xy, yaw, vel, acc = circle_drive()
    with pytest.raises(IndexError):
        labels.trajectory_labels(t, xy, yaw, len(t))
    with pytest.raises(ValueError, match="velocities: expected shape"):
        labels.trajectory_labels(t, xy, yaw, 0, velocities=vel[:, :1], accelerations=acc)


def test_future_path_is_30_m_in_ego_frame():
    radius, speed = 40.0, 10.0
    t, xy, yaw, _, _ = circle_drive(radius, speed)
    path = labels.future_path(xy, yaw, 20)
    np.testing.assert_allclose(path[0], [0.0, 0.0], atol=1e-12)
    seg = np.linalg.norm(np.diff(path, axis=0), axis=-1)
    assert abs(seg.sum() - 30.0) < 1e-9
    # Recorded vertices lie on the circle of radius r centred at (0, r) in the ego frame; the
    # cut-off vertex lies on a 1 m chord (sagitta 1 / (8 r) m at most).
    dist = np.linalg.norm(path - [0.0, radius], axis=-1)
    np.testing.assert_allclose(dist[:-1], radius, atol=1e-9)
    assert radius - 1 / (8 * radius) - 1e-9 <= dist[-1] <= radius
    assert np.all(path[1:, 1] > 0)  # a left turn curves to +y
    # Heading change over 30 m of arc on a circle of 40 m: 0.75 rad, to the left.
    assert abs(labels.heading_change(xy, yaw, 20) - 0.75) < 0.03
    assert labels.command_from_heading_change(0.75) == "left"
    assert labels.command_from_heading_change(-0.75) == "right"
    assert labels.command_from_heading_change(0.1) == "follow"


def test_future_path_short_drive_and_standing_still():
    xy = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    path = labels.future_path(xy, np.zeros(3), 0)
    np.testing.assert_array_equal(path, [[0.0, 0.0]])
    xy = np.array([[0.0, 0.0], [5.0, 0.0], [10.0, 0.0]])
    path = labels.future_path(xy, np.full(3, np.pi / 2), 0)  # heading +y: world x is ego -y
    np.testing.assert_allclose(path, [[0, 0], [0, -5], [0, -10]], atol=1e-12)
