"""Parsers for the Oxford RobotCar / Radar RobotCar formats: relative-pose odometry files,
timestamp lists, Bayer images, the SDK's camera models and extrinsics, and ``velodyne_left``
point clouds.

Odometry (``vo/vo.csv``, ``gt/radar_odometry.csv``, ``radar_odometry.csv``): a header line,
then ``source_timestamp, destination_timestamp, x, y, z, roll, pitch, yaw[, ...]`` per row
(microseconds, metres, radians). As in the RobotCar SDK (``interpolate_vo_poses``), the pose
at row k's source timestamp is ``rel_0 @ rel_1 @ ... @ rel_k`` with
``rel = [R_z(yaw) R_y(pitch) R_x(roll) | (x, y, z)]``. Frames are x forward, y right, z down;
:func:`planar` converts them to the ego convention (docs/conventions.md, "Frames and units": y
left, yaw counter-clockwise).

Camera models (RobotCar SDK ``models/``; the centre stereo camera is ``stereo_narrow_left``):
``<camera>.txt`` holds ``fx fy cx cy`` (pixels) on its first line and the 4 x 4
``G_camera_image`` on the next four; ``<camera>_distortion_lut.bin`` holds float64
``2 x (H*W)`` values: first the source column u of every undistorted pixel (row-major),
then its source row v, sampled bilinearly (the SDK's ``map_coordinates(order=1)``, here
``cv2.remap``; outside the image reads 0).

Extrinsics (SDK ``extrinsics/<sensor>.txt``): one line ``x y z roll pitch yaw`` (metres,
radians), the sensor's pose in the stereo camera's frame (RobotCar axes), i.e.
``p_stereo = se3_from_xyzrpy(e) @ p_sensor``.

Velodyne (Radar RobotCar ``velodyne_left/<timestamp>.bin``): float32 ``4 x N`` (all x, then
all y, all z, all intensities), sensor frame, metres. The SDK computes the points from the
HDL-32E's raw returns: ranges are uint16 at 2 mm (at most 131.07 m), intensities the 8-bit
reflectivity (integers 0..255). The file has no header, so a scan cut short by whole points
still reshapes into 4 rows, each starting with the tail of the row before:
:func:`velodyne_problems` finds those by their impossible values.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np

from cict_jax.io import files


class RobotCarFormatError(ValueError):
    """A RobotCar file does not have the documented layout (names file and line)."""


def read_relative_poses(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """An odometry CSV -> source timestamps (N,) int64 microseconds and (N, 6) float64
    ``x, y, z, roll, pitch, yaw`` relative poses, in file order."""
    path = Path(path)
    lines = files.read_text(path, RobotCarFormatError).splitlines()
    if not lines:
        raise RobotCarFormatError(f"{path}: empty; expected a header and relative poses")
    stamps, rows = [], []
    for lineno, line in enumerate(lines[1:], 2):
        if not line.strip():
            continue
        fields = line.split(",")
        if len(fields) < 8:
            raise RobotCarFormatError(
                f"{path}:{lineno}: expected at least 8 comma-separated fields "
                "(source_timestamp, destination_timestamp, x, y, z, roll, pitch, yaw), "
                f"got {len(fields)}"
            )
        try:
            stamps.append(int(fields[0]))
            rows.append([float(v) for v in fields[2:8]])
        except ValueError as err:
            raise RobotCarFormatError(f"{path}:{lineno}: expected numbers: {err}") from err
    if not rows:
        raise RobotCarFormatError(f"{path}: no relative poses after the header")
    return np.array(stamps, np.int64), np.array(rows, np.float64)


def se3_from_xyzrpy(xyzrpy: np.ndarray) -> np.ndarray:
    """(..., 6) x, y, z, roll, pitch, yaw -> (..., 4, 4) ``[R_z R_y R_x | t]`` (SDK order)."""
    xyzrpy = np.asarray(xyzrpy, np.float64)
    r, p, y = xyzrpy[..., 3], xyzrpy[..., 4], xyzrpy[..., 5]
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    out = np.zeros(xyzrpy.shape[:-1] + (4, 4))
    out[..., 0, 0] = cy * cp
    out[..., 0, 1] = cy * sp * sr - sy * cr
    out[..., 0, 2] = cy * sp * cr + sy * sr
    out[..., 1, 0] = sy * cp
    out[..., 1, 1] = sy * sp * sr + cy * cr
    out[..., 1, 2] = sy * sp * cr - cy * sr
    out[..., 2, 0] = -sp
    out[..., 2, 1] = cp * sr
    out[..., 2, 2] = cp * cr
    out[..., :3, 3] = xyzrpy[..., :3]
    out[..., 3, 3] = 1.0
    return out


def chain_relative_poses(xyzrpy: np.ndarray) -> np.ndarray:
    """(N, 6) relative poses -> (N, 4, 4) absolute poses ``rel_0 @ ... @ rel_k``. A
    non-finite row makes every later pose non-finite, so callers cut the drive there."""
    rel = se3_from_xyzrpy(xyzrpy)
    out = np.empty_like(rel)
    current = np.eye(4)
    for k in range(len(rel)):
        current = current @ rel[k]
        out[k] = current
    return out


def planar(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 4, 4) poses in RobotCar axes (x forward, y right, z down) -> xy (N, 2) metres and
    yaw (N,) radians in the ego axes of docs/conventions.md (y left, yaw counter-clockwise)."""
    poses = np.asarray(poses, np.float64)
    xy = np.stack([poses[:, 0, 3], -poses[:, 1, 3]], -1)
    yaw = np.arctan2(-poses[:, 1, 0], poses[:, 0, 0])
    return xy, np.unwrap(yaw) if np.all(np.isfinite(yaw)) else yaw


def read_timestamps(path: str | Path) -> np.ndarray:
    """``stereo.timestamps`` (``timestamp chunk`` a line) -> (N,) int64 microseconds."""
    path = Path(path)
    out = []
    text = files.read_text(path, RobotCarFormatError)
    for lineno, line in enumerate(text.splitlines(), 1):
        fields = line.split()
        if not fields:
            continue
        try:
            out.append(int(fields[0]))
        except ValueError as err:
            raise RobotCarFormatError(
                f"{path}:{lineno}: expected 'TIMESTAMP CHUNK' (integer microseconds)"
            ) from err
    return np.array(out, np.int64)


# OpenCV names Bayer codes after the second row's first two pixels, so the sensor pattern
# GBRG (first row G B, second row R G) is OpenCV's "GR".
_BAYER_CODES = {
    "gbrg": cv2.COLOR_BayerGR2RGB,
    "grbg": cv2.COLOR_BayerGB2RGB,
    "rggb": cv2.COLOR_BayerBG2RGB,
    "bggr": cv2.COLOR_BayerRG2RGB,
}


def demosaic(raw: np.ndarray, pattern: str = "gbrg") -> np.ndarray:
    """(H, W) uint8 Bayer mosaic -> (H, W, 3) uint8 RGB (RobotCar stereo: ``gbrg``)."""
    raw = np.asarray(raw)
    if raw.ndim != 2 or raw.dtype != np.uint8:
        raise ValueError(f"raw: expected a (H, W) uint8 Bayer image, got {raw.shape} {raw.dtype}")
    return cv2.cvtColor(raw, _BAYER_CODES[pattern])


@dataclasses.dataclass(frozen=True)
class CameraIntrinsics:
    """A RobotCar SDK camera model's intrinsics: focal lengths and principal point (pixels, of
    the full-size image) and the (4, 4) ``G_camera_image`` transform."""

    fx: float
    fy: float
    cx: float
    cy: float
    G_camera_image: np.ndarray

    @property
    def K(self) -> np.ndarray:
        """(3, 3) pinhole intrinsics of the full-size undistorted image, pixels."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


def ego_camera(
    intrinsics: CameraIntrinsics,
    image_shape: tuple[int, int],
    stereo_height: float,
    camera_ahead_of_rear_axle: float = 0.0,
):
    """The undistorted centre camera as a ``cict_jax.geometry.Camera`` on the ego frame (full
    size ``image_shape`` = (H, W); ``.resized`` scales it to the stored image).

    A point goes ego (docs/conventions.md) -> stereo frame (RobotCar axes, the camera
    ``camera_ahead_of_rear_axle`` m ahead of and ``stereo_height`` m above the ego origin)
    -> image frame (optical: x right, y down, z forward) by ``G_camera_image^-1``, as the
    SDK's ``CameraModel.project``."""
    from cict_jax import geometry

    ego_to_stereo = np.diag([1.0, -1.0, -1.0])
    stereo_t = np.array([-camera_ahead_of_rear_axle, 0.0, stereo_height])
    image_from_stereo = np.linalg.inv(intrinsics.G_camera_image)
    r = image_from_stereo[:3, :3] @ ego_to_stereo
    t = image_from_stereo[:3, :3] @ stereo_t + image_from_stereo[:3, 3]
    return geometry.Camera(intrinsics.K, r, t, int(image_shape[0]), int(image_shape[1]))


def read_intrinsics(path: str | Path) -> CameraIntrinsics:
    """An SDK ``models/<camera>.txt`` -> :class:`CameraIntrinsics`.

    Raises :class:`RobotCarFormatError` naming the file and line unless the first line holds
    4 numbers ``fx fy cx cy`` (fx, fy > 0) and the next four lines 4 numbers each."""
    path = Path(path)
    text = files.read_text(path, RobotCarFormatError)
    lines = [line for line in text.splitlines() if line.strip()]
    expected = ("'fx fy cx cy'", "4 numbers (a row of G_camera_image)")

    def numbers(lineno: int) -> list[float]:
        what = expected[0] if lineno == 1 else expected[1]
        if lineno > len(lines):
            raise RobotCarFormatError(
                f"{path}:{lineno}: missing; expected {what} (the file has {len(lines)} lines: "
                "fx fy cx cy, then the 4 x 4 G_camera_image)"
            )
        fields = lines[lineno - 1].split()
        try:
            values = [float(v) for v in fields]
        except ValueError as err:
            raise RobotCarFormatError(f"{path}:{lineno}: expected {what}: {err}") from err
        if len(values) != 4 or not np.all(np.isfinite(values)):
            raise RobotCarFormatError(
                f"{path}:{lineno}: expected {what} (finite), got {len(values)} values"
            )
        return values

    fx, fy, cx, cy = numbers(1)
    if fx <= 0 or fy <= 0:
        raise RobotCarFormatError(f"{path}:1: expected positive focal lengths, got {fx}, {fy}")
    g = np.array([numbers(k) for k in range(2, 6)], np.float64)
    return CameraIntrinsics(fx, fy, cx, cy, g)


def read_distortion_lut(
    path: str | Path, image_shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """An SDK ``<camera>_distortion_lut.bin`` -> ``(map_x, map_y)``, each (H, W) float32:
    the source column and row of every undistorted pixel, for :func:`undistort`.

    Raises :class:`RobotCarFormatError` naming the file when it does not hold exactly
    2 x H x W float64 values for ``image_shape`` = (H, W) or holds non-finite values."""
    path = Path(path)
    h, w = image_shape
    size = path.stat().st_size
    if size != 2 * h * w * 8:
        raise RobotCarFormatError(
            f"{path}: {size} bytes; expected 2 x {h} x {w} float64 values ({2 * h * w * 8} "
            f"bytes: source u then v of every pixel) for the {h} x {w} images"
        )
    lut = np.fromfile(path, dtype="<f8").reshape(2, h, w)
    if not np.all(np.isfinite(lut)):
        raise RobotCarFormatError(f"{path}: expected finite source coordinates")
    return lut[0].astype(np.float32), lut[1].astype(np.float32)


def write_distortion_lut(path: str | Path, map_x: np.ndarray, map_y: np.ndarray) -> None:
    """Writes (H, W) source columns and rows as an SDK distortion LUT (float64 2 x H*W)."""
    table = np.stack([np.asarray(map_x, np.float64), np.asarray(map_y, np.float64)])
    table.reshape(2, -1).astype("<f8").tofile(str(path))


def undistort(image: np.ndarray, map_x: np.ndarray, map_y: np.ndarray) -> np.ndarray:
    """(H, W[, C]) image -> the undistorted image, bilinear (``cv2.remap``), 0 outside."""
    if image.shape[:2] != map_x.shape or map_x.shape != map_y.shape:
        raise ValueError(
            f"undistort: image {image.shape[:2]} and LUT {map_x.shape} / {map_y.shape} differ"
        )
    return cv2.remap(
        image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
    )


# SDK extrinsics/velodyne_left.txt (robotcar-dataset-sdk): the left HDL-32E relative to the
# stereo camera, mounted facing backwards (yaw ~ -pi).
DEFAULT_VELODYNE_LEFT_EXTRINSICS = np.array(
    [-0.60072, -0.34077, -0.26837, -0.0053948, -0.041998, -3.1337]
)


def read_extrinsics(path: str | Path) -> np.ndarray:
    """An SDK ``extrinsics/<sensor>.txt`` -> (6,) float64 ``x y z roll pitch yaw``."""
    path = Path(path)
    text = files.read_text(path, RobotCarFormatError)
    lines = [line for line in text.splitlines() if line.strip()]
    try:
        values = [float(v) for v in lines[0].split()] if lines else []
    except ValueError as err:
        raise RobotCarFormatError(f"{path}:1: expected 'x y z roll pitch yaw': {err}") from err
    if len(values) != 6 or not np.all(np.isfinite(values)):
        raise RobotCarFormatError(
            f"{path}:1: expected 6 finite numbers 'x y z roll pitch yaw' (metres, radians), "
            f"got {len(values)}"
        )
    return np.array(values, np.float64)


def read_velodyne(path: str | Path) -> np.ndarray:
    """A ``velodyne_left/<timestamp>.bin`` -> (N, 4) float32 points (x, y, z, intensity),
    sensor frame. Raises :class:`RobotCarFormatError` when the file is not a whole number of
    4 x float32 points (truncated)."""
    raw = Path(path).read_bytes()
    if len(raw) % 16:
        raise RobotCarFormatError(
            f"{path}: {len(raw)} bytes is not a whole number of points (4 x N float32: rows x, "
            "y, z, intensity); the file is truncated"
        )
    return np.frombuffer(raw, dtype="<f4").reshape(4, -1).T.copy()


# Farthest return of a valid scan, metres: the SDK's ranges end at 65535 x 2 mm = 131.07 m;
# the margin covers the 9 cm fire-height offset of its points.
VELODYNE_MAX_RANGE = 150.0
VELODYNE_MAX_INTENSITY = 255  # 8-bit reflectivity, stored as float32 integers


def velodyne_problems(points: np.ndarray) -> list[str]:
    """Why an (N, 4) scan of :func:`read_velodyne` cannot be a real one: returns farther than
    :data:`VELODYNE_MAX_RANGE` from the sensor, intensities that are not integers in 0..255.
    Empty when it can. Non-finite returns are not judged (callers remove them)."""
    points = np.asarray(points)
    finite = points[np.all(np.isfinite(points), axis=1)]
    out = []
    far = int(np.sum(np.linalg.norm(finite[:, :3].astype(np.float64), axis=1) > VELODYNE_MAX_RANGE))
    if far:
        out.append(f"{far} returns farther than {VELODYNE_MAX_RANGE:g} m from the sensor")
    intensity = finite[:, 3]
    odd = int(np.sum((intensity < 0) | (intensity > VELODYNE_MAX_INTENSITY)
                     | (intensity != np.round(intensity))))
    if odd:
        out.append(f"{odd} intensities not integers in 0..{VELODYNE_MAX_INTENSITY}")
    return out


def velodyne_to_ego(
    points: np.ndarray,
    extrinsics: np.ndarray,
    stereo_height: float,
    camera_ahead_of_rear_axle: float = 0.0,
) -> np.ndarray:
    """(N, 4) sensor-frame points -> (N, 4) float32 in the ego frame (docs/conventions.md: x
    forward, y left, z up from the ground, origin under the rear axle).

    The points go to the stereo frame (``extrinsics``, see :func:`read_extrinsics`), then
    from RobotCar axes (y right, z down) to the ego frame, with the stereo camera
    ``stereo_height`` metres above the ground and ``camera_ahead_of_rear_axle`` ahead of the
    ego origin (the builder's odometry-frame offset)."""
    transform = se3_from_xyzrpy(np.asarray(extrinsics, np.float64))
    xyz = np.asarray(points[:, :3], np.float64) @ transform[:3, :3].T + transform[:3, 3]
    ego = np.stack(
        [xyz[:, 0] + camera_ahead_of_rear_axle, -xyz[:, 1], stereo_height - xyz[:, 2]], -1
    )
    return np.concatenate([ego, np.asarray(points[:, 3:4], np.float64)], 1).astype(np.float32)


def nearest_within(query: np.ndarray, stamps: np.ndarray, tolerance: int) -> np.ndarray:
    """For each (Q,) query time, the index of the nearest of the sorted (S,) ``stamps`` when
    within ``tolerance`` (same unit), else -1. (Q,) int64."""
    stamps = np.asarray(stamps)
    out = np.full(len(query), -1, np.int64)
    if len(stamps) == 0:
        return out
    right = np.clip(np.searchsorted(stamps, query), 1, max(len(stamps) - 1, 1))
    left = right - 1 if len(stamps) > 1 else np.zeros_like(right)
    right = np.minimum(right, len(stamps) - 1)
    pick = np.where(np.abs(stamps[left] - query) <= np.abs(stamps[right] - query), left, right)
    ok = np.abs(stamps[pick] - query) <= tolerance
    out[ok] = pick[ok]
    return out
