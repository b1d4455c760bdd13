"""Ground-truth driving intention I_gt (docs/conventions.md, "Driving intention"): the future path
actually driven, as a
band of the vehicle's half-width either side, projected into the camera image.

The band is cut into short quads along the path; each quad lies on the ground, is clipped at
the camera's near plane and filled in the image, so the mask is exact for curved paths and
for paths that start behind the camera. Occlusion by boxes is not applied (as in the
original: the label is where the car will drive, seen or not).
"""

from __future__ import annotations

import cv2
import numpy as np

from cict_jax import geometry
from cict_jax.potential_map import VEHICLE_HALF_WIDTH

INTENTION_LENGTH = 30.0  # metres of future path in the label
_SHIFT = 4


def path_ahead(path_world: np.ndarray, pose: np.ndarray, length: float = INTENTION_LENGTH):
    """The future path in the ego frame, cut to its first ``length`` metres.

    Args:
      path_world: (N, 2) world positions of the ego origin from now on, in driving order.
      pose: (3,) the current ego pose.
      length: metres of arc length to keep (the last point is interpolated).
    Returns:
      (M, 2) float64 ego-frame path, starting where ``path_world`` starts.
    """
    path_world = _check_path(path_world, "path_world")
    return truncate_path(geometry.world_to_ego(path_world, pose), length)


def truncate_path(path_xy: np.ndarray, length: float) -> np.ndarray:
    """Cuts a polyline (N, 2) to its first ``length`` metres of arc length."""
    path_xy = _check_path(path_xy, "path_xy")
    if len(path_xy) < 2:
        return path_xy
    seg = np.linalg.norm(np.diff(path_xy, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    if arc[-1] <= length:
        return path_xy
    k = int(np.searchsorted(arc, length, side="right"))  # first vertex beyond length
    frac = (length - arc[k - 1]) / max(seg[k - 1], 1e-12)
    end = path_xy[k - 1] + frac * (path_xy[k] - path_xy[k - 1])
    return np.concatenate([path_xy[:k], end[None]], axis=0)


def resample_path(path_xy: np.ndarray, spacing: float) -> np.ndarray:
    """Resamples a polyline at (at most) ``spacing`` metres, keeping both end points; repeated
    points (a stopped vehicle) are dropped."""
    path_xy = _check_path(path_xy, "path_xy")
    if len(path_xy) < 2:
        return path_xy
    seg = np.linalg.norm(np.diff(path_xy, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    path_xy = path_xy[keep]
    if len(path_xy) < 2:
        return path_xy
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path_xy, axis=0), axis=1))])
    n = max(int(np.ceil(arc[-1] / spacing)), 1) + 1
    s = np.linspace(0.0, arc[-1], n)
    return np.stack([np.interp(s, arc, path_xy[:, 0]), np.interp(s, arc, path_xy[:, 1])], -1)


def intention_mask(
    path_xy: np.ndarray,
    camera: geometry.Camera,
    *,
    half_width: float = VEHICLE_HALF_WIDTH,
    length: float = INTENTION_LENGTH,
    spacing: float = 0.5,
) -> np.ndarray:
    """Renders I_gt.

    Args:
      path_xy: (N, 2) future path of the ego origin in the current ego frame, metres, in
        driving order (see :func:`path_ahead`).
      camera: the camera.
      half_width: metres either side of the path.
      length: metres of path kept.
      spacing: quad length along the path, metres (smaller: smoother curves).
    Returns:
      (camera.height, camera.width) uint8, 255 on the projected band, 0 elsewhere.
    """
    path = resample_path(truncate_path(path_xy, length), spacing)
    mask = np.zeros((camera.height, camera.width), np.uint8)
    if len(path) < 2:
        return mask
    tangent = np.gradient(path, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], -1)  # to the left
    left = path + half_width * normal
    right = path - half_width * normal
    quads = np.stack([left[:-1], left[1:], right[1:], right[:-1]], axis=1)  # (S, 4, 2)
    quads3 = np.concatenate([quads, np.zeros(quads.shape[:2] + (1,))], axis=-1)
    cam = quads3 @ camera.R.T + camera.t  # (S, 4, 3)
    front = cam[..., 2] >= geometry.NEAR_PLANE
    scale = float(1 << _SHIFT)
    for q, f in zip(cam, front, strict=True):
        if not f.any():
            continue
        poly = q if f.all() else geometry.clip_polygon_near(q)
        if len(poly) < 3:
            continue
        uv = geometry.project_camera_points(camera, poly)
        cv2.fillConvexPoly(mask, np.round(uv * scale).astype(np.int32), 255, cv2.LINE_8, _SHIFT)
    return mask


def _check_path(path: np.ndarray, name: str) -> np.ndarray:
    path = np.asarray(path, dtype=np.float64)
    if path.ndim != 2 or path.shape[1] != 2:
        raise ValueError(f"{name}: expected shape (N, 2) metres, got {path.shape}")
    if not np.all(np.isfinite(path)):
        raise ValueError(f"{name}: contains NaN or inf")
    return path
