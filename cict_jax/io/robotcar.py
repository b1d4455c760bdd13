"""Parsers for the Oxford RobotCar / Radar RobotCar formats: relative-pose odometry files,
timestamp lists and Bayer images.

Odometry (``vo/vo.csv``, ``gt/radar_odometry.csv``, ``radar_odometry.csv``): a header line,
then ``source_timestamp, destination_timestamp, x, y, z, roll, pitch, yaw[, ...]`` per row
(microseconds, metres, radians). As in the RobotCar SDK (``interpolate_vo_poses``), the pose
at row k's source timestamp is ``rel_0 @ rel_1 @ ... @ rel_k`` with
``rel = [R_z(yaw) R_y(pitch) R_x(roll) | (x, y, z)]``. Frames are x forward, y right, z down;
:func:`planar` converts them to SPEC section 2 (y left, yaw counter-clockwise).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


class RobotCarFormatError(ValueError):
    """A RobotCar file does not have the documented layout (names file and line)."""


def read_relative_poses(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """An odometry CSV -> source timestamps (N,) int64 microseconds and (N, 6) float64
    ``x, y, z, roll, pitch, yaw`` relative poses, in file order."""
    path = Path(path)
    lines = path.read_text().splitlines()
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
    yaw (N,) radians in SPEC section 2 axes (y left, yaw counter-clockwise)."""
    poses = np.asarray(poses, np.float64)
    xy = np.stack([poses[:, 0, 3], -poses[:, 1, 3]], -1)
    yaw = np.arctan2(-poses[:, 1, 0], poses[:, 0, 0])
    return xy, np.unwrap(yaw) if np.all(np.isfinite(yaw)) else yaw


def read_timestamps(path: str | Path) -> np.ndarray:
    """``stereo.timestamps`` (``timestamp chunk`` a line) -> (N,) int64 microseconds."""
    path = Path(path)
    out = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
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
