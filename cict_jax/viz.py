"""Drawing helpers (OpenCV, RGB uint8 in and out): masks and LiDAR over the camera image,
trajectories on the potential map and in the camera image, and a panel compositor."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from cict_jax import geometry
from cict_jax import potential_map as pm

_SHIFT = 4


def _rgb(image: np.ndarray, name: str = "image") -> np.ndarray:
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise ValueError(f"{name}: expected uint8, got {image.dtype}")
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    if image.ndim == 3 and image.shape[2] == 1:
        return cv2.cvtColor(image[..., 0], cv2.COLOR_GRAY2RGB)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"{name}: expected (H, W), (H, W, 1) or (H, W, 3), got {image.shape}")
    return image.copy()


def overlay_mask(
    image: np.ndarray,
    mask: np.ndarray,
    color: tuple[int, int, int] = (255, 0, 255),
    alpha: float = 0.5,
) -> np.ndarray:
    """Tints ``image`` by ``color`` where ``mask`` is on.

    Args:
      image: (H, W, 3) uint8 RGB.
      mask: (H, W) or (H, W, 1): bool, uint8 [0, 255] or float [0, 1]; its value scales the
        tint (soft masks blend softly).
    Returns:
      (H, W, 3) uint8 RGB (a new array).
    """
    out = _rgb(image)
    mask = np.asarray(mask)
    if mask.ndim == 3 and mask.shape[2] == 1:
        mask = mask[..., 0]
    if mask.shape != out.shape[:2]:
        raise ValueError(f"mask: expected shape {out.shape[:2]}, got {mask.shape}")
    weight = (mask.astype(np.float32) / 255.0 if mask.dtype == np.uint8
              else mask.astype(np.float32))
    weight = np.clip(weight, 0.0, 1.0)[..., None] * alpha
    blended = out.astype(np.float32) * (1 - weight) + weight * np.asarray(color, np.float32)
    return np.clip(np.rint(blended), 0, 255).astype(np.uint8)


def draw_lidar_on_image(
    image: np.ndarray,
    points: np.ndarray,
    camera: geometry.Camera,
    *,
    max_depth: float = 40.0,
    min_height: float | None = None,
) -> np.ndarray:
    """Draws LiDAR points into the camera image, coloured by depth (near red, far blue).

    Args:
      image: (H, W, 3) uint8 RGB of ``camera``.
      points: (N, 3) or (N, 4) ego-frame points, metres.
      camera: the camera.
      max_depth: depth of the far end of the colour scale, metres.
      min_height: if given, only points higher than this (the obstacles) are drawn.
    Returns:
      (H, W, 3) uint8 RGB.
    """
    out = _rgb(image)
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[1] not in (3, 4):
        raise ValueError(f"points: expected shape (N, 3) or (N, 4), got {points.shape}")
    if min_height is not None:
        points = points[points[:, 2] > min_height]
    uv, depth = geometry.project_points(camera, points[:, :3])
    front = depth > 0.5
    uv, depth = uv[front], depth[front]
    u = np.round(uv[:, 0]).astype(np.int64)
    v = np.round(uv[:, 1]).astype(np.int64)
    ok = (u >= 0) & (u < out.shape[1]) & (v >= 0) & (v < out.shape[0])
    order = np.argsort(-depth[ok])  # far first, near points drawn on top
    u, v, depth = u[ok][order], v[ok][order], depth[ok][order]
    level = np.clip(depth / max_depth * 255, 0, 255).astype(np.uint8)
    colors = cv2.applyColorMap(255 - level.reshape(-1, 1), cv2.COLORMAP_JET)[:, 0, ::-1]
    out[v, u] = colors
    return out


def potential_map_rgb(cmap: np.ndarray) -> np.ndarray:
    """(200, 400) uint8 potential map -> (200, 400, 3) RGB, flipped left-right so that the
    ego's left is on the left of the picture (the map's columns grow to the left)."""
    cmap = np.asarray(cmap)
    if cmap.shape != (pm.MAP_HEIGHT, pm.MAP_WIDTH):
        raise ValueError(
            f"cmap: expected shape {(pm.MAP_HEIGHT, pm.MAP_WIDTH)}, got {cmap.shape}")
    return cv2.cvtColor(np.ascontiguousarray(cmap[:, ::-1]).astype(np.uint8), cv2.COLOR_GRAY2RGB)


def draw_trajectory_on_map(
    cmap_rgb: np.ndarray,
    positions: np.ndarray,
    color: tuple[int, int, int] = (255, 0, 0),
    *,
    thickness: int = 2,
    flipped: bool = True,
) -> np.ndarray:
    """Draws an ego-frame trajectory on a potential-map picture.

    Args:
      cmap_rgb: (200, 400, 3) uint8, from :func:`potential_map_rgb` (``flipped=True``) or the
        map as stored (``flipped=False``).
      positions: (T, 2) ego-frame (x, y) metres.
    Returns:
      (200, 400, 3) uint8 RGB.
    """
    out = _rgb(cmap_rgb, "cmap_rgb")
    positions = np.asarray(positions, np.float64)
    if positions.ndim != 2 or positions.shape[1] != 2:
        raise ValueError(f"positions: expected shape (T, 2) metres, got {positions.shape}")
    rc = pm.ego_to_pixel(positions)
    col = (pm.MAP_WIDTH - 1) - rc[:, 1] if flipped else rc[:, 1]
    pts = np.round(np.stack([col, rc[:, 0]], -1) * (1 << _SHIFT)).astype(np.int32)
    if len(pts) > 1:
        cv2.polylines(out, [pts.reshape(-1, 1, 2)], False, color, thickness, cv2.LINE_AA, _SHIFT)
    for p in pts:
        cv2.circle(out, tuple(int(x) for x in p), (thickness + 1) << _SHIFT, color, -1,
                   cv2.LINE_AA, _SHIFT)
    return out


def draw_trajectory_on_image(
    image: np.ndarray,
    positions: np.ndarray,
    camera: geometry.Camera,
    color: tuple[int, int, int] = (255, 0, 0),
    *,
    thickness: int = 2,
) -> np.ndarray:
    """Projects an ego-frame ground trajectory (T, 2) into the camera image and draws it; the
    part behind the camera's near plane is cut off."""
    out = _rgb(image)
    positions = np.asarray(positions, np.float64)
    if positions.ndim != 2 or positions.shape[1] != 2:
        raise ValueError(f"positions: expected shape (T, 2) metres, got {positions.shape}")
    if len(positions) == 0:
        return out
    cam = geometry.ego_to_camera(camera, np.concatenate(
        [positions, np.zeros((len(positions), 1))], 1))
    near = geometry.NEAR_PLANE * 10  # keep the projected polyline within sane coordinates
    for a, b in zip(cam[:-1], cam[1:], strict=True):
        if a[2] < near and b[2] < near:
            continue
        if a[2] < near:
            a = a + (near - a[2]) / (b[2] - a[2]) * (b - a)
        elif b[2] < near:
            b = b + (near - b[2]) / (a[2] - b[2]) * (a - b)
        uv = geometry.project_camera_points(camera, np.stack([a, b]))
        pts = np.round(uv * (1 << _SHIFT)).astype(np.int32)
        cv2.line(out, tuple(int(x) for x in pts[0]), tuple(int(x) for x in pts[1]), color,
                 thickness, cv2.LINE_AA, _SHIFT)
    return out


def compose_panel(
    images: Sequence[tuple[str, np.ndarray]],
    *,
    columns: int = 2,
    cell_height: int = 200,
    title_height: int = 18,
) -> np.ndarray:
    """Lays out titled images on a grid (each scaled to ``cell_height`` rows, keeping its
    aspect ratio, then padded to the widest in its column).

    Args:
      images: (title, (H, W[, 3]) uint8) pairs, in reading order.
    Returns:
      (rows, cols, 3) uint8 RGB.
    """
    if not images:
        raise ValueError("images: expected at least one (title, image) pair")
    cells = []
    for title, img in images:
        img = _rgb(img, f"images[{title!r}]")
        scale = cell_height / img.shape[0]
        width = max(1, int(round(img.shape[1] * scale)))
        img = cv2.resize(img, (width, cell_height), interpolation=cv2.INTER_NEAREST
                         if scale >= 1 else cv2.INTER_AREA)
        bar = np.full((title_height, width, 3), 32, np.uint8)
        cv2.putText(bar, str(title), (4, title_height - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (235, 235, 235), 1, cv2.LINE_AA)
        cells.append(np.concatenate([bar, img], 0))
    rows = [cells[i:i + columns] for i in range(0, len(cells), columns)]
    col_widths = [max(r[c].shape[1] for r in rows if c < len(r)) for c in range(columns)]
    out_rows = []
    for r in rows:
        padded = []
        for c in range(columns):
            h = title_height + cell_height
            cell = r[c] if c < len(r) else np.zeros((h, 0, 3), np.uint8)
            pad = np.zeros((h, col_widths[c] - cell.shape[1], 3), np.uint8)
            padded.append(np.concatenate([cell, pad], 1))
            padded.append(np.zeros((h, 4, 3), np.uint8))
        out_rows.append(np.concatenate(padded[:-1], 1))
        out_rows.append(np.zeros((4, out_rows[-1].shape[1], 3), np.uint8))
    return np.concatenate(out_rows[:-1], 0)
