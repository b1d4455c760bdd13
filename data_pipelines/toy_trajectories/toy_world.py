"""Analytic driving-like trajectories for the ``toy_trajectories`` dataset (pure NumPy).

A sample is a path of constant curvature (arc, straight) or linearly varying curvature
(clothoid) driven with a constant-acceleration speed profile (accelerating, cruising or braking,
stopping at zero speed), v0 in [0, 12] m/s. Labels are exact: position, velocity v t_hat and
acceleration dv/dt t_hat + v^2 kappa n_hat in the ego frame of t0. The K past potential maps are
rendered in the ego frame of each past pose (0.1 s apart): the next 30 m of the path as the
intention, and car-sized boxes beside the road; a braking profile that stops puts a stopped car
on the path just beyond the stopping point, so braking is visible in the maps.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cict_jax import potential_map as pm

PROFILES = ("accelerate", "cruise", "brake")
MAX_LATERAL_ACCEL = 2.5  # m/s^2, bounds the curvature at the fastest speed of a sample
INTENTION_LENGTH = 30.0  # metres of path ahead drawn as intention
FRAME_DT = 0.1  # seconds between past maps
CAR = (4.5, 1.9)  # length, width in metres


@dataclasses.dataclass(frozen=True)
class ToySample:
    """One sample. Arrays in the ego frame of t0 unless noted.

    Attributes:
      maps: (K, 200, 400) uint8 past potential maps, oldest first.
      v0: m/s.
      times: (N,) s; positions, velocities, accelerations: (N, 2) SI.
      profile: one of PROFILES; curve: "straight", "arc" or "clothoid".
    """

    maps: np.ndarray
    v0: float
    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    profile: str
    curve: str


def speed_profile(
    v0: float, accel: float, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Constant acceleration from v0 clipped at zero speed: (s(t), v(t), a(t)) for t >= or < 0.

    Before t0 the same law runs backwards (a vehicle that accelerated from rest was at rest
    earlier), so s is negative for t < 0.
    """
    t = np.asarray(t, np.float64)
    v = v0 + accel * t
    if accel < 0:  # braking: stops at t_stop and stays
        t_stop = v0 / -accel
        tc = np.minimum(t, t_stop)
        s = v0 * tc + 0.5 * accel * tc**2
        a = np.where(t < t_stop, accel, 0.0)
        v = np.maximum(v, 0.0)
    elif accel > 0:  # accelerating: at rest before t_start = -v0 / a
        t_start = -v0 / accel
        tc = np.maximum(t, t_start)
        s = v0 * tc + 0.5 * accel * tc**2
        a = np.where(t > t_start, accel, 0.0)
        v = np.maximum(v, 0.0)
    else:
        s = v0 * t
        a = np.zeros_like(t)
        v = np.full_like(t, v0)
    return s, v, a


def curve(kappa0: float, dkappa: float, s_min: float, s_max: float, ds: float = 0.05):
    """Path with curvature kappa(s) = kappa0 + dkappa * s through the origin heading +x.

    Returns (s (M,), xy (M, 2), heading (M,), kappa (M,)) sampled every ``ds`` metres.
    """
    n_back = int(np.ceil(max(-s_min, 0.0) / ds))
    n_fwd = int(np.ceil(max(s_max, 0.0) / ds))
    s = ds * np.arange(-n_back, n_fwd + 1)  # holds s = 0 exactly, at index n_back
    kappa = kappa0 + dkappa * s
    heading = kappa0 * s + 0.5 * dkappa * s**2
    # Midpoint integration of (cos, sin) outwards from s = 0.
    mid = 0.5 * (heading[1:] + heading[:-1])
    steps = np.stack([np.cos(mid), np.sin(mid)], -1) * ds
    xy = np.concatenate([np.zeros((1, 2)), np.cumsum(steps, axis=0)])
    xy = xy - xy[n_back]
    return s, xy, heading, kappa


def _interp(s_query, s, values):
    return np.stack([np.interp(s_query, s, values[:, i]) for i in range(values.shape[1])], -1)


def to_frame(points: np.ndarray, origin: np.ndarray, heading: float) -> np.ndarray:
    """World points (..., 2) into the frame at ``origin`` with ``heading`` (x forward)."""
    c, s = np.cos(heading), np.sin(heading)
    d = points - origin
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)


def sample(
    rng: np.random.Generator, num_frames: int = 10, num_times: int = 31, horizon: float = 3.0
) -> ToySample:
    """Draws one toy sample."""
    v0 = float(rng.uniform(0.0, 12.0))
    profile = PROFILES[int(rng.integers(len(PROFILES)))]
    accel = {
        "accelerate": rng.uniform(0.5, 2.5),
        "cruise": 0.0,
        "brake": -rng.uniform(1.0, 3.5),
    }[profile]
    times = np.linspace(0.0, horizon, num_times)
    past = -FRAME_DT * np.arange(num_frames - 1, -1, -1)
    s_t, v_t, a_t = speed_profile(v0, accel, times)
    s_past, _, _ = speed_profile(v0, accel, past)
    v_max = max(float(v_t.max()), 3.0)
    kmax = min(MAX_LATERAL_ACCEL / v_max**2, 1 / 12.0)
    curve_kind = ("straight", "arc", "clothoid")[int(rng.integers(3))]
    if curve_kind == "straight":
        kappa0, dkappa = 0.0, 0.0
    elif curve_kind == "arc":
        kappa0, dkappa = rng.uniform(-kmax, kmax), 0.0
    else:
        kappa0 = rng.uniform(-kmax, kmax) * 0.3
        span = s_t[-1] + INTENTION_LENGTH + 1.0
        dkappa = rng.uniform(-1, 1) * (kmax - abs(kappa0)) / span
    s_lo = float(s_past[0]) - 1.0
    s_hi = float(s_t[-1]) + INTENTION_LENGTH + 15.0
    s_grid, xy, heading, kappa = curve(kappa0, dkappa, s_lo, s_hi)

    pos = _interp(s_t, s_grid, xy)
    th = np.interp(s_t, s_grid, heading)
    kap = np.interp(s_t, s_grid, kappa)
    tangent = np.stack([np.cos(th), np.sin(th)], -1)
    normal = np.stack([-np.sin(th), np.cos(th)], -1)
    vel = v_t[:, None] * tangent
    acc = a_t[:, None] * tangent + (v_t**2 * kap)[:, None] * normal

    boxes = _obstacles(rng, s_grid, xy, heading, profile, v0, accel)
    maps = np.empty((num_frames, pm.MAP_HEIGHT, pm.MAP_WIDTH), np.uint8)
    for k, s_k in enumerate(s_past):
        origin = _interp(np.array([s_k]), s_grid, xy)[0]
        th_k = float(np.interp(s_k, s_grid, heading))
        ahead = (s_grid >= s_k) & (s_grid <= s_k + INTENTION_LENGTH)
        path = to_frame(xy[ahead], origin, th_k)
        frame_boxes = boxes.copy()
        if len(boxes):
            frame_boxes[:, :2] = to_frame(boxes[:, :2], origin, th_k)
            frame_boxes[:, 2] = boxes[:, 2] - th_k
        maps[k] = pm.render_potential_map(path, frame_boxes)
    return ToySample(
        maps=maps,
        v0=v0,
        times=times.astype(np.float32),
        positions=pos.astype(np.float32),
        velocities=vel.astype(np.float32),
        accelerations=acc.astype(np.float32),
        profile=profile,
        curve=curve_kind,
    )


def _obstacles(rng, s_grid, xy, heading, profile, v0, accel) -> np.ndarray:
    """World boxes (M, 5): parked cars beside the path, and a stopped car ahead of a stop."""
    boxes = []
    for _ in range(int(rng.integers(0, 4))):
        s_b = rng.uniform(4.0, min(40.0, s_grid[-1]))
        side = rng.choice([-1.0, 1.0])
        offset = side * rng.uniform(3.2, 8.0)
        p = _interp(np.array([s_b]), s_grid, xy)[0]
        th = float(np.interp(s_b, s_grid, heading))
        centre = p + offset * np.array([-np.sin(th), np.cos(th)])
        boxes.append([centre[0], centre[1], th, *CAR])
    if profile == "brake":
        s_stop = v0**2 / (2 * -accel)
        s_car = s_stop + 1.2 + CAR[0] / 2 + rng.uniform(0.0, 1.0)
        if s_car < s_grid[-1]:
            p = _interp(np.array([s_car]), s_grid, xy)[0]
            th = float(np.interp(s_car, s_grid, heading))
            boxes.append([p[0], p[1], th, *CAR])
    return np.asarray(boxes, np.float64).reshape(-1, 5)
