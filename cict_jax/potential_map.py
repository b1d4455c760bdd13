"""The bird's-eye potential map C (SPEC sections 2 and 5; paper appendix "Definition of
Potential Maps").

Grid: ``MAP_HEIGHT`` = 200 rows x ``MAP_WIDTH`` = 400 columns at ``RESOLUTION`` = 0.125 m per
pixel. Rows cover x in [0, 25) m ahead of the rear axle (row 199 holds x in [0, 0.125)), columns
cover y in [-25, 25) m (column 200 holds y in [0, 0.125); increasing column is increasing y, to
the left). Values: obstacle 0, free space 127, driving intention 255; the goal potential is
smoothed, so values between 127 and 255 occur near the intention, and obstacles always win.

This module holds the grid conventions and the NumPy/OpenCV rendering used to build datasets.
"""

from __future__ import annotations

from typing import Any

import cv2
import jax
import jax.numpy as jnp
import numpy as np

MAP_HEIGHT = 200
MAP_WIDTH = 400
RESOLUTION = 0.125  # metres per pixel
PIXELS_PER_METRE = 1.0 / RESOLUTION
OBSTACLE = 0
FREE = 127
INTENTION = 255
VEHICLE_HALF_WIDTH = 1.0  # metres; the original dilates obstacles by a 17 x 17 kernel (~1 m)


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
    """C = 127 + 128 * smooth(goal), then obstacle pixels set to 0 (SPEC section 5).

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


def to_network_input(image: Any) -> Any:
    """uint8 image(s) (potential maps, camera, route or intention images) -> float32 in
    [-1, 1] (0 -> -1, 255 -> 1), the networks' input scale. A jax array stays on device (so a
    jitted step converts the bytes the host shipped); anything else becomes NumPy. Floating
    input is taken to be in that scale already and is returned as it is."""
    if isinstance(image, jax.Array):
        return image.astype(jnp.float32) / 127.5 - 1.0 if image.dtype == jnp.uint8 else image
    image = np.asarray(image)
    if np.issubdtype(image.dtype, np.floating):
        return image
    return image.astype(np.float32) / 127.5 - 1.0


def from_network_output(values: Any) -> np.ndarray:
    """Values in the networks' scale [-1, 1] (G's intention, a jnp potential map) -> uint8
    (-1 -> 0, 1 -> 255; rounded, clipped): the inverse of :func:`to_network_input`, on host."""
    scaled = (np.asarray(values, np.float32) + 1.0) * 127.5
    return np.clip(scaled, 0, 255).round().astype(np.uint8)


# --------------------------------------------------------------------------------------------
# From sensors: LiDAR obstacles, and the differentiable (jnp) smoothing and fusion
# --------------------------------------------------------------------------------------------


def obstacle_points(
    points: np.ndarray, *, min_height: float = 0.2, max_height: float | None = None
) -> np.ndarray:
    """The LiDAR returns that are obstacles: ``min_height < z`` (and ``z <= max_height``).

    Args:
      points: (N, 3) or (N, 4) ego frame (x, y, z[, intensity]), metres, z above the ground.
    Returns:
      (M, 2) float64 ground positions (x, y) of the obstacle returns.
    """
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] not in (3, 4):
        raise ValueError(
            f"points: expected shape (N, 4) (x, y, z, intensity) or (N, 3), ego frame metres, "
            f"got {points.shape}"
        )
    if not np.all(np.isfinite(points[:, :3])):
        rows = np.flatnonzero(~np.all(np.isfinite(points[:, :3]), axis=1))
        raise ValueError(f"points: rows {rows[:5].tolist()} are not finite (NaN or inf)")
    z = points[:, 2]
    keep = z > min_height
    if max_height is not None:
        keep &= z <= max_height
    return points[keep, :2].astype(np.float64)


def obstacle_mask_from_lidar(
    points: np.ndarray,
    *,
    min_height: float = 0.2,
    max_height: float | None = None,
    half_width: float = VEHICLE_HALF_WIDTH,
) -> np.ndarray:
    """Obstacle raster of a LiDAR sweep: returns above ``min_height`` rasterised into the map
    (:func:`rasterize_points`) and grown by ``half_width`` (:func:`dilate`).

    The zero set of the fused map is exactly this mask: every map pixel whose centre is within
    the dilation disc (OpenCV's elliptic ``2r+1`` kernel, r = round(half_width / RESOLUTION)
    pixels) of a pixel that holds an obstacle return.

    Returns:
      (H, W) bool.
    """
    hits = rasterize_points(obstacle_points(points, min_height=min_height, max_height=max_height))
    return dilate(hits, half_width)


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
    import jax
    import jax.numpy as jnp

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
    import jax.numpy as jnp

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
    import jax.numpy as jnp

    goal = jnp.asarray(goal)
    obstacles = jnp.asarray(obstacles)
    if goal.shape != (MAP_HEIGHT, MAP_WIDTH) or obstacles.shape != (MAP_HEIGHT, MAP_WIDTH):
        raise ValueError(
            f"fuse_jnp: expected goal and obstacles of shape {(MAP_HEIGHT, MAP_WIDTH)}, "
            f"got {goal.shape} and {obstacles.shape}"
        )
    value = FREE + (INTENTION - FREE) * smooth_jnp(goal, sigma_px)
    return jnp.where(obstacles.astype(bool), jnp.float32(OBSTACLE), value)
