import math

import cv2
import numpy as np
import pytest

from cict_jax import geometry as g
from cict_jax import potential_map as pm


def test_world_to_ego_hand_worked():
    pose = np.array([10.0, 5.0, math.pi / 2])  # at (10, 5) heading north
    pts = np.array([[10.0, 7.0], [9.0, 5.0], [10.0, 4.0]])
    np.testing.assert_allclose(g.world_to_ego(pts, pose), [[2, 0], [0, 1], [-1, 0]], atol=1e-12)
    pts3 = np.array([[10.0, 7.0, 1.5]])
    np.testing.assert_allclose(g.world_to_ego(pts3, pose), [[2, 0, 1.5]], atol=1e-12)


def test_world_ego_round_trip_and_matrices():
    rng = np.random.default_rng(0)
    pose = np.array([3.0, -7.0, 2.3])
    pts = rng.normal(size=(20, 2)) * 30
    ego = g.world_to_ego(pts, pose)
    np.testing.assert_allclose(g.ego_to_world(ego, pose), pts, atol=1e-10)
    homog = np.concatenate([pts, np.ones((20, 1))], 1)
    np.testing.assert_allclose((homog @ g.world_to_ego_matrix(pose).T)[:, :2], ego, atol=1e-10)
    np.testing.assert_allclose(g.pose_matrix(pose) @ g.world_to_ego_matrix(pose), np.eye(3),
                               atol=1e-12)


def test_compose_and_relative_pose_are_inverse():
    a = np.array([1.0, 2.0, 0.7])
    b = np.array([-4.0, 3.0, -2.9])
    rel = g.relative_pose(a, b)
    np.testing.assert_allclose(g.compose_poses(a, rel), b, atol=1e-12)
    # Hand-worked: b one metre ahead of a heading east is (1, 0, 0) in a's frame.
    np.testing.assert_allclose(g.relative_pose([0, 0, 0], [1, 0, 0]), [1, 0, 0])
    np.testing.assert_allclose(g.relative_pose([0, 0, math.pi / 2], [0, 2, math.pi]),
                               [2, 0, math.pi / 2], atol=1e-12)


def test_wrap_angle():
    np.testing.assert_allclose(g.wrap_angle([math.pi, -math.pi, 3 * math.pi / 2, 0.1]),
                               [-math.pi, -math.pi, -math.pi / 2, 0.1])


def test_box_corners_and_footprints():
    boxes = np.array([[1.0, 2.0, 0.5, math.pi / 2, 4.0, 2.0, 1.5]])
    c = g.box_corners(boxes)[0]
    # Front-left of a box heading north: 2 m north, 1 m west of the centre.
    np.testing.assert_allclose(c[0], [0.0, 4.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(c[6], [2.0, 0.0, 2.0], atol=1e-12)  # top rear-right
    inside = g.points_in_footprints(np.array([[1.0, 3.9], [1.9, 2.0], [2.1, 2.0]]), boxes)
    assert inside[:, 0].tolist() == [True, True, False]


def test_boxes_world_to_ego():
    pose = np.array([10.0, 0.0, math.pi])
    boxes = np.array([[5.0, 1.0, 0.0, math.pi, 4.0, 2.0, 1.5]])
    ego = g.boxes_world_to_ego(boxes, pose)
    np.testing.assert_allclose(ego[0, :4], [5.0, -1.0, 0.0, 0.0], atol=1e-12)


def test_carla_camera_intrinsics_and_position():
    cam = g.carla_camera()
    f = 256 / (2 * math.tan(math.radians(60)))
    np.testing.assert_allclose(cam.K, [[f, 0, 128], [0, f, 64], [0, 0, 1]])
    np.testing.assert_allclose(cam.position_ego, [0.5, 0.0, 2.5])
    assert cam.image_shape == (128, 256)
    # A point straight ahead at camera height lands on the principal point.
    uv, depth = g.project_points(cam, np.array([[10.5, 0.0, 2.5]]))
    np.testing.assert_allclose(uv, [[128, 64]])
    np.testing.assert_allclose(depth, [10.0])
    # Left of the car is left in the image; the ground is below the horizon.
    uv, _ = g.project_points(cam, np.array([[10.5, 2.0, 0.0]]))
    assert uv[0, 0] < 128 and uv[0, 1] > 64


def test_project_points_matches_opencv():
    rng = np.random.default_rng(1)
    cam = g.carla_camera()
    pts = np.stack([rng.uniform(1, 60, 50), rng.uniform(-20, 20, 50), rng.uniform(0, 5, 50)], 1)
    uv, depth = g.project_points(cam, pts)
    rvec, _ = cv2.Rodrigues(cam.R)
    ref, _ = cv2.projectPoints(pts, rvec, cam.t, cam.K, None)
    np.testing.assert_allclose(uv, ref[:, 0], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(depth, pts[:, 0] - 0.5)


def test_project_points_matches_opencv_for_a_pitched_camera():
    pitch = math.radians(8.0)  # looking down
    rx = np.array([[1, 0, 0], [0, math.cos(pitch), -math.sin(pitch)],
                   [0, math.sin(pitch), math.cos(pitch)]])
    base = g.carla_camera()
    r = rx @ g.EGO_TO_CAMERA_AXES
    cam = g.Camera(base.K, r, -r @ np.array([1.2, 0.3, 1.6]), 128, 256)
    pts = np.array([[5.0, 1.0, 0.0], [20.0, -3.0, 1.0], [8.0, 0.0, 2.0]])
    uv, _ = g.project_points(cam, pts)
    ref, _ = cv2.projectPoints(pts, cv2.Rodrigues(cam.R)[0], cam.t, cam.K, None)
    np.testing.assert_allclose(uv, ref[:, 0], atol=1e-9)
    # Ground homography agrees with full projection for z = 0 points.
    uv_h, _ = g.ground_to_image(cam, pts[:1, :2])
    np.testing.assert_allclose(uv_h, uv[:1], atol=1e-9)


def test_ground_image_round_trip_and_horizon():
    cam = g.carla_camera()
    rng = np.random.default_rng(2)
    xy = np.stack([rng.uniform(3.5, 40, 100), rng.uniform(-10, 10, 100)], 1)
    uv, depth = g.ground_to_image(cam, xy)
    assert np.all(depth > 0)
    back, valid = g.image_to_ground(cam, uv)
    assert valid.all()
    np.testing.assert_allclose(back, xy, atol=1e-9)
    # Rows at or above the horizon (v <= cy for a level camera) never reach the ground.
    _, valid = g.image_to_ground(cam, np.array([[100.0, 64.0], [10.0, 20.0], [10.0, 64.5]]))
    assert valid.tolist() == [False, False, True]


def test_map_to_image_homography_agrees_with_pixel_to_ego():
    cam = g.carla_camera()
    rc = np.array([[150.0, 200.0], [10.0, 37.0], [199.0, 399.0]])
    ego = pm.pixel_to_ego(rc)
    uv_direct, _ = g.ground_to_image(cam, ego)
    uv_h, _ = g.apply_homography(pm.map_to_image_homography(cam), rc[:, ::-1])
    np.testing.assert_allclose(uv_h, uv_direct, atol=1e-9)
    back, _ = g.apply_homography(pm.image_to_map_homography(cam), uv_h)
    np.testing.assert_allclose(back, rc[:, ::-1], atol=1e-8)


def test_clip_polygon_near():
    quad = np.array([[0, 0, -1.0], [1, 0, -1.0], [1, 0, 1.0], [0, 0, 1.0]])
    clipped = g.clip_polygon_near(quad, near=0.5)
    assert len(clipped) == 4
    assert np.all(clipped[:, 2] >= 0.5 - 1e-12)
    np.testing.assert_allclose(sorted(clipped[:, 2]), [0.5, 0.5, 1.0, 1.0])
    assert len(g.clip_polygon_near(quad[:2], near=0.5)) == 0
    np.testing.assert_array_equal(g.clip_polygon_near(quad + [0, 0, 5]), quad + [0, 0, 5])


def test_resized_camera_scales_projection():
    cam = g.carla_camera()
    big = cam.resized(256, 512)
    pts = np.array([[10.0, 1.0, 0.0], [30.0, -4.0, 1.0]])
    uv, _ = g.project_points(cam, pts)
    uv2, _ = g.project_points(big, pts)
    np.testing.assert_allclose(uv2, (uv + 0.5) * 2 - 0.5, atol=1e-9)


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="pose"):
        g.world_to_ego(np.zeros((3, 2)), np.array([0.0, 0.0]))
    with pytest.raises(ValueError, match="pose"):
        g.world_to_ego(np.zeros((3, 2)), np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match="points"):
        g.world_to_ego(np.zeros((3, 4)), np.zeros(3))
    with pytest.raises(ValueError, match="points_ego"):
        g.project_points(g.carla_camera(), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="Camera.K"):
        g.Camera(np.eye(2), np.eye(3), np.zeros(3), 10, 10)
    with pytest.raises(ValueError, match="rotation"):
        g.Camera(np.eye(3), 2 * np.eye(3), np.zeros(3), 10, 10)
    with pytest.raises(ValueError, match="boxes"):
        g.boxes_world_to_ego(np.zeros((2, 5)), np.zeros(3))
