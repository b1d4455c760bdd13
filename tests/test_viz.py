import numpy as np
import pytest

from cict_jax import geometry as g
from cict_jax import potential_map as pm
from cict_jax import viz

CAM = g.carla_camera()


def test_overlay_mask_blends_only_inside():
    img = np.full((128, 256, 3), 100, np.uint8)
    mask = np.zeros((128, 256), np.uint8)
    mask[70:, 100:150] = 255
    out = viz.overlay_mask(img, mask, (255, 0, 0), alpha=0.5)
    np.testing.assert_array_equal(out[0, 0], [100, 100, 100])
    np.testing.assert_array_equal(out[100, 120], [178, 50, 50])
    with pytest.raises(ValueError, match="mask"):
        viz.overlay_mask(img, mask[:10])


def test_lidar_point_lands_on_its_projection():
    img = np.zeros((128, 256, 3), np.uint8)
    pts = np.array([[10.0, 1.0, 0.5, 0.3], [-5.0, 0.0, 0.0, 0.3]])
    out = viz.draw_lidar_on_image(img, pts, CAM)
    (uv,), _ = g.project_points(CAM, pts[:1, :3])
    assert out[int(round(uv[1])), int(round(uv[0]))].any()
    assert np.count_nonzero(out.any(-1)) == 1  # the point behind is not drawn


def test_trajectory_on_map_and_image():
    traj = np.stack([np.linspace(0, 20, 21), np.linspace(0, 5, 21)], 1)
    cmap = np.full((pm.MAP_HEIGHT, pm.MAP_WIDTH), 127, np.uint8)
    rgb = viz.potential_map_rgb(cmap)
    out = viz.draw_trajectory_on_map(rgb, traj)
    r, c = pm.ego_to_pixel(traj[10])
    # Flipped picture: the ego's left (y > 0) is on the left.
    assert out[int(round(r)), int(round(pm.MAP_WIDTH - 1 - c)), 0] == 255
    assert out[int(round(r)), int(round(c)), 0] == 127
    img = viz.draw_trajectory_on_image(np.zeros((128, 256, 3), np.uint8), traj, CAM)
    uv = g.ground_to_image(CAM, traj[10:11])[0][0]
    assert img[int(round(uv[1])), int(round(uv[0])), 0] > 100


def test_compose_panel_layout():
    a = np.zeros((128, 256, 3), np.uint8)
    b = np.zeros((200, 400), np.uint8)
    panel = viz.compose_panel([("camera", a), ("map", b), ("route", a)], columns=2,
                              cell_height=100)
    assert panel.dtype == np.uint8 and panel.ndim == 3
    assert panel.shape[0] == 2 * (100 + 18) + 4
    assert panel.shape[1] == 200 + 4 + 200
    with pytest.raises(ValueError, match="at least one"):
        viz.compose_panel([])
