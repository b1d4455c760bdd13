"""The routing planning map R (docs/conventions.md, "Route map"; paper appendix "Definition of
Routing Planning
Maps").

Offline: the planned route is drawn once into a raster of the whole town (the original: 12 px
per metre, a 2.5 m wide line), optionally over the road network. Online: the raster is cropped
around the (noisy) GPS position and rotated by the (noisy) IMU yaw so the heading points up,
keeping 25 m across and 20 m ahead with the vehicle at the bottom centre; the crop is resized
to the generator's 128 x 256. Both steps go through an isotropic 12 px/m intermediate (300 x
240 px), so the route's width is the same in every direction before the final resize (which,
as in the original, is anisotropic: 25 m -> 256 columns, 20 m -> 128 rows).

:func:`draw_route_map` draws the same crop straight from the route polyline without the
whole-town raster (same geometry, no memory for the raster).

Values: background 0, road network ``ROAD_VALUE``, route 255; returned as RGB (grey on all
three channels), uint8.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from cict_jax import geometry

PIXELS_PER_METRE = 12.0
ROUTE_WIDTH = 2.5  # metres
CROP_WIDTH = 25.0  # metres across
CROP_AHEAD = 20.0  # metres ahead
OUTPUT_SHAPE = (128, 256)
ROUTE_VALUE = 255
ROAD_VALUE = 80
_SHIFT = 4


@dataclasses.dataclass(frozen=True)
class RouteRaster:
    """The offline route raster of a town.

    Pixel (row r, col c) has its centre at world (x0 + c * resolution, y0 + r * resolution)
    (the :class:`~cict_jax.sim.scene.GroundTexture` convention).

    Attributes:
      image: (H, W) uint8: 0 background, ``ROAD_VALUE`` roads, ``ROUTE_VALUE`` route.
      origin: (x0, y0) world metres of the centre of pixel (0, 0).
      resolution: metres per pixel.
    """

    image: np.ndarray
    origin: tuple[float, float]
    resolution: float


def _check_polyline(points: np.ndarray, name: str) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 2 or len(points) < 1:
        raise ValueError(f"{name}: expected shape (N, 2) world metres with N >= 1, got "
                         f"{points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError(f"{name}: contains NaN or inf")
    return points


def _polyline(image, pts_px, value, thickness_px):
    pts = np.round(pts_px * (1 << _SHIFT)).astype(np.int32).reshape(-1, 1, 2)
    cv2.polylines(image, [pts], False, value, thickness=thickness_px, lineType=cv2.LINE_AA,
                  shift=_SHIFT)
    if len(pts) == 1:
        cv2.circle(image, tuple(int(v) for v in pts[0, 0]), (thickness_px // 2) << _SHIFT,
                   value, -1, cv2.LINE_AA, _SHIFT)


def route_raster(
    route_xy: np.ndarray,
    *,
    bounds: tuple[float, float, float, float] | None = None,
    roads: tuple[np.ndarray, ...] = (),
    pixels_per_metre: float = PIXELS_PER_METRE,
    route_width: float = ROUTE_WIDTH,
    road_width: float = 7.0,
    margin: float = 30.0,
) -> RouteRaster:
    """Draws the route (and optionally the road network under it) into a town raster.

    Args:
      route_xy: (N, 2) world route polyline, metres.
      bounds: (x_min, y_min, x_max, y_max) world area of the raster; default: the route's
        bounding box plus ``margin``.
      roads: world polylines (each (M, 2)) of the road network, drawn ``road_width`` wide.
      pixels_per_metre: raster resolution.
      route_width: metres.
    Returns:
      The :class:`RouteRaster`.
    """
    route_xy = _check_polyline(route_xy, "route_xy")
    if bounds is None:
        lo = route_xy.min(0) - margin
        hi = route_xy.max(0) + margin
        bounds = (lo[0], lo[1], hi[0], hi[1])
    x0, y0, x1, y1 = (float(b) for b in bounds)
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"bounds: expected x_min < x_max and y_min < y_max, got {bounds}")
    res = 1.0 / pixels_per_metre
    width = int(math.ceil((x1 - x0) / res)) + 1
    height = int(math.ceil((y1 - y0) / res)) + 1
    image = np.zeros((height, width), np.uint8)

    def to_px(p):
        return (np.asarray(p, np.float64) - [x0, y0]) / res

    for i, road in enumerate(roads):
        road = _check_polyline(road, f"roads[{i}]")
        _polyline(image, to_px(road), ROAD_VALUE, max(1, round(road_width * pixels_per_metre)))
    _polyline(image, to_px(route_xy), ROUTE_VALUE, max(1, round(route_width * pixels_per_metre)))
    return RouteRaster(image=image, origin=(x0, y0), resolution=res)


def _intermediate_shape(pixels_per_metre: float) -> tuple[int, int]:
    return (int(round(CROP_AHEAD * pixels_per_metre)), int(round(CROP_WIDTH * pixels_per_metre)))


def _crop_to_ego(pixels_per_metre: float) -> np.ndarray:
    """(3, 3) intermediate crop pixel (col, row, 1) -> ego ground (x, y, 1): heading up,
    left on the left, the vehicle at the bottom centre."""
    res = 1.0 / pixels_per_metre
    h, w = _intermediate_shape(pixels_per_metre)
    # Row i centre at x = (h - 0.5 - i) * res, column j centre at y = (w / 2 - 0.5 - j) * res.
    return np.array([[0.0, -res, (h - 0.5) * res], [-res, 0.0, (w / 2 - 0.5) * res], [0, 0, 1]])


def _finish(crop: np.ndarray, output_shape: tuple[int, int]) -> np.ndarray:
    out = cv2.resize(crop, (output_shape[1], output_shape[0]), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(out, cv2.COLOR_GRAY2RGB)


def crop_route_map(
    raster: RouteRaster,
    gps_xy: np.ndarray,
    yaw: float,
    *,
    output_shape: tuple[int, int] = OUTPUT_SHAPE,
) -> np.ndarray:
    """The egocentric route map R from the town raster.

    Args:
      raster: the offline :class:`RouteRaster`.
      gps_xy: (2,) (noisy) world position of the ego origin, metres.
      yaw: (noisy) heading, radians.
      output_shape: (H, W) of R.
    Returns:
      (H, W, 3) uint8 RGB.
    """
    pose = np.array(geometry.check_pose(np.array([*np.asarray(gps_xy).reshape(-1), yaw]),
                                        "gps_xy and yaw"))
    ppm = 1.0 / raster.resolution
    h, w = _intermediate_shape(ppm)
    x0, y0 = raster.origin
    world_to_raster = np.array([[1 / raster.resolution, 0, -x0 / raster.resolution],
                                [0, 1 / raster.resolution, -y0 / raster.resolution], [0, 0, 1]])
    m = world_to_raster @ geometry.pose_matrix(pose) @ _crop_to_ego(ppm)
    crop = cv2.warpAffine(raster.image, m[:2], (w, h),
                          flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return _finish(crop, output_shape)


def draw_route_map(
    route_xy: np.ndarray,
    gps_xy: np.ndarray,
    yaw: float,
    *,
    roads: tuple[np.ndarray, ...] = (),
    output_shape: tuple[int, int] = OUTPUT_SHAPE,
    pixels_per_metre: float = PIXELS_PER_METRE,
    route_width: float = ROUTE_WIDTH,
    road_width: float = 7.0,
) -> np.ndarray:
    """The egocentric route map R drawn straight from the route polyline (no town raster).

    Same arguments and result as :func:`crop_route_map` on a raster made by
    :func:`route_raster` with the same widths.
    """
    route_xy = _check_polyline(route_xy, "route_xy")
    pose = np.array(geometry.check_pose(np.array([*np.asarray(gps_xy).reshape(-1), yaw]),
                                        "gps_xy and yaw"))
    h, w = _intermediate_shape(pixels_per_metre)
    ego_to_crop = np.linalg.inv(_crop_to_ego(pixels_per_metre))
    reach = math.hypot(CROP_WIDTH, CROP_AHEAD) + max(route_width, road_width)
    crop = np.zeros((h, w), np.uint8)

    def draw(poly, value, width_m):
        ego = geometry.world_to_ego(poly, pose)
        # Only the runs of the polyline near the crop: cv2 would clip the rest anyway, but
        # far-away vertices overflow its fixed-point coordinates on big towns.
        if len(ego) == 1:
            keep = np.linalg.norm(ego, axis=1) < reach
        else:
            a, d = ego[:-1], np.diff(ego, axis=0)
            t = np.clip(-(a * d).sum(1) / np.maximum((d * d).sum(1), 1e-12), 0.0, 1.0)
            segment = np.linalg.norm(a + t[:, None] * d, axis=1) < reach
            keep = np.zeros(len(ego), bool)
            keep[:-1] |= segment
            keep[1:] |= segment
        idx = np.flatnonzero(keep)
        if len(idx) == 0:
            return
        runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
        px = ego @ ego_to_crop[:2, :2].T + ego_to_crop[:2, 2]
        for run in runs:
            _polyline(crop, px[run], value, max(1, round(width_m * pixels_per_metre)))

    for i, road in enumerate(roads):
        draw(_check_polyline(road, f"roads[{i}]"), ROAD_VALUE, road_width)
    draw(route_xy, ROUTE_VALUE, route_width)
    return _finish(crop, output_shape)
