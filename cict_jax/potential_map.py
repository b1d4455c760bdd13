"""The bird's-eye potential map C: its grid, its encoding, and how it is made from an intention
mask and a LiDAR sweep, in NumPy/OpenCV (dataset builders) and in JAX (training and planning,
differentiable), side by side (conventions: ``docs/conventions.md``).

Grid: ``MAP_HEIGHT`` = 200 rows x ``MAP_WIDTH`` = 400 columns at ``RESOLUTION`` = 0.125 m per
pixel. Rows cover x in [0, 25) m ahead of the rear axle (row 199 holds x in [0, 0.125)), columns
cover y in [-25, 25) m (column 200 holds y in [0, 0.125); increasing column is increasing y, to
the left). Values: obstacle 0, free space 127, driving intention 255; the goal potential is
smoothed, so values between 127 and 255 occur near the intention, and obstacles always win.
The networks read maps and images in [-1, 1]: :func:`to_network_input` and
:func:`from_network_output` are the one conversion pair.

Obstacles are the LiDAR returns higher than ``GROUND_THRESHOLD`` above the ground, rasterised
and dilated by the vehicle half-width (:func:`obstacle_mask_from_lidar`).

Inverse perspective mapping (the camera-image intention mask to the map) has two
implementations that agree within interpolation error:

* NumPy/OpenCV (:func:`ipm_opencv`, :func:`potential_map_from_sensors`), used to build datasets;
* JAX (:func:`make_ipm_grid`, :func:`ipm_jnp`, :func:`potential_map_jnp`), a fixed bilinear
  sampling grid, jit-, vmap- and grad-compatible, so a trajectory loss can reach the generator.

Sampling. Each map pixel is the mean of ``supersample`` x ``supersample`` bilinear samples of
the image at the ground points of a regular sub-grid of the pixel (``supersample = 1``: one
sample at the pixel centre, exactly ``cv2.warpPerspective``). Near the car one map pixel
covers about 3 x 3 image pixels, so point sampling would skip image pixels (and give them no
gradient); the default of 4 covers every image pixel that sees the map. The OpenCV path does
the same by warping to a ``supersample``-times finer grid and area-averaging it back.

Map pixels whose ground point is behind (or on) the camera's near plane, or whose image
point falls outside the image, read 0. The original release instead thresholds I > 200/255
and scatters image pixels into the map; :func:`ipm_scatter_parity` keeps that for comparison.
"""

from __future__ import annotations

import functools
from typing import Any

import cv2
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from cict_jax import geometry

MAP_HEIGHT = 200
MAP_WIDTH = 400
RESOLUTION = 0.125  # metres per pixel
PIXELS_PER_METRE = 1.0 / RESOLUTION
OBSTACLE = 0
FREE = 127
INTENTION = 255
VEHICLE_HALF_WIDTH = 1.0  # metres; the original dilates obstacles by a 17 x 17 kernel (~1 m)
GROUND_THRESHOLD = 0.2  # metres above the ground that make a LiDAR return an obstacle
DEFAULT_SUPERSAMPLE = 4
PARITY_THRESHOLD = 200  # the original's intention threshold, out of 255


# --------------------------------------------------------------------------------------------
# The grid: ego frame <-> map pixels <-> camera image
# --------------------------------------------------------------------------------------------


def ego_to_pixel(xy: np.ndarray) -> np.ndarray:
    """Ego-frame ground points to continuous pixel coordinates.

    Args:
      xy: (..., 2) metres, x forward, y left.
    Returns:
      (..., 2) float (row, col); integer values are pixel centres, ``np.floor(v + 0.5)`` is the
      pixel that holds the point.
    """
    xy = np.asarray(xy, dtype=np.float64)
    row = (MAP_HEIGHT - 0.5) - xy[..., 0] * PIXELS_PER_METRE
    col = MAP_WIDTH / 2 - 0.5 + xy[..., 1] * PIXELS_PER_METRE
    return np.stack([row, col], axis=-1)


def pixel_to_ego(rc: np.ndarray) -> np.ndarray:
    """Inverse of :func:`ego_to_pixel`: (..., 2) (row, col) -> (..., 2) (x, y) metres."""
    rc = np.asarray(rc, dtype=np.float64)
    x = ((MAP_HEIGHT - 0.5) - rc[..., 0]) * RESOLUTION
    y = (rc[..., 1] - (MAP_WIDTH / 2 - 0.5)) * RESOLUTION
    return np.stack([x, y], axis=-1)


def pixel_centres_ego() -> np.ndarray:
    """(H, W, 2) ego-frame (x, y) metres of every pixel centre of the map."""
    rows, cols = np.meshgrid(np.arange(MAP_HEIGHT), np.arange(MAP_WIDTH), indexing="ij")
    return pixel_to_ego(np.stack([rows, cols], axis=-1).astype(np.float64))


def map_pixel_to_ego_matrix() -> np.ndarray:
    """(3, 3) affine map from potential-map pixel (col, row, 1) to ego ground (x, y, 1).

    Matches :func:`pixel_to_ego`.
    """
    res = RESOLUTION
    return np.array(
        [
            [0.0, -res, (MAP_HEIGHT - 0.5) * res],
            [res, 0.0, -(MAP_WIDTH / 2 - 0.5) * res],
            [0.0, 0.0, 1.0],
        ]
    )


def map_to_image_homography(camera: geometry.Camera) -> np.ndarray:
    """(3, 3) homography from potential-map pixel (col, row, 1) to image (u, v, 1).

    This is the ``M`` to pass to ``cv2.warpPerspective(image, M, (MAP_WIDTH, MAP_HEIGHT),
    flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)`` to bring an image mask to bird's-eye view.
    """
    return geometry.ground_to_image_homography(camera) @ map_pixel_to_ego_matrix()


def image_to_map_homography(camera: geometry.Camera) -> np.ndarray:
    """(3, 3) homography from image (u, v, 1) to potential-map pixel (col, row, 1)."""
    return np.linalg.inv(map_to_image_homography(camera))


# --------------------------------------------------------------------------------------------
# Encoding: uint8 maps and images <-> the networks' [-1, 1]
# --------------------------------------------------------------------------------------------


def to_network_input(image: Any) -> Any:
    """uint8 image(s) (potential maps, camera, route or intention images) -> float32 in
    [-1, 1] (0 -> -1, 255 -> 1), the networks' input scale. A jax array stays on device (so a
    jitted step converts the bytes the host shipped); anything else becomes NumPy. Floating
    input is taken to be in that scale already and is returned as it is."""
    if isinstance(image, jax.Array):
        return _byte_scale_to_unit(image.astype(jnp.float32)) if image.dtype == jnp.uint8 else image
    image = np.asarray(image)
    if np.issubdtype(image.dtype, np.floating):
        return image
    return _byte_scale_to_unit(image.astype(np.float32))


def _byte_scale_to_unit(values: Any) -> Any:
    """Values on the uint8 scale [0, 255] (float, NumPy or jnp) -> [-1, 1]."""
    return values / 127.5 - 1.0


def from_network_output(values: Any) -> np.ndarray:
    """Values in the networks' scale [-1, 1] (G's intention, a jnp potential map) -> uint8
    (-1 -> 0, 1 -> 255; rounded, clipped): the inverse of :func:`to_network_input`, on host."""
    scaled = (np.asarray(values, np.float32) + 1.0) * 127.5
    return np.clip(scaled, 0, 255).round().astype(np.uint8)


def intention_to_unit(intention: jax.Array) -> jax.Array:
    """Generator output I in (-1, 1) -> mask in (0, 1)."""
    return (jnp.asarray(intention) + 1.0) * 0.5


# --------------------------------------------------------------------------------------------
# Input checks shared by both paths
# --------------------------------------------------------------------------------------------


def check_intention_mask(
    mask: np.ndarray, camera: geometry.Camera, name: str = "intention_mask"
) -> np.ndarray:
    """Validates an intention mask and returns it as (H, W) float32 in [0, 1].

    Accepts (H, W) or (H, W, 1) of the camera's image size; uint8 in [0, 255] or float in
    [0, 1].
    """
    mask = np.asarray(mask)
    expected = (camera.height, camera.width)
    if mask.ndim == 3 and mask.shape[-1] == 1:
        mask = mask[..., 0]
    if mask.shape != expected:
        raise ValueError(
            f"{name}: expected shape {expected} or {expected + (1,)} (one channel, the "
            f"camera's image size), got {np.shape(mask)}"
        )
    if mask.dtype == np.uint8:
        return mask.astype(np.float32) / 255.0
    if not np.issubdtype(mask.dtype, np.floating) and mask.dtype != bool:
        raise ValueError(f"{name}: expected uint8 [0, 255] or float [0, 1], got {mask.dtype}")
    mask = mask.astype(np.float32)
    if not np.all(np.isfinite(mask)) or mask.min(initial=0) < 0 or mask.max(initial=0) > 1:
        raise ValueError(f"{name}: float masks must be finite and in [0, 1]")
    return mask


def check_lidar_points(points: np.ndarray, name: str = "lidar_points") -> np.ndarray:
    """Validates LiDAR points: (N, 3) or (N, 4) finite, ego frame; returns (N, 3) float64."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] not in (3, 4):
        raise ValueError(
            f"{name}: expected shape (N, 4) (x, y, z, intensity) or (N, 3), ego frame metres, "
            f"got {points.shape}"
        )
    bad = ~np.all(np.isfinite(points), axis=1)
    if bad.any():
        rows = np.flatnonzero(bad)
        raise ValueError(
            f"{name}: {len(rows)} rows are not finite (NaN or inf), first rows {rows[:5].tolist()}"
        )
    return points[:, :3].astype(np.float64)


# --------------------------------------------------------------------------------------------
# NumPy / OpenCV: rendering, LiDAR obstacles, IPM (dataset builders)
# --------------------------------------------------------------------------------------------


def draw_path(path_xy: np.ndarray, half_width: float = VEHICLE_HALF_WIDTH) -> np.ndarray:
    """Rasterises a path as a band of ``half_width`` metres either side of it.

    Args:
      path_xy: (N, 2) metres in the ego frame, in driving order.
      half_width: metres either side of the path.
    Returns:
      (H, W) float32 in {0, 1}: 1 on the band.
    """
    path_xy = np.asarray(path_xy, dtype=np.float64)
    if path_xy.ndim != 2 or path_xy.shape[-1] != 2:
        raise ValueError(f"path_xy: expected shape (N, 2) metres, got {path_xy.shape}")
    mask = np.zeros((MAP_HEIGHT, MAP_WIDTH), np.uint8)
    if len(path_xy) == 0:
        return mask.astype(np.float32)
    rc = ego_to_pixel(path_xy)
    # cv2 wants (x=col, y=row) fixed-point points; 4 fractional bits keep sub-pixel accuracy.
    shift = 4
    pts = np.round(rc[:, ::-1] * (1 << shift)).astype(np.int32).reshape(-1, 1, 2)
    thickness = max(1, int(round(2 * half_width * PIXELS_PER_METRE)))
    cv2.polylines(mask, [pts], False, 1, thickness=thickness, lineType=cv2.LINE_8, shift=shift)
    if len(path_xy) == 1:
        centre = tuple(int(v) for v in pts[0, 0])
        cv2.circle(mask, centre, thickness // 2, 1, -1, shift=shift)
    return mask.astype(np.float32)


def rasterize_points(points_xy: np.ndarray) -> np.ndarray:
    """Marks the map pixels that hold at least one ground-projected point.

    Args:
      points_xy: (N, 2) metres in the ego frame (points outside the map are ignored).
    Returns:
      (H, W) bool.
    """
    points_xy = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    rc = np.floor(ego_to_pixel(points_xy) + 0.5).astype(np.int64)
    inside = (rc[:, 0] >= 0) & (rc[:, 0] < MAP_HEIGHT) & (rc[:, 1] >= 0) & (rc[:, 1] < MAP_WIDTH)
    mask = np.zeros((MAP_HEIGHT, MAP_WIDTH), bool)
    mask[rc[inside, 0], rc[inside, 1]] = True
    return mask


def rasterize_boxes(boxes: np.ndarray) -> np.ndarray:
    """Fills oriented ground-plane boxes.

    Args:
      boxes: (N, 5) ego frame: centre x, centre y (m), yaw (rad), length, width (m).
    Returns:
      (H, W) bool, True inside any box.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    mask = np.zeros((MAP_HEIGHT, MAP_WIDTH), np.uint8)
    for cx, cy, yaw, length, width in boxes:
        c, s = np.cos(yaw), np.sin(yaw)
        corners = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], np.float64) * [
            length / 2,
            width / 2,
        ]
        xy = corners @ np.array([[c, s], [-s, c]]) + [cx, cy]
        rc = ego_to_pixel(xy)
        pts = np.round(rc[:, ::-1] * 16).astype(np.int32).reshape(-1, 1, 2)
        cv2.fillPoly(mask, [pts], 1, lineType=cv2.LINE_8, shift=4)
    return mask.astype(bool)


def dilate(mask: np.ndarray, radius_m: float = VEHICLE_HALF_WIDTH) -> np.ndarray:
    """Grows a boolean mask by a disc of ``radius_m`` metres (obstacles by the half-width)."""
    radius = int(round(radius_m * PIXELS_PER_METRE))
    if radius <= 0:
        return mask.astype(bool)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    return cv2.dilate(mask.astype(np.uint8), kernel).astype(bool)


def smooth(goal: np.ndarray, sigma_px: float = 2.0) -> np.ndarray:
    """Gaussian smoothing of the goal potential; returns float32 in [0, 1]."""
    goal = np.asarray(goal, dtype=np.float32)
    if sigma_px <= 0:
        return np.clip(goal, 0.0, 1.0)
    return np.clip(cv2.GaussianBlur(goal, (0, 0), sigma_px, borderType=cv2.BORDER_CONSTANT), 0, 1)


def fuse(goal: np.ndarray, obstacles: np.ndarray, sigma_px: float = 2.0) -> np.ndarray:
    """C = 127 + 128 * smooth(goal), then obstacle pixels set to 0 (docs/conventions.md, "Potential
    map").

    Args:
      goal: (H, W) float in [0, 1], the driving intention on the ground.
      obstacles: (H, W) bool, already dilated.
      sigma_px: Gaussian sigma of the goal smoothing, pixels.
    Returns:
      (H, W) uint8 potential map.
    """
    goal = np.asarray(goal)
    obstacles = np.asarray(obstacles, dtype=bool)
    if goal.shape != (MAP_HEIGHT, MAP_WIDTH) or obstacles.shape != (MAP_HEIGHT, MAP_WIDTH):
        raise ValueError(
            f"fuse: expected goal and obstacles of shape {(MAP_HEIGHT, MAP_WIDTH)}, "
            f"got {goal.shape} and {obstacles.shape}"
        )
    value = FREE + (INTENTION - FREE) * smooth(goal, sigma_px)
    cmap = np.clip(np.rint(value), FREE, INTENTION).astype(np.uint8)
    cmap[obstacles] = OBSTACLE
    return cmap


def render_potential_map(
    path_xy: np.ndarray,
    obstacle_boxes: np.ndarray | None = None,
    obstacle_points_xy: np.ndarray | None = None,
    *,
    half_width: float = VEHICLE_HALF_WIDTH,
    sigma_px: float = 2.0,
) -> np.ndarray:
    """The potential map of a known future path and known obstacles (ground truth).

    Args:
      path_xy: (N, 2) metres, the intended path in the ego frame.
      obstacle_boxes: optional (M, 5) boxes (see :func:`rasterize_boxes`).
      obstacle_points_xy: optional (P, 2) above-ground LiDAR points projected to the ground.
      half_width: vehicle half-width: the path band and the obstacle dilation, metres.
      sigma_px: goal smoothing, pixels.
    Returns:
      (H, W) uint8 in {0} U [127, 255].
    """
    goal = draw_path(path_xy, half_width)
    obstacles = np.zeros((MAP_HEIGHT, MAP_WIDTH), bool)
    if obstacle_boxes is not None and len(obstacle_boxes):
        obstacles |= rasterize_boxes(obstacle_boxes)
    if obstacle_points_xy is not None and len(obstacle_points_xy):
        obstacles |= rasterize_points(obstacle_points_xy)
    return fuse(goal, dilate(obstacles, half_width), sigma_px)


def obstacle_points(
    points: np.ndarray,
    *,
    min_height: float = GROUND_THRESHOLD,
    max_height: float | None = None,
    name: str = "points",
) -> np.ndarray:
    """The LiDAR returns that are obstacles: ``min_height < z`` (and ``z <= max_height``).

    Args:
      points: (N, 3) or (N, 4) finite, ego frame (x, y, z[, intensity]), metres, z above the
        ground (:func:`check_lidar_points`; errors name ``name``).
    Returns:
      (M, 2) float64 ground positions (x, y) of the obstacle returns.
    """
    points = check_lidar_points(points, name)
    z = points[:, 2]
    keep = z > min_height
    if max_height is not None:
        keep &= z <= max_height
    return points[keep, :2].astype(np.float64)


def obstacle_mask_from_lidar(
    points: np.ndarray,
    *,
    min_height: float = GROUND_THRESHOLD,
    max_height: float | None = None,
    half_width: float = VEHICLE_HALF_WIDTH,
    name: str = "points",
) -> np.ndarray:
    """Obstacle raster of a LiDAR sweep: returns above ``min_height`` rasterised into the map
    (:func:`rasterize_points`) and grown by ``half_width`` (:func:`dilate`).

    The zero set of the fused map is exactly this mask: every map pixel whose centre is within
    the dilation disc (OpenCV's elliptic ``2r+1`` kernel, r = round(half_width / RESOLUTION)
    pixels) of a pixel that holds an obstacle return.

    Returns:
      (H, W) bool.
    """
    hits = rasterize_points(
        obstacle_points(points, min_height=min_height, max_height=max_height, name=name)
    )
    return dilate(hits, half_width)


def map_sample_points(supersample: int = DEFAULT_SUPERSAMPLE) -> np.ndarray:
    """(H*s, W*s, 2) map-pixel (col, row) coordinates of the sub-pixel sample points.

    Sub-sample (i, j) of map pixel (r, c) sits at (c + (j + 0.5)/s - 0.5, r + (i + 0.5)/s -
    0.5); row-major, so block (r, c) is ``[r*s:(r+1)*s, c*s:(c+1)*s]``.
    """
    if supersample < 1:
        raise ValueError(f"supersample: expected an integer >= 1, got {supersample}")
    s = supersample
    offs = (np.arange(s) + 0.5) / s - 0.5
    rows = (np.arange(MAP_HEIGHT)[:, None] + offs[None, :]).reshape(-1)
    cols = (np.arange(MAP_WIDTH)[:, None] + offs[None, :]).reshape(-1)
    rr, cc = np.meshgrid(rows, cols, indexing="ij")
    return np.stack([cc, rr], axis=-1)


def ipm_sample_coordinates(
    camera: geometry.Camera, supersample: int = DEFAULT_SUPERSAMPLE
) -> tuple[np.ndarray, np.ndarray]:
    """Image coordinates of every map sample point.

    Returns:
      uv: (H*s, W*s, 2) float64 image (u, v) of each sample's ground point.
      valid: (H*s, W*s) bool, False where the ground point is not in front of the camera's
        near plane (such samples read 0).
    """
    uv, depth = geometry.apply_homography(
        map_to_image_homography(camera), map_sample_points(supersample)
    )
    valid = depth > geometry.NEAR_PLANE
    return np.where(valid[..., None], uv, -1e6), valid


def ipm_opencv(
    mask: np.ndarray, camera: geometry.Camera, *, supersample: int = DEFAULT_SUPERSAMPLE
) -> np.ndarray:
    """Brings an image-space mask to the bird's-eye map through the ground homography.

    Args:
      mask: (H, W) or (H, W, 1) camera-image mask, uint8 [0, 255] or float [0, 1].
      camera: the camera that saw it.
      supersample: sub-samples per map pixel side (see the module docstring).
    Returns:
      (MAP_HEIGHT, MAP_WIDTH) float32 in [0, 1].
    """
    mask = check_intention_mask(mask, camera, "mask")
    s = supersample
    scale = np.array([[1.0 / s, 0.0, 0.5 / s - 0.5], [0.0, 1.0 / s, 0.5 / s - 0.5], [0, 0, 1]])
    m = map_to_image_homography(camera) @ scale
    fine = cv2.warpPerspective(
        mask, m, (MAP_WIDTH * s, MAP_HEIGHT * s),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )
    fine *= _valid_samples(camera, s)
    if s == 1:
        return fine
    return cv2.resize(fine, (MAP_WIDTH, MAP_HEIGHT), interpolation=cv2.INTER_AREA)


def _valid_samples(camera: geometry.Camera, supersample: int) -> np.ndarray:
    # Samples behind the camera map through the homography to mirrored image points above
    # the horizon; they must read 0, not the mask there. Cached: it is fixed per camera.
    key = (camera.K.tobytes(), camera.R.tobytes(), camera.t.tobytes(), supersample)
    valid = _VALID_CACHE.get(key)
    if valid is None:
        _, valid = ipm_sample_coordinates(camera, supersample)
        valid = valid.astype(np.float32)
        if len(_VALID_CACHE) >= 8:
            _VALID_CACHE.pop(next(iter(_VALID_CACHE)))
        _VALID_CACHE[key] = valid
    return valid


_VALID_CACHE: dict[tuple, np.ndarray] = {}


def ipm_scatter_parity(
    mask: np.ndarray, camera: geometry.Camera, threshold: int = PARITY_THRESHOLD
) -> np.ndarray:
    """The original release's IPM: pixels with mask > ``threshold``/255 are sent to the ground
    and marked in the map (no interpolation; far rows leave gaps).

    Returns:
      (MAP_HEIGHT, MAP_WIDTH) float32 in {0, 1}.
    """
    mask = check_intention_mask(mask, camera, "mask")
    v, u = np.nonzero(mask * 255.0 > threshold)
    xy, valid = geometry.image_to_ground(camera, np.stack([u, v], -1).astype(np.float64))
    hit = rasterize_points(xy[valid])
    return hit.astype(np.float32)


def potential_map_from_sensors(
    intention_mask: np.ndarray,
    lidar_points: np.ndarray,
    camera: geometry.Camera,
    *,
    supersample: int = DEFAULT_SUPERSAMPLE,
    half_width: float = VEHICLE_HALF_WIDTH,
    sigma_px: float = 2.0,
    min_height: float = GROUND_THRESHOLD,
    max_height: float | None = None,
) -> np.ndarray:
    """The potential map C from an image intention mask and a LiDAR sweep (dataset path).

    Args:
      intention_mask: (H, W) or (H, W, 1) camera-image mask, uint8 [0, 255] or float [0, 1].
      lidar_points: (N, 4) or (N, 3) ego-frame points, metres.
      camera: the camera of the mask.
      supersample: IPM sub-samples per map pixel side.
      half_width: obstacle dilation radius, metres.
      sigma_px: goal smoothing, map pixels.
      min_height, max_height: the height band (metres above ground) of obstacle returns.
    Returns:
      (MAP_HEIGHT, MAP_WIDTH) uint8 in {0} U [127, 255]. The zero set is exactly
      :func:`obstacle_mask_from_lidar` of the sweep (the intention only
      raises values above 127).
    """
    intention_mask = check_intention_mask(intention_mask, camera, "intention_mask")
    goal = ipm_opencv(intention_mask, camera, supersample=supersample)
    obstacles = obstacle_mask_from_lidar(
        lidar_points, min_height=min_height, max_height=max_height, half_width=half_width,
        name="lidar_points",
    )
    return fuse(goal, obstacles, sigma_px)


# --------------------------------------------------------------------------------------------
# JAX: smoothing, fusion and IPM, differentiable (training and planning)
# --------------------------------------------------------------------------------------------


def gaussian_kernel_1d(sigma_px: float) -> np.ndarray:
    """The 1-D kernel ``cv2.GaussianBlur`` uses on float32 images for ``sigma_px`` (size
    round(8 sigma + 1) | 1), so :func:`smooth_jnp` matches :func:`smooth`."""
    size = int(round(sigma_px * 8 + 1)) | 1
    return cv2.getGaussianKernel(size, sigma_px, cv2.CV_32F)[:, 0]


def gaussian_blur_matrix(size: int, sigma_px: float) -> np.ndarray:
    """(size, size) float32 matrix ``B`` such that ``B @ x`` blurs a length-``size`` signal
    with :func:`gaussian_kernel_1d` and a zero border (``cv2.BORDER_CONSTANT``)."""
    k = gaussian_kernel_1d(sigma_px)
    half = len(k) // 2
    offsets = np.arange(size)[None, :] - np.arange(size)[:, None]  # column - row
    inside = np.abs(offsets) <= half
    return np.where(inside, k[np.clip(offsets + half, 0, len(k) - 1)], 0.0).astype(np.float32)


def clip_straight_through(x, lo: float, hi: float):
    """``clip(x, lo, hi)`` in value with the identity's gradient.

    The jnp potential map clips only to absorb float rounding (a normalised blur of values in
    [0, 1] can come out at 1 + 1e-7); a plain clip would zero the gradient on such saturated
    pixels, i.e. exactly where the intention is confident.
    """
    return x + jax.lax.stop_gradient(jnp.clip(x, lo, hi) - x)


def smooth_jnp(goal, sigma_px: float = 2.0):
    """Differentiable :func:`smooth`: separable Gaussian, zero border, clipped to [0, 1]
    (:func:`clip_straight_through`: the gradient is not cut at the clip).

    Written as two banded matrix products (rows, then columns): on CPU these are several
    times faster than a one-channel convolution, forward and backward.

    Args:
      goal: (H, W) float goal potential.
    Returns:
      (H, W) float32.
    """
    goal = jnp.asarray(goal, jnp.float32)
    if sigma_px <= 0:
        return clip_straight_through(goal, 0.0, 1.0)
    h, w = goal.shape
    rows = jnp.asarray(gaussian_blur_matrix(h, sigma_px))
    cols = jnp.asarray(gaussian_blur_matrix(w, sigma_px))
    return clip_straight_through(rows @ goal @ cols.T, 0.0, 1.0)


def fuse_jnp(goal, obstacles, sigma_px: float = 2.0):
    """Differentiable :func:`fuse`: C = 127 + 128 * smooth(goal), obstacle pixels 0.

    Args:
      goal: (H, W) float in [0, 1].
      obstacles: (H, W) bool, already dilated.
    Returns:
      (H, W) float32 in {0} U [127, 255] (not rounded: equals :func:`fuse` within 0.5).
    """
    goal = jnp.asarray(goal)
    obstacles = jnp.asarray(obstacles)
    if goal.shape != (MAP_HEIGHT, MAP_WIDTH) or obstacles.shape != (MAP_HEIGHT, MAP_WIDTH):
        raise ValueError(
            f"fuse_jnp: expected goal and obstacles of shape {(MAP_HEIGHT, MAP_WIDTH)}, "
            f"got {goal.shape} and {obstacles.shape}"
        )
    value = FREE + (INTENTION - FREE) * smooth_jnp(goal, sigma_px)
    return jnp.where(obstacles.astype(bool), jnp.float32(OBSTACLE), value)


@struct.dataclass
class IpmGrid:
    """A fixed linear map image -> bird's-eye map, as a sparse list of bilinear taps.

    ``map.ravel()[dst[k]] += weight[k] * image.ravel()[src[k]]``; ``dst`` is sorted.

    Attributes:
      src: (M,) int32 flat image index (row * W + col).
      dst: (M,) int32 flat map index (row * MAP_WIDTH + col), sorted.
      weight: (M,) float32 tap weights (bilinear weight / supersample^2).
      image_shape: (H, W) of the camera image (static).
      supersample: sub-samples per map pixel side (static).
    """

    src: jax.Array
    dst: jax.Array
    weight: jax.Array
    image_shape: tuple[int, int] = struct.field(pytree_node=False)
    supersample: int = struct.field(pytree_node=False)


def make_ipm_grid(camera: geometry.Camera, supersample: int = DEFAULT_SUPERSAMPLE) -> IpmGrid:
    """Precomputes the bilinear sampling grid of ``camera`` (once per camera; ~0.1-0.5 s)."""
    h, w = camera.height, camera.width
    s = supersample
    uv, valid = ipm_sample_coordinates(camera, s)
    # Map index of each sample's map pixel.
    rr, cc = np.meshgrid(np.arange(MAP_HEIGHT * s) // s, np.arange(MAP_WIDTH * s) // s,
                         indexing="ij")
    dst_all = (rr * MAP_WIDTH + cc).reshape(-1)
    u = uv[..., 0].reshape(-1)
    v = uv[..., 1].reshape(-1)
    keep = valid.reshape(-1) & (u > -1) & (u < w) & (v > -1) & (v < h)
    u, v, dst_all = u[keep], v[keep], dst_all[keep]
    u0 = np.floor(u).astype(np.int64)
    v0 = np.floor(v).astype(np.int64)
    fu, fv = u - u0, v - v0
    srcs, dsts, weights = [], [], []
    for du, dv, wt in (
        (0, 0, (1 - fu) * (1 - fv)),
        (1, 0, fu * (1 - fv)),
        (0, 1, (1 - fu) * fv),
        (1, 1, fu * fv),
    ):
        uu, vv = u0 + du, v0 + dv
        ok = (uu >= 0) & (uu < w) & (vv >= 0) & (vv < h) & (wt > 0)
        srcs.append((vv * w + uu)[ok])
        dsts.append(dst_all[ok])
        weights.append(wt[ok])
    src = np.concatenate(srcs)
    dst = np.concatenate(dsts)
    weight = np.concatenate(weights) / (s * s)
    # Merge repeated (dst, src) pairs: far rows sample the same image pixels many times.
    key = dst * (h * w) + src
    unique, inverse = np.unique(key, return_inverse=True)
    merged = np.bincount(inverse, weights=weight, minlength=len(unique))
    return IpmGrid(
        src=jnp.asarray(unique % (h * w), jnp.int32),
        dst=jnp.asarray(unique // (h * w), jnp.int32),
        weight=jnp.asarray(merged, jnp.float32),
        image_shape=(h, w),
        supersample=s,
    )


def ipm_jnp(mask: jax.Array, grid: IpmGrid) -> jax.Array:
    """Differentiable IPM of one image mask.

    Args:
      mask: (H, W) or (H, W, 1) float, the intention in [0, 1] (use
        :func:`intention_to_unit` for the generator's (-1, 1) output).
      grid: from :func:`make_ipm_grid`.
    Returns:
      (MAP_HEIGHT, MAP_WIDTH) float32 goal potential. Linear in ``mask``; ``jax.vmap`` it for
      batches.
    """
    mask = jnp.asarray(mask)
    if mask.ndim == 3 and mask.shape[-1] == 1:
        mask = mask[..., 0]
    if mask.shape != tuple(grid.image_shape):
        raise ValueError(
            f"mask: expected shape {tuple(grid.image_shape)} or {tuple(grid.image_shape) + (1,)}"
            f" (the grid's camera image, one channel), got {mask.shape}"
        )
    values = mask.reshape(-1).astype(jnp.float32)[grid.src] * grid.weight
    out = jax.ops.segment_sum(
        values, grid.dst, num_segments=MAP_HEIGHT * MAP_WIDTH, indices_are_sorted=True
    )
    return out.reshape(MAP_HEIGHT, MAP_WIDTH)


def potential_map_jnp(
    intention: jax.Array,
    obstacles: jax.Array,
    grid: IpmGrid,
    *,
    sigma_px: float = 2.0,
) -> jax.Array:
    """Differentiable potential map from the generator's intention and an obstacle raster.

    Args:
      intention: (H, W) or (H, W, 1) generator output in (-1, 1); with a batch of obstacle
        rasters, (B, H, W) or (B, H, W, 1).
      obstacles: (MAP_HEIGHT, MAP_WIDTH) bool, dilated (see :func:`obstacle_mask_from_lidar`),
        or (B, MAP_HEIGHT, MAP_WIDTH) for a batch.
      grid: the camera's IPM grid.
      sigma_px: goal smoothing, map pixels.
    Returns:
      (MAP_HEIGHT, MAP_WIDTH) float32 in [-1, 1] (the network input scale: 0 -> -1, 255 -> 1),
      (B, MAP_HEIGHT, MAP_WIDTH) for a batch.
    """
    intention = jnp.asarray(intention)
    obstacles = jnp.asarray(obstacles)
    if obstacles.ndim == 3 and obstacles.shape[1:] == (MAP_HEIGHT, MAP_WIDTH):
        one = functools.partial(potential_map_jnp, grid=grid, sigma_px=sigma_px)
        if intention.shape[:1] != obstacles.shape[:1]:
            raise ValueError(
                f"intention: expected the batch size {obstacles.shape[0]} of obstacles, got "
                f"shape {intention.shape}"
            )
        return jax.vmap(one)(intention, obstacles)
    image_shape = tuple(grid.image_shape)
    if intention.shape not in (image_shape, image_shape + (1,)):
        raise ValueError(
            f"intention: expected shape {image_shape} or {image_shape + (1,)} (the generator's "
            f"one-channel output at the camera's image size), got {intention.shape}"
        )
    if obstacles.shape != (MAP_HEIGHT, MAP_WIDTH):
        raise ValueError(
            f"obstacles: expected shape {(MAP_HEIGHT, MAP_WIDTH)} bool (see "
            f"obstacle_mask_from_lidar), or (B, {MAP_HEIGHT}, {MAP_WIDTH}) for a batch, got "
            f"{obstacles.shape}"
        )
    goal = ipm_jnp(intention_to_unit(intention), grid)
    cmap = fuse_jnp(goal, obstacles, sigma_px)
    # The clip only absorbs float rounding; its gradient is the identity.
    return clip_straight_through(_byte_scale_to_unit(cmap), -1.0, 1.0)
