import numpy as np
import pytest

from cict_jax import geometry as g
from cict_jax.sim.camera import Lighting, render_camera
from cict_jax.sim.scene import KIND_CAR, GroundTexture, Scene

CAM = g.carla_camera()
GREY = (100, 100, 100)


def texture_with_stripe(stripe_x=8.0):
    """A 200 m x 100 m grey ground (0.1 m/px, origin (-50, -50)) with a red band at world
    x in [stripe_x - 0.5, stripe_x + 0.5]."""
    img = np.zeros((1000, 2000, 3), np.uint8)
    img[:] = GREY
    xs = -50 + np.arange(2000) * 0.1
    img[:, np.abs(xs - stripe_x) <= 0.5] = (220, 0, 0)
    return GroundTexture(img, (-50.0, -50.0), 0.1)


def scene(boxes=(), colors=(), ground=None):
    boxes = np.asarray(boxes, np.float64).reshape(-1, 7)
    colors = np.asarray(colors, np.uint8).reshape(-1, 3)
    return Scene(ground or texture_with_stripe(), boxes, colors,
                 np.full(len(boxes), KIND_CAR, np.int32))


NO_HAZE = Lighting(haze_distance=1e9)


def test_ground_stripe_appears_at_the_projected_row():
    img = render_camera(scene(), np.zeros(3), CAM, lighting=NO_HAZE)
    assert img.shape == (128, 256, 3) and img.dtype == np.uint8
    col = img[:, 128].astype(int)
    red_rows = np.flatnonzero((col[:, 0] > 150) & (col[:, 1] < 60))
    v_near = g.ground_to_image(CAM, np.array([[7.5, 0.0]]))[0][0, 1]
    v_far = g.ground_to_image(CAM, np.array([[8.5, 0.0]]))[0][0, 1]
    assert len(red_rows) >= 2
    assert red_rows.min() >= np.floor(v_far) and red_rows.max() <= np.ceil(v_near)
    # Nearer than the stripe: the texture's grey.
    v_ground = int(g.ground_to_image(CAM, np.array([[5.0, 0.0]]))[0][0, 1])
    np.testing.assert_allclose(img[v_ground, 128], GREY, atol=1)


def test_pose_moves_the_ground():
    # Driving 3 m towards the stripe brings it to where a stripe at 5 m would be seen.
    a = render_camera(scene(), np.array([3.0, 0.0, 0.0]), CAM, lighting=NO_HAZE)
    b = render_camera(scene(ground=texture_with_stripe(5.0)), np.zeros(3), CAM, lighting=NO_HAZE)
    assert np.abs(a.astype(int) - b.astype(int)).max() <= 2


def test_sky_above_the_horizon_and_box_in_view():
    light = Lighting()
    box = [15.0, 0.0, 0.0, 0.0, 4.0, 2.0, 1.5]
    img = render_camera(scene([box], [(0, 0, 200)]), np.zeros(3), CAM, lighting=light)
    # Sky at the top corners (rows above the horizon v = 64).
    np.testing.assert_allclose(img[0, 0], img[0, 255], atol=1)
    assert img[0, 0, 2] > img[0, 0, 0]  # blue-ish
    # The centre of the box's rear face (the face towards us) is blue and shaded.
    (uv,), _ = g.project_points(CAM, np.array([[13.0, 0.0, 0.75]]))
    px = img[int(round(uv[1])), int(round(uv[0]))].astype(int)
    assert px[2] > 80 and px[0] < 60 and px[1] < 60
    # The box's silhouette is where its corners project.
    corners = g.box_corners(np.array([box]))[0]
    uv_c, _ = g.project_points(CAM, corners)
    u0, u1 = uv_c[:, 0].min(), uv_c[:, 0].max()
    row = img[int(round(uv[1]))].astype(int)
    blue = np.flatnonzero((row[:, 2] > 80) & (row[:, 0] < 60))
    assert abs(blue.min() - u0) <= 1.5 and abs(blue.max() - u1) <= 1.5


def test_near_box_occludes_far_box():
    near = [10.0, 0.0, 0.0, 0.0, 2.0, 2.0, 2.0]
    far = [30.0, 0.0, 0.0, 0.0, 4.0, 6.0, 6.0]
    for order in ((near, far), (far, near)):
        colors = [(200, 0, 0), (0, 200, 0)] if order[0] is near else [(0, 200, 0), (200, 0, 0)]
        img = render_camera(scene(order, colors), np.zeros(3), CAM)
        (uv,), _ = g.project_points(CAM, np.array([[9.0, 0.0, 1.0]]))
        px = img[int(round(uv[1])), int(round(uv[0]))]
        assert px[0] > px[1], order  # red (near) wins regardless of list order


def test_ego_box_and_boxes_behind_are_not_drawn_and_near_plane_clips():
    base = render_camera(scene(), np.zeros(3), CAM)
    ego = [1.3, 0.0, 0.0, 0.0, 4.5, 1.9, 1.5]
    behind = [-10.0, 0.0, 0.0, 0.0, 4.5, 1.9, 1.5]
    img = render_camera(scene([ego, behind], [(255, 0, 0), (255, 0, 0)]), np.zeros(3), CAM)
    np.testing.assert_array_equal(img, base)
    # A wall beside the car, from behind the camera to 20 m ahead, fills the left edge.
    wall = [5.0, 4.0, 0.0, 0.0, 30.0, 1.0, 5.0]
    img = render_camera(scene([wall], [(0, 200, 0)]), np.zeros(3), CAM)
    assert img[100, 0, 1] > 100 and img[100, 0, 0] < 60
    assert img[100, 255, 1] < 150  # not on the right


def test_lighting_randomisation_is_seeded():
    sc = scene([[15.0, 0.0, 0.0, 0.3, 4.0, 2.0, 1.5]], [(0, 0, 200)])
    a = render_camera(sc, np.zeros(3), CAM, np.random.default_rng(1))
    b = render_camera(sc, np.zeros(3), CAM, np.random.default_rng(1))
    c = render_camera(sc, np.zeros(3), CAM, np.random.default_rng(2))
    np.testing.assert_array_equal(a, b)
    assert np.abs(a.astype(int) - c.astype(int)).mean() > 2


def test_other_image_sizes_and_bad_pose():
    small = g.carla_camera(64, 128)
    assert render_camera(scene(), np.zeros(3), small).shape == (64, 128, 3)
    with pytest.raises(ValueError, match="ego_pose"):
        render_camera(scene(), np.zeros(4), CAM)
