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
import functools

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
        position = tuple(float(v) for v in self.position)
        if len(position) != 3:
            raise ValueError(f"LidarConfig.position: expected (x, y, z) metres, got {position}")
        object.__setattr__(self, "position", position)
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
    slope, dir_xy, ground = _sweep_tables(config)
    nb, na = len(slope), len(dir_xy)
    # Horizontal distance travelled along each ray (inf: no hit) and the surface's intensity.
    horiz = ground.copy()
    intensity = np.full((nb, na), GROUND_INTENSITY)

    if len(scene.boxes):
        boxes = geometry.boxes_world_to_ego(scene.boxes, ego_pose)
        reach = config.max_range
        is_ego = geometry.points_in_footprints(np.zeros((1, 2)), boxes)[0]
        d = boxes[:, :2] - origin[None, :2]
        radius = 0.5 * np.hypot(boxes[:, 4], boxes[:, 5])
        near = (np.hypot(d[:, 0], d[:, 1]) - radius <= reach) & ~is_ego
        idx = np.flatnonzero(near)
        if len(idx):
            a_i, m_i = _candidate_pairs(origin[:2], boxes[idx], na)
            s_in, s_out = _footprint_slabs(origin[:2], dir_xy[a_i], boxes[idx[m_i]])  # (P,)
            hit2d = (s_in <= s_out) & (s_out > 0) & (s_in <= reach)
            a_i, m_i, s_in, s_out = a_i[hit2d], m_i[hit2d], s_in[hit2d], s_out[hit2d]
            if len(a_i):
                s_lo = np.maximum(s_in, 0.0)  # (P,)
                s_hi = s_out
                b = boxes[idx[m_i]]
                z_lo = b[:, 2] - origin[2]
                z_hi = b[:, 2] + b[:, 6] - origin[2]
                # A beam of slope m crosses heights z = m s for s in [s_lo, s_hi]; it can hit
                # the box only if m lies in [min z_lo / s, max z_hi / s] over that interval,
                # which selects a contiguous run of beams per pair.
                with np.errstate(divide="ignore", invalid="ignore"):
                    m_min = np.where(z_lo < 0, z_lo / s_lo, z_lo / s_hi)
                    m_max = np.where(z_hi > 0, z_hi / s_lo, z_hi / s_hi)
                m_min = np.where(s_lo > 0, m_min - 1e-9, -np.inf)  # margin: rounding only
                m_max = np.where(s_lo > 0, m_max + 1e-9, np.inf)
                ascending = slope[::-1]
                first_beam = nb - np.searchsorted(ascending, m_max, side="right")
                last_beam = nb - 1 - np.searchsorted(ascending, m_min, side="left")
                counts = np.maximum(last_beam - first_beam + 1, 0)
                pair = np.repeat(np.arange(len(a_i)), counts)
                offset = np.arange(len(pair)) - np.repeat(np.cumsum(counts) - counts, counts)
                beam = np.repeat(first_beam, counts) + offset
                m = slope[beam]
                zl, zh = z_lo[pair], z_hi[pair]
                with np.errstate(divide="ignore", invalid="ignore"):
                    t1 = zl / m
                    t2 = zh / m
                flat = m == 0
                enter = np.where(flat, np.where((zl <= 0) & (zh >= 0), -np.inf, np.inf),
                                 np.minimum(t1, t2))
                leave = np.where(flat, np.inf, np.maximum(t1, t2))
                hit_s = np.maximum(s_lo[pair], enter)
                hit = hit_s <= np.minimum(s_hi[pair], leave)
                ray = beam[hit] * na + a_i[pair][hit]
                dist = hit_s[hit]
                kind = scene.kinds[idx[m_i]][pair][hit]
                # Nearest hit per ray, boxes and ground together.
                horiz_flat = horiz.reshape(-1)
                np.minimum.at(horiz_flat, ray, dist)
                won = dist <= horiz_flat[ray]
                intensity.reshape(-1)[ray[won]] = _kind_intensity(kind[won])

    rng_range = horiz * np.sqrt(1.0 + slope[:, None] ** 2)
    valid = np.flatnonzero(rng_range.reshape(-1) <= config.max_range)  # inf: no return
    beam, az_index = np.divmod(valid, na)
    ranges = rng_range.reshape(-1)[valid]
    if rng is not None and config.range_noise > 0:
        ranges = ranges + config.range_noise * rng.standard_normal(len(valid), dtype=np.float32)
        keep = (ranges > 0) & (ranges <= config.max_range)
        valid, beam, az_index, ranges = valid[keep], beam[keep], az_index[keep], ranges[keep]
    h = ranges / np.sqrt(1.0 + slope[beam] ** 2)
    points = np.empty((len(valid), 4), np.float32)
    points[:, 0] = origin[0] + h * dir_xy[az_index, 0]
    points[:, 1] = origin[1] + h * dir_xy[az_index, 1]
    points[:, 2] = origin[2] + h * slope[beam]
    inten = intensity.reshape(-1)[valid]
    if rng is not None and config.intensity_noise > 0:
        inten = np.clip(inten + config.intensity_noise * rng.standard_normal(
            len(valid), dtype=np.float32), 0.0, 1.0)
    points[:, 3] = inten
    return points


@functools.lru_cache(maxsize=8)
def _sweep_tables(config: LidarConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Beam slopes (B,), azimuth directions (A, 2) and the flat ground's horizontal hit
    distances (B, A) (inf for beams at or above the horizon): fixed per sensor."""
    slope = np.tan(config.elevations())
    az = config.azimuths()
    dir_xy = np.stack([np.cos(az), np.sin(az)], -1)
    ground = np.full((len(slope), len(az)), np.inf)
    down = slope < 0
    ground[down, :] = (config.position[2] / -slope[down])[:, None]
    for table in (slope, dir_xy, ground):
        table.flags.writeable = False
    return slope, dir_xy, ground


def _kind_intensity(kinds: np.ndarray) -> np.ndarray:
    table = np.array([KIND_INTENSITY.get(k, 0.5) for k in range(max(KIND_INTENSITY) + 1)])
    kinds = np.asarray(kinds, np.int64)
    known = (kinds >= 0) & (kinds < len(table))
    return np.where(known, table[np.clip(kinds, 0, len(table) - 1)], 0.5)


def _candidate_pairs(
    origin_xy: np.ndarray, boxes: np.ndarray, azimuth_steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """The (azimuth index, box index) pairs whose ray may cross the box's footprint: the
    azimuths inside the angular interval the box's corners subtend from the sensor (all
    azimuths for a box around the sensor).

    Returns:
      (P,) int azimuth indices into :meth:`LidarConfig.azimuths` and (P,) int box indices.
    """
    corners = geometry.box_corners(boxes)[:, :4, :2] - origin_xy  # (M, 4, 2)
    rel = boxes[:, :2] - origin_xy
    centre = np.arctan2(rel[:, 1], rel[:, 0])
    spread = geometry.wrap_angle(np.arctan2(corners[..., 1], corners[..., 0]) - centre[:, None])
    lo = centre + spread.min(axis=1)
    hi = centre + spread.max(axis=1)
    around = geometry.points_in_footprints(origin_xy[None], boxes)[0]
    step = 2 * np.pi / azimuth_steps
    k_lo = np.ceil((lo + np.pi) / step).astype(np.int64)
    k_hi = np.floor((hi + np.pi) / step).astype(np.int64)
    k_lo = np.where(around, 0, k_lo)
    k_hi = np.where(around, azimuth_steps - 1, k_hi)
    counts = np.clip(k_hi - k_lo + 1, 0, azimuth_steps)
    m_i = np.repeat(np.arange(len(boxes)), counts)
    start = np.repeat(np.cumsum(counts) - counts, counts)
    a_i = (np.repeat(k_lo, counts) + np.arange(len(m_i)) - start) % azimuth_steps
    return a_i, m_i


def _footprint_slabs(
    origin_xy: np.ndarray, dir_xy: np.ndarray, boxes: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """2-D slab test of rays ``origin + s * dir`` against box footprints, pair by pair.

    Args:
      origin_xy: (2,) ray origin; dir_xy: (P, 2) unit directions; boxes: (P, 7).
    Returns:
      s_in, s_out: (P,) entry and exit distances (s_in > s_out: the ray misses).
    """
    c, s = np.cos(boxes[:, 3]), np.sin(boxes[:, 3])
    rel = origin_xy[None] - boxes[:, :2]
    o_a = rel[:, 0] * c + rel[:, 1] * s  # along the box's length
    o_b = -rel[:, 0] * s + rel[:, 1] * c
    d_a = dir_xy[:, 0] * c + dir_xy[:, 1] * s
    d_b = -dir_xy[:, 0] * s + dir_xy[:, 1] * c
    hl, hw = boxes[:, 4] / 2, boxes[:, 5] / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        ta1 = (-hl - o_a) / d_a
        ta2 = (hl - o_a) / d_a
        tb1 = (-hw - o_b) / d_b
        tb2 = (hw - o_b) / d_b
    # A ray parallel to a slab is inside it for all s or for none.
    par_a = d_a == 0
    par_b = d_b == 0
    in_a = np.abs(o_a) <= hl
    in_b = np.abs(o_b) <= hw
    lo_a = np.where(par_a, np.where(in_a, -np.inf, np.inf), np.minimum(ta1, ta2))
    hi_a = np.where(par_a, np.where(in_a, np.inf, -np.inf), np.maximum(ta1, ta2))
    lo_b = np.where(par_b, np.where(in_b, -np.inf, np.inf), np.minimum(tb1, tb2))
    hi_b = np.where(par_b, np.where(in_b, np.inf, -np.inf), np.maximum(tb1, tb2))
    return np.maximum(lo_a, lo_b), np.minimum(hi_a, hi_b)
