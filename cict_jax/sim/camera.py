"""The camera renderer: a :class:`~cict_jax.sim.scene.Scene` seen through a pinhole camera.

The ground is the scene's bird's-eye texture warped into the image through its homography
(one ``cv2.warpPerspective``); the sky fills the pixels whose rays do not reach the ground;
distance haze blends both towards the horizon colour, which also hides the aliasing of very
distant texture. Boxes are drawn as flat-shaded faces (one directional sun plus ambient light),
back faces culled, far to near by the distance from the camera to the box (painter's
algorithm), each face clipped at the camera's near plane.

Boxes whose footprint contains the ego origin (the rear axle) are the ego vehicle itself and
are not drawn.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from cict_jax import geometry
from cict_jax.sim.scene import Scene

# Faces of a box as indices into :func:`cict_jax.geometry.box_corners` (bottom ring 0-3
# front-left, rear-left, rear-right, front-right; top ring 4-7) and their outward normals in
# the box frame (x along the box's length, y across, z up). The bottom face is never seen.
_FACES = np.array([[0, 3, 7, 4], [1, 5, 6, 2], [0, 4, 5, 1], [3, 2, 6, 7], [4, 7, 6, 5]])
_FACE_NORMALS_LOCAL = np.array(
    [[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0]]
)
_SHIFT = 4  # fixed-point bits of the polygon vertices given to OpenCV


@dataclasses.dataclass(frozen=True)
class Lighting:
    """Light and palette of one frame.

    Attributes:
      sun: (3,) unit vector towards the sun, world frame.
      ambient: fraction of a face's colour lit by ambient light.
      diffuse: fraction added for a face facing the sun.
      sky_zenith, sky_horizon: RGB of the sky straight up and at the horizon.
      haze_distance: metres at which the haze covers 63 % (1 - 1/e) of the ground or a box.
      gain: (3,) RGB multiplier of the whole image (white balance and brightness).
    """

    sun: tuple[float, float, float] = (0.36, 0.48, 0.8)
    ambient: float = 0.55
    diffuse: float = 0.45
    sky_zenith: tuple[int, int, int] = (92, 142, 212)
    sky_horizon: tuple[int, int, int] = (196, 214, 232)
    haze_distance: float = 220.0
    gain: tuple[float, float, float] = (1.0, 1.0, 1.0)


# The ranges random_lighting draws from: the datasets' weather.
SUN_ELEVATION_RANGE_DEG = (20.0, 75.0)
BRIGHTNESS_RANGE = (0.8, 1.2)
WHITE_BALANCE_RANGE = (0.94, 1.06)  # per-channel factor on the brightness
AMBIENT_RANGE = (0.45, 0.65)


def random_lighting(rng: np.random.Generator) -> Lighting:
    """Draws a lighting condition: sun position, brightness, white balance and sky colours."""
    azimuth = rng.uniform(0, 2 * math.pi)
    elevation = rng.uniform(*(math.radians(d) for d in SUN_ELEVATION_RANGE_DEG))
    sun = (
        math.cos(elevation) * math.cos(azimuth),
        math.cos(elevation) * math.sin(azimuth),
        math.sin(elevation),
    )
    brightness = rng.uniform(*BRIGHTNESS_RANGE)
    gain = tuple(float(brightness * g) for g in rng.uniform(*WHITE_BALANCE_RANGE, size=3))
    overcast = rng.uniform(0.0, 1.0)
    zenith = np.array([92, 142, 212]) * (1 - overcast) + np.array([165, 170, 178]) * overcast
    horizon = np.array([196, 214, 232]) * (1 - overcast) + np.array([200, 202, 206]) * overcast
    return Lighting(
        sun=sun,
        ambient=float(rng.uniform(*AMBIENT_RANGE)),
        diffuse=float(rng.uniform(0.3, 0.5)),
        sky_zenith=tuple(int(v) for v in zenith),
        sky_horizon=tuple(int(v) for v in horizon),
        haze_distance=float(rng.uniform(150.0, 300.0)),
        gain=gain,
    )


def render_camera(
    scene: Scene,
    ego_pose: np.ndarray,
    camera: geometry.Camera,
    rng: np.random.Generator | None = None,
    *,
    lighting: Lighting | None = None,
    max_distance: float = 200.0,
) -> np.ndarray:
    """Renders the camera image of ``scene`` from the ego pose.

    Args:
      scene: ground texture and boxes (world frame).
      ego_pose: (3,) world (x, y, yaw) of the ego rear axle, metres and radians.
      camera: the camera, mounted in the ego frame.
      rng: if given (and ``lighting`` is not), the lighting is randomised with it
        (:func:`random_lighting`); otherwise the default :class:`Lighting`.
      lighting: an explicit lighting condition.
      max_distance: boxes farther than this from the camera are not drawn, metres.
    Returns:
      (camera.height, camera.width, 3) uint8 RGB.
    """
    ego_pose = np.array(geometry.check_pose(ego_pose, "ego_pose"))
    if lighting is None:
        lighting = random_lighting(rng) if rng is not None else Lighting()
    sky_weight, distance, _ = _camera_tables(camera)
    ground = _render_ground(scene, ego_pose, camera)
    horizon = np.asarray(lighting.sky_horizon, np.float32)
    zenith = np.asarray(lighting.sky_zenith, np.float32)
    haze = 1.0 - np.exp(distance * np.float32(-1.0 / lighting.haze_distance))  # 1 in the sky
    # Ground pixels fade to the horizon colour with distance; sky pixels get the gradient
    # (sky_weight is 0 on the ground, so one expression serves both).
    target = horizon + sky_weight[..., None] * (zenith - horizon)
    image = ground.astype(np.float32)
    image *= (1.0 - haze)[..., None]
    image += haze[..., None] * target
    image = image.astype(np.uint8)
    _draw_boxes(image, scene, ego_pose, camera, lighting, max_distance)
    if lighting.gain != (1.0, 1.0, 1.0):
        lut = np.clip(np.arange(256)[:, None] * np.asarray(lighting.gain)[None], 0, 255)
        image = cv2.LUT(image, lut.astype(np.uint8).reshape(256, 1, 3))
    return image


def _render_ground(scene: Scene, ego_pose: np.ndarray, camera: geometry.Camera) -> np.ndarray:
    tex = scene.ground
    x0, y0 = tex.origin
    texture_to_world = np.array(
        [[tex.resolution, 0.0, x0], [0.0, tex.resolution, y0], [0.0, 0.0, 1.0]]
    )
    h = (
        geometry.ground_to_image_homography(camera)
        @ geometry.world_to_ego_matrix(ego_pose)
        @ texture_to_world
    )
    border = tuple(int(v) for v in tex.image[0, 0])
    return cv2.warpPerspective(
        tex.image, h, (camera.width, camera.height), flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT, borderValue=border,
    )


_TABLE_CACHE: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _camera_tables(camera: geometry.Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-pixel sky gradient weight (0 on the ground), distance to the ground along the ray
    (inf in the sky) and "the ray meets the ground" flag, all (H, W).

    Fixed per camera (cached): the world is flat and the camera rigidly mounted.
    """
    key = (camera.K.tobytes(), camera.R.tobytes(), camera.t.tobytes(), camera.height,
           camera.width)
    tables = _TABLE_CACHE.get(key)
    if tables is not None:
        return tables
    rays = geometry.ray_directions_ego(camera, geometry.pixel_centres(camera.height, camera.width))
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    height = camera.position_ego[2]
    ground_ok = rays[..., 2] < -1e-6
    distance = np.where(ground_ok, height / np.maximum(-rays[..., 2], 1e-6), np.inf)
    sky_weight = np.where(ground_ok, 0.0, np.sqrt(np.clip(rays[..., 2], 0.0, 1.0)))
    if len(_TABLE_CACHE) >= 16:
        _TABLE_CACHE.pop(next(iter(_TABLE_CACHE)))
    tables = (sky_weight.astype(np.float32), distance.astype(np.float32), ground_ok)
    _TABLE_CACHE[key] = tables
    return tables


def _draw_boxes(
    image: np.ndarray,
    scene: Scene,
    ego_pose: np.ndarray,
    camera: geometry.Camera,
    lighting: Lighting,
    max_distance: float,
) -> None:
    if len(scene.boxes) == 0:
        return
    boxes = geometry.boxes_world_to_ego(scene.boxes, ego_pose)
    cam_pos = camera.position_ego
    # Distance from the camera to the nearest point of each box.
    d = cam_pos[None, :2] - boxes[:, :2]
    c, s = np.cos(boxes[:, 3]), np.sin(boxes[:, 3])
    local = np.stack([d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c], -1)
    excess = np.maximum(np.abs(local) - boxes[:, 4:6] / 2, 0.0)
    z_excess = np.maximum(
        np.maximum(boxes[:, 2] - cam_pos[2], cam_pos[2] - boxes[:, 2] - boxes[:, 6]), 0.0
    )
    distance = np.sqrt((excess**2).sum(-1) + z_excess**2)
    is_ego = geometry.points_in_footprints(np.zeros((1, 2)), boxes)[0]
    corners = geometry.box_corners(boxes)  # (N, 8, 3) ego
    corners_cam = corners @ camera.R.T + camera.t
    in_front = (corners_cam[..., 2] > geometry.NEAR_PLANE).any(axis=1)
    draw = in_front & ~is_ego & (distance <= max_distance)
    if not draw.any():
        return
    # Cull boxes entirely outside the left / right / top / bottom of the view frustum.
    fx, fy, cx, cy = camera.K[0, 0], camera.K[1, 1], camera.K[0, 2], camera.K[1, 2]
    zc = np.maximum(corners_cam[..., 2], geometry.NEAR_PLANE)
    u = cx + fx * corners_cam[..., 0] / zc
    v = cy + fy * corners_cam[..., 1] / zc
    all_front = (corners_cam[..., 2] > geometry.NEAR_PLANE).all(axis=1)
    outside = all_front & (
        (u < 0).all(1) | (u > camera.width).all(1) | (v < 0).all(1) | (v > camera.height).all(1)
    )
    draw &= ~outside

    # Face normals and visibility (camera on the outer side of the face plane).
    yaw_world = scene.boxes[:, 3]
    cw, sw = np.cos(yaw_world), np.sin(yaw_world)
    nl = _FACE_NORMALS_LOCAL
    normals_world = np.stack(
        [cw[:, None] * nl[None, :, 0] - sw[:, None] * nl[None, :, 1],
         sw[:, None] * nl[None, :, 0] + cw[:, None] * nl[None, :, 1],
         np.broadcast_to(nl[None, :, 2], (len(boxes), 5))], axis=-1
    )  # (N, 5, 3)
    ce, se = np.cos(boxes[:, 3]), np.sin(boxes[:, 3])
    normals_ego = np.stack(
        [ce[:, None] * nl[None, :, 0] - se[:, None] * nl[None, :, 1],
         se[:, None] * nl[None, :, 0] + ce[:, None] * nl[None, :, 1],
         np.broadcast_to(nl[None, :, 2], (len(boxes), 5))], axis=-1
    )
    face_points = corners[:, _FACES[:, 0], :]  # (N, 5, 3)
    visible = ((cam_pos[None, None] - face_points) * normals_ego).sum(-1) > 0
    sun = np.asarray(lighting.sun, np.float64)
    sun = sun / np.linalg.norm(sun)
    shade = lighting.ambient + lighting.diffuse * np.clip(normals_world @ sun, 0.0, None)
    haze = 1.0 - np.exp(-distance / lighting.haze_distance)
    horizon = np.asarray(lighting.sky_horizon, np.float64)
    base = scene.colors.astype(np.float64)
    face_colors = base[:, None, :] * shade[..., None]
    face_colors = face_colors * (1 - haze[:, None, None]) + haze[:, None, None] * horizon
    face_colors = np.clip(face_colors, 0, 255)

    scale = float(1 << _SHIFT)
    pts_all = np.round(np.stack([u, v], -1) * scale).astype(np.int32)  # (N, 8, 2)
    for n in np.flatnonzero(draw)[np.argsort(-distance[draw], kind="stable")]:
        front = bool(all_front[n])
        colors = face_colors[n].tolist()
        for f in np.flatnonzero(visible[n]):
            if front:
                pts = pts_all[n, _FACES[f]]
            else:
                quad = geometry.clip_polygon_near(corners_cam[n, _FACES[f]])
                if len(quad) < 3:
                    continue
                pts = np.round(geometry.project_camera_points(camera, quad) * scale).astype(
                    np.int32)
            cv2.fillConvexPoly(image, pts, colors[f], lineType=cv2.LINE_AA, shift=_SHIFT)
