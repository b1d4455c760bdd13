"""Writes small synthetic drives in the KITTI raw layout (for tests and ``cict bench``).

A drive is a straight road driven at constant speed; the point clouds hold a flat ground and
one stopped car (a box of returns) on the road ahead, the images a plain gradient. The
calibration files are the real 2011_09_26 ones (numbers copied from KITTI).
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path

import cv2
import numpy as np

from cict_jax.io import kitti

DATE = "2011_09_26"
LAT0, LON0 = 49.015003823272, 8.4342971002335  # the first record of 2011_09_26 drive 0001

CALIB_CAM_TO_CAM = """calib_time: 09-Jan-2012 13:57:47
corner_dist: 9.950000e-02
S_rect_00: 1.242000e+03 3.750000e+02
R_rect_00: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01
P_rect_00: 7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
S_rect_02: 1.242000e+03 3.750000e+02
R_rect_02: 9.998817e-01 1.511453e-02 -2.841595e-03 -1.511724e-02 9.998853e-01 -9.338510e-04 2.827154e-03 9.766976e-04 9.999955e-01
P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
"""  # noqa: E501
CALIB_VELO_TO_CAM = """calib_time: 15-Mar-2012 11:37:16
R: 7.533745e-03 -9.999714e-01 -6.166020e-04 1.480249e-02 7.280733e-04 -9.998902e-01 9.998621e-01 7.523790e-03 1.480755e-02
T: -4.069766e-03 -7.631618e-02 -2.717806e-01
delta_f: 0.000000e+00 0.000000e+00
delta_c: 0.000000e+00 0.000000e+00
"""  # noqa: E501
CALIB_IMU_TO_VELO = """calib_time: 25-May-2012 16:47:16
R: 9.999976e-01 7.553071e-04 -2.035826e-03 -7.854027e-04 9.998898e-01 -1.482298e-02 2.024406e-03 1.482454e-02 9.998881e-01
T: -8.086759e-01 3.195559e-01 -7.997231e-01
"""  # noqa: E501


def write_calibration(day: Path, focal: float | None = None) -> None:
    """Writes the day's three calibration files (``focal``: camera 2's focal length in pixels
    instead of 2011_09_26's, for a day with another calibration)."""
    day.mkdir(parents=True, exist_ok=True)
    cam_to_cam = CALIB_CAM_TO_CAM
    if focal is not None:
        head, rect = cam_to_cam.split("P_rect_02: ")
        rect = rect.replace("7.215377e+02", f"{focal:.6e}")
        cam_to_cam = head + "P_rect_02: " + rect
    (day / "calib_cam_to_cam.txt").write_text(cam_to_cam)
    (day / "calib_velo_to_cam.txt").write_text(CALIB_VELO_TO_CAM)
    (day / "calib_imu_to_velo.txt").write_text(CALIB_IMU_TO_VELO)


def mercator_inverse(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Metric (x east, y north) offsets from (LAT0, LON0) -> latitude, longitude in degrees,
    inverting ``kitti.oxts_to_planar``."""
    scale = np.cos(np.deg2rad(LAT0))
    r = scale * kitti.EARTH_RADIUS
    mx0 = r * np.deg2rad(LON0)
    my0 = r * np.log(np.tan(np.deg2rad(90.0 + LAT0) / 2.0))
    lon = np.rad2deg((mx0 + xy[:, 0]) / r)
    lat = 2.0 * np.rad2deg(np.arctan(np.exp((my0 + xy[:, 1]) / r))) - 90.0
    return lat, lon


def car_points(centre_xy: np.ndarray, yaw: float, spacing: float = 0.2) -> np.ndarray:
    """(N, 3) world returns on the sides of a 4.5 x 1.8 x 1.5 m box standing on the ground."""
    s = np.arange(-2.25, 2.25 + 1e-9, spacing)
    w = np.arange(-0.9, 0.9 + 1e-9, spacing)
    z = np.arange(0.3, 1.5 + 1e-9, spacing)
    sides = [np.stack(np.meshgrid(s, [sign * 0.9], z, indexing="ij"), -1) for sign in (-1, 1)]
    sides += [np.stack(np.meshgrid([sign * 2.25], w, z, indexing="ij"), -1) for sign in (-1, 1)]
    local = np.concatenate([p.reshape(-1, 3) for p in sides])
    c, sn = np.cos(yaw), np.sin(yaw)
    world = local.copy()
    world[:, 0] = centre_xy[0] + c * local[:, 0] - sn * local[:, 1]
    world[:, 1] = centre_xy[1] + sn * local[:, 0] + c * local[:, 1]
    return world


def write_drive(
    root: Path,
    drive: int = 1,
    *,
    frames: int = 40,
    speed: float = 8.0,
    heading: float = 0.5,
    car_ahead: float | None = 25.0,
    glitches: dict[str, int] | None = None,
    date: str = DATE,
    focal: float | None = None,
) -> Path:
    """Writes ``root/date/date_drive_NNNN_sync`` (and the day's calibration).

    Args:
      root: the manual directory.
      drive: drive number.
      frames: number of 10 Hz frames.
      speed: m/s along ``heading`` (radians, world frame, 0 east).
      car_ahead: metres along the road from the start to a stopped car, or None.
      glitches: name -> frame: ``bad_oxts`` (29 fields), ``missing_oxts``, ``truncated_bin``,
        ``empty_bin`` (0 bytes), ``missing_bin``, ``undecodable_png``, ``wrong_size_png``
        (621 x 188 instead of the calibration's 1242 x 375), ``repeated_time`` (the previous
        frame's timestamp), ``backward_time`` (0.5 s earlier than the previous frame),
        ``nan_velocity`` (the OXTS forward velocity ``vf`` is nan), ``nan_point`` (one
        return of the scan is nan).
      date: the recording day's folder name.
      focal: camera 2's focal length, pixels (None: 2011_09_26's calibration).
    Returns:
      The drive folder.
    """
    glitches = glitches or {}
    day = root / date
    write_calibration(day, focal)
    folder = day / f"{date}_drive_{drive:04d}_sync"
    for sub in ("oxts", "image_02", "velodyne_points"):
        (folder / sub / "data").mkdir(parents=True, exist_ok=True)
    t = 0.1 * np.arange(frames)
    direction = np.array([np.cos(heading), np.sin(heading)])
    xy = speed * t[:, None] * direction  # the OXTS unit's track
    lat, lon = mercator_inverse(xy)
    start = _dt.datetime(2011, 9, 26, 13, 2, 25, tzinfo=_dt.UTC)
    stamps = [
        (start + _dt.timedelta(seconds=float(v))).strftime("%Y-%m-%d %H:%M:%S.%f") + "000"
        for v in t
    ]
    if "repeated_time" in glitches:
        stamps[glitches["repeated_time"]] = stamps[glitches["repeated_time"] - 1]
    if "backward_time" in glitches:
        k = glitches["backward_time"]
        stamps[k] = (start + _dt.timedelta(seconds=float(t[k - 1]) - 0.5)).strftime(
            "%Y-%m-%d %H:%M:%S.%f"
        ) + "000"
    for sub in ("oxts", "image_02", "velodyne_points"):
        (folder / sub / "timestamps.txt").write_text("\n".join(stamps) + "\n")

    imu_to_velo = kitti.read_rigid(day / "calib_imu_to_velo.txt")
    ego_velo = kitti.ego_to_velodyne(imu_to_velo)
    gx, gy = np.meshgrid(np.arange(2.0, 30.0, 0.5), np.arange(-10.0, 10.0, 0.5), indexing="ij")
    ground = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], -1)
    car = car_points(car_ahead * direction, heading) if car_ahead is not None else np.zeros((0, 3))
    image = np.tile(np.linspace(40, 220, 1242, dtype=np.uint8)[None, :, None], (375, 1, 3))
    for i in range(frames):
        name = f"{i:010d}"
        record = np.zeros(len(kitti.OXTS_FIELDS))
        record[:6] = [lat[i], lon[i], 116.4, 0.0, 0.0, heading]
        fields = dict(vn=speed * direction[1], ve=speed * direction[0], vf=speed, vl=0.0,
                      af=0.0, al=0.0, au=9.81, navstat=4, numsats=11)  # fmt: skip
        for key, value in fields.items():
            record[kitti.OXTS_FIELDS.index(key)] = value
        if glitches.get("nan_velocity") == i:
            record[kitti.OXTS_FIELDS.index("vf")] = np.nan
        values = record[:29] if glitches.get("bad_oxts") == i else record
        if glitches.get("missing_oxts") != i:
            (folder / "oxts" / "data" / f"{name}.txt").write_text(
                " ".join(repr(float(v)) for v in values) + "\n"
            )
        # Car returns in this frame's ego frame, then in the Velodyne frame.
        c, s = np.cos(heading), np.sin(heading)
        rel = car - np.array([xy[i, 0], xy[i, 1], 0.0])
        car_ego = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1],
                            rel[:, 2]], -1)  # fmt: skip
        ego = np.concatenate([ground, car_ego[car_ego[:, 0] > 0]])
        velo = ego @ ego_velo.R.T + ego_velo.t
        cloud = np.concatenate([velo, np.full((len(velo), 1), 0.5)], 1).astype("<f4")
        if glitches.get("nan_point") == i:
            cloud[3, 1] = np.nan
        cloud = cloud.tobytes()
        if glitches.get("truncated_bin") == i:
            cloud = cloud[:-6]
        if glitches.get("empty_bin") == i:
            cloud = b""
        if glitches.get("missing_bin") != i:
            (folder / "velodyne_points" / "data" / f"{name}.bin").write_bytes(cloud)
        png = folder / "image_02" / "data" / f"{name}.png"
        if glitches.get("undecodable_png") == i:
            png.write_bytes(b"\x89PNG broken")
        elif glitches.get("wrong_size_png") == i:
            cv2.imwrite(str(png), image[::2, ::2])
        else:
            cv2.imwrite(str(png), image)
    return folder
