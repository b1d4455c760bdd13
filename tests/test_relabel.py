"""Causal relabelling against hand-worked constant-deceleration stops."""

import numpy as np
import pytest

from cict_jax import labels as lb
from cict_jax import potential_map as pm
from cict_jax import relabel

SPEED = 10.0


def straight_labels(speed=SPEED):
    t = np.arange(0.0, 10.0, 0.1)
    xy = np.stack([speed * t, np.zeros_like(t)], -1)
    return lb.trajectory_labels(t, xy, np.zeros_like(t), 0)


def map_with_car(x_centre, path):
    """A stopped 4.5 m x 1.8 m car on the ego lane, drawn as the builders draw obstacles."""
    return pm.render_potential_map(path, obstacle_boxes=np.array([[x_centre, 0.0, 0.0, 4.5, 1.8]]))


def first_obstacle_x(cmap):
    """Independent collision point: lower edge of the nearest obstacle pixel on the y=0 column."""
    col = int(np.floor(pm.ego_to_pixel(np.array([0.0, 0.0]))[1] + 0.5))
    rows = np.nonzero(cmap[:, col] == pm.OBSTACLE)[0]
    return pm.pixel_to_ego(np.array([rows.max(), col]))[0] - pm.RESOLUTION / 2


def test_queue_becomes_constant_deceleration_stop():
    labels = straight_labels()
    cmap = map_with_car(20.0, labels["positions"])
    out, relabelled = relabel.relabel_causal_stop(labels, cmap, deceleration=4.0, margin=1.0)
    assert relabelled
    x_hit = first_obstacle_x(cmap)
    assert 16.5 < x_hit < 17.0  # 20 - 2.25 (half length) - 1.0 (dilation by the half-width)
    s_stop = x_hit - 1.0
    t_brake = (s_stop - SPEED**2 / (2 * 4.0)) / SPEED  # s(t_b) + v^2 / 2d = s_stop
    t = out["times"]
    tau = np.clip(t - t_brake, 0.0, SPEED / 4.0)
    x_ref = np.where(t < t_brake, SPEED * t, SPEED * t_brake + SPEED * tau - 2.0 * tau**2)
    v_ref = np.where(t < t_brake, SPEED, SPEED - 4.0 * tau)
    a_ref = np.where((t >= t_brake) & (tau < SPEED / 4.0), -4.0, 0.0)
    tol = relabel._SAMPLE_STEP + 1e-6  # the collision point is found to a quarter pixel
    np.testing.assert_allclose(out["positions"][:, 0], x_ref, atol=tol)
    np.testing.assert_allclose(out["positions"][:, 1], 0.0, atol=1e-9)
    np.testing.assert_allclose(out["velocities"][:, 0], v_ref, atol=4 * tol)
    np.testing.assert_allclose(out["velocities"][:, 1], 0.0, atol=1e-9)
    np.testing.assert_allclose(out["accelerations"][:, 0], a_ref, atol=1e-9)
    # Stopped before the obstacle, at rest at the end, never inside an obstacle pixel.
    assert out["positions"][-1, 0] < x_hit - 0.9
    assert out["velocities"][-1, 0] == 0.0
    assert relabel.collision_arclength(out["positions"], cmap) is None
    np.testing.assert_array_equal(out["valid"], labels["valid"])
    # The input is left as it was.
    np.testing.assert_allclose(labels["positions"][:, 0], SPEED * labels["times"])


def test_free_road_is_unchanged():
    labels = straight_labels()
    cmap = pm.render_potential_map(labels["positions"])
    out, relabelled = relabel.relabel_causal_stop(labels, cmap)
    assert not relabelled
    for key in labels:
        np.testing.assert_array_equal(out[key], labels[key])


def test_too_late_for_comfort_brakes_from_t0_harder():
    labels = straight_labels()
    cmap = map_with_car(8.0, labels["positions"])
    s_stop = first_obstacle_x(cmap) - 1.0  # ~3.75 m: 10 m/s needs 13.3 m/s^2
    decel = SPEED**2 / (2 * s_stop)
    out, relabelled = relabel.relabel_causal_stop(labels, cmap, max_deceleration=20.0)
    assert relabelled
    t = out["times"]
    tau = np.minimum(t, SPEED / decel)
    np.testing.assert_allclose(out["velocities"][:, 0], SPEED - decel * tau, atol=0.2)
    np.testing.assert_allclose(out["positions"][-1], [s_stop, 0.0], atol=relabel._SAMPLE_STEP)
    braking = t < SPEED / decel - 0.05
    np.testing.assert_allclose(out["accelerations"][braking, 0], -decel, rtol=0.02)
    # Beyond the hardest accepted stop no causal label exists: left unchanged.
    out, relabelled = relabel.relabel_causal_stop(labels, cmap, max_deceleration=10.0)
    assert not relabelled
    np.testing.assert_array_equal(out["positions"], labels["positions"])


def test_curved_approach_stays_on_the_recorded_path():
    radius = 40.0
    t = np.arange(0.0, 10.0, 0.1)
    theta = SPEED / radius * t
    xy = radius * np.stack([np.sin(theta), 1 - np.cos(theta)], -1)  # ego frame at t = 0
    labels = lb.trajectory_labels(t, xy, theta, 0)
    angle = 20.0 / radius  # a car 20 m of arc ahead, aligned with the road
    car = [radius * np.sin(angle), radius * (1 - np.cos(angle)), angle, 4.5, 1.8]
    cmap = pm.render_potential_map(labels["positions"], obstacle_boxes=np.array([car]))
    out, relabelled = relabel.relabel_causal_stop(labels, cmap, deceleration=4.0)
    assert relabelled
    # On the circle (to the sagitta of a 1 m label chord), moving along its tangent.
    dist = np.linalg.norm(out["positions"] - [0.0, radius], axis=-1)
    np.testing.assert_allclose(dist, radius, atol=1 / (8 * radius) + 1e-6)
    speed = np.linalg.norm(out["velocities"], axis=-1)
    moving = speed > 0
    heading = np.arctan2(out["velocities"][moving, 1], out["velocities"][moving, 0])
    phi = np.arctan2(out["positions"][moving, 0], radius - out["positions"][moving, 1])
    np.testing.assert_allclose(heading, phi, atol=0.03)
    # Constant deceleration: speed falls by 4 m/s^2 x 0.1 s between braking samples.
    # Braking lasts 10 / 4 = 2.5 s: 25 steps, all but the two partial ones exactly -0.4 m/s.
    dv = np.diff(speed)
    assert np.all((dv <= 1e-9) & (dv >= -0.4 - 1e-9))
    assert np.sum(np.abs(dv + 0.4) < 1e-9) >= 23
    assert speed[-1] == 0.0
    assert relabel.collision_arclength(out["positions"], cmap) is None


def test_vehicle_inside_an_obstacle_and_bad_input():
    labels = straight_labels()
    cmap = map_with_car(0.0, labels["positions"])
    out, relabelled = relabel.relabel_causal_stop(labels, cmap)
    assert not relabelled
    with pytest.raises(ValueError, match="potential_map: expected shape"):
        relabel.relabel_causal_stop(labels, cmap[:100])
    with pytest.raises(ValueError, match="deceleration"):
        relabel.relabel_causal_stop(labels, cmap, deceleration=0.0)
