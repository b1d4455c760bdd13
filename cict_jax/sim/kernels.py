"""Compiled loops of the world's step: the lane paths ahead of the traffic cars and their
poses (a bucketed knot lookup), the nearest leader on each path, the cars' IDM update, the
pedestrians' walk, the ego's footprint test against nearby boxes, and the feet of a point on
the route's segments.

Each kernel does the arithmetic of the NumPy formulation it replaced, operation for
operation and element by element, so its results are equal bit for bit: no reassociation and
no fused multiply-add (numba's default, ``fastmath`` off), ``np.maximum`` / ``np.minimum``
semantics for NaN, ``np.argmin``'s first minimum, and what libm would compute differently
(sums whose order matters, ``**`` with exponents other than 2, ``arctan2``) left to NumPy by
the callers. The one exception is :func:`footprints_overlap`, whose boolean result can differ
only for rectangles that touch to within rounding. ``tests/sim/test_world_exact.py`` checks
every kernel against plain references, and ``tests/sim/test_world_reference.py`` whole
episodes.

The loops replace one NumPy call per operation on arrays of a few dozen cars, where the
calls' overhead, not the arithmetic, was the cost of a world step. Compiled code is cached
next to this file (or in numba's user cache where that is read-only), so only the first
process on a machine pays the compilation (a few seconds).
"""

from __future__ import annotations

import math

import numba
import numpy as np

_jit = numba.njit(cache=True, nogil=True)


@_jit
def _maximum(a: float, b: float) -> float:
    """``np.maximum`` of two floats (NaN wins)."""
    return a if (a >= b or a != a) else b


@_jit
def _minimum(a: float, b: float) -> float:
    """``np.minimum`` of two floats (NaN wins)."""
    return a if (a <= b or a != a) else b


@_jit
def lane_paths(lane, s, plan, distances, length, offset):
    """Where each car's path is ``distances`` ahead: walked along its plan of next lanes while
    past a lane's end (a point stops at the last planned lane's end).

    Args: lane (C,) int64, s (C,), plan (C, P) int64 (-1: none), distances (D,), the table's
    length and offset (L,). Returns (cur (C, D) lane, rem (C, D) arc length on it, local
    (C, D) = rem clamped to the lane, g (C, D) = offset[cur] + local, finite: whether every
    rem is finite)."""
    c_n, d_n, p_n = lane.shape[0], distances.shape[0], plan.shape[1]
    cur = np.empty((c_n, d_n), np.int64)
    rem = np.empty((c_n, d_n))
    local = np.empty((c_n, d_n))
    g = np.empty((c_n, d_n))
    finite = True
    for c in range(c_n):
        for k in range(d_n):
            r = s[c] + distances[k]
            cu = lane[c]
            cl = length[cu]
            for j in range(p_n):
                nxt = plan[c, j]
                if r > cl and nxt >= 0:
                    r = r - cl
                    cu = nxt
                    cl = length[cu]
            lo = _minimum(_maximum(r, 0.0), cl)
            cur[c, k] = cu
            rem[c, k] = r
            local[c, k] = lo
            g[c, k] = offset[cu] + lo
            if not r < np.inf:
                finite = False
    return cur, rem, local, g, finite


@_jit
def knot_interp(g, lane, local, s, s_ext, bucket_first, lane_bucket, inv_bucket, steps, values,
                slopes):
    """``np.interp(g, s, f)`` for every row ``f`` of ``values`` (F, K), with ``slopes`` (F, K),
    at points ``g = offset[lane] + local`` (``traffic._KnotLookup``'s bucket search; see
    there). g, lane, local: (N,). Returns (F, N)."""
    n, f_n = g.shape[0], values.shape[0]
    out = np.empty((f_n, n))
    for i in range(n):
        x = g[i]
        j = bucket_first[lane_bucket[lane[i]] + np.intp(local[i] * inv_bucket)]
        for _ in range(steps):
            if s_ext[j + 1] <= x:
                j += 1
        dg = x - s[j]
        for f in range(f_n):
            out[f, i] = slopes[f, j] * dg + values[f, j]
    return out


@_jit
def nearest_leaders(path_x, path_y, path_d, per_follower_d, centre_x, centre_y, agents_x,
                    agents_y, agents_v, agents_half, corridor, exclude, use_exclude,
                    exclude_own_index):
    """``traffic.nearest_leaders`` after its path means (``centre_x``, ``centre_y``, (C,),
    computed by NumPy as the bounding-circle test needs them). ``path_d`` is (1, D) or, with
    ``per_follower_d``, (C, D); ``exclude`` (C, M) bool is read with ``use_exclude``.
    Returns (gap (C,), leader speed (C,))."""
    c_n, d_n, m_n = path_x.shape[0], path_x.shape[1], agents_x.shape[0]
    best = np.full(c_n, np.inf)
    speed = np.zeros(c_n)
    for c in range(c_n):
        cx, cy = centre_x[c], centre_y[c]
        r2 = 0.0
        for k in range(d_n):
            ex = path_x[c, k] - cx
            ey = path_y[c, k] - cy
            v = ex * ex + ey * ey
            if k == 0 or (r2 == r2 and (v > r2 or v != v)):
                r2 = v
        radius = math.sqrt(r2)
        found = False
        best_dist = np.inf
        best_v = 0.0
        for m in range(m_n):
            if exclude_own_index and m == c:
                continue
            if use_exclude and exclude[c, m]:
                continue
            ax, ay = agents_x[m], agents_y[m]
            reach = radius + corridor[m]
            ex = cx - ax
            ey = cy - ay
            if not ex * ex + ey * ey < reach * reach:
                continue
            corr2 = corridor[m] * corridor[m]
            hit = False
            nearest = 0
            d2_min = 0.0
            for k in range(d_n):
                dx = path_x[c, k] - ax
                dy = path_y[c, k] - ay
                d2 = dx * dx + dy * dy
                if d2 < corr2:
                    hit = True
                if k == 0 or (d2_min == d2_min and (d2 < d2_min or d2 != d2)):
                    d2_min = d2
                    nearest = k
            if not hit:
                continue
            along = path_d[c, nearest] if per_follower_d else path_d[0, nearest]
            dist = along - agents_half[m]
            # The lowest distance wins, NaN last, the lower agent index on ties (a stable sort).
            if not found or (dist < best_dist or (best_dist != best_dist and dist == dist)):
                found = True
                best_dist = dist
                best_v = agents_v[m]
        if found:
            best[c] = best_dist
            speed[c] = best_v
    return best, speed


@_jit
def idm_desired_speed(desired_speed, path_k, path_d, lateral_accel, brake):
    """The IDM's desired speed of each car: ``np.maximum(np.minimum(desired_speed,
    traffic.curvature_speed(path_k, path_d, ...)), 0.1)``, (C,)."""
    c_n, d_n = path_k.shape[0], path_d.shape[0]
    v0 = np.empty(c_n)
    brake2 = 2 * brake
    for c in range(c_n):
        lim2 = 0.0
        for k in range(d_n):
            v_lim = math.sqrt(lateral_accel / _maximum(abs(path_k[c, k]), 1e-4))
            q = v_lim * v_lim + brake2 * _maximum(path_d[k] - 1.0, 0.0)
            if k == 0 or (lim2 == lim2 and (q < lim2 or q != q)):
                lim2 = q
        v0[c] = _maximum(_minimum(desired_speed[c], math.sqrt(lim2)), 0.1)
    return v0


@_jit
def idm_step(v, speed_ratio4, gap, leader_v, must_stop, stop_gap, dt, a_max, b, headway, s0,
             stop_s0, acc_min, acc_max):
    """The cars' IDM update before lane changes (``traffic.advance_cars``): the accelerations
    towards the leader and the stop line (``traffic.idm_accel`` with s0 and stop_s0) from
    ``speed_ratio4`` = (v / v0) ** 4 (NumPy's power, which libm's does not equal), the clamp,
    and the new speed and arc length. Returns (acc, v_new, ds), each (C,)."""
    c_n = v.shape[0]
    acc = np.empty(c_n)
    v_new = np.empty(c_n)
    ds = np.empty(c_n)
    root = 2 * math.sqrt(a_max * b)
    for c in range(c_n):
        vc = v[c]
        free = 1.0 - speed_ratio4[c]
        v_headway = vc * headway
        s_star = s0 + _maximum(0.0, v_headway + vc * (vc - leader_v[c]) / root)
        s_stop = stop_s0 + _maximum(0.0, v_headway + vc * (vc - 0.0) / root)
        g = gap[c]
        interaction = 0.0
        if math.isfinite(g):
            q = s_star / _maximum(g, 0.1)
            interaction = q * q  # NumPy's ``** 2`` is a square
        a = a_max * (free - interaction)
        if must_stop[c]:
            sg = stop_gap[c]
            stop_interaction = 0.0
            if math.isfinite(sg):
                q = s_stop / _maximum(sg, 0.1)
                stop_interaction = q * q
            a = _minimum(a, a_max * (free - stop_interaction))
        a = _minimum(_maximum(a, acc_min), acc_max)
        vn = _maximum(vc + a * dt, 0.0)
        acc[c] = a
        v_new[c] = vn
        ds[c] = _maximum(0.5 * (vc + vn) * dt, 0.0)
    return acc, v_new, ds


@_jit
def pedestrian_walk(u, lateral, side, direction, crossing, speed, length, draws, dt, lo, walk,
                    margin, cross_threshold):
    """``traffic.step_pedestrians`` up to the vehicle check: walk along the sidewalk (turning
    at the ends, clamped to them), step across while crossing (done within 1e-6 m of the far
    sidewalk), and who wants to start crossing (``draws < cross_threshold``, not crossing,
    mid-block). Returns (u, lateral, side, direction, crossing, want), each (P,)."""
    p_n = u.shape[0]
    u_out = np.empty(p_n)
    lateral_out = np.empty(p_n)
    side_out = np.empty(p_n)
    direction_out = np.empty(p_n)
    crossing_out = np.empty(p_n, np.bool_)
    want = np.empty(p_n, np.bool_)
    for i in range(p_n):
        far_end = length[i] - lo
        d = direction[i]
        if crossing[i]:
            ui = u[i]
        else:
            ui = u[i] + d * speed[i] * dt
            if ui < lo or ui > far_end:
                d = -d
        ui = _minimum(_maximum(ui, lo), far_end)
        lat, sd, cr, done = lateral[i], side[i], crossing[i], False
        if cr:
            target = -sd * walk
            step = speed[i] * dt
            lat = lat + _minimum(_maximum(target - lat, -step), step)
            if abs(lat - target) < 1e-6:
                done = True
                sd = -sd
                cr = False
        u_out[i] = ui
        lateral_out[i] = lat
        side_out[i] = sd
        direction_out[i] = d
        crossing_out[i] = cr
        want[i] = (draws[i] < cross_threshold and not cr and not done and ui > margin
                   and ui < length[i] - margin)
    return u_out, lateral_out, side_out, direction_out, crossing_out, want


@_jit
def footprints_overlap(box, boxes):
    """Which ground footprints of ``boxes`` (N, 7) overlap that of ``box`` (7,), Scene form:
    the separating axis test on oriented rectangles (``world.boxes_overlap``). The corners
    are ``geometry.box_corners``'s; a projection may differ from NumPy's ``einsum`` in its
    last bit (its summation is NumPy's own), which moves only rectangles that touch to
    within rounding. Returns (N,) bool."""
    n = boxes.shape[0]
    out = np.empty(n, np.bool_)
    signs_x = (1.0, -1.0, -1.0, 1.0)
    signs_y = (1.0, 1.0, -1.0, -1.0)
    ca, sa = math.cos(box[3]), math.sin(box[3])
    hax, hay = box[4] / 2, box[5] / 2
    ax_ = np.empty(4)
    ay_ = np.empty(4)
    for k in range(4):
        lx, ly = signs_x[k] * hax, signs_y[k] * hay
        ax_[k] = (ca * lx - sa * ly) + box[0]
        ay_[k] = (sa * lx + ca * ly) + box[1]
    bx_ = np.empty(4)
    by_ = np.empty(4)
    axes = np.empty((4, 2))
    for i in range(n):
        cb, sb = math.cos(boxes[i, 3]), math.sin(boxes[i, 3])
        hbx, hby = boxes[i, 4] / 2, boxes[i, 5] / 2
        for k in range(4):
            lx, ly = signs_x[k] * hbx, signs_y[k] * hby
            bx_[k] = (cb * lx - sb * ly) + boxes[i, 0]
            by_[k] = (sb * lx + cb * ly) + boxes[i, 1]
        axes[0, 0], axes[0, 1] = ca, sa
        axes[1, 0], axes[1, 1] = -sa, ca
        axes[2, 0], axes[2, 1] = cb, sb
        axes[3, 0], axes[3, 1] = -sb, cb
        separated = False
        for a in range(4):
            ux, uy = axes[a, 0], axes[a, 1]
            pa_min = pa_max = ax_[0] * ux + ay_[0] * uy
            pb_min = pb_max = bx_[0] * ux + by_[0] * uy
            for k in range(1, 4):
                pa = ax_[k] * ux + ay_[k] * uy
                pb = bx_[k] * ux + by_[k] * uy
                pa_min, pa_max = _minimum(pa_min, pa), _maximum(pa_max, pa)
                pb_min, pb_max = _minimum(pb_min, pb), _maximum(pb_max, pb)
            if pa_max < pb_min or pb_max < pa_min:
                separated = True
                break
        out[i] = not separated
    return out


@_jit
def segment_feet(points, ab, denom, x, y, lo, hi):
    """Foot of the point (x, y) on each polyline segment lo..hi-1 (``routing._segment_feet``):
    the clamped parameter t along the segment, the foot (n, 2) and the squared distance to it,
    each (n,), n = hi - lo."""
    n = hi - lo
    t = np.empty(n)
    foot = np.empty((n, 2))
    d2 = np.empty(n)
    for r in range(n):
        i = lo + r
        ax, ay = points[i, 0], points[i, 1]
        bx, by = ab[i, 0], ab[i, 1]
        ti = _minimum(_maximum(((x - ax) * bx + (y - ay) * by) / denom[i], 0.0), 1.0)
        fx = ax + ti * bx
        fy = ay + ti * by
        t[r] = ti
        foot[r, 0] = fx
        foot[r, 1] = fy
        ex, ey = x - fx, y - fy
        d2[r] = ex * ex + ey * ey
    return t, foot, d2
