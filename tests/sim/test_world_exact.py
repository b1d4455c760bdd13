"""The world's fast paths give the same numbers, bit for bit, as straightforward references:
a short drive in dense traffic is checked step by step against per-point loops with np.interp
(lane paths), a brute-force leader search, and the plain NumPy formulations of the car,
pedestrian, ego and route-projection updates (the code the fast paths replaced)."""

from __future__ import annotations

import numpy as np
import pytest

from cict_jax.control import odometry
from cict_jax.sim import expert as expert_lib
from cict_jax.sim import frozen, routing, suites, traffic, vehicle
from cict_jax.sim import town as town_lib
from cict_jax.sim import world as world_lib

# --- references ---------------------------------------------------------------------------


def _reference_path_ahead(table, lane, s, plan, distances):
    """Each point walked along its plan on its own: move on while past the lane's end."""
    c, d = len(lane), len(distances)
    g = np.empty((c, d))
    for i in range(c):
        for j in range(d):
            rem, cur = s[i] + distances[j], lane[i]
            for nxt in plan[i]:
                if rem > table.length[cur] and nxt >= 0:
                    rem -= table.length[cur]
                    cur = nxt
            g[i, j] = table.offset[cur] + min(max(rem, 0.0), table.length[cur])
    return tuple(np.interp(g, table.s, f) for f in (table.x, table.y, table.k))


def _reference_leaders(path_x, path_y, path_d, ax, ay, av, half, corridor, own):
    """Every (follower, agent) pair tested on every path point; the nearest agent's rear
    along the path wins, the lower agent index on ties. ``own[c]``: agent c ignores."""
    c = path_x.shape[0]
    gap, speed = np.full(c, np.inf), np.zeros(c)
    path_d = np.broadcast_to(path_d, path_x.shape)
    for i in range(c):
        for m in range(len(ax)):
            if m == own[i]:
                continue
            d2 = (path_x[i] - ax[m]) ** 2 + (path_y[i] - ay[m]) ** 2
            if (d2 < corridor[m] ** 2).any():
                dist = path_d[i, np.argmin(d2)] - half[m]
                if dist < gap[i]:
                    gap[i], speed[i] = dist, av[m]
    return gap, speed


def _reference_plan_next(table, last, rng):
    out = np.empty_like(last)
    for i, lane in enumerate(last):
        succ = table.successors[lane] if lane >= 0 else np.zeros(0, np.int64)
        out[i] = rng.choice(succ) if len(succ) else -1
    return out


def _reference_step_cars(table, cars, gap, v_lead, path_k, grants, dt, rng):
    """The IDM step written out plainly (two idm_accel calls, np.clip-like bounds)."""
    granted = cars.granted.copy()
    for i, conn in grants.items():
        granted[i] = conn
    d = np.arange(1.0, traffic.LOOKAHEAD + traffic.LOOKAHEAD_STEP, traffic.LOOKAHEAD_STEP)
    gap = gap - cars.length / 2
    v_lim = np.sqrt(traffic.LATERAL_ACCEL / np.maximum(np.abs(path_k), 1e-4))
    curve = np.min(np.sqrt(v_lim**2 + 2 * 2.0 * np.maximum(d - 1.0, 0.0)[None, :]), axis=1)
    v0 = np.minimum(cars.desired_speed, curve)
    acc = traffic.idm_accel(cars.v, v0, gap, v_lead, a_max=1.5, b=2.0, headway=1.5, s0=2.5)
    on_road = ~table.is_connector[cars.lane]
    nxt = cars.plan[:, 0]
    must_stop = (on_road & (nxt >= 0) & (granted != nxt)) | (nxt < 0)
    stop_gap = table.length[cars.lane] - cars.s - cars.length / 2
    acc_stop = traffic.idm_accel(cars.v, v0, stop_gap, 0.0, a_max=1.5, b=2.0, headway=1.5, s0=1.0)
    acc = np.where(must_stop, np.minimum(acc, acc_stop), acc)
    acc = np.minimum(np.maximum(acc, -8.0), 1.5)
    v_new = np.maximum(cars.v + acc * dt, 0.0)
    s = cars.s + np.maximum(0.5 * (cars.v + v_new) * dt, 0.0)
    lane, plan = cars.lane.copy(), cars.plan.copy()
    for _ in range(2):
        over = (s > table.length[lane]) & (plan[:, 0] >= 0)
        if not over.any():
            break
        idx = np.nonzero(over)[0]
        s[idx] -= table.length[lane[idx]]
        lane[idx] = plan[idx, 0]
        plan[idx, :-1] = plan[idx, 1:]
        plan[idx, -1] = _reference_plan_next(table, plan[idx, -2], rng)
    s = np.minimum(s, table.length[lane])
    release = (
        (granted >= 0) & (lane != granted) & ~table.is_connector[lane]
        & (s > traffic.RELEASE_DISTANCE)
    )
    release |= (granted >= 0) & table.is_connector[lane] & (lane != granted)
    return lane, s, v_new, acc, plan, np.where(release, -1, granted)


def _reference_step_pedestrians(town, peds, vehicles_xy, vehicles_yaw, dt, rng, cross_rate):
    cfg = town.config
    start = town.nodes[town.links[:, 0]]
    length = np.linalg.norm(town.nodes[town.links[:, 1]] - start, axis=1)[peds.link]
    lo = cfg.carriageway_half_width + 1.0
    walk = cfg.carriageway_half_width + cfg.sidewalk_width / 2
    u, lateral, side = peds.u.copy(), peds.lateral.copy(), peds.side.copy()
    direction, crossing = peds.direction.copy(), peds.crossing.copy()
    walking = ~crossing
    u = np.where(walking, u + direction * peds.speed * dt, u)
    turn = walking & ((u < lo) | (u > length - lo))
    direction = np.where(turn, -direction, direction)
    u = np.clip(u, lo, length - lo)
    target = -side * walk
    step = peds.speed * dt
    lateral = np.where(crossing, lateral + np.clip(target - lateral, -step, step), lateral)
    done = crossing & (np.abs(lateral - target) < 1e-6)
    side = np.where(done, -side, side)
    crossing = crossing & ~done
    margin = cfg.stop_offset + 12.0
    want = (~crossing) & ~done & (rng.random(len(u)) < cross_rate * dt)
    want &= (u > margin) & (u < length - margin)
    a = town.nodes[town.links[peds.link, 0]]
    b = town.nodes[town.links[peds.link, 1]]
    cross_pt = a + (b - a) / length[:, None] * u[:, None]
    for i in np.nonzero(want)[0]:
        rel = cross_pt[i] - vehicles_xy
        dist = np.hypot(rel[:, 0], rel[:, 1])
        heading = np.stack([np.cos(vehicles_yaw), np.sin(vehicles_yaw)], 1)
        towards = (rel * heading).sum(1) > 0.3 * dist
        if np.any(dist < 12.0) or np.any(towards & (dist < 45.0)):
            want[i] = False
    return u, lateral, side, direction, crossing | want


def _reference_pedestrian_poses(town, peds):
    a = town.nodes[town.links[peds.link, 0]]
    d = town.nodes[town.links[peds.link, 1]] - a
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    n = np.stack([-d[:, 1], d[:, 0]], 1)
    pos = a + d * peds.u[:, None] + n * peds.lateral[:, None]
    walk_dir = np.where(
        peds.crossing[:, None], -n * np.sign(peds.side)[:, None], d * peds.direction[:, None]
    )
    return pos[:, 0], pos[:, 1], np.arctan2(walk_dir[:, 1], walk_dir[:, 0])


def _reference_project(points, s, xy, s_hint, window=30.0):
    lo = max(0, int(np.searchsorted(s, s_hint - window)) - 1)
    hi = min(len(s) - 1, int(np.searchsorted(s, s_hint + window)) + 1)
    if hi <= lo:
        lo, hi = len(points) - 2, len(points) - 1
    a = points[lo:hi]
    ab = points[lo + 1 : hi + 1] - a
    denom = np.maximum((ab**2).sum(1), 1e-12)
    t = np.clip(((xy - a) * ab).sum(1) / denom, 0.0, 1.0)
    foot = a + t[:, None] * ab
    k = int(np.argmin(((xy - foot) ** 2).sum(1)))
    seg_len = np.sqrt(denom[k])
    tangent = ab[k] / seg_len
    rel = xy - foot[k]
    return (
        float(s[lo + k] + t[k] * seg_len),
        float(tangent[0] * rel[1] - tangent[1] * rel[0]),
        float(np.arctan2(tangent[1], tangent[0])),
        lo + k,
    )


# --- the drive ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def dense_drive():
    spec = suites.episode_specs("nocrash", "train", 1, (100_000,), tasks=("dense",),
                                route_length=80.0)[0]
    state = suites.make_world(spec, town_lib.TownConfig())
    states, controls = [state], []
    for _ in range(120):
        control, state = world_lib.expert_control(state)
        controls.append(control)
        state = world_lib.step(state, control)
        states.append(state)
    return states, controls


def _equal(a, b):
    return np.array_equal(np.asarray(a), np.asarray(b))


def test_paths_and_leaders_equal_the_brute_force_references(dense_drive):
    states, _ = dense_drive
    for state in states[::6]:
        st, cars, peds = state.static, state.cars, state.pedestrians
        table = st.table
        ref_x, ref_y, ref_k = _reference_path_ahead(table, cars.lane, cars.s, cars.plan,
                                                    traffic.PATH_D)
        x, y, k, _, _ = table.path_ahead(cars.lane, cars.s, cars.plan, traffic.PATH_D)
        assert _equal(x, ref_x) and _equal(y, ref_y) and _equal(k, ref_k)
        probe = frozen.replace(state)  # fresh caches
        car_gap, car_v, car_k, ego_gap, ego_v = world_lib._leaders(probe, with_ego=True)
        cx, cy, _ = traffic.car_poses(table, cars)
        px, py, _ = traffic.pedestrian_poses(st.town, peds)
        ego_xy = world_lib._ego_centre(state)
        c = len(cars)
        ax = np.concatenate([cx, [ego_xy[0]], px])
        ay = np.concatenate([cy, [ego_xy[1]], py])
        av = np.concatenate([cars.v, [float(state.ego.v)], np.zeros(len(px))])
        half = np.concatenate([cars.length / 2, [st.config.vehicle.length / 2],
                               np.full(len(px), 0.3)])
        corridor = np.concatenate([np.full(c + 1, traffic.VEHICLE_CORRIDOR),
                                   np.where(peds.crossing, traffic.PEDESTRIAN_CORRIDOR, 0.0)])
        gap, v = _reference_leaders(ref_x, ref_y, traffic.PATH_D, ax, ay, av, half, corridor,
                                    np.arange(c))
        assert _equal(car_gap, gap) and _equal(car_v, v) and _equal(car_k, ref_k)
        front = st.config.vehicle.length - st.config.vehicle.rear_overhang
        d = np.arange(front, front + traffic.LOOKAHEAD, traffic.LOOKAHEAD_STEP)
        s = np.minimum(state.route_s + d, st.route.length)
        ego_path = (np.interp(s, st.route.s, st.route.points[:, 0])[None],
                    np.interp(s, st.route.s, st.route.points[:, 1])[None])
        gap, v = _reference_leaders(*ego_path, d - front, ax, ay, av, half, corridor, [c])
        assert (ego_gap, ego_v) == (gap[0], v[0])
    # The drive met leaders (cars and the expert were following someone).
    assert any(np.isfinite(world_lib._leaders(s, True)[0]).any() for s in states)


def test_traffic_updates_equal_the_plain_numpy_updates(dense_drive):
    states, _ = dense_drive
    lane_changes = crossings = 0
    for k, state in enumerate(states[:-1]):
        st, cars, peds = state.static, state.cars, state.pedestrians
        table = st.table
        gap, v_lead, path_k, _, _ = world_lib._leaders(state, with_ego=False)
        on_road = ~table.is_connector[cars.lane]
        grants = {int(i): int(cars.plan[i, 0]) for i in np.nonzero(on_road)[0][:3]
                  if cars.plan[i, 0] >= 0}  # some grants, whether or not they are free
        new = traffic.advance_cars(table, cars, gap, v_lead, path_k, grants, st.config.dt,
                                   np.random.default_rng(k))
        ref = _reference_step_cars(table, cars, gap, v_lead, path_k, grants, st.config.dt,
                                   np.random.default_rng(k))
        for ours, theirs in zip((new.lane, new.s, new.v, new.a, new.plan, new.granted), ref,
                                strict=True):
            assert _equal(ours, theirs)
        lane_changes += int((new.lane != cars.lane).sum())
        cx, cy, cyaw = traffic.car_poses(table, cars)
        veh_xy = np.stack([cx, cy], 1)
        new_p = traffic.step_pedestrians(st.town, peds, veh_xy, cyaw, cars.v, st.config.dt,
                                         np.random.default_rng(k), cross_rate=5.0)
        ref_p = _reference_step_pedestrians(st.town, peds, veh_xy, cyaw, st.config.dt,
                                            np.random.default_rng(k), 5.0)
        for ours, theirs in zip((new_p.u, new_p.lateral, new_p.side, new_p.direction,
                                 new_p.crossing), ref_p, strict=True):
            assert _equal(ours, theirs)
        for ours, theirs in zip(traffic.pedestrian_poses(st.town, new_p),
                                _reference_pedestrian_poses(st.town, new_p), strict=True):
            assert _equal(ours, theirs)
        crossings += int(new_p.crossing.sum())
    assert lane_changes > 0 and crossings > 0  # both branches were exercised


def test_ego_projection_and_streams_equal_their_references(dense_drive):
    states, controls = dense_drive
    for state, control in zip(states[:-1], controls, strict=True):
        st = state.static
        vp = st.config.vehicle
        ours = vehicle.step_one(state.ego, control.steer, control.accel, st.config.dt, vp)
        ref = vehicle.step(state.ego, control.steer, control.accel, st.config.dt, vp)
        assert [float(getattr(ours, f)) for f in "x y yaw v".split()] == [
            float(getattr(ref, f)) for f in "x y yaw v".split()]
        xy = np.array([ours.x, ours.y])
        first, second = routing.project_and_reproject(st.route.points, st.route.heading,
                                                      st.route.s, xy, s_hint=state.route_s)
        ref_first = _reference_project(st.route.points, st.route.s, xy, state.route_s)
        assert first == ref_first
        assert second == _reference_project(st.route.points, st.route.s, xy, ref_first[0])
        for tag in (1, 3, 6):
            assert _equal(world_lib._step_rng(st, state.step_index, tag).normal(size=3),
                          np.random.default_rng([st.seed, state.step_index + 1, tag])
                          .normal(size=3))


def test_scalar_fast_paths_equal_the_array_code():
    rng = np.random.default_rng(3)
    odo = odometry.init_odometry(0.3, 2.0)
    for _ in range(300):
        speed, yaw = float(rng.uniform(0, 9)), float(rng.uniform(-4, 4))
        if rng.random() < 0.1:
            yaw = float(odo.imu_yaw)  # dyaw = 0: the sinc's special case
        ours = odometry.update_odometry(odo, speed, yaw, 0.05)
        ref = odometry.update_odometry(
            odometry.OdometryState(odo.pose[None], odo.imu_yaw[None], odo.speed[None]),
            np.array([speed]), np.array([yaw]), 0.05)
        assert _equal(ours.pose, ref.pose[0]) and ours.pose.shape == (3,)
        assert float(ours.imu_yaw) == float(ref.imu_yaw[0]) and ours.imu_yaw.shape == ()
        odo = ours
    kw = dict(a_max=1.4, b=2.1, headway=1.6, s0=3.2)
    for _ in range(2000):
        v, v0, v_lead = rng.uniform(0, 10, 3)
        gap = float(rng.choice([np.inf, np.nan, rng.uniform(-1, 60)]))
        ours = expert_lib._idm_scalar(float(v), float(v0), gap, float(v_lead), kw["a_max"],
                                      kw["b"], kw["headway"], kw["s0"])
        ref = float(traffic.idm_accel(float(v), float(v0), gap, float(v_lead), **kw))
        assert ours == ref or (np.isnan(ours) and np.isnan(ref))



def test_compiled_idm_update_equals_the_numpy_formulas_on_random_cars():
    """kernels.idm_desired_speed + idm_step (advance_cars's compiled loop) against the IDM
    written with idm_accel and curvature_speed, with free roads (inf), NaN gaps, gaps below
    the floor, standing cars and sharp curves."""
    from cict_jax.sim import kernels

    rng = np.random.default_rng(11)
    n, dt = 4000, 0.05
    v = np.where(rng.random(n) < 0.2, 0.0, rng.uniform(0, 12, n))
    desired = rng.uniform(0, 12, n)
    path_k = rng.choice([0.0, 1e-5, 0.02, 0.3], size=(n, len(traffic.PATH_D)))
    path_k *= rng.choice([-1.0, 1.0], size=path_k.shape)
    gap = rng.choice([np.inf, np.nan, 0.05, 3.0, 40.0], n) + rng.uniform(0, 1, n)
    stop_gap = rng.choice([np.inf, -2.0, 0.0, 8.0], n) + rng.uniform(0, 1, n)
    v_lead = rng.uniform(0, 12, n)
    must_stop = rng.random(n) < 0.5
    v0 = np.minimum(desired, traffic.curvature_speed(path_k, traffic.PATH_D,
                                                     lateral_accel=traffic.LATERAL_ACCEL,
                                                     brake=2.0))
    acc = traffic.idm_accel(v, v0, gap, v_lead, a_max=1.5, b=2.0, headway=1.5, s0=2.5)
    acc_stop = traffic.idm_accel(v, v0, stop_gap, 0.0, a_max=1.5, b=2.0, headway=1.5, s0=1.0)
    acc = np.minimum(np.maximum(np.where(must_stop, np.minimum(acc, acc_stop), acc), -8.0), 1.5)
    v_new = np.maximum(v + acc * dt, 0.0)
    ds = np.maximum(0.5 * (v + v_new) * dt, 0.0)

    ours_v0 = kernels.idm_desired_speed(desired, path_k, traffic.PATH_D, traffic.LATERAL_ACCEL,
                                        2.0)
    assert _equal(ours_v0, np.maximum(v0, 0.1))
    ours = kernels.idm_step(v, (v / ours_v0) ** 4, gap, v_lead, must_stop, stop_gap, dt,
                            1.5, 2.0, 1.5, 2.5, 1.0, -8.0, 1.5)
    for mine, theirs in zip(ours, (acc, v_new, ds), strict=True):
        assert np.array_equal(mine, theirs, equal_nan=True)
    assert (ours[0] == -8.0).any() and (ours[0] == 1.5).any()  # both bounds were reached


def test_compiled_leader_search_equals_the_brute_force_on_random_scenes():
    """traffic.nearest_leaders against the plain pair-by-pair search on random paths and
    agents, with agents on the paths' points (gaps of 0), two agents at one place (the
    lower index wins the tie), per-follower distances and an exclusion matrix."""
    rng = np.random.default_rng(12)
    for trial in range(60):
        c, m, d = int(rng.integers(1, 12)), int(rng.integers(1, 30)), 25
        start = rng.uniform(-30, 30, (c, 2))
        heading = rng.uniform(-np.pi, np.pi, c)
        steps = np.linspace(0.0, 30.0, d)
        bend = rng.uniform(-0.02, 0.02, c)[:, None] * steps**2
        path_x = start[:, :1] + np.cos(heading)[:, None] * steps - np.sin(heading)[:, None] * bend
        path_y = start[:, 1:] + np.sin(heading)[:, None] * steps + np.cos(heading)[:, None] * bend
        ax, ay = rng.uniform(-45, 45, m), rng.uniform(-45, 45, m)
        on_path = rng.random(m) < 0.4
        pick_c, pick_k = rng.integers(0, c, m), rng.integers(0, d, m)
        ax = np.where(on_path, path_x[pick_c, pick_k], ax)
        ay = np.where(on_path, path_y[pick_c, pick_k], ay)
        if m > 1:
            ax[-1], ay[-1] = ax[0], ay[0]  # a tie between agents 0 and m - 1
        av = rng.uniform(0, 10, m)
        half = rng.choice([0.3, 2.2], m)
        corridor = rng.choice([0.0, 2.0, 6.0], m)
        path_d = steps if trial % 2 else steps[None] + rng.uniform(0, 3, (c, 1))
        exclude = rng.random((c, m)) < 0.2
        gap, speed = traffic.nearest_leaders(path_x, path_y, path_d, ax, ay, av, half,
                                             corridor, exclude=exclude)
        ref_gap, ref_speed = np.full(c, np.inf), np.zeros(c)
        for i in range(c):
            keep = ~exclude[i]
            sub = np.nonzero(keep)[0]
            g, s = _reference_leaders(path_x[i:i + 1], path_y[i:i + 1],
                                      np.broadcast_to(path_d, path_x.shape)[i:i + 1],
                                      ax[sub], ay[sub], av[sub], half[sub], corridor[sub],
                                      [-1])
            ref_gap[i], ref_speed[i] = g[0], s[0]
        assert _equal(gap, ref_gap) and _equal(speed, ref_speed)
        own_gap, own_speed = traffic.nearest_leaders(path_x, path_y, path_d, ax, ay, av, half,
                                                     corridor, exclude_own_index=True)
        ref = _reference_leaders(path_x, path_y, path_d, ax, ay, av, half, corridor,
                                 np.arange(c))
        assert _equal(own_gap, ref[0]) and _equal(own_speed, ref[1])



def _reference_boxes_overlap(box, boxes):
    """The separating axis test written with box_corners and einsum."""
    from cict_jax import geometry

    a = geometry.box_corners(box[None])[0, :4, :2]
    b = geometry.box_corners(boxes)[:, :4, :2]
    ya, yb = box[3], boxes[:, 3]
    axes_a = np.array([[np.cos(ya), np.sin(ya)], [-np.sin(ya), np.cos(ya)]])
    axes_b = np.stack([np.stack([np.cos(yb), np.sin(yb)], -1),
                       np.stack([-np.sin(yb), np.cos(yb)], -1)], 1)
    axes = np.concatenate([np.broadcast_to(axes_a, (len(boxes), 2, 2)), axes_b], 1)
    pa = np.einsum("kd,nad->nak", a, axes)
    pb = np.einsum("nkd,nad->nak", b, axes)
    return ~((pa.max(-1) < pb.min(-1)) | (pb.max(-1) < pa.min(-1))).any(-1)


def test_compiled_overlap_test_equals_the_numpy_one_on_random_boxes():
    rng = np.random.default_rng(13)
    for _ in range(50):
        box = np.array([*rng.uniform(-3, 3, 2), 0.0, rng.uniform(-4, 4), *rng.uniform(0.5, 5, 2),
                        1.5])
        n = 400
        boxes = np.stack([*rng.uniform(-8, 8, (2, n)), np.zeros(n), rng.uniform(-4, 4, n),
                          *rng.uniform(0.3, 6, (2, n)), np.ones(n)], 1)
        boxes[:10, 3] = box[3]  # parallel boxes: the four axes are two
        ours = world_lib.boxes_overlap(box, boxes)
        assert _equal(ours, _reference_boxes_overlap(box, boxes))
        assert 0 < ours.sum() < n


def test_vehicle_step_one_equals_step_on_random_inputs():
    rng = np.random.default_rng(5)
    params = vehicle.VehicleParams()
    for _ in range(3000):
        state = vehicle.VehicleState(x=float(rng.normal(0, 100)), y=float(rng.normal(0, 100)),
                                     yaw=float(rng.uniform(-4, 4)),
                                     v=float(rng.choice([0.0, rng.uniform(0, 12)])))
        steer = float(rng.choice([0.0, rng.uniform(-1, 1)]))
        accel = float(rng.uniform(-12, 5))  # beyond both limits, braking to a stop included
        dt = float(rng.choice([0.05, 0.1]))
        ours = vehicle.step_one(state, steer, accel, dt, params)
        ref = vehicle.step(state, steer, accel, dt, params)
        for f in ("x", "y", "yaw", "v"):
            assert float(getattr(ours, f)) == float(getattr(ref, f))
    with pytest.raises(ValueError, match="dt"):
        vehicle.step_one(state, 0.0, 0.0, 0.0)
