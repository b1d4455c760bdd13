"""Rigid transforms, the pinhole camera and the ground-plane homography (docs/conventions.md,
"Frames and units", "Camera and images").

Frames:
  * world: x east, y north, z up (metres); yaw counter-clockwise from +x (radians).
  * ego: x forward, y left, z up, origin at the rear axle on the ground. A pose is
    ``(x, y, yaw)``: the ego origin and heading in the world frame.
  * camera: x right, y down, z forward (OpenCV). A camera point is
    ``p_cam = R @ p_ego + t``.
  * image: continuous pixel coordinates ``(u, v)`` = (column, row) with integer values at pixel
    centres (OpenCV's convention: pixel ``(r, c)`` covers ``[c - 0.5, c + 0.5) x [r - 0.5, r +
    0.5)``).

Everything here is NumPy (float64) and pure; the potential-map grid, its homography to the
image and the differentiable IPM live in :mod:`cict_jax.potential_map`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

# Closest distance in front of the camera that is still rendered / projected, metres.
NEAR_PLANE = 0.05


# --------------------------------------------------------------------------------------------
# SE(2) / SE(3)
# --------------------------------------------------------------------------------------------


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Wraps radians to [-pi, pi)."""
    return (np.asarray(angle, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi


def rotation_2d(yaw: float) -> np.ndarray:
    """(2, 2) rotation matrix of a counter-clockwise angle ``yaw`` (radians)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


def pose_matrix(pose: np.ndarray) -> np.ndarray:
    """(3, 3) homogeneous SE(2) matrix mapping ego (x, y, 1) to world for ``pose`` (x, y, yaw)."""
    x, y, yaw = check_pose(pose)
    m = np.eye(3)
    m[:2, :2] = rotation_2d(yaw)
    m[:2, 2] = (x, y)
    return m


def world_to_ego_matrix(pose: np.ndarray) -> np.ndarray:
    """(3, 3) homogeneous SE(2) matrix mapping world (x, y, 1) to ego for ``pose``."""
    x, y, yaw = check_pose(pose)
    m = np.eye(3)
    rot_t = rotation_2d(yaw).T
    m[:2, :2] = rot_t
    m[:2, 2] = -rot_t @ np.array([x, y])
    return m


def world_to_ego(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World points to the ego frame of ``pose``.

    Args:
      points: (..., 2) or (..., 3) metres, world frame (z, if present, is unchanged: the world
        is flat and the ego origin is on the ground).
      pose: (3,) ego pose (x, y, yaw) in the world, metres and radians.
    Returns:
      Same shape as ``points``, ego frame, float64.
    """
    points = _check_points(points, "points")
    x, y, yaw = check_pose(pose)
    rot_t = rotation_2d(yaw).T
    out = points.copy()
    out[..., :2] = (points[..., :2] - np.array([x, y])) @ rot_t.T
    return out


def ego_to_world(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Inverse of :func:`world_to_ego`: (..., 2|3) ego points -> world."""
    points = _check_points(points, "points")
    x, y, yaw = check_pose(pose)
    out = points.copy()
    out[..., :2] = points[..., :2] @ rotation_2d(yaw).T + np.array([x, y])
    return out


def compose_poses(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pose ``b`` given in the frame of pose ``a``, expressed in ``a``'s parent: a (+) b."""
    ax, ay, ayaw = check_pose(a)
    bx, by, byaw = check_pose(b)
    dx, dy = rotation_2d(ayaw) @ np.array([bx, by])
    return np.array([ax + dx, ay + dy, float(wrap_angle(ayaw + byaw))])


def relative_pose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pose ``b`` expressed in the frame of pose ``a`` (both in the same parent): a^-1 (+) b."""
    ax, ay, ayaw = check_pose(a)
    bx, by, byaw = check_pose(b)
    dx, dy = rotation_2d(ayaw).T @ np.array([bx - ax, by - ay])
    return np.array([dx, dy, float(wrap_angle(byaw - ayaw))])


def boxes_world_to_ego(boxes: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """(N, 7) world boxes (x, y, z_bottom, yaw, length, width, height) -> ego-frame boxes."""
    boxes = np.asarray(boxes, dtype=np.float64)
    if boxes.ndim != 2 or boxes.shape[1] != 7:
        raise ValueError(f"boxes: expected shape (N, 7), got {boxes.shape}")
    out = boxes.copy()
    out[:, :2] = world_to_ego(boxes[:, :2], pose)
    out[:, 3] = wrap_angle(boxes[:, 3] - float(pose[2]))
    return out


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """Corners of (N, 7) boxes, in the boxes' own frame (world or ego).

    Returns:
      (N, 8, 3): corners 0-3 on the bottom, 4-7 on the top, each ring counter-clockwise seen
      from above starting at (+length/2, +width/2): front-left, rear-left, rear-right,
      front-right.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    signs = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], np.float64)
    half = boxes[:, None, 4:6] / 2  # (N, 1, 2)
    local = signs[None] * half  # (N, 4, 2)
    c, s = np.cos(boxes[:, 3])[:, None], np.sin(boxes[:, 3])[:, None]
    xy = np.stack(
        [c * local[..., 0] - s * local[..., 1], s * local[..., 0] + c * local[..., 1]], axis=-1
    ) + boxes[:, None, :2]
    bottom = np.broadcast_to(boxes[:, None, 2:3], (len(boxes), 4, 1))
    top = bottom + boxes[:, None, 6:7]
    return np.concatenate(
        [np.concatenate([xy, bottom], -1), np.concatenate([xy, top], -1)], axis=1
    )


def points_in_footprints(points_xy: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(P, N) bool: whether ground point p lies inside the footprint of box n (same frame)."""
    points_xy = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    d = points_xy[:, None, :] - boxes[None, :, :2]
    c, s = np.cos(boxes[:, 3]), np.sin(boxes[:, 3])
    along = d[..., 0] * c + d[..., 1] * s
    across = -d[..., 0] * s + d[..., 1] * c
    return (np.abs(along) <= boxes[:, 4] / 2) & (np.abs(across) <= boxes[:, 5] / 2)


def check_pose(pose: np.ndarray, name: str = "pose") -> tuple[float, float, float]:
    """Validates a (3,) pose (x, y, yaw) and returns it as floats."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (3,) or not np.all(np.isfinite(pose)):
        raise ValueError(f"{name}: expected finite (x, y, yaw) of shape (3,), got {pose!r}")
    return float(pose[0]), float(pose[1]), float(pose[2])


def _check_points(points: np.ndarray, name: str) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim < 1 or points.shape[-1] not in (2, 3):
        raise ValueError(f"{name}: expected shape (..., 2) or (..., 3) metres, got {points.shape}")
    return points


# --------------------------------------------------------------------------------------------
# Pinhole camera
# --------------------------------------------------------------------------------------------

# Rotation from ego axes (x forward, y left, z up) to camera axes (x right, y down, z forward).
EGO_TO_CAMERA_AXES = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


@dataclasses.dataclass(frozen=True, eq=False)
class Camera:
    """A pinhole camera rigidly mounted on the ego vehicle (no distortion).

    Attributes:
      K: (3, 3) intrinsics, pixels (fx, fy, cx, cy; OpenCV convention).
      R: (3, 3) rotation ego -> camera.
      t: (3,) translation, metres: ``p_cam = R @ p_ego + t``.
      height: image rows.
      width: image columns.
    """

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    height: int
    width: int

    def __post_init__(self) -> None:
        for name, shape in (("K", (3, 3)), ("R", (3, 3)), ("t", (3,))):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != shape or not np.all(np.isfinite(value)):
                raise ValueError(f"Camera.{name}: expected finite shape {shape}, got {value.shape}")
            object.__setattr__(self, name, value)
        if not np.allclose(self.R @ self.R.T, np.eye(3), atol=1e-9):
            raise ValueError("Camera.R: expected a rotation matrix (orthonormal)")
        if self.height <= 0 or self.width <= 0:
            raise ValueError(f"Camera: image size must be positive, got {self.height}x{self.width}")

    @property
    def position_ego(self) -> np.ndarray:
        """(3,) optical centre in the ego frame, metres."""
        return -self.R.T @ self.t

    @property
    def image_shape(self) -> tuple[int, int]:
        """(height, width) pixels."""
        return (self.height, self.width)

    def resized(self, height: int, width: int) -> Camera:
        """The same camera with its image resampled to ``height`` x ``width`` pixels."""
        sx, sy = width / self.width, height / self.height
        scale = np.diag([sx, sy, 1.0])
        # Pixel centres at integers: a resize maps u -> (u + 0.5) * s - 0.5.
        scale[0, 2] = 0.5 * sx - 0.5
        scale[1, 2] = 0.5 * sy - 0.5
        return Camera(scale @ self.K, self.R, self.t, height, width)


def carla_camera(
    height: int = 128,
    width: int = 256,
    *,
    fov_deg: float = 120.0,
    x: float = 0.5,
    z: float = 2.5,
) -> Camera:
    """The original's CARLA rig: level, looking forward, ``x`` m ahead of the ego origin and
    ``z`` m above the ground, horizontal field of view ``fov_deg``, square pixels.

    CARLA's intrinsics put the principal point at (W/2, H/2) and f = W / (2 tan(fov/2)); we
    keep them (f = 73.9 px at 256 wide, 120 deg). The ego origin here is the rear axle
    (docs/conventions.md, "Frames and units"), where the original measured from the vehicle's
    CARLA origin.
    """
    f = width / (2.0 * math.tan(math.radians(fov_deg) / 2.0))
    K = np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])
    R = EGO_TO_CAMERA_AXES
    t = -R @ np.array([x, 0.0, z])
    return Camera(K, R, t, height, width)


def ego_to_camera(camera: Camera, points_ego: np.ndarray) -> np.ndarray:
    """(N, 3) ego points -> (N, 3) camera-frame points, metres."""
    points_ego = np.asarray(points_ego, dtype=np.float64)
    if points_ego.ndim != 2 or points_ego.shape[1] != 3:
        raise ValueError(f"points_ego: expected shape (N, 3) metres, got {points_ego.shape}")
    return points_ego @ camera.R.T + camera.t


def project_camera_points(camera: Camera, points_cam: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points -> (N, 2) pixel (u, v). Points must have z > 0."""
    uvw = points_cam @ camera.K.T
    with np.errstate(divide="ignore", invalid="ignore"):
        return uvw[:, :2] / uvw[:, 2:3]


def project_points(camera: Camera, points_ego: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Projects ego-frame points into the image.

    Args:
      camera: the camera.
      points_ego: (N, 3) metres, ego frame.
    Returns:
      uv: (N, 2) float64 pixel (u = column, v = row); meaningless where ``depth <= 0``.
      depth: (N,) float64 camera z, metres (positive in front of the camera).
    """
    cam = ego_to_camera(camera, points_ego)
    return project_camera_points(camera, cam), cam[:, 2]


def ground_to_image_homography(camera: Camera) -> np.ndarray:
    """(3, 3) homography from ego ground (x, y, 1) (z = 0) to image (u, v, 1)."""
    return camera.K @ np.column_stack([camera.R[:, 0], camera.R[:, 1], camera.t])


def image_to_ground_homography(camera: Camera) -> np.ndarray:
    """(3, 3) homography from image (u, v, 1) to ego ground (x, y, 1); valid below the horizon."""
    return np.linalg.inv(ground_to_image_homography(camera))


def apply_homography(h: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Applies a (3, 3) homography to (..., 2) points.

    Returns:
      (..., 2) mapped points and (...,) the homogeneous scale w (its sign tells whether a
      ground point lies in front of the camera: w is the camera depth for
      :func:`ground_to_image_homography`).
    """
    points = np.asarray(points, dtype=np.float64)
    mapped = points @ h[:, :2].T + h[:, 2]
    w = mapped[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return mapped[..., :2] / w[..., None], w


def ground_to_image(camera: Camera, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ego ground points (..., 2) metres -> image (..., 2) pixels and (...,) camera depth."""
    return apply_homography(ground_to_image_homography(camera), xy)


def image_to_ground(camera: Camera, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Image points (..., 2) pixels -> ego ground (..., 2) metres and (...,) bool ``valid``.

    ``valid`` is False for pixels on or above the horizon (their rays never reach the ground
    in front of the camera).
    """
    uv = np.asarray(uv, dtype=np.float64)
    rays = ray_directions_ego(camera, uv)
    valid = rays[..., 2] < -1e-12
    xy, _ = apply_homography(image_to_ground_homography(camera), uv)
    return xy, valid


def ray_directions_ego(camera: Camera, uv: np.ndarray) -> np.ndarray:
    """(..., 2) pixels -> (..., 3) ego-frame ray directions (unnormalised, camera z = 1)."""
    uv = np.asarray(uv, dtype=np.float64)
    k_inv = np.linalg.inv(camera.K)
    cam = uv @ k_inv[:, :2].T + k_inv[:, 2]
    return cam @ camera.R  # R^T applied to row vectors


def pixel_centres(height: int, width: int) -> np.ndarray:
    """(H, W, 2) (u, v) pixel-centre coordinates of an image."""
    v, u = np.meshgrid(np.arange(height, dtype=np.float64), np.arange(width, dtype=np.float64),
                       indexing="ij")
    return np.stack([u, v], axis=-1)


def clip_polygon_near(points_cam: np.ndarray, near: float = NEAR_PLANE) -> np.ndarray:
    """Clips a planar polygon (camera frame) to the half-space z >= ``near``.

    Sutherland-Hodgman against one plane; keeps vertex order.

    Args:
      points_cam: (M, 3) polygon vertices in order, camera frame, metres.
      near: the near plane, metres.
    Returns:
      (M', 3) clipped polygon (M' may be 0).
    """
    z = points_cam[:, 2]
    inside = z >= near
    if inside.all():
        return points_cam
    if not inside.any():
        return points_cam[:0]
    out = []
    m = len(points_cam)
    for i in range(m):
        a, b = points_cam[i], points_cam[(i + 1) % m]
        ina, inb = inside[i], inside[(i + 1) % m]
        if ina:
            out.append(a)
        if ina != inb:
            s = (near - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.asarray(out)
