"""The closed-loop runtime on its simulated clock: plans queried at t_now - t_start, latency
delaying plans by exactly the configured amount, the async tracker driving on while a plan is
late, the expert passing every suite, and the failures counted with the right cause."""

import dataclasses

import numpy as np
import pytest

from cict_jax.closed_loop import episodes, policies
from cict_jax.control import controller
from cict_jax.sim import expert as expert_lib
from cict_jax.sim import gnss as gnss_lib
from cict_jax.sim import scene, suites
from cict_jax.sim import town as town_lib
from cict_jax.sim import world as world_lib

TOWN = town_lib.TownConfig(num_blocks_x=2, num_blocks_y=2, link_removal=0.0)
NO_PARKED = dataclasses.replace(TOWN, parked_car_probability=0.0)
TRAIN = (11, 12)


class ScriptedPolicy:
    """A planner policy whose plan is an analytic function of time; it logs every query."""

    kind = "planner"
    horizon = 3.0

    def __init__(self, batch_size, fn, name="scripted"):
        self.batch_size = batch_size
        self.fn = fn  # t (N,) -> pos, vel, acc (N, 2)
        self.name = name
        self.log = []  # (t_start, t_query) per slot and call
        self.observed = []

    # The clock and the speedometer: its plans are functions of time (no camera, LiDAR or
    # route map is rendered for it).
    observe = staticmethod(policies.ConstantVelocityPolicy.observe)

    def reset_slot(self, slot):
        pass

    def plan(self, observations):
        out = []
        for obs in observations:
            if obs is None:
                out.append(None)
                continue
            self.observed.append(obs["time"])
            pos, _, _ = self.fn(policies.DRAW_TIMES)
            payload = np.array([obs["time"]])
            out.append(policies.PlanRecord(payload, self.horizon, bool(np.isfinite(pos).all()),
                                           pos))
        return out

    def query(self, plans, t):
        pos, vel, acc = self.fn(np.asarray(t, float))
        for p, ti in zip(plans, t, strict=True):
            if p is not None:
                self.log.append((float(p.payload[0]), float(ti)))
        return pos, vel, acc


def straight(speed):
    return lambda t: (np.stack([speed * t, 0 * t], -1), np.stack([speed + 0 * t, 0 * t], -1),
                      np.zeros(np.shape(t) + (2,)))


def _specs(suite="carla", tasks=("straight",), n=1, length=60.0, condition="train"):
    return suites.episode_specs(suite, condition, n, TRAIN, tasks=tasks, route_length=length)


PAPER_LAW = controller.ControllerConfig(preview=0.0, rest_speed=0.0)


@pytest.mark.parametrize("preview", [0.0, 0.3])
def test_plans_are_queried_at_t_now_minus_t_start_plus_the_preview(preview):
    policy = ScriptedPolicy(1, straight(5.0))
    clock = episodes.ClockConfig(controller=controller.ControllerConfig(preview=preview))
    episodes.run_episodes(_specs(), policy, town_config=TOWN, clock=clock, batch_size=1)
    starts = np.array([s for s, _ in policy.log])
    t_query = np.array([q for _, q in policy.log]) - preview
    now = starts + t_query
    # One query per control tick, at consecutive ticks of the 20 Hz clock.
    np.testing.assert_allclose(np.diff(now), 0.05, atol=1e-9)
    # Plans are made every 0.1 s and the newest is used: t_now - t_start is 0 or 0.05 s.
    assert set(np.round(t_query, 9)) <= {0.0, 0.05}
    assert np.allclose(np.diff(policy.observed), 0.1)


def test_the_benchmark_clock_tracks_with_its_preview():
    assert episodes.ClockConfig().controller.preview == episodes.DRIVE_PREVIEW_S > 0
    assert controller.ControllerConfig().preview == 0.0  # the paper's law reads the present


@pytest.mark.parametrize("latency_ms,first_use", [(300.0, 0.3), (120.0, 0.15), (0.0, 0.0)])
def test_latency_delays_each_plan_by_the_configured_amount(latency_ms, first_use):
    policy = ScriptedPolicy(1, straight(5.0))
    clock = episodes.ClockConfig(latency_ms=latency_ms, controller=PAPER_LAW)
    episodes.run_episodes(_specs(), policy, town_config=TOWN, clock=clock, batch_size=1)
    t_query = np.array([q for _, q in policy.log])
    # A plan becomes usable at the first control tick at or after t_start + latency.
    assert t_query.min() == pytest.approx(first_use, abs=1e-9)
    assert t_query.max() == pytest.approx(first_use + 0.05, abs=1e-9)


def test_a_late_first_plan_starts_the_standing_car_from_the_plans_start():
    # The car stands until its first plan arrives 300 ms late. Read at t_now - t_start (the
    # paper's law, rest_speed 0), the plans made at rest are 0.3 s along when they are used;
    # read from when the car set off, at 0 and 0.05 s like plans without latency.
    def first_queries(rest_speed):
        policy = ScriptedPolicy(1, straight(5.0))
        clock = episodes.ClockConfig(latency_ms=300.0, controller=controller.ControllerConfig(
            rest_speed=rest_speed))
        episodes.run_episodes(_specs(length=35.0), policy, town_config=TOWN, clock=clock,
                              batch_size=1)
        return policy.log

    paper = first_queries(0.0)
    retimed = first_queries(0.05)
    # (t_start, t_query): the first plan (made at 0 s) is used from 0.3 s, then the plan made
    # at 0.1 s (at rest too) from 0.4 s.
    assert [round(q, 9) for _, q in paper[:3]] == [0.3, 0.35, 0.3]
    assert [(round(s, 9), round(q, 9)) for s, q in retimed[:3]] == [
        (0.0, 0.0), (0.0, 0.05), (0.1, 0.1)]
    # Plans made after the car set off are read at t_now - t_start again.
    moving = [q for s, q in retimed if s >= 0.5]
    assert set(np.round(moving, 9)) <= {0.3, 0.35}


def test_latency_jitter_is_seeded_and_bounded():
    clock = episodes.ClockConfig(latency_ms=200.0, latency_jitter_ms=50.0)
    draws = [episodes.plan_latency(3, i, clock) for i in range(200)]
    assert draws == [episodes.plan_latency(3, i, clock) for i in range(200)]
    assert 0.15 <= min(draws) and max(draws) <= 0.25 and np.std(draws) > 0.02


def test_async_tracker_keeps_driving_while_plans_are_late():
    policy = ScriptedPolicy(1, straight(6.0))
    clock = episodes.ClockConfig(latency_ms=300.0)
    rec = episodes.run_episodes(_specs(), policy, town_config=TOWN, clock=clock,
                                batch_size=1)[0]
    assert rec["success"], rec
    # Standing still until the first plan arrives, then 6 m/s: about route / 6 + 0.3 + ramp.
    assert rec["time_s"] < rec["distance_m"] / 6.0 + 4.0


def test_expert_succeeds_on_every_task_of_both_suites():
    specs = []
    for suite in suites.SUITES:
        for condition in suites.CONDITIONS:
            specs += suites.episode_specs(suite, condition, 1, TRAIN, route_length=60.0)
    recs = episodes.run_episodes(specs, policies.ExpertPolicy(), town_config=TOWN, batch_size=4)
    assert len(recs) == 14
    for rec in recs:
        assert rec["success"] and rec["route_completion"] == 100.0, rec
        assert rec["driving_score"] == 100.0


def test_a_policy_that_stands_still_times_out():
    stand = lambda t: (np.zeros(np.shape(t) + (2,)),) * 3
    rec = episodes.run_episodes(_specs(), ScriptedPolicy(1, stand), town_config=TOWN,
                                batch_size=1)[0]
    assert rec["failure"] == "timeout" and not rec["success"]
    assert rec["time_s"] == pytest.approx(rec["time_limit_s"], abs=0.05)
    # The car starts about 4 m into its route (the world's start offset).
    assert rec["time_limit_s"] == pytest.approx(suites.time_limit(rec["route_length_m"] - 4.0),
                                                abs=0.2)
    assert rec["route_completion"] == 0.0 and rec["distance_m"] == 0.0


class TowardsNearestBuilding(ScriptedPolicy):
    """Plans a straight line at 4 m/s towards the centre of the building nearest to the car
    (a test policy: it reads the true pose, which a driving policy must not)."""

    def __init__(self, buildings):
        super().__init__(1, straight(4.0))
        self.buildings = buildings

    @staticmethod
    def observe(state):
        return {"time": state.time, "true_pose": state.ego_pose}

    def plan(self, observations):
        obs = observations[0]
        x, y, yaw = obs["true_pose"]
        centres = self.buildings[:, :2]
        target = centres[np.argmin(np.hypot(centres[:, 0] - x, centres[:, 1] - y))]
        heading = np.arctan2(target[1] - y, target[0] - x) - yaw
        self.direction = np.array([np.cos(heading), np.sin(heading)])
        return super().plan(observations)

    def query(self, plans, t):
        self.log.append(float(t[0]))
        tt = np.asarray(t, float)[:, None]
        d = self.direction[None]
        return 4.0 * tt * d, 4.0 * d + 0 * tt, 0 * d + 0 * tt


def test_steering_into_a_building_is_a_static_collision():
    spec = _specs()[0]
    town = town_lib.generate_town(spec.town_seed, NO_PARKED)
    assert set(town.static_kinds.tolist()) == {scene.KIND_BUILDING}
    policy = TowardsNearestBuilding(town.static_boxes)
    rec = episodes.run_episodes([spec], policy, town_config=NO_PARKED, batch_size=1)[0]
    assert rec["failure"] == "collision_static", rec
    assert rec["collisions"] == {"pedestrian": 0, "vehicle": 0, "static": 1}
    assert rec["infraction_score"] == pytest.approx(0.65)
    detail = rec["collision_detail"]
    assert detail["type"] == "static" and detail["ego_side"] == "front", detail
    assert detail["ego_speed"] > 0 and detail["other_speed"] == 0.0
    assert detail["in_junction"] is False and detail["right_of_way"] is False
    assert 0 < detail["route_progress_m"] < rec["distance_m"] + 1e-6
    # The GPS error process does not depend on the driving: a car standing still for as many
    # steps has the same error, of the same length in any frame.
    state = suites.make_world(spec, NO_PARKED, town=town)
    for _ in range(round(rec["time_s"] / state.static.config.dt)):
        state = world_lib.step(state, expert_lib.Control(steer=0.0, accel=0.0))
    assert np.hypot(*detail["gnss_error_m"]) == pytest.approx(
        np.hypot(*state.gnss.position_error), abs=2e-3)
    assert np.hypot(*detail["gnss_error_m"]) > 0.01
    exact = gnss_lib.scaled(gnss_lib.GnssConfig(), 0.0)
    rec = episodes.run_episodes([spec], TowardsNearestBuilding(town.static_boxes),
                                town_config=NO_PARKED, batch_size=1, gnss=exact)[0]
    assert rec["failure"] == "collision_static"
    assert rec["collision_detail"]["gnss_error_m"] == [0.0, 0.0]


def test_a_nan_plan_is_counted_and_the_car_stops():
    def broken(t):
        pos, vel, acc = straight(5.0)(t)
        return pos * np.nan, vel * np.nan, acc * np.nan
    rec = episodes.run_episodes(_specs(), ScriptedPolicy(1, broken), town_config=TOWN,
                                batch_size=1)[0]
    assert rec["nan_plans"] == rec["plans"] > 0
    assert rec["failure"] == "timeout" and rec["distance_m"] == 0.0


def test_records_do_not_depend_on_the_batch_or_order():
    specs = _specs("nocrash", ("regular",), n=3, length=50.0)
    a = episodes.run_episodes(specs, policies.ConstantVelocityPolicy(1), town_config=TOWN,
                              batch_size=1)
    b = episodes.run_episodes(specs[::-1], policies.ConstantVelocityPolicy(3), town_config=TOWN,
                              batch_size=3)
    assert a == b[::-1]


def test_sync_tracker_holds_its_command_between_plans():
    policy = ScriptedPolicy(1, straight(5.0))
    clock = episodes.ClockConfig(tracker="sync", latency_ms=200.0)
    rec = episodes.run_episodes(_specs(), policy, town_config=TOWN, clock=clock,
                                batch_size=1)[0]
    assert rec["success"]
    # Queried once per arrived plan (at the look-ahead time), not at every control tick.
    assert len(policy.log) == pytest.approx(rec["plans"], abs=3)
    assert {q for _, q in policy.log} == {clock.lookahead_s}


def test_clock_config_errors_are_named():
    with pytest.raises(ValueError, match="latency: expected >= 0 ms"):
        episodes.ClockConfig(latency_ms=-5.0)
    with pytest.raises(ValueError, match="must divide world_hz"):
        episodes.ClockConfig(plan_hz=7.0)
    with pytest.raises(ValueError, match="tracker"):
        episodes.ClockConfig(tracker="lazy")
    with pytest.raises(ValueError, match="jitter"):
        episodes.ClockConfig(latency_ms=10.0, latency_jitter_ms=20.0)



def test_episodes_with_one_id_are_refused_before_any_runs():
    spec = suites.episode_specs("carla", "train", 1, TRAIN, tasks=("straight",),
                                route_length=40.0)[0]
    twin = dataclasses.replace(spec, seed=spec.seed + 1)  # another episode under the same id
    with pytest.raises(ValueError, match="unique.*carla/straight/train/000"):
        episodes.run_episodes([spec, twin], policies.ExpertPolicy(),
                              town_config=town_lib.TownConfig(), batch_size=1)


class RouteOracle:
    """A privileged planner: the route's lane centre ahead at a fixed speed, in the ego frame
    at the observation (from the true pose). With it the whole chain (plan frames, query by
    time, odometry, controller, world) must complete routes, also with late plans."""

    kind = "planner"
    name = "route_oracle"
    horizon = 3.0

    def __init__(self, batch_size, speed=6.0):
        self.batch_size = batch_size
        self.speed = speed

    def reset_slot(self, slot):
        pass

    @staticmethod
    def observe(state):
        return {"speed": float(state.ego.v), "time": state.time, "pose": state.ego_pose,
                "route": state.static.route, "route_s": state.route_s}

    def plan(self, observations):
        # The plan is the observation itself: the query follows the route from it.
        return [None if obs is None else policies.PlanRecord(obs, self.horizon, True,
                                                             np.zeros((16, 2)))
                for obs in observations]

    def query(self, plans, t):
        n = len(plans)
        pos, vel, acc = (np.full((n, 2), np.nan) for _ in range(3))
        for i, p in enumerate(plans):
            if p is None:
                continue
            obs = p.payload
            route, (x, y, yaw) = obs["route"], obs["pose"]
            s = min(obs["route_s"] + self.speed * t[i], route.length)
            px = np.interp(s, route.s, route.points[:, 0])
            py = np.interp(s, route.s, route.points[:, 1])
            hd = np.interp(s, route.s, np.unwrap(route.heading))
            k = np.interp(s, route.s, route.curvature)
            c, sn = np.cos(yaw), np.sin(yaw)
            to_ego = lambda v: np.array([c * v[0] + sn * v[1], -sn * v[0] + c * v[1]])
            pos[i] = to_ego([px - x, py - y])
            vel[i] = to_ego(self.speed * np.array([np.cos(hd), np.sin(hd)]))
            acc[i] = to_ego(self.speed**2 * k * np.array([-np.sin(hd), np.cos(hd)]))
        return pos, vel, acc


@pytest.mark.parametrize("latency_ms", [0.0, 300.0])
def test_a_route_following_plan_completes_routes_through_the_whole_chain(latency_ms):
    specs = suites.episode_specs("nocrash", "train", 1, TRAIN, tasks=("empty",),
                                 route_length=80.0)
    # An exact plan is tracked exactly by the paper's law (no preview) ...
    clock = episodes.ClockConfig(latency_ms=latency_ms, controller=PAPER_LAW)
    rec = episodes.run_episodes(specs, RouteOracle(1), town_config=TOWN, clock=clock,
                                batch_size=1, observe_fn=RouteOracle.observe)[0]
    assert rec["success"], rec
    assert rec["lane_departures"] == 0 and rec["route_completion"] == 100.0
    # ... and still completed with the benchmark's preview, which cuts its corners a little.
    clock = episodes.ClockConfig(latency_ms=latency_ms)
    rec = episodes.run_episodes(specs, RouteOracle(1), town_config=TOWN, clock=clock,
                                batch_size=1, observe_fn=RouteOracle.observe)[0]
    assert rec["success"] and rec["route_completion"] > 99.0, rec
