"""A heading-up bird's-eye picture of the town around the ego, for episode videos.

Heading-up: the ego always points to the top of the picture, so the top view reads the same
way as the camera and the potential map beside it in a video frame (the ego's left is the
picture's left). A small arrow in the corner shows north.

Picture frame: ``size`` x ``size`` pixels covering ``metres`` x ``metres`` of ground; the ego's
rear axle (the ego frame's origin) sits at the continuous pixel position
``(u, v) = (size / 2, EGO_ROW_FRACTION * size)`` (OpenCV convention: integer values at pixel
centres), so about two thirds of the view lies ahead of the car. A world point with ego-frame
coordinates ``(x forward, y left)`` metres is drawn at
``u = size / 2 - y * size / metres``, ``v = EGO_ROW_FRACTION * size - x * size / metres``.
"""

from __future__ import annotations

import cv2
import numpy as np

from cict_jax import geometry
from cict_jax.sim import town as town_lib
from cict_jax.sim import traffic as traffic_lib
from cict_jax.sim import world as world_lib

EGO_ROW_FRACTION = 0.65

# Colours, RGB uint8.
BACKGROUND_COLOR = (46, 58, 46)  # grass / unbuilt ground
ROAD_COLOR = (92, 92, 96)
LANE_LINE_COLOR = (150, 150, 150)
ROUTE_COLOR = (70, 140, 255)
DRIVEN_COLOR = (255, 160, 0)
PLAN_COLOR = (235, 30, 30)
EGO_COLOR = (0, 230, 255)
OUTLINE_COLOR = (20, 20, 20)
PEDESTRIAN_RADIUS = 0.6  # metres; pedestrians are drawn as discs at least this large

_SHIFT = 4  # sub-pixel bits for OpenCV's anti-aliased drawing
_ONE = 1 << _SHIFT


def top_view_transform(pose: np.ndarray, *, size: int, metres: float) -> np.ndarray:
    """The (2, 3) affine map from world metres to top-view pixels (u, v) around ``pose``.

    Args:
      pose: (3,) ego rear-axle pose (x, y, yaw) in the world frame, metres / radians.
      size: picture side, pixels.
      metres: ground side covered by the picture, metres.
    Returns:
      (2, 3) float64 ``A`` with ``[u, v] = A @ [x, y, 1]``.
    """
    x0, y0, yaw = geometry.check_pose(pose)
    ppm = size / metres
    c, s = np.cos(yaw), np.sin(yaw)
    # Ego frame: x_e = c dx + s dy, y_e = -s dx + c dy; u = u0 - ppm y_e, v = v0 - ppm x_e.
    linear = np.array([[ppm * s, -ppm * c], [-ppm * c, -ppm * s]])
    u0, v0 = size / 2.0, EGO_ROW_FRACTION * size
    offset = np.array([u0, v0]) - linear @ np.array([x0, y0])
    return np.concatenate([linear, offset[:, None]], 1)


def world_to_top_view(
    points: np.ndarray, pose: np.ndarray, *, size: int, metres: float
) -> np.ndarray:
    """World points (N, 2) metres -> (N, 2) float64 top-view pixels (u = column, v = row)."""
    points = np.asarray(points, np.float64).reshape(-1, 2)
    a = top_view_transform(pose, size=size, metres=metres)
    return points @ a[:, :2].T + a[:, 2]


def _fixed(uv: np.ndarray) -> np.ndarray:
    return np.round(uv * _ONE).astype(np.int32)


def _visible(centres: np.ndarray, radii: np.ndarray, anchor: np.ndarray, reach: float):
    return np.hypot(centres[:, 0] - anchor[0], centres[:, 1] - anchor[1]) < reach + radii


def _draw_boxes(image, boxes, colors, pose, size, metres, anchor, reach, outline=OUTLINE_COLOR):
    if len(boxes) == 0:
        return
    radii = 0.5 * np.hypot(boxes[:, 4], boxes[:, 5])
    keep = _visible(boxes[:, :2], radii, anchor, reach)
    corners = geometry.box_corners(boxes[keep])[:, :4, :2] if keep.any() else np.zeros((0, 4, 2))
    for quad, color in zip(corners, np.asarray(colors)[keep], strict=True):
        pts = _fixed(world_to_top_view(quad, pose, size=size, metres=metres)).reshape(-1, 1, 2)
        col = tuple(int(c) for c in color)
        cv2.fillPoly(image, [pts], col, cv2.LINE_AA, _SHIFT)
        cv2.polylines(image, [pts], True, outline, 1, cv2.LINE_AA, _SHIFT)


def _runs_near(points: np.ndarray, anchor: np.ndarray, reach: float) -> list[np.ndarray]:
    """The maximal runs of consecutive ``points`` within ``reach`` of ``anchor``, each with one
    extra point on either side, so that segments crossing the picture's edge are kept. Drawing
    only these keeps thick anti-aliased lines cheap when most of a polyline is out of view."""
    near = np.hypot(points[:, 0] - anchor[0], points[:, 1] - anchor[1]) < reach
    near[1:] |= near[:-1].copy()
    near[:-1] |= near[1:].copy()
    edges = np.flatnonzero(np.diff(np.concatenate([[0], near.astype(np.int8), [0]])))
    return [points[a:b] for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _draw_path(image, points, pose, size, metres, color, thickness, *, reach, dots=False):
    points = np.asarray(points, np.float64)
    if points.size == 0:
        return
    if points.ndim != 2 or points.shape[-1] != 2:
        raise ValueError(f"path: expected shape (M, 2) world metres, got {points.shape}")
    points = points[np.all(np.isfinite(points), axis=1)]
    for run in _runs_near(points, pose[:2], reach):
        pts = _fixed(world_to_top_view(run, pose, size=size, metres=metres))
        if len(pts) > 1:
            cv2.polylines(image, [pts.reshape(-1, 1, 2)], False, color, thickness, cv2.LINE_AA,
                          _SHIFT)
        if dots or len(pts) == 1:
            for p in pts[:: max(1, len(pts) // 12)]:
                cv2.circle(image, (int(p[0]), int(p[1])), thickness * _ONE, color, -1,
                           cv2.LINE_AA, _SHIFT)


def _draw_north_arrow(image: np.ndarray, yaw: float) -> None:
    size = image.shape[0]
    centre = np.array([size - 18.0, 18.0])
    # North (world +y) in ego coordinates is (sin yaw, cos yaw); up in the picture is ego +x.
    direction = np.array([-np.cos(yaw), -np.sin(yaw)])  # (du, dv) of world +y
    tip, tail = centre + 11 * direction, centre - 7 * direction
    cv2.arrowedLine(image, tuple(int(v) for v in _fixed(tail)), tuple(int(v) for v in _fixed(tip)),
                    (235, 235, 235), 2, cv2.LINE_AA, _SHIFT, 0.45)
    cv2.putText(image, "N", (int(centre[0]) - 16, int(centre[1]) + 14), cv2.FONT_HERSHEY_SIMPLEX,
                0.35, (235, 235, 235), 1, cv2.LINE_AA)


def _draw_scale_bar(image: np.ndarray, metres: float) -> None:
    size = image.shape[0]
    bar_m = 10.0 if metres <= 120 else 50.0
    length = bar_m * size / metres
    y = size - 10
    cv2.line(image, (8, y), (int(8 + length), y), (235, 235, 235), 2, cv2.LINE_AA)
    cv2.putText(image, f"{bar_m:.0f} m", (int(12 + length), y + 4), cv2.FONT_HERSHEY_SIMPLEX,
                0.35, (235, 235, 235), 1, cv2.LINE_AA)


def render_top_view(
    state: world_lib.WorldState,
    driven_path: np.ndarray,
    plan_world: np.ndarray | None = None,
    *,
    size: int = 320,
    metres: float = 60.0,
) -> np.ndarray:
    """Draws the town around the ego, heading-up (see the module docstring for the frame).

    Layers, bottom to top: roads (every lane polyline as a band of the lane width, road lanes
    with a thin centre line), the planned route (translucent blue), buildings and parked cars
    (their own colours), the driven path (orange), traffic cars (their colours), pedestrians
    (discs), the current plan (red) and the ego body (cyan). Everything is anti-aliased.

    Args:
      state: the world now.
      driven_path: (M, 2) world metres, the ego's past rear-axle positions (M may be 0).
        Non-finite rows are skipped (also in ``plan_world``).
      plan_world: (K, 2) world metres, the current plan's positions; None draws no plan.
      size: picture side, pixels (>= 32).
      metres: ground side covered by the picture, metres (> 0).
    Returns:
      (size, size, 3) uint8 RGB.
    """
    if not isinstance(size, (int, np.integer)) or size < 32:
        raise ValueError(f"render_top_view: size must be an integer >= 32 pixels, got {size!r}")
    if not (np.isfinite(metres) and metres > 0):
        raise ValueError(f"render_top_view: metres must be > 0, got {metres!r}")
    st = state.static
    town = st.town
    pose = state.ego_pose
    ppm = size / metres
    anchor = pose[:2]
    # Any point within this distance of the rear axle may be inside the picture.
    reach = metres * np.hypot(0.5, max(EGO_ROW_FRACTION, 1 - EGO_ROW_FRACTION)) + 1.0
    image = np.empty((size, size, 3), np.uint8)
    image[:] = BACKGROUND_COLOR

    lane_px = max(1, int(round(town.config.lane_width * ppm)))
    # One distance test over all lane points picks the few lanes in view.
    all_points = np.concatenate([lane.points for lane in town.lanes])
    starts = np.cumsum([0] + [len(lane.points) for lane in town.lanes[:-1]])
    near = np.hypot(all_points[:, 0] - anchor[0], all_points[:, 1] - anchor[1]) < reach
    in_view = [town.lanes[i] for i in np.flatnonzero(np.logical_or.reduceat(near, starts))]
    for lane in in_view:
        _draw_path(image, lane.points, pose, size, metres, ROAD_COLOR, lane_px, reach=reach)
    for lane in in_view:
        if lane.kind == town_lib.ROAD:
            _draw_path(image, lane.points, pose, size, metres, LANE_LINE_COLOR, 1, reach=reach)

    route_layer = image.copy()
    _draw_path(route_layer, st.route.points, pose, size, metres, ROUTE_COLOR,
               max(2, int(round(0.6 * lane_px))), reach=reach)
    image = cv2.addWeighted(route_layer, 0.45, image, 0.55, 0.0)

    _draw_boxes(image, town.static_boxes, town.static_colors, pose, size, metres, anchor, reach)
    _draw_path(image, driven_path, pose, size, metres, DRIVEN_COLOR, 2, reach=reach)
    car_boxes = traffic_lib.car_boxes(st.table, state.cars)
    _draw_boxes(image, car_boxes, state.cars.color, pose, size, metres, anchor, reach)

    ped_boxes, ped_colors = traffic_lib.pedestrian_boxes(town, state.pedestrians)
    if len(ped_boxes):
        keep = _visible(ped_boxes[:, :2], np.zeros(len(ped_boxes)), anchor, reach)
        radius = max(2.0, PEDESTRIAN_RADIUS * ppm)
        uv = world_to_top_view(ped_boxes[keep, :2], pose, size=size, metres=metres)
        for p, color in zip(_fixed(uv), ped_colors[keep], strict=True):
            col = tuple(int(c) for c in color)
            cv2.circle(image, (int(p[0]), int(p[1])), int(radius * _ONE), col, -1, cv2.LINE_AA,
                       _SHIFT)
            cv2.circle(image, (int(p[0]), int(p[1])), int(radius * _ONE), (250, 250, 250), 1,
                       cv2.LINE_AA, _SHIFT)

    if plan_world is not None:
        _draw_path(image, plan_world, pose, size, metres, PLAN_COLOR, 2, reach=reach, dots=True)
    ego = world_lib.ego_box(state)[None]
    _draw_boxes(image, ego, np.array([EGO_COLOR]), pose, size, metres, anchor, reach)

    _draw_north_arrow(image, float(pose[2]))
    _draw_scale_bar(image, metres)
    return image


__all__ = [
    "EGO_COLOR",
    "EGO_ROW_FRACTION",
    "render_top_view",
    "top_view_transform",
    "world_to_top_view",
]

