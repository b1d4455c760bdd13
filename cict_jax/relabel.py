"""Causal relabelling of trajectory labels (docs/conventions.md, "Relabelling"; paper, "Data
Relabeling").

A recorded future can drive through what the current potential map shows as an obstacle (the
queue that moves off when a light turns green, seconds later): no driver could know that at
t0. Such labels are replaced by a constant-deceleration stop in front of the obstacle.

Rule, for labels in the ego frame of t0 (``cict_jax.labels.trajectory_labels``):

1. The collision point is the first point of the label path (the polyline through the valid
   label positions, sampled every quarter pixel) that falls in an obstacle pixel (value 0) of
   the map (``potential_map.ego_to_pixel``; points outside the map count as free). No such
   point: the labels are returned unchanged, ``relabelled`` False.
2. The stop point is ``margin`` metres of path before the collision point (at least half the
   way to it, so it stays ahead of the vehicle).
3. With recorded arc length s(t) and speed v(t) (the norm of the label velocities; both
   linear between label times), braking starts at the last time t_b at which
   s(t_b) + v(t_b)^2 / (2 d) <= s_stop for the comfortable deceleration d: from there, braking
   at exactly d stops at s_stop. If even braking from t0 at d cannot stop in time, braking
   starts at t0 with the deceleration v0^2 / (2 s_stop) that does (harder than d: the label
   stays causal and collision-free; ``max_deceleration`` bounds how hard, beyond which the
   labels are left unchanged and ``relabelled`` is False, since no stop is physically possible).
4. While braking, the arc length follows s(t) = s_b + v_b tau - d tau^2 / 2 (tau = t - t_b)
   along the recorded path; velocity = speed x the unit path tangent; acceleration = -d x
   the tangent (the tangential part only: the centripetal part speed^2 x curvature is left
   out, because the curvature of a 10 Hz label polyline is too noisy to be worth it, and it
   vanishes on the straight approach of a typical queue). After the stop, the position stays
   and velocity = acceleration = 0. Labels before t_b are unchanged; ``valid`` is unchanged.
5. If the vehicle already stands in an obstacle pixel at t0 (a map artefact: the obstacles
   cover the vehicle itself) no causal stop exists and the labels are returned unchanged.
"""

from __future__ import annotations

import numpy as np

from cict_jax import potential_map as pm

DEFAULT_DECELERATION = 4.0  # m/s^2, a firm but comfortable stop
DEFAULT_MAX_DECELERATION = 10.0  # m/s^2, about the friction limit (the original's a_brake)
DEFAULT_MARGIN = 1.0  # metres of path between the stop point and the collision point
_SAMPLE_STEP = pm.RESOLUTION / 4  # metres between collision-check samples along the path
_MIN_SPEED = 0.1  # m/s: below this a velocity has no reliable direction


def _path_arclength(positions: np.ndarray) -> np.ndarray:
    seg = np.linalg.norm(np.diff(positions, axis=0), axis=-1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def _point_at(positions: np.ndarray, arc: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points at arc lengths ``s`` (...,) along the polyline (N, 2) -> (..., 2)."""
    return np.stack([np.interp(s, arc, positions[:, k]) for k in range(2)], axis=-1)


def collision_arclength(positions: np.ndarray, potential_map: np.ndarray) -> float | None:
    """Arc length (m) of the first path point in an obstacle pixel, or None.

    Args:
      positions: (N, 2) metres, ego frame, the path in driving order.
      potential_map: (200, 400) uint8, obstacles are 0.
    """
    arc = _path_arclength(positions)
    count = max(2, int(np.ceil(arc[-1] / _SAMPLE_STEP)) + 1)
    s = np.linspace(0.0, arc[-1], count)
    rc = np.floor(pm.ego_to_pixel(_point_at(positions, arc, s)) + 0.5).astype(np.int64)
    inside = (
        (rc[:, 0] >= 0) & (rc[:, 0] < pm.MAP_HEIGHT) & (rc[:, 1] >= 0) & (rc[:, 1] < pm.MAP_WIDTH)
    )
    hit = np.zeros(len(s), bool)
    hit[inside] = potential_map[rc[inside, 0], rc[inside, 1]] == pm.OBSTACLE
    if not hit.any():
        return None
    return float(s[int(np.argmax(hit))])


def _tangents(positions: np.ndarray, velocities: np.ndarray, arc: np.ndarray) -> np.ndarray:
    """(N, 2) unit directions of motion at the label points: the recorded velocity direction
    where the vehicle moves, else the direction of the neighbouring path segments."""
    seg = np.diff(positions, axis=0)
    seg_dir = np.zeros_like(positions)
    seg_dir[:-1] += seg
    seg_dir[1:] += seg
    speed = np.linalg.norm(velocities, axis=-1)
    tangent = np.where((speed > _MIN_SPEED)[:, None], velocities, seg_dir)
    norm = np.linalg.norm(tangent, axis=-1, keepdims=True)
    return np.where(norm > 0, tangent / np.maximum(norm, 1e-12), np.array([1.0, 0.0]))


def relabel_causal_stop(
    labels: dict[str, np.ndarray],
    potential_map: np.ndarray,
    *,
    deceleration: float = DEFAULT_DECELERATION,
    max_deceleration: float = DEFAULT_MAX_DECELERATION,
    margin: float = DEFAULT_MARGIN,
) -> tuple[dict[str, np.ndarray], bool]:
    """Replaces labels that drive into an obstacle of the current map by a causal stop.

    Args:
      labels: dict of ``times`` (N,) s, ``positions`` (N, 2) m, ``velocities`` (N, 2) m/s,
        ``accelerations`` (N, 2) m/s^2 (ego frame of t0), ``valid`` (N,) bool.
      potential_map: (200, 400) uint8 potential map at t0 (obstacles 0).
      deceleration: comfortable constant deceleration d, m/s^2 (> 0).
      max_deceleration: the hardest stop accepted when d is too late, m/s^2 (>= d).
      margin: metres of path kept free before the collision point.
    Returns:
      (labels, relabelled): new arrays (the input is not modified) and whether they changed.
      See the module docstring for the rule.
    """
    if not deceleration > 0 or not max_deceleration >= deceleration or not margin >= 0:
        raise ValueError(
            "expected deceleration > 0, max_deceleration >= deceleration and margin >= 0, got "
            f"{deceleration}, {max_deceleration}, {margin}"
        )
    potential_map = np.asarray(potential_map)
    if potential_map.shape != (pm.MAP_HEIGHT, pm.MAP_WIDTH):
        raise ValueError(
            f"potential_map: expected shape ({pm.MAP_HEIGHT}, {pm.MAP_WIDTH}), "
            f"got {potential_map.shape}"
        )
    times = np.asarray(labels["times"], np.float64)
    positions = np.asarray(labels["positions"], np.float64)
    velocities = np.asarray(labels["velocities"], np.float64)
    valid = np.asarray(labels["valid"], bool)
    n = len(times)
    if positions.shape != (n, 2) or velocities.shape != (n, 2) or valid.shape != (n,):
        raise ValueError(
            f"labels: expected times (N,), positions/velocities (N, 2), valid (N,), got "
            f"{times.shape}, {positions.shape}, {velocities.shape}, {valid.shape}"
        )
    unchanged = {k: np.array(v, copy=True) for k, v in labels.items()}
    count = int(np.sum(np.cumprod(valid)))  # the valid prefix
    if count < 2:
        return unchanged, False
    path = positions[:count]
    arc = _path_arclength(path)
    s_hit = collision_arclength(path, potential_map)
    if s_hit is None or s_hit <= 0.0:
        return unchanged, False
    s_stop = max(s_hit - margin, 0.5 * s_hit)

    speed = np.linalg.norm(velocities[:count], axis=-1)
    slack = arc + speed**2 / (2 * deceleration) - s_stop  # <= 0: braking at d stops in time
    if slack[0] > 0:
        t_b, s_b, v_b = times[0], 0.0, speed[0]
        decel = v_b**2 / (2 * s_stop)
        if decel > max_deceleration:
            return unchanged, False
    else:
        # slack > 0 somewhere, since the path reaches s_hit > s_stop; k is the last label
        # before the first such point. The last instant with slack <= 0 lies between label
        # times k and k + 1 (s and v are linear there): bisection on the fraction in [0, 1].
        k = int(np.argmax(slack > 0)) - 1
        lo, hi = 0.0, 1.0
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            s_mid = arc[k] + mid * (arc[k + 1] - arc[k])
            v_mid = speed[k] + mid * (speed[k + 1] - speed[k])
            if s_mid + v_mid**2 / (2 * deceleration) - s_stop <= 0:
                lo = mid
            else:
                hi = mid
        t_b = times[k] + lo * (times[k + 1] - times[k])
        s_b = arc[k] + lo * (arc[k + 1] - arc[k])
        v_b = speed[k] + lo * (speed[k + 1] - speed[k])
        decel = deceleration
    t_stop = t_b + v_b / decel

    tau = np.clip(times - t_b, 0.0, t_stop - t_b)
    s_new = np.where(times >= t_stop, s_stop, s_b + v_b * tau - 0.5 * decel * tau**2)
    v_new = np.where(times >= t_stop, 0.0, v_b - decel * tau)
    braking = times >= t_b
    tangent_vertices = _tangents(path, velocities[:count], arc)
    tangent = _point_at(tangent_vertices, arc, s_new)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=-1, keepdims=True), 1e-12)
    out = unchanged
    moving = (v_new > 0)[:, None]
    out["positions"] = np.where(braking[:, None], _point_at(path, arc, s_new), positions)
    out["velocities"] = np.where(braking[:, None], v_new[:, None] * tangent, velocities)
    out["accelerations"] = np.where(
        braking[:, None],
        np.where(moving, -decel * tangent, 0.0),
        np.asarray(labels["accelerations"], np.float64),
    )
    for key in ("positions", "velocities", "accelerations"):
        out[key] = out[key].astype(np.asarray(labels[key]).dtype, copy=False)
    return out, True
