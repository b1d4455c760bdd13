"""Trajectory labels cut from a timed pose sequence (pure NumPy).

Every dataset (synthetic or recorded) turns a drive -- times, planar positions and headings in
a world frame -- into the supervision of the trajectory model: positions, velocities and
accelerations on a uniform grid of times after each planning instant t0, in the ego frame of
t0 (x forward, y left; docs/conventions.md, "Frames and units"), with a validity mask where the
drive ends.

Methods (chosen so that real, noisy poses give usable derivatives):

* positions: a cubic spline (not-a-knot) through the recorded positions, so labels pass
  exactly through the recorded poses and position(0) is the origin;
* velocities / accelerations, when the dataset does not measure them: a local cubic
  least-squares fit of the positions over a window of ``smoothing_window`` seconds centred on
  each recorded sample (a Savitzky-Golay filter for non-uniform times; one-sided at the ends of
  a drive), differentiated analytically, then interpolated linearly to the label times.
  Raw second differences of 10 Hz KITTI ground-truth poses have a 99th percentile of ~9 m/s^2;
  the 1 s fit keeps real accelerations (a cubic is reproduced exactly) and removes that noise.
  Given (measured) world-frame velocities / accelerations are interpolated linearly instead.

Rotating world-frame vectors by -yaw(t0) gives their ego-frame components: the ego frame is
fixed at t0, so the ego-frame velocity is exactly the derivative of the ego-frame position.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline

DEFAULT_HORIZON = 3.0  # seconds (docs/conventions.md, "Frames and units")
DEFAULT_NUM_TIMES = 31  # 0.0 .. 3.0 s every 0.1 s
DEFAULT_SMOOTHING_WINDOW = 1.0  # seconds
DEFAULT_PATH_LENGTH = 30.0  # metres (paper, "Implementation Details")
DEFAULT_TURN_THRESHOLD = np.deg2rad(30.0)
_TIME_EPS = 1e-6  # seconds: a label time this close past the last record is still valid


def _check_drive(
    times: np.ndarray, xy: np.ndarray, yaw: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    times = np.asarray(times, dtype=np.float64)
    xy = np.asarray(xy, dtype=np.float64)
    if times.ndim != 1 or len(times) < 2:
        raise ValueError(f"times: expected shape (T,) with T >= 2 seconds, got {times.shape}")
    if xy.shape != (len(times), 2):
        raise ValueError(f"xy: expected shape ({len(times)}, 2) metres, got {xy.shape}")
    if not np.all(np.isfinite(times)):
        raise ValueError(f"times: non-finite value at index {int(np.argmin(np.isfinite(times)))}")
    steps = np.diff(times)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0))
        raise ValueError(
            f"times: expected strictly increasing seconds, got times[{i}]={times[i]!r} then "
            f"times[{i + 1}]={times[i + 1]!r}"
        )
    bad = ~np.all(np.isfinite(xy), axis=-1)
    if np.any(bad):
        raise ValueError(f"xy: non-finite position at index {int(np.argmax(bad))}")
    if yaw is not None:
        yaw = np.asarray(yaw, dtype=np.float64)
        if yaw.shape != times.shape:
            raise ValueError(f"yaw: expected shape {times.shape} radians, got {yaw.shape}")
        if not np.all(np.isfinite(yaw)):
            raise ValueError(f"yaw: non-finite heading at index {int(np.argmin(np.isfinite(yaw)))}")
    return times, xy, yaw


def _check_index(index: int, length: int) -> int:
    if not (0 <= int(index) < length):
        raise IndexError(f"index: expected 0 <= index < {length}, got {index}")
    return int(index)


def _rotation_to_ego(yaw0: float) -> np.ndarray:
    """(2, 2) matrix R with ``R @ v_world = v_ego`` for a vehicle heading ``yaw0`` radians."""
    c, s = np.cos(yaw0), np.sin(yaw0)
    return np.array([[c, s], [-s, c]])


def smooth_derivatives(
    times: np.ndarray,
    xy: np.ndarray,
    *,
    window: float = DEFAULT_SMOOTHING_WINDOW,
    degree: int = 3,
) -> tuple[np.ndarray, np.ndarray]:
    """Velocities and accelerations of a drive by local polynomial fits.

    At each sample i, a polynomial of ``degree`` in (t - t_i) is fitted by least squares to
    the positions of the ``n`` nearest samples in time, where ``n`` covers ``window`` seconds
    at the drive's median sample interval (at least ``degree + 2``); near the ends of a drive
    the neighbourhood is one-sided. Polynomials of degree <= ``degree`` are reproduced exactly.

    Args:
      times: (T,) seconds, strictly increasing.
      xy: (T, 2) metres.
      window: seconds spanned by each fit.
      degree: polynomial degree (>= 2 for accelerations).
    Returns:
      velocities (T, 2) m/s and accelerations (T, 2) m/s^2, in the frame of ``xy``.
    """
    times, xy, _ = _check_drive(times, xy)
    if degree < 2:
        raise ValueError(f"degree: expected >= 2 to estimate accelerations, got {degree}")
    count = len(times)
    dt = float(np.median(np.diff(times)))
    n = max(degree + 2, int(round(window / dt)) + 1)
    n = min(n, count)
    if n < degree + 1:
        # Too few samples for this degree: fit the highest degree the drive supports.
        degree = n - 1
    start = np.clip(np.arange(count) - n // 2, 0, count - n)
    neighbours = start[:, None] + np.arange(n)[None, :]  # (T, n)
    scale = max(window, dt)
    u = (times[neighbours] - times[:, None]) / scale  # (T, n), well conditioned
    design = u[..., None] ** np.arange(degree + 1)  # (T, n, d+1)
    coef = np.linalg.pinv(design) @ xy[neighbours]  # (T, d+1, 2)
    velocities = coef[:, 1, :] / scale
    accelerations = (2.0 * coef[:, 2, :] / scale**2) if degree >= 2 else np.zeros_like(velocities)
    return velocities, accelerations


def label_times(horizon: float = DEFAULT_HORIZON, num_times: int = DEFAULT_NUM_TIMES) -> np.ndarray:
    """(num_times,) float64 label grid ``linspace(0, horizon, num_times)`` seconds after t0."""
    if not (horizon > 0 and num_times >= 2):
        raise ValueError(f"expected horizon > 0 s and num_times >= 2, got {horizon}, {num_times}")
    return np.linspace(0.0, horizon, num_times)


def trajectory_labels(
    times: np.ndarray,
    xy: np.ndarray,
    yaw: np.ndarray,
    index: int,
    *,
    horizon: float = DEFAULT_HORIZON,
    num_times: int = DEFAULT_NUM_TIMES,
    velocities: np.ndarray | None = None,
    accelerations: np.ndarray | None = None,
    smoothing_window: float = DEFAULT_SMOOTHING_WINDOW,
) -> dict[str, np.ndarray]:
    """The trajectory label of frame ``index`` of a drive, in the ego frame of that frame.

    Args:
      times: (T,) seconds, strictly increasing.
      xy: (T, 2) metres, world frame.
      yaw: (T,) radians, world-frame heading (0 along world x, counter-clockwise positive).
      index: the planning frame t0 = ``times[index]``.
      horizon, num_times: label grid ``linspace(0, horizon, num_times)`` seconds after t0.
      velocities, accelerations: optional (T, 2) world-frame m/s and m/s^2 (measured);
        when absent they come from :func:`smooth_derivatives` (``smoothing_window`` s).
        Callers labelling every frame of a long drive should compute them once and pass them.
    Returns:
      dict with ``times`` (N,) float64 s, ``positions`` (N, 2) m, ``velocities`` (N, 2) m/s,
      ``accelerations`` (N, 2) m/s^2 (ego frame of t0), ``valid`` (N,) bool: False where
      t0 + t is past the last record; those entries repeat the values at the last record.
    """
    times, xy, yaw = _check_drive(times, xy, yaw)
    index = _check_index(index, len(times))
    derived = velocities is None or accelerations is None
    if derived:
        velocities, accelerations = smooth_derivatives(times, xy, window=smoothing_window)
    for name, arr in (("velocities", velocities), ("accelerations", accelerations)):
        arr = np.asarray(arr, dtype=np.float64)
        if arr.shape != xy.shape:
            raise ValueError(f"{name}: expected shape {xy.shape} (world frame), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            row = int(np.argmax(~np.all(np.isfinite(arr), axis=-1)))
            raise ValueError(f"{name}: non-finite value at index {row}")
    velocities = np.asarray(velocities, dtype=np.float64)
    accelerations = np.asarray(accelerations, dtype=np.float64)

    grid = label_times(horizon, num_times)
    query = times[index] + grid
    valid = query <= times[-1] + _TIME_EPS
    query = np.minimum(query, times[-1])

    # Spline only over the samples the labels need (plus margin), so labelling every frame
    # of a drive costs O(T) overall rather than O(T^2).
    lo = max(0, index - 3)
    hi = min(len(times), int(np.searchsorted(times, query[-1], side="right")) + 3)
    if hi - lo < 2:
        lo, hi = max(0, hi - 2), max(hi, 2)
    spline = CubicSpline(times[lo:hi], xy[lo:hi], axis=0, bc_type="not-a-knot")
    positions_world = spline(query)
    positions_world[0] = xy[index]  # exact at t0 (the spline interpolates; avoids round-off)
    vel_world = np.stack([np.interp(query, times, velocities[:, k]) for k in range(2)], -1)
    acc_world = np.stack([np.interp(query, times, accelerations[:, k]) for k in range(2)], -1)

    rot = _rotation_to_ego(yaw[index])
    return {
        "times": grid,
        "positions": (positions_world - xy[index]) @ rot.T,
        "velocities": vel_world @ rot.T,
        "accelerations": acc_world @ rot.T,
        "valid": valid,
    }


def _frames_ahead(xy: np.ndarray, index: int, length: float) -> np.ndarray:
    """``xy[index:end]`` for the smallest window (doubling from 64 frames) whose path reaches
    ``length`` metres, or the rest of the drive: labelling every frame of a long drive stays
    O(T) instead of O(T^2)."""
    window = 64
    while True:
        ahead = xy[index : index + window]
        if index + window >= len(xy):
            return ahead
        if np.sum(np.linalg.norm(np.diff(ahead, axis=0), axis=-1)) > length:
            return ahead
        window *= 2


def future_path(
    xy: np.ndarray, yaw: np.ndarray, index: int, length: float = DEFAULT_PATH_LENGTH
) -> np.ndarray:
    """The next ``length`` metres driven after frame ``index``, in its ego frame.

    Time-independent (the intention of the paper's "Implementation Details"): the recorded
    positions from ``index`` on, cut where the arc length reaches ``length`` (the last vertex
    interpolated onto that arc length). A drive that ends sooner gives a shorter path; a
    stationary vehicle gives the single point (0, 0).

    Args:
      xy: (T, 2) metres, world frame.
      yaw: (T,) radians.
      index: the frame whose ego frame the path is expressed in.
      length: metres of path.
    Returns:
      (M, 2) float64 metres, ego frame, starting at (0, 0), M >= 1.
    """
    xy = np.asarray(xy, dtype=np.float64)
    yaw = np.asarray(yaw, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[-1] != 2 or yaw.shape != (len(xy),):
        raise ValueError(
            f"expected xy (T, 2) metres and yaw (T,) radians, got {xy.shape}, {yaw.shape}"
        )
    index = _check_index(index, len(xy))
    ahead = _frames_ahead(xy, index, length)
    if not np.all(np.isfinite(ahead)):
        raise ValueError(f"xy: non-finite position after index {index}")
    seg = np.linalg.norm(np.diff(ahead, axis=0), axis=-1)
    keep = np.concatenate([[True], seg > 1e-6])  # drop repeated points (standing still)
    ahead = ahead[keep]
    arc = np.concatenate([[0.0], np.cumsum(seg[seg > 1e-6])])
    if arc[-1] > length:
        end = int(np.searchsorted(arc, length))  # first vertex at or past ``length``
        frac = (length - arc[end - 1]) / (arc[end] - arc[end - 1])
        last = ahead[end - 1] + frac * (ahead[end] - ahead[end - 1])
        ahead = np.concatenate([ahead[:end], last[None]], axis=0)
    return (ahead - xy[index]) @ _rotation_to_ego(yaw[index]).T


def heading_change(
    xy: np.ndarray, yaw: np.ndarray, index: int, length: float = DEFAULT_PATH_LENGTH
) -> float:
    """Heading change (radians, wrapped to [-pi, pi), left positive) between frame ``index``
    and the first later frame at least ``length`` metres of path ahead (or the drive's last)."""
    xy = np.asarray(xy, dtype=np.float64)
    yaw = np.asarray(yaw, dtype=np.float64)
    index = _check_index(index, len(xy))
    seg = np.linalg.norm(np.diff(_frames_ahead(xy, index, length), axis=0), axis=-1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    end = index + min(int(np.searchsorted(arc, length)), len(arc) - 1)
    return float((yaw[end] - yaw[index] + np.pi) % (2 * np.pi) - np.pi)


def command_from_heading_change(
    delta_yaw: float, threshold: float = DEFAULT_TURN_THRESHOLD
) -> str:
    """Discrete route command from the future heading change: ``left`` / ``right`` beyond
    ``threshold`` radians, else ``follow`` (lane following). Poses alone cannot tell a
    junction, so ``straight`` (straight through a junction) is never produced here."""
    if delta_yaw > threshold:
        return "left"
    if delta_yaw < -threshold:
        return "right"
    return "follow"
