"""The LiDAR: analytic ray casting against the flat ground and the scene's boxes.

Boxes are vertical prisms (yaw only), so a ray's intersection splits into a horizontal part
(a 2-D slab test of the azimuth's ray against the box footprint, shared by all beams of that
azimuth) and a vertical part (the heights the beam crosses inside the footprint). Only the
(azimuth, box) pairs whose footprint the azimuth ray crosses within range are expanded over
the beams, which keeps a 32 x 1024 sweep over a town block at a few milliseconds.

Boxes whose footprint contains the ego origin (the ego vehicle itself) are ignored.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cict_jax import geometry
from cict_jax.sim.scene import (
    KIND_BUILDING,
    KIND_CAR,
    KIND_PARKED_CAR,
    KIND_PEDESTRIAN,
    Scene,
)

# Intensity of a return per surface (reflectivity-like, in [0, 1]).
GROUND_INTENSITY = 0.25
KIND_INTENSITY = {
    KIND_BUILDING: 0.45,
    KIND_CAR: 0.8,
    KIND_PARKED_CAR: 0.8,
    KIND_PEDESTRIAN: 0.35,
}


@dataclasses.dataclass(frozen=True)
class LidarConfig:
    """A spinning multi-beam LiDAR (defaults: a 32-beam sensor like the Velodyne HDL-32E).

    Attributes:
      beams: number of laser channels.
      fov_up, fov_down: elevation of the highest and lowest beam, degrees.
      azimuth_steps: rays per beam over 360 degrees.
      max_range: no returns beyond this range, metres.
      position: (3,) sensor origin in the ego frame, metres.
      range_noise: standard deviation of the Gaussian range noise, metres.
      intensity_noise: standard deviation of the intensity noise.
    """

    beams: int = 32
    fov_up: float = 10.0
    fov_down: float = -30.0
    azimuth_steps: int = 1024
    max_range: float = 50.0
    position: tuple[float, float, float] = (0.5, 0.0, 2.0)
    range_noise: float = 0.02
    intensity_noise: float = 0.03

    def __post_init__(self) -> None:
        if self.beams < 1 or self.azimuth_steps < 1:
            raise ValueError(
                f"LidarConfig: beams and azimuth_steps must be >= 1, got {self.beams}, "
                f"{self.azimuth_steps}"
            )
        if not self.fov_down < self.fov_up or not -90 < self.fov_down or not self.fov_up < 90:
            raise ValueError(
                f"LidarConfig: expected -90 < fov_down < fov_up < 90 degrees, got "
                f"{self.fov_down}, {self.fov_up}"
            )
        if self.max_range <= 0 or self.position[2] <= 0:
            raise ValueError("LidarConfig: max_range and the mounting height must be positive")

    def elevations(self) -> np.ndarray:
        """(beams,) beam elevations, radians, top to bottom."""
        if self.beams == 1:
            return np.radians(np.array([self.fov_down]))
        return np.radians(np.linspace(self.fov_up, self.fov_down, self.beams))

    def azimuths(self) -> np.ndarray:
        """(azimuth_steps,) azimuths, radians, counter-clockwise from ego +x."""
        return np.arange(self.azimuth_steps) * (2 * np.pi / self.azimuth_steps) - np.pi


def cast_lidar(
    scene: Scene,
    ego_pose: np.ndarray,
    rng: np.random.Generator | None,
    *,
    config: LidarConfig = LidarConfig(),
    beams: int | None = None,
    max_range: float | None = None,
) -> np.ndarray:
    """One LiDAR sweep.

    Args:
      scene: the boxes (world frame); the ground is the plane z = 0.
      ego_pose: (3,) world (x, y, yaw) of the ego rear axle.
      rng: range and intensity noise; ``None`` gives exact ranges.
      config: the sensor; ``beams`` and ``max_range`` override its fields.
    Returns:
      (N, 4) float32 ego-frame (x, y, z, intensity): one row per ray that hit something within
      ``max_range``, ordered beam-major (top beam first) then by azimuth.
    """
    if beams is not None or max_range is not None:
        config = dataclasses.replace(
            config,
            beams=config.beams if beams is None else beams,
            max_range=config.max_range if max_range is None else max_range,
        )
    ego_pose = np.array(geometry.check_pose(ego_pose, "ego_pose"))
    origin = np.asarray(config.position, np.float64)
    slope = np.tan(config.elevations())  # (B,) dz per metre of horizontal travel
    az = config.azimuths()
    dir_xy = np.stack([np.cos(az), np.sin(az)], -1)  # (A, 2)
    nb, na = len(slope), len(az)
    # Horizontal distance travelled along each ray (inf: no hit yet) and what was hit.
    horiz = np.full((nb, na), np.inf)
    intensity = np.full((nb, na), GROUND_INTENSITY)
    down = slope < 0
    horiz[down, :] = (origin[2] / -slope[down])[:, None]

    if len(scene.boxes):
        boxes = geometry.boxes_world_to_ego(scene.boxes, ego_pose)
        reach = config.max_range
        is_ego = geometry.points_in_footprints(np.zeros((1, 2)), boxes)[0]
        d = boxes[:, :2] - origin[None, :2]
        radius = 0.5 * np.hypot(boxes[:, 4], boxes[:, 5])
        near = (np.hypot(d[:, 0], d[:, 1]) - radius <= reach) & ~is_ego
        idx = np.flatnonzero(near)
        if len(idx):
            s_in, s_out = _footprint_slabs(origin[:2], dir_xy, boxes[idx])  # (A, M)
            a_i, m_i = np.nonzero((s_in <= s_out) & (s_out > 0) & (s_in <= reach))
            if len(a_i):
                s_lo = np.maximum(s_in[a_i, m_i], 0.0)  # (P,)
                s_hi = s_out[a_i, m_i]
                b = boxes[idx[m_i]]
                z_lo = b[:, 2] - origin[2]
                z_hi = b[:, 2] + b[:, 6] - origin[2]
                # Heights crossed inside the footprint: z(s) = slope * s for s in [s_lo, s_hi].
                m = slope[:, None]  # (B, 1)
                with np.errstate(divide="ignore", invalid="ignore"):
                    t1 = z_lo[None] / m
                    t2 = z_hi[None] / m
                flat = m == 0
                enter = np.where(flat, -np.inf, np.minimum(t1, t2))
                leave = np.where(flat, np.inf, np.maximum(t1, t2))
                inside_flat = (z_lo <= 0) & (z_hi >= 0)
                enter = np.where(flat & ~inside_flat[None], np.inf, enter)
                hit_s = np.maximum(s_lo[None], enter)  # (B, P)
                hit = hit_s <= np.minimum(s_hi[None], leave)
                hit_s = np.where(hit, hit_s, np.inf)
                ray = (np.arange(nb)[:, None] * na + a_i[None]).reshape(-1)
                dist = hit_s.reshape(-1)
                kind = np.broadcast_to(scene.kinds[idx[m_i]][None], hit_s.shape).reshape(-1)
                finite = np.isfinite(dist)
                ray, dist, kind = ray[finite], dist[finite], kind[finite]
                # Nearest box hit per ray: sort by (ray, distance), keep each ray's first.
                order = np.lexsort((dist, ray))
                ray, dist, kind = ray[order], dist[order], kind[order]
                first = np.ones(len(ray), bool)
                first[1:] = ray[1:] != ray[:-1]
                ray, dist, kind = ray[first], dist[first], kind[first]
                horiz_flat = horiz.reshape(-1)
                closer = dist < horiz_flat[ray]
                horiz_flat[ray[closer]] = dist[closer]
                intensity.reshape(-1)[ray[closer]] = _kind_intensity(kind[closer])

    rng_range = horiz * np.sqrt(1.0 + slope[:, None] ** 2)
    if rng is not None and config.range_noise > 0:
        rng_range = rng_range + rng.normal(0.0, config.range_noise, size=rng_range.shape)
    valid = np.isfinite(rng_range) & (rng_range > 0) & (rng_range <= config.max_range)
    cos_e = 1.0 / np.sqrt(1.0 + slope**2)
    h = np.where(valid, rng_range, 0.0) * cos_e[:, None]
    x = origin[0] + h * dir_xy[None, :, 0]
    y = origin[1] + h * dir_xy[None, :, 1]
    z = origin[2] + h * slope[:, None]
    inten = intensity
    if rng is not None and config.intensity_noise > 0:
        inten = np.clip(inten + rng.normal(0.0, config.intensity_noise, inten.shape), 0.0, 1.0)
    points = np.stack([x[valid], y[valid], z[valid], inten[valid]], axis=-1)
    return points.astype(np.float32)


def _kind_intensity(kinds: np.ndarray) -> np.ndarray:
    table = np.array([KIND_INTENSITY.get(k, 0.5) for k in range(max(KIND_INTENSITY) + 1)])
    kinds = np.asarray(kinds, np.int64)
    known = (kinds >= 0) & (kinds < len(table))
    return np.where(known, table[np.clip(kinds, 0, len(table) - 1)], 0.5)


def _footprint_slabs(
    origin_xy: np.ndarray, dir_xy: np.ndarray, boxes: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """2-D slab test of rays ``origin + s * dir`` against box footprints.

    Returns:
      s_in, s_out: (A, M) entry and exit distances (s_in > s_out: the ray misses).
    """
    c, s = np.cos(boxes[:, 3]), np.sin(boxes[:, 3])
    rel = origin_xy[None] - boxes[:, :2]  # (M, 2)
    o_a = rel[:, 0] * c + rel[:, 1] * s  # along the box's length
    o_b = -rel[:, 0] * s + rel[:, 1] * c
    d_a = dir_xy[:, 0:1] * c[None] + dir_xy[:, 1:2] * s[None]  # (A, M)
    d_b = -dir_xy[:, 0:1] * s[None] + dir_xy[:, 1:2] * c[None]
    hl, hw = boxes[:, 4] / 2, boxes[:, 5] / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        ta1 = (-hl - o_a)[None] / d_a
        ta2 = (hl - o_a)[None] / d_a
        tb1 = (-hw - o_b)[None] / d_b
        tb2 = (hw - o_b)[None] / d_b
    # A ray parallel to a slab is inside it for all s or for none.
    par_a = d_a == 0
    par_b = d_b == 0
    in_a = (np.abs(o_a) <= hl)[None]
    in_b = (np.abs(o_b) <= hw)[None]
    lo_a = np.where(par_a, np.where(in_a, -np.inf, np.inf), np.minimum(ta1, ta2))
    hi_a = np.where(par_a, np.where(in_a, np.inf, -np.inf), np.maximum(ta1, ta2))
    lo_b = np.where(par_b, np.where(in_b, -np.inf, np.inf), np.minimum(tb1, tb2))
    hi_b = np.where(par_b, np.where(in_b, np.inf, -np.inf), np.maximum(tb1, tb2))
    return np.maximum(lo_a, lo_b), np.minimum(hi_a, hi_b)
