"""The potential-map grid, its encoding, LiDAR obstacles, and both IPM paths
(cict_jax.potential_map)."""

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cict_jax import geometry as g
from cict_jax import potential_map as pm

H, W = pm.MAP_HEIGHT, pm.MAP_WIDTH
CAM = g.carla_camera()


def pitched_camera():
    """A KITTI-like rig: 1.65 m high, 1.3 m ahead, 0.5 m left, pitched 3 deg down, rolled
    0.5 deg, narrower field of view (f = 150 px at 256 wide), off-centre principal point."""
    pitch, roll = np.radians(3.0), np.radians(0.5)
    c, s = np.cos(pitch), np.sin(pitch)
    rx = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    rz = np.array([[np.cos(roll), -np.sin(roll), 0], [np.sin(roll), np.cos(roll), 0], [0, 0, 1]])
    r = rz @ rx @ g.EGO_TO_CAMERA_AXES
    k = np.array([[150.0, 0, 131.0], [0, 150.0, 60.0], [0, 0, 1]])
    return g.Camera(k, r, -r @ np.array([1.3, 0.5, 1.65]), 128, 256)


@pytest.fixture(scope="module")
def grid4():
    return pm.make_ipm_grid(CAM, 4)


@pytest.fixture(scope="module")
def grid1():
    return pm.make_ipm_grid(CAM, 1)


def smooth_mask(seed=0):
    rng = np.random.default_rng(seed)
    m = cv2.GaussianBlur(rng.random((128, 256)).astype(np.float32), (0, 0), 2.0)
    return (m - m.min()) / (m.max() - m.min())


# ------------------------------------------------------------------ grid conventions (lead's)


def test_ego_pixel_hand_worked_and_round_trip():
    # Row 199 holds x in [0, 0.125); column 200 holds y in [0, 0.125).
    np.testing.assert_allclose(pm.ego_to_pixel([0.0625, 0.0625]), [199.0, 200.0])
    np.testing.assert_allclose(pm.ego_to_pixel([24.9375, -24.9375]), [0.0, 0.0])
    np.testing.assert_allclose(pm.pixel_to_ego([0.0, 399.0]), [24.9375, 24.9375])
    xy = np.random.default_rng(0).uniform(-25, 25, (50, 2))
    np.testing.assert_allclose(pm.pixel_to_ego(pm.ego_to_pixel(xy)), xy, atol=1e-12)
    centres = pm.pixel_centres_ego()
    np.testing.assert_allclose(centres[199, 200], [0.0625, 0.0625])


def test_rasterize_points_and_boxes_hand_worked():
    mask = pm.rasterize_points(np.array([[0.0625, 0.0625], [10.0, -3.0], [30.0, 0.0]]))
    assert mask.sum() == 2 and mask[199, 200]
    r, c = np.floor(pm.ego_to_pixel([10.0, -3.0]) + 0.5).astype(int)
    assert mask[r, c]
    boxes = pm.rasterize_boxes(np.array([[10.0, 0.0, 0.0, 4.0, 2.0]]))
    rows, cols = np.nonzero(boxes)
    # 4 m x 2 m at 8 px/m: about 32 rows x 16 columns around (row 119.5, col 199.5).
    assert 31 <= rows.max() - rows.min() + 1 <= 34 and 15 <= cols.max() - cols.min() + 1 <= 18
    assert abs(rows.mean() - 119.5) < 1 and abs(cols.mean() - 199.5) < 1


# ------------------------------------------------------------------ LiDAR obstacles and fusion


def lidar_like_points(seed=0):
    rng = np.random.default_rng(seed)
    ground = np.stack([rng.uniform(0, 25, 3000), rng.uniform(-25, 25, 3000),
                       rng.normal(0, 0.02, 3000), rng.random(3000)], 1)
    above = np.stack([rng.uniform(2, 30, 40), rng.uniform(-20, 20, 40),
                      rng.uniform(0.3, 2.0, 40), rng.random(40)], 1)
    return ground, above


def test_ground_returns_are_not_obstacles():
    ground, _ = lidar_like_points()
    assert not pm.obstacle_mask_from_lidar(ground).any()


def test_potential_map_zero_exactly_at_dilated_lidar_obstacles():
    ground, above = lidar_like_points()
    points = np.concatenate([ground, above]).astype(np.float32)
    mask = np.zeros((128, 256), np.uint8)
    mask[70:, 100:156] = 255
    cmap = pm.potential_map_from_sensors(mask, points, CAM)
    assert cmap.dtype == np.uint8 and cmap.shape == (H, W)
    values = np.unique(cmap)
    assert np.all((values == 0) | ((values >= 127) & (values <= 255)))
    assert values.max() == 255  # the intention reaches the map
    # Independent: pixel distance from each map pixel to the nearest obstacle-return pixel.
    rc = np.floor(pm.ego_to_pixel(above[:, :2]) + 0.5).astype(int)
    inside = (rc[:, 0] >= 0) & (rc[:, 0] < H) & (rc[:, 1] >= 0) & (rc[:, 1] < W)
    hits = np.ones((H, W), np.uint8)
    hits[rc[inside, 0], rc[inside, 1]] = 0
    dist = cv2.distanceTransform(hits, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    radius = round(pm.VEHICLE_HALF_WIDTH * pm.PIXELS_PER_METRE)
    assert np.all(cmap[rc[inside, 0], rc[inside, 1]] == 0)
    assert np.all(cmap[dist <= radius - 1] == 0)
    assert np.all(cmap[dist > radius + 1] >= 127)
    # And exactly: the zero set is the dilated raster of the above-ground returns.
    np.testing.assert_array_equal(cmap == 0, pm.obstacle_mask_from_lidar(points))


def test_obstacle_height_band():
    pts = np.array([[10.0, 0.0, 0.1, 0.5], [10.0, 5.0, 1.0, 0.5], [10.0, -5.0, 4.0, 0.5]])
    xy = pm.obstacle_points(pts, min_height=0.2, max_height=3.0)
    np.testing.assert_allclose(xy, [[10.0, 5.0]])
    assert len(pm.obstacle_points(pts)) == 2


def test_smooth_and_fuse_jnp_match_numpy():
    goal = np.zeros((H, W), np.float32)
    goal[50:150, 190:210] = 1.0
    goal[20, 300] = 1.0
    np.testing.assert_allclose(pm.smooth_jnp(goal), pm.smooth(goal), atol=1e-5)
    obstacles = np.zeros((H, W), bool)
    obstacles[100:120, 180:200] = True
    ref = pm.fuse(goal, obstacles).astype(np.float32)
    out = np.asarray(jax.jit(pm.fuse_jnp)(goal, obstacles))
    assert np.max(np.abs(out - ref)) <= 0.5 + 1e-4
    assert np.all(out[obstacles] == 0)
    np.testing.assert_allclose(pm.gaussian_kernel_1d(2.0).sum(), 1.0, rtol=1e-6)


# ------------------------------------------------------------------ IPM


def bilinear_reference(image, u, v):
    """Zero-border bilinear sampling, written independently of pm.make_ipm_grid."""
    h, w = image.shape
    padded = np.zeros((h + 2, w + 2), np.float64)
    padded[1:-1, 1:-1] = image
    u = np.clip(u + 1, -1, w + 2)
    v = np.clip(v + 1, -1, h + 2)
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    out = np.zeros(u.shape)
    for du in (0, 1):
        for dv in (0, 1):
            uu, vv = u0 + du, v0 + dv
            wgt = (1 - np.abs(u - uu)) * (1 - np.abs(v - vv))
            ok = (uu >= 0) & (uu < w + 2) & (vv >= 0) & (vv < h + 2)
            out[ok] += wgt[ok] * padded[vv[ok], uu[ok]]
    return out


@pytest.mark.parametrize("camera", [CAM, pitched_camera()], ids=["carla", "pitched"])
def test_ipm_opencv_point_sampling_matches_reference(camera):
    mask = smooth_mask(0)
    out = pm.ipm_opencv(mask, camera, supersample=1)
    uv, depth = g.ground_to_image(camera, pm.pixel_centres_ego())
    ref = bilinear_reference(mask, uv[..., 0], uv[..., 1]) * (depth > g.NEAR_PLANE)
    # OpenCV quantises interpolation weights to 1/32.
    assert np.max(np.abs(out - ref)) < 1.5 / 32
    assert np.mean(np.abs(out - ref)) < 2e-3


@pytest.mark.parametrize("supersample", [1, 4])
def test_ipm_jnp_equals_opencv(supersample, grid1, grid4):
    grid = grid1 if supersample == 1 else grid4
    mask = smooth_mask(1)
    ref = pm.ipm_opencv(mask, CAM, supersample=supersample)
    out = np.asarray(pm.ipm_jnp(jnp.asarray(mask), grid))
    assert np.max(np.abs(out - ref)) < 1.5 / 32
    assert np.mean(np.abs(out - ref)) < 1e-3
    binary = (mask > 0.5).astype(np.float32)
    ref_b = pm.ipm_opencv(binary, CAM, supersample=supersample)
    out_b = np.asarray(pm.ipm_jnp(binary, grid))
    assert np.max(np.abs(out_b - ref_b)) < 1.5 / 32


@pytest.mark.parametrize("supersample", [1, 4])
def test_ipm_returns_ground_points_to_their_place(supersample, grid1, grid4):
    """Each map pixel samples the image where its own ground point appears: IPM of the
    images u and v, sent back to the ground, lands on the pixel within 0.5 px / 0.1 m."""
    grid = grid1 if supersample == 1 else grid4
    v_img, u_img = np.mgrid[0:128, 0:256].astype(np.float32)
    for path in ("opencv", "jnp"):
        if path == "opencv":
            u_map = pm.ipm_opencv(u_img / 256, CAM, supersample=supersample) * 256
            v_map = pm.ipm_opencv(v_img / 128, CAM, supersample=supersample) * 128
        else:
            u_map = np.asarray(pm.ipm_jnp(u_img / 256, grid)) * 256
            v_map = np.asarray(pm.ipm_jnp(v_img / 128, grid)) * 128
        centres = pm.pixel_centres_ego()
        # Map pixels whose whole area (all sub-samples and their bilinear taps) sees the image.
        rows, cols = np.mgrid[0:H, 0:W].astype(np.float64)
        interior = np.ones((H, W), bool)
        for dr in (-0.5, 0.5):
            for dc in (-0.5, 0.5):
                uv_c, depth = g.ground_to_image(CAM, pm.pixel_to_ego(np.stack(
                    [rows + dr, cols + dc], -1)))
                interior &= ((depth > 1.0) & (uv_c[..., 0] > 1) & (uv_c[..., 0] < 254)
                             & (uv_c[..., 1] > 1) & (uv_c[..., 1] < 126))
        assert interior.sum() > 20000
        uv = np.stack([u_map, v_map], -1)[interior]
        xy, valid = g.image_to_ground(CAM, uv)
        assert valid.all()
        err_m = np.linalg.norm(xy - centres[interior], axis=-1)
        err_px = np.linalg.norm(pm.ego_to_pixel(xy) - pm.ego_to_pixel(centres[interior]), axis=-1)
        tol = 0.01 if supersample == 1 else 0.05  # OpenCV's 1/32 weights; sub-pixel averaging
        assert err_px.max() < 0.5 and err_m.max() < 0.1, (path, err_px.max(), err_m.max())
        assert np.median(err_px) < tol + 0.05


def test_ipm_jnp_equals_opencv_for_a_pitched_camera():
    camera = pitched_camera()
    grid = pm.make_ipm_grid(camera, 2)
    mask = smooth_mask(4)
    ref = pm.ipm_opencv(mask, camera, supersample=2)
    out = np.asarray(pm.ipm_jnp(mask, grid))
    assert ref.max() > 0.3
    assert np.max(np.abs(out - ref)) < 1.5 / 32 and np.mean(np.abs(out - ref)) < 1e-3


def test_ipm_jnp_jit_equals_eager_and_vmaps(grid4):
    masks = np.stack([smooth_mask(2), smooth_mask(3)])
    eager = np.asarray(pm.ipm_jnp(masks[0], grid4))
    jitted = np.asarray(jax.jit(pm.ipm_jnp)(masks[0], grid4))
    np.testing.assert_allclose(jitted, eager, atol=1e-6)
    batched = np.asarray(jax.vmap(pm.ipm_jnp, in_axes=(0, None))(masks, grid4))
    np.testing.assert_allclose(batched[1], np.asarray(pm.ipm_jnp(masks[1], grid4)), atol=1e-6)
    # (H, W, 1) masks are accepted.
    np.testing.assert_allclose(np.asarray(pm.ipm_jnp(masks[0][..., None], grid4)), eager)


def test_ipm_gradient_nonzero_exactly_where_the_image_projects_into_the_map(grid4):
    weights = jnp.ones((H, W))
    grad = np.asarray(jax.grad(lambda m: jnp.sum(pm.ipm_jnp(m, grid4) * weights))(
        jnp.zeros((128, 256))))
    # Geometric reference: the ground points of each pixel's corners (+-1 px).
    centres = g.pixel_centres(128, 256)
    inside_all = np.ones((128, 256), bool)
    inside_any = np.zeros((128, 256), bool)
    for du in (-1.0, 1.0):
        for dv in (-1.0, 1.0):
            xy, valid = g.image_to_ground(CAM, centres + [du, dv])
            rc = pm.ego_to_pixel(xy)
            inside = (valid & (rc[..., 0] >= -0.5) & (rc[..., 0] <= H - 0.5)
                      & (rc[..., 1] >= -0.5) & (rc[..., 1] <= W - 0.5))
            inside_all &= inside
            inside_any |= inside
    assert inside_all.sum() > 5000
    assert np.all(grad[inside_all] > 0)
    assert np.all(grad[~inside_any] == 0)
    # Above the horizon (the sky) never influences the map.
    assert np.all(grad[:64] == 0)
    # Pixel by pixel against OpenCV, on the boundary band and elsewhere.
    rng = np.random.default_rng(0)
    band = np.argwhere(inside_any & ~inside_all)
    picks = np.concatenate([band[rng.choice(len(band), 25, replace=False)],
                            np.stack([rng.integers(0, 128, 25), rng.integers(0, 256, 25)], 1)])
    for r, c in picks:
        probe = np.zeros((128, 256), np.float32)
        probe[r, c] = 1.0
        response = pm.ipm_opencv(probe, CAM).max()
        if grad[r, c] == 0:
            assert response == 0, (r, c)
        elif grad[r, c] > 0.2:  # OpenCV rounds tiny bilinear weights to 0
            assert response > 0, (r, c)


def test_potential_map_jnp_matches_numpy_and_is_differentiable(grid4):
    intention = np.full((128, 256), -1.0, np.float32)
    intention[70:, 110:146] = 1.0
    points = np.array([[12.0, 0.0, 1.0, 0.5], [20.0, 5.0, 0.1, 0.5]], np.float32)
    obstacles = pm.obstacle_mask_from_lidar(points)
    ref = pm.potential_map_from_sensors(((intention + 1) * 127.5).astype(np.uint8), points, CAM)
    fn = jax.jit(pm.potential_map_jnp)
    out = np.asarray(fn(intention, obstacles, grid4))
    assert out.min() >= -1.0 and out.max() <= 1.0
    np.testing.assert_allclose((out + 1) * 127.5, ref, atol=1.0)
    grad = jax.grad(lambda i: jnp.sum(fn(i, obstacles, grid4)))(jnp.asarray(intention))
    assert np.abs(np.asarray(grad)).sum() > 0
    assert np.all(np.asarray(grad)[:64] == 0)
    # Saturated pixels (the intention's interior, C = 255) still pass gradient to I.
    g = np.asarray(grad)
    interior = np.zeros((128, 256), bool)
    interior[90:120, 120:136] = True
    assert np.all(g[interior] != 0)
    # A batch (leading axis on both inputs) equals the per-sample maps.
    batch = jax.jit(pm.potential_map_jnp)(
        jnp.stack([intention, -intention])[..., None], jnp.stack([obstacles, obstacles]), grid4)
    assert batch.shape == (2, H, W)
    np.testing.assert_allclose(np.asarray(batch[0]), out, atol=1e-6)
    np.testing.assert_allclose(np.asarray(batch[1]), np.asarray(fn(-intention, obstacles, grid4)),
                               atol=1e-6)


def test_parity_scatter_path_agrees_in_the_near_field():
    mask = np.zeros((128, 256), np.uint8)
    mask[80:, 100:156] = 255
    scatter = pm.ipm_scatter_parity(mask, CAM)
    bilinear = pm.ipm_opencv(mask, CAM) > 0.5
    near = np.zeros((H, W), bool)
    # x < 5.2 m: one image row spans less than a map row there, so scattering leaves no gaps.
    near[158:, :] = True
    inter = (scatter.astype(bool) & bilinear & near).sum()
    union = ((scatter.astype(bool) | bilinear) & near).sum()
    assert union > 300 and inter / union > 0.9, (inter, union)


def test_bad_inputs_raise_clear_errors(grid1):
    points = np.zeros((5, 4), np.float32)
    good = np.zeros((128, 256), np.uint8)
    with pytest.raises(ValueError, match=r"intention_mask: expected shape \(128, 256\)"):
        pm.potential_map_from_sensors(np.zeros((64, 128), np.uint8), points, CAM)
    with pytest.raises(ValueError, match="one channel"):
        pm.potential_map_from_sensors(np.zeros((128, 256, 3), np.uint8), points, CAM)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        pm.potential_map_from_sensors(np.full((128, 256), 2.0, np.float32), points, CAM)
    bad = points.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"rows \[2\]"):
        pm.potential_map_from_sensors(good, bad, CAM)
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        pm.potential_map_from_sensors(good, np.zeros((5, 2)), CAM)
    with pytest.raises(ValueError, match="mask: expected shape"):
        pm.ipm_jnp(jnp.zeros((128, 256, 3)), grid1)
    with pytest.raises(ValueError, match=r"intention: expected shape \(128, 256\)"):
        pm.potential_map_jnp(jnp.zeros((128, 256, 3)), jnp.zeros((H, W), bool), grid1)
    with pytest.raises(ValueError, match="obstacles: expected shape"):
        pm.potential_map_jnp(jnp.zeros((128, 256)), jnp.zeros((H, W, 1), bool), grid1)
    with pytest.raises(ValueError, match="fuse_jnp"):
        pm.fuse_jnp(jnp.zeros((10, 10)), jnp.zeros((H, W), bool))
    with pytest.raises(ValueError, match="supersample"):
        pm.make_ipm_grid(CAM, 0)


def test_clip_straight_through_keeps_the_gradient():
    x = jnp.array([-0.5, 0.0, 0.5, 1.0, 1.0000001, 2.0])
    np.testing.assert_array_equal(np.asarray(pm.clip_straight_through(x, 0.0, 1.0)),
                                  np.clip(np.asarray(x), 0.0, 1.0))
    grad = jax.grad(lambda v: jnp.sum(pm.clip_straight_through(v, 0.0, 1.0) * 3.0))(x)
    np.testing.assert_array_equal(np.asarray(grad), np.full(6, 3.0))


def test_network_encoding_pair_hand_worked_and_round_trip():
    """uint8 -> [-1, 1] and back: 0 -> -1, 255 -> 1, 127 -> 127 / 127.5 - 1; every byte value
    survives the round trip; jax arrays stay jax arrays and floats pass through."""
    every_byte = np.arange(256, dtype=np.uint8)
    unit = pm.to_network_input(every_byte)
    assert unit.dtype == np.float32
    np.testing.assert_allclose(unit[[0, 127, 255]], [-1.0, 127 / 127.5 - 1.0, 1.0], rtol=1e-6)
    np.testing.assert_array_equal(pm.from_network_output(unit), every_byte)
    on_device = pm.to_network_input(jnp.asarray(every_byte))
    assert isinstance(on_device, jax.Array)
    np.testing.assert_allclose(np.asarray(on_device), unit, atol=1e-6)
    already = np.linspace(-1, 1, 5, dtype=np.float32)
    assert pm.to_network_input(already) is already
    np.testing.assert_array_equal(pm.from_network_output([-2.0, -1.0, 0.0, 1.0, 3.0]),
                                  [0, 0, 128, 255, 255])
