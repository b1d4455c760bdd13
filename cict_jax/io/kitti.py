"""Parsers for the KITTI file formats (odometry ground truth, raw OXTS, calibration,
timestamps) and their conversion to this project's planar ego convention (docs/conventions.md,
"Frames and units").

Every parser raises :class:`KittiFormatError` naming the file, the line and what was expected;
nothing is skipped silently. Cleaning rules for real-data glitches (duplicated frames, gaps,
GPS jumps) live in ``data_pipelines.drives``, not here.

Frames:
  * odometry poses map camera 0 of frame i into camera 0 of frame 0 (x right, y down,
    z forward); the planar world here is x = camera z, y = -camera x of frame 0;
  * OXTS poses follow the KITTI devkit (``convertOxtsToPose``): Mercator projection with the
    scale of the first latitude, earth radius 6378137 m; x east, y north, yaw 0 east,
    counter-clockwise positive.
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cict_jax.io import files

EARTH_RADIUS = 6378137.0  # metres (KITTI devkit)

# Offset of the rear axle behind camera 0, metres. This project takes the OXTS (GPS/IMU)
# origin as the ego origin: KITTI mounts the unit in the rear, about over the rear axle (the
# calibration files do not give the axle itself), and the paper fuses in INS coordinates.
# The 2011_09_26 calibration puts the OXTS 0.81 m (imu->velo) + 0.27 m (velo->cam) = 1.08 m
# behind camera 0.
CAMERA0_AHEAD_OF_REAR_AXLE = 1.08

OXTS_FIELDS = (
    "lat", "lon", "alt", "roll", "pitch", "yaw", "vn", "ve", "vf", "vl", "vu",
    "ax", "ay", "az", "af", "al", "au", "wx", "wy", "wz", "wf", "wl", "wu",
    "pos_accuracy", "vel_accuracy", "navstat", "numsats", "posmode", "velmode", "orimode",
)  # fmt: skip


class KittiFormatError(ValueError):
    """A KITTI file does not have the documented layout (message names file and line)."""


def _read_lines(path: str | Path) -> list[str]:
    return files.read_text(path, KittiFormatError).splitlines()


def _parse_floats(path, lineno: int, text: str, count: int | None, what: str) -> np.ndarray:
    fields = text.split()
    if count is not None and len(fields) != count:
        raise KittiFormatError(
            f"{path}:{lineno}: expected {count} numbers ({what}), got {len(fields)}"
        )
    try:
        return np.array([float(f) for f in fields], dtype=np.float64)
    except ValueError as err:
        raise KittiFormatError(f"{path}:{lineno}: expected numbers ({what}): {err}") from err


def read_odometry_poses(path: str | Path) -> np.ndarray:
    """``poses/NN.txt`` of the odometry benchmark.

    Returns:
      (T, 3, 4) float64: rows of the camera-0 -> world (camera 0 of frame 0) transform.
    Raises:
      KittiFormatError: a line without 12 numbers, a non-finite value or a rotation that is
        not orthonormal (tolerance 1e-3).
    """
    rows = []
    for lineno, line in enumerate(_read_lines(path), 1):
        if not line.strip():
            continue
        values = _parse_floats(path, lineno, line, 12, "a 3x4 row-major pose")
        if not np.all(np.isfinite(values)):
            raise KittiFormatError(f"{path}:{lineno}: non-finite pose value")
        pose = values.reshape(3, 4)
        rot = pose[:, :3]
        if np.abs(rot @ rot.T - np.eye(3)).max() > 1e-3:
            raise KittiFormatError(f"{path}:{lineno}: the 3x3 rotation is not orthonormal")
        rows.append(pose)
    if not rows:
        raise KittiFormatError(f"{path}: no poses")
    return np.stack(rows)


def read_times(path: str | Path) -> np.ndarray:
    """``sequences/NN/times.txt``: one number (seconds) per line -> (T,) float64.

    Order is not checked here (see ``data_pipelines.drives``); values must be finite.
    """
    times = []
    for lineno, line in enumerate(_read_lines(path), 1):
        if not line.strip():
            continue
        (value,) = _parse_floats(path, lineno, line, 1, "a time in seconds")
        if not np.isfinite(value):
            raise KittiFormatError(f"{path}:{lineno}: non-finite time")
        times.append(value)
    if not times:
        raise KittiFormatError(f"{path}: no times")
    return np.array(times)


def parse_timestamp(text: str) -> float:
    """``2011-09-26 13:02:25.964389445`` (UTC) -> seconds since the Unix epoch (float64,
    sub-microsecond digits kept as far as float64 allows, ~0.2 us)."""
    date_time, _, frac = text.strip().partition(".")
    stamp = _dt.datetime.strptime(date_time, "%Y-%m-%d %H:%M:%S").replace(tzinfo=_dt.UTC)
    if frac and not frac.isdigit():
        raise ValueError(f"bad fractional seconds {frac!r}")
    return stamp.timestamp() + (int(frac) / 10 ** len(frac) if frac else 0.0)


def read_timestamps(path: str | Path) -> np.ndarray:
    """A raw-data ``timestamps.txt`` -> (T,) float64 seconds since the Unix epoch."""
    out = []
    for lineno, line in enumerate(_read_lines(path), 1):
        if not line.strip():
            continue
        try:
            out.append(parse_timestamp(line))
        except ValueError as err:
            raise KittiFormatError(
                f"{path}:{lineno}: expected 'YYYY-MM-DD HH:MM:SS.fffffffff', got {line!r} ({err})"
            ) from err
    if not out:
        raise KittiFormatError(f"{path}: no timestamps")
    return np.array(out)


def read_oxts(path: str | Path) -> np.ndarray:
    """One OXTS record (``oxts/data/NNNNNNNNNN.txt``) -> (30,) float64 in :data:`OXTS_FIELDS`
    order. Raises :class:`KittiFormatError` unless it holds exactly 30 numbers on one line."""
    lines = [line for line in _read_lines(path) if line.strip()]
    if len(lines) != 1:
        raise KittiFormatError(
            f"{path}: expected one line of 30 OXTS values, got {len(lines)} lines"
        )
    return _parse_floats(path, 1, lines[0], len(OXTS_FIELDS), "OXTS fields, see dataformat.txt")


def oxts_field(records: np.ndarray, name: str) -> np.ndarray:
    """Column ``name`` (see :data:`OXTS_FIELDS`) of (T, 30) records -> (T,)."""
    return np.asarray(records)[..., OXTS_FIELDS.index(name)]


def oxts_to_planar(records: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OXTS records -> planar poses, as the KITTI devkit (``latToScale``, ``latlonToMercator``).

    Args:
      records: (T, 30) float64 OXTS records.
    Returns:
      xy (T, 2) metres (x east, y north, origin at the first record) and yaw (T,) radians
      (0 east, counter-clockwise positive).
    """
    records = np.asarray(records, dtype=np.float64)
    lat, lon = oxts_field(records, "lat"), oxts_field(records, "lon")
    scale = np.cos(np.deg2rad(lat[0]))
    mx = scale * EARTH_RADIUS * np.deg2rad(lon)
    my = scale * EARTH_RADIUS * np.log(np.tan(np.deg2rad(90.0 + lat) / 2.0))
    xy = np.stack([mx - mx[0], my - my[0]], axis=-1)
    return xy, oxts_field(records, "yaw").copy()


def oxts_world_kinematics(records: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-frame (x east, y north) planar velocities and accelerations from the OXTS
    vehicle-frame fields: (vf, vl) and (af, al) (parallel to the earth surface) rotated by
    the yaw. Returns (T, 2) m/s and (T, 2) m/s^2."""
    records = np.asarray(records, dtype=np.float64)
    yaw = oxts_field(records, "yaw")
    c, s = np.cos(yaw), np.sin(yaw)

    def rotate(fwd, left):
        return np.stack([c * fwd - s * left, s * fwd + c * left], axis=-1)

    vel = rotate(oxts_field(records, "vf"), oxts_field(records, "vl"))
    acc = rotate(oxts_field(records, "af"), oxts_field(records, "al"))
    return vel, acc


def odometry_to_planar(
    poses: np.ndarray, ahead_of_rear_axle: float = CAMERA0_AHEAD_OF_REAR_AXLE
) -> tuple[np.ndarray, np.ndarray]:
    """Odometry camera-0 poses -> planar rear-axle poses in the ego convention.

    World frame: x = camera z, y = -camera x of frame 0 (the ground plane, y left). The ego
    heading is the camera's optical axis projected onto that plane; the rear axle lies
    ``ahead_of_rear_axle`` metres behind camera 0 along it.

    Args:
      poses: (T, 3, 4) camera-0 -> world transforms (:func:`read_odometry_poses`).
    Returns:
      xy (T, 2) metres and yaw (T,) radians.
    """
    poses = np.asarray(poses, dtype=np.float64)
    forward = np.stack([poses[:, 2, 2], -poses[:, 0, 2]], axis=-1)  # camera z in the plane
    yaw = np.arctan2(forward[:, 1], forward[:, 0])
    camera_xy = np.stack([poses[:, 2, 3], -poses[:, 0, 3]], axis=-1)
    heading = np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)
    return camera_xy - ahead_of_rear_axle * heading, np.unwrap(yaw)


@dataclass(frozen=True)
class CameraCalibration:
    """One rectified KITTI camera: ``K`` (3, 3) px, projection ``P`` (3, 4) px, image size
    (width, height) px, and ``R_rect`` (3, 3) the rectifying rotation of camera 0."""

    K: np.ndarray
    P: np.ndarray
    R_rect: np.ndarray
    image_size: tuple[int, int]


@dataclass(frozen=True)
class RigidTransform:
    """x_to = R @ x_from + t (metres)."""

    R: np.ndarray
    t: np.ndarray

    def matrix(self) -> np.ndarray:
        """(4, 4) homogeneous matrix."""
        out = np.eye(4)
        out[:3, :3], out[:3, 3] = self.R, self.t
        return out


def read_calibration_file(path: str | Path) -> dict[str, np.ndarray]:
    """A ``key: numbers`` calibration file -> dict of float64 arrays (``calib_time`` and any
    other non-numeric value is skipped: only dates are non-numeric in KITTI files)."""
    out = {}
    for lineno, line in enumerate(_read_lines(path), 1):
        if not line.strip():
            continue
        key, sep, value = line.partition(":")
        if not sep:
            raise KittiFormatError(f"{path}:{lineno}: expected 'key: values', got {line!r}")
        key = key.strip()
        if key == "calib_time":
            continue
        out[key] = _parse_floats(path, lineno, value, None, f"values of {key}")
    return out


def _field(calib: dict, path, key: str, count: int) -> np.ndarray:
    if key not in calib:
        raise KittiFormatError(f"{path}: missing {key!r}")
    if calib[key].size != count:
        raise KittiFormatError(f"{path}: {key!r} expected {count} numbers, got {calib[key].size}")
    if not np.all(np.isfinite(calib[key])):
        raise KittiFormatError(f"{path}: {key!r} has non-finite values {calib[key].tolist()}")
    return calib[key]


def read_cam_to_cam(path: str | Path, camera: int = 2) -> CameraCalibration:
    """``calib_cam_to_cam.txt`` -> the rectified calibration of ``camera`` (KITTI colour
    left camera: 2). K is the intrinsic part of ``P_rect_0N``, the camera after rectification."""
    calib = read_calibration_file(path)
    P = _field(calib, path, f"P_rect_{camera:02d}", 12).reshape(3, 4)
    R_rect = _field(calib, path, "R_rect_00", 9).reshape(3, 3)
    size = _field(calib, path, f"S_rect_{camera:02d}", 2)
    if np.any(size < 1) or np.any(size != np.round(size)):
        raise KittiFormatError(f"{path}: 'S_rect_{camera:02d}' expected the image width and "
                               f"height (positive integers, pixels), got {size.tolist()}")
    return CameraCalibration(
        K=P[:, :3].copy(), P=P, R_rect=R_rect, image_size=(int(size[0]), int(size[1]))
    )


def read_rigid(path: str | Path) -> RigidTransform:
    """``calib_velo_to_cam.txt`` / ``calib_imu_to_velo.txt`` -> the transform R, T."""
    calib = read_calibration_file(path)
    return RigidTransform(
        R=_field(calib, path, "R", 9).reshape(3, 3), t=_field(calib, path, "T", 3).copy()
    )


def read_velodyne(path: str | Path) -> np.ndarray:
    """A ``velodyne_points/data/*.bin`` scan -> (N, 4) float32 (x, y, z metres, reflectance).
    Raises :class:`KittiFormatError` when the size is not a whole number of 16-byte points."""
    raw = Path(path).read_bytes()
    if len(raw) % 16:
        raise KittiFormatError(
            f"{path}: {len(raw)} bytes is not a whole number of points (16 bytes each: "
            "float32 x, y, z, reflectance); the file is truncated"
        )
    return np.frombuffer(raw, dtype="<f4").reshape(-1, 4).copy()


# Height of the OXTS unit above the ground, metres (KITTI setup: GPS/IMU 0.93 m). The ego
# origin (docs/conventions.md, "Frames and units") is the OXTS origin projected to the ground.
OXTS_HEIGHT = 0.93


def nearest_rotation(matrix: np.ndarray) -> np.ndarray:
    """The rotation closest to ``matrix`` (3, 3) in the Frobenius norm (SVD). KITTI prints
    rotations to 7 digits, so they are orthonormal only to ~1e-6."""
    u, _, vt = np.linalg.svd(np.asarray(matrix, dtype=np.float64))
    rot = u @ vt
    if np.linalg.det(rot) < 0:
        u[:, -1] *= -1
        rot = u @ vt
    return rot


def ego_to_velodyne(
    imu_to_velo: RigidTransform, oxts_height: float = OXTS_HEIGHT
) -> RigidTransform:
    """Ego frame (x forward, y left, z up; origin on the ground below the OXTS unit) ->
    Velodyne frame."""
    rot = nearest_rotation(imu_to_velo.R)
    return RigidTransform(R=rot, t=imu_to_velo.t - rot @ np.array([0.0, 0.0, oxts_height]))


def velodyne_to_ego(
    points: np.ndarray, imu_to_velo: RigidTransform, oxts_height: float = OXTS_HEIGHT
) -> np.ndarray:
    """(N, 4) Velodyne points (x, y, z, reflectance) -> (N, 4) float32 in the ego frame."""
    ego = ego_to_velodyne(imu_to_velo, oxts_height)
    xyz = (np.asarray(points[:, :3], np.float64) - ego.t) @ ego.R  # R^T (p - t), row-wise
    return np.concatenate([xyz, np.asarray(points[:, 3:4], np.float64)], 1).astype(np.float32)


def ego_camera(
    camera: CameraCalibration,
    velo_to_cam: RigidTransform,
    imu_to_velo: RigidTransform,
    oxts_height: float = OXTS_HEIGHT,
):
    """The rectified KITTI camera as a ``cict_jax.geometry.Camera`` on the ego frame.

    A point goes ego -> Velodyne -> camera 0 (``velo_to_cam``) -> rectified camera 0
    (``R_rect_00``) -> rectified camera N, which differs by the baseline offset
    ``K^-1 P[:, 3]`` of ``P_rect_0N`` (KITTI devkit). Rotations are re-orthonormalised.
    """
    from cict_jax import geometry

    ego_velo = ego_to_velodyne(imu_to_velo, oxts_height)
    r_vc = nearest_rotation(velo_to_cam.R)
    r_rect = nearest_rotation(camera.R_rect)
    baseline = np.linalg.solve(camera.K, camera.P[:, 3])
    rot = r_rect @ r_vc @ ego_velo.R
    t = r_rect @ (r_vc @ ego_velo.t + velo_to_cam.t) + baseline
    width, height = camera.image_size
    return geometry.Camera(K=camera.K, R=nearest_rotation(rot), t=t, height=height, width=width)
