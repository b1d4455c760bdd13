"""Closed-loop episodes on a simulated clock: N worlds in lockstep, a planner and a controller
at their own rates, planning latency, and the per-episode record.

Clock (defaults: world and control at 20 Hz, planning at 10 Hz). At every planning tick t the
policy receives the observations of all running cars in one batched call; a plan requested at t
becomes usable at t + latency (the latency is fixed, or drawn uniformly from
[latency - jitter, latency + jitter] from the episode seed and the plan index, so runs are
reproducible). The planner is pipelined: it accepts a request every planning tick whatever the
latency (its throughput stays 10 Hz, so the trajectory model sees its frames 0.1 s apart as in
training); latency only delays results.

Trackers:

- ``"async"`` (the paper's): at every control tick the controller uses the newest plan that has
  arrived and queries it at t = t_now - t_start + preview, carried into the current ego frame by
  the car's own odometry (speed and IMU yaw; never the true pose). It never waits for the planner.
  A plan made while the car stood is read from the instant the car set off after it
  (``ControllerConfig.rest_speed``, ``tracking.plan_time_origin``), so that a late first plan does
  not start the car with a step in acceleration. The benchmark's preview is ``DRIVE_PREVIEW_S`` =
  0.3 s (0: the paper's law exactly). Measured with the ``drive`` preset, NoCrash empty, 8
  training-town episodes: success 0 / 8 at preview 0 (every car ran wide out of its first sharp
  turn: the model's curvature of the first tenths of a second lags the turn it draws), 2 / 8 at
  0.2 s, 5 / 8 at 0.3 s, 4 / 8 at 0.45 s. The world's drivers steer with a 0.15-0.35 s preview
  too.
- ``"sync"`` (the paper's comparison): when a plan arrives, the controller tracks one
  look-ahead point of it (``lookahead_s`` after the plan's start, pure pursuit) and holds that
  command until the next plan arrives.

Until its first plan arrives a car stands still (brakes).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from cict_jax.closed_loop import collisions as collisions_lib
from cict_jax.closed_loop import scores
from cict_jax.closed_loop import trace as trace_lib
from cict_jax.control import controller as controller_lib
from cict_jax.control import odometry as odometry_lib
from cict_jax.control import tracking
from cict_jax.sim import expert as expert_lib
from cict_jax.sim import gnss as gnss_lib
from cict_jax.sim import suites as suites_lib
from cict_jax.sim import town as town_lib
from cict_jax.sim import world as world_lib

TRACKERS = ("async", "sync")
TOWN_CACHE_SIZE = 8  # generated towns kept (about 14 MB each, mostly the ground texture)
# Which side of its lane a moving car keeps (the records' ``left_of_lane_s`` /
# ``right_of_lane_s``): seconds above MOVING_SPEED (m/s) more than SIDE_OFFSET (m) from the
# lane centre.
MOVING_SPEED = 1.0
SIDE_OFFSET = 0.5
# (town seed, town config) -> town, most recently used last; shared by runs in one process
# (generating a town takes a good part of a second, and runs often revisit the same towns:
# the runner re-drives episodes for their videos).
_TOWNS: dict = {}
DRIVE_PREVIEW_S = 0.3  # the async tracker's preview in the benchmark (module docstring)


@dataclasses.dataclass(frozen=True)
class ClockConfig:
    """Rates, latency and tracker of a closed-loop run.

    Attributes:
      world_hz: world steps per second.
      control_hz: controller ticks per second (divides ``world_hz``).
      plan_hz: planning ticks per second (divides ``world_hz``).
      latency_ms: planning latency, milliseconds (>= 0).
      latency_jitter_ms: half-width of the uniform latency distribution (0: fixed).
      tracker: ``"async"`` or ``"sync"`` (module docstring).
      lookahead_s: the sync tracker's look-ahead time into a plan, seconds.
      controller: the controller's gains and limits (default: the original release's, with
        the benchmark's preview ``DRIVE_PREVIEW_S``).
    """

    world_hz: float = 20.0
    control_hz: float = 20.0
    plan_hz: float = 10.0
    latency_ms: float = 0.0
    latency_jitter_ms: float = 0.0
    tracker: str = "async"
    lookahead_s: float = 1.0
    controller: controller_lib.ControllerConfig = dataclasses.field(
        default_factory=lambda: controller_lib.ControllerConfig(preview=DRIVE_PREVIEW_S)
    )

    def __post_init__(self) -> None:
        for name in ("world_hz", "control_hz", "plan_hz"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ClockConfig.{name}: expected > 0 Hz, got {getattr(self, name)}")
        for name in ("control_hz", "plan_hz"):
            ratio = self.world_hz / getattr(self, name)
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                raise ValueError(
                    f"ClockConfig.{name}: {getattr(self, name)} Hz must divide world_hz "
                    f"{self.world_hz} Hz"
                )
        if not (math.isfinite(self.latency_ms) and self.latency_ms >= 0):
            raise ValueError(f"latency: expected >= 0 ms, got {self.latency_ms}")
        if not (0 <= self.latency_jitter_ms <= self.latency_ms):
            raise ValueError(
                f"latency jitter: expected 0 <= jitter <= latency ({self.latency_ms} ms), got "
                f"{self.latency_jitter_ms}"
            )
        if self.tracker not in TRACKERS:
            raise ValueError(f"tracker: expected one of {list(TRACKERS)}, got {self.tracker!r}")
        if not self.lookahead_s > 0:
            raise ValueError(f"lookahead_s: expected > 0 s, got {self.lookahead_s}")

    @property
    def dt(self) -> float:
        return 1.0 / self.world_hz

    @property
    def control_every(self) -> int:
        return int(round(self.world_hz / self.control_hz))

    @property
    def plan_every(self) -> int:
        return int(round(self.world_hz / self.plan_hz))


def plan_latency(spec_seed: int, plan_index: int, clock: ClockConfig) -> float:
    """Seconds from request to arrival of plan ``plan_index`` of an episode (deterministic)."""
    latency = clock.latency_ms
    if clock.latency_jitter_ms > 0:
        rng = np.random.default_rng([int(spec_seed), int(plan_index), 41])
        latency += rng.uniform(-clock.latency_jitter_ms, clock.latency_jitter_ms)
    return max(latency, 0.0) / 1000.0


@dataclasses.dataclass
class _Pending:
    arrival: float
    t_start: float
    origin: np.ndarray  # (3,) odometry pose when the observation was taken
    plan: object
    speed: float = math.inf  # m/s measured when the observation was taken
    time_origin: float = math.nan  # the instant its time axis is read from, set on arrival


@dataclasses.dataclass
class _Slot:
    """The running state of one car (mutable: the runner's bookkeeping, not the world)."""

    spec: suites_lib.EpisodeSpec
    state: world_lib.WorldState
    odometry: object
    start_s: float
    limit: float
    pending: list = dataclasses.field(default_factory=list)
    plan: _Pending | None = None
    last_rest: float = -math.inf  # the last control tick at which the car stood (s)
    held: expert_lib.Control = dataclasses.field(
        default_factory=lambda: expert_lib.Control(steer=0.0, accel=0.0)
    )
    plans: int = 0
    nan_plans: int = 0
    stale_ticks: int = 0
    lane_departures: int = 0
    departed: bool = False
    departed_distance: float = 0.0
    distance: float = 0.0
    max_progress: float = 0.0
    max_abs_jerk: float = 0.0
    max_abs_lateral_accel: float = 0.0
    last_accel: float = 0.0
    moving_time: float = 0.0
    moving_offset_integral: float = 0.0  # of the signed lane offset over the moving time, m s
    left_time: float = 0.0
    right_time: float = 0.0
    collision: str | None = None
    collision_detail: dict | None = None
    failure: str | None = None
    done: bool = False
    path: list = dataclasses.field(default_factory=list)
    frames: list | None = None
    trace: list | None = None  # per-step rows (``closed_loop.trace``) when tracing
    plan_offsets: list | None = None  # the traced lane offsets of the plan requested this step


def _new_slot(spec, town_config, clock, towns: dict, gnss=None) -> _Slot:
    key = (spec.town_seed, town_config)
    town = towns.pop(key, None)
    if town is None:
        town = town_lib.generate_town(spec.town_seed, town_config)
    towns[key] = town  # most recently used last
    while len(towns) > TOWN_CACHE_SIZE:  # towns hold large ground textures
        towns.pop(next(iter(towns)))
    state = suites_lib.make_world(spec, town_config, dt=clock.dt, town=town, gnss=gnss)
    meas = world_lib.measure(state)
    return _Slot(
        spec=spec,
        state=state,
        odometry=odometry_lib.init_odometry(meas["imu_yaw"]),
        start_s=state.route_s,
        limit=suites_lib.time_limit(state.static.route.length - state.route_s),
        path=[state.ego_pose[:2].copy()],
    )


def _record(slot: _Slot, policy_name: str, clock: ClockConfig) -> dict:
    st = slot.state.static
    to_drive = st.route.length - world_lib.ROUTE_END_MARGIN - slot.start_s
    rc = scores.route_completion(slot.max_progress, to_drive, slot.departed_distance)
    collisions = {k: 0 for k in scores.PENALTIES}
    if slot.collision:
        collisions[slot.collision] += 1
    inf = scores.infraction_score(collisions)
    success = slot.failure is None
    spec = slot.spec
    return {
        "episode_id": spec.episode_id,
        "suite": spec.suite,
        "task": spec.task,
        "towns": spec.condition,
        "town_seed": spec.town_seed,
        "seed": spec.seed,
        "density": spec.density,
        "policy": policy_name,
        "tracker": clock.tracker,
        "latency_ms": clock.latency_ms,
        "success": success,
        "failure": slot.failure,
        "route_completion": rc,
        "infraction_score": inf,
        "driving_score": rc * inf,
        "collisions": collisions,
        "collision_detail": slot.collision_detail,
        "lane_departures": slot.lane_departures,
        "time_s": round(slot.state.time, 6),
        "time_limit_s": slot.limit,
        "distance_m": slot.distance,
        "route_length_m": float(st.route.length),
        "max_abs_jerk": slot.max_abs_jerk,
        "max_abs_lateral_accel": slot.max_abs_lateral_accel,
        "moving_time_s": slot.moving_time,
        "lane_offset_mean_m": (slot.moving_offset_integral / slot.moving_time
                               if slot.moving_time > 0 else None),
        "left_of_lane_s": slot.left_time,
        "right_of_lane_s": slot.right_time,
        "plans": slot.plans,
        "nan_plans": slot.nan_plans,
        "stale_ticks": slot.stale_ticks,
    }


def _advance(slot: _Slot, control: expert_lib.Control, clock: ClockConfig) -> None:
    """One world step of one car, with the episode's bookkeeping and end conditions."""
    prev = slot.state
    state = world_lib.step(prev, control, clock.dt)
    slot.state = state
    meas = world_lib.measure(state)
    slot.odometry = odometry_lib.update_odometry(slot.odometry, meas["speed"], meas["imu_yaw"],
                                                 clock.dt)
    step_len = float(np.hypot(state.ego.x - prev.ego.x, state.ego.y - prev.ego.y))
    slot.distance += step_len
    slot.path.append(state.ego_pose[:2].copy())
    slot.max_progress = max(slot.max_progress, state.route_s - slot.start_s)
    vp = state.static.config.vehicle
    lat = float(state.ego.v) ** 2 * math.tan(state.ego_steer) / vp.wheelbase
    slot.max_abs_lateral_accel = max(slot.max_abs_lateral_accel, abs(lat))
    if state.step_index > 1:
        jerk = (state.ego_accel - slot.last_accel) / clock.dt
        slot.max_abs_jerk = max(slot.max_abs_jerk, abs(jerk))
    slot.last_accel = state.ego_accel
    signed_offset = world_lib.route_offset(state)
    offset = abs(signed_offset)
    if float(state.ego.v) > MOVING_SPEED:
        slot.moving_time += clock.dt
        slot.moving_offset_integral += signed_offset * clock.dt
        if signed_offset > SIDE_OFFSET:
            slot.left_time += clock.dt
        elif signed_offset < -SIDE_OFFSET:
            slot.right_time += clock.dt
    departed = offset > world_lib.LANE_DEPARTURE_OFFSET
    if departed and not slot.departed:
        slot.lane_departures += 1
    if departed:
        slot.departed_distance += step_len
    slot.departed = departed
    hits = world_lib.collisions(state)
    kind = scores.collision_class(hits.kinds)
    if kind is not None:
        slot.collision = kind
        slot.collision_detail = _collision_detail(state, hits, slot.start_s)
        slot.failure = f"collision_{kind}"
        slot.done = True
    elif offset > scores.OFF_ROUTE_OFFSET:
        slot.failure = "off_route"
        slot.done = True
    elif world_lib.route_completed(state):
        slot.done = True
    elif state.time >= slot.limit - 1e-9:
        slot.failure = "timeout"
        slot.done = True


def _collision_detail(state: world_lib.WorldState, hits: world_lib.Collisions,
                      start_s: float) -> dict:
    detail = collisions_lib.describe(world_lib.ego_box(state), float(state.ego.v), hits.boxes,
                                     hits.kinds, hits.speeds)
    in_junction, right_of_way = world_lib.ego_in_junction(state)
    detail.update(
        in_junction=in_junction,
        right_of_way=right_of_way,
        lane_offset_m=float(world_lib.route_offset(state)),
        route_progress_m=float(state.route_s - start_s),
        gnss_error_m=[round(float(e), 3) for e in world_lib.gnss_error_ego(state)],
    )
    return detail


def _stop_control(v: float, config: controller_lib.ControllerConfig) -> expert_lib.Control:
    return expert_lib.Control(steer=0.0, accel=-config.stop_decel if v > 0 else 0.0)


def _control_async(slots, active, policy, clock) -> None:
    cfg = clock.controller
    plans = [s.plan.plan if (s is not None and s.plan is not None and i in active) else None
             for i, s in enumerate(slots)]
    t_since = np.array([s.state.time - s.plan.time_origin if plans[i] is not None else 0.0
                        for i, s in enumerate(slots)])
    horizon = np.array([p.horizon if p is not None else 1.0 for p in plans])
    pos, vel, acc = policy.query(plans, tracking.query_time(t_since, horizon, cfg.preview))
    for i in active:
        s = slots[i]
        if plans[i] is None:
            s.held = _stop_control(float(s.state.ego.v), cfg)
            continue
        control, status = tracking.track(
            pos[i], vel[i], acc[i], s.plan.origin, s.odometry.pose,
            float(s.state.ego.v), t_since[i], plans[i].horizon, cfg,
            age_on_arrival=s.plan.arrival - s.plan.t_start,
        )
        if int(status) == tracking.TrackStatus.STALE:
            s.stale_ticks += 1
        s.held = expert_lib.Control(steer=float(control.steer), accel=float(control.accel))


def _control_sync(slots, active, arrived, policy, clock) -> None:
    cfg = clock.controller
    fresh = [i for i in active if i in arrived]
    plans = [slots[i].plan.plan if i in fresh else None for i in range(len(slots))]
    t = np.full(len(slots), clock.lookahead_s)
    pos, vel, _ = policy.query(plans, t)
    for i in active:
        s = slots[i]
        if s.plan is None:
            s.held = _stop_control(float(s.state.ego.v), cfg)
            continue
        if i not in fresh:
            continue  # hold the last command until the next plan arrives
        # The point is taken in the plan's own frame: the synchronous tracker does not
        # compensate the motion made while the plan was computed (non-finite values stop it).
        control = tracking.point_tracking_control(
            pos[i], float(np.hypot(*vel[i])), float(s.state.ego.v), cfg
        )
        s.held = expert_lib.Control(steer=float(control.steer), accel=float(control.accel))


def _draw_times() -> np.ndarray:
    # The policies module needs JAX; expert-only runs never get here.
    from cict_jax.closed_loop import policies

    return policies.DRAW_TIMES


def run_episodes(
    specs: list[suites_lib.EpisodeSpec],
    policy,
    *,
    town_config: town_lib.TownConfig,
    clock: ClockConfig = ClockConfig(),
    batch_size: int = 8,
    on_done: Callable[[dict, _Slot], None] | None = None,
    record_frames: frozenset[str] = frozenset(),
    frame_fn: Callable | None = None,
    observe_fn: Callable[[world_lib.WorldState], dict] | None = None,
    supervisor=None,
    trace: bool = False,
    gnss: gnss_lib.GnssConfig | None = None,
) -> list[dict]:
    """Runs ``specs`` with ``policy``, ``batch_size`` cars in lockstep (a finished car's slot
    takes the next episode). Returns the episode records in the order of ``specs``.

    Args:
      on_done: called with (record, slot) as each episode finishes (the runner writes JSONL).
      record_frames: episode ids whose frames are kept; ``frame_fn(slot, observation, plan)``
        makes one frame (called at every planning tick of those episodes).
      observe_fn: what a planning car senses (default: the policy's ``observe`` if it has
        one, else ``world.observe``; privileged policies for ablations and checks may add
        ground truth).
      supervisor: decides the control each car executes (e.g. expert takeovers,
        :class:`cict_jax.closed_loop.takeover.TakeoverRecorder`): ``start(i, slot)`` when a
        car's episode begins, ``command(i, slot, control) -> control`` before every world step
        (``control`` is the policy's), ``finish(i, slot, record)`` when it ends.
      trace: keep a per-step trace of every episode in ``slot.trace`` (rows of
        ``closed_loop.trace``; read it in ``on_done``).
      gnss: the GPS / IMU yaw noise of every world (default: the sensors' own,
        ``sim.gnss.GnssConfig()``; ``sim.gnss.scaled`` for a noise ablation).
    """
    if observe_fn is None:
        observe_fn = getattr(policy, "observe", world_lib.observe)
    if batch_size < 1:
        raise ValueError(f"batch_size: expected >= 1, got {batch_size}")
    ids = [spec.episode_id for spec in specs]
    if len(set(ids)) != len(ids):
        repeated = sorted({i for i in ids if ids.count(i) > 1})
        raise ValueError(f"specs: episode ids must be unique (records are keyed by them), got "
                         f"{repeated} more than once")
    if supervisor is not None and policy.kind != "planner":
        raise ValueError(f"supervisor: needs a planner policy to supervise, got {policy.name!r}")
    if policy.kind == "planner" and getattr(policy, "batch_size", batch_size) != batch_size:
        raise ValueError(f"policy plans {policy.batch_size} cars at once, runner {batch_size}")
    queue = list(specs)
    slots: list[_Slot | None] = [None] * batch_size
    towns = _TOWNS
    records: dict[str, dict] = {}
    plan_index: dict[int, int] = {}

    def refill(i: int) -> None:
        slots[i] = None
        if queue:
            spec = queue.pop(0)
            slot = _new_slot(spec, town_config, clock, towns, gnss)
            if spec.episode_id in record_frames:
                slot.frames = []
            if trace:
                slot.trace = []
            slots[i] = slot
            plan_index[i] = 0
            if hasattr(policy, "reset_slot"):
                policy.reset_slot(i)
            if supervisor is not None:
                supervisor.start(i, slot)

    for i in range(batch_size):
        refill(i)
    while any(s is not None for s in slots):
        active = [i for i, s in enumerate(slots) if s is not None]
        step_index = {i: slots[i].state.step_index for i in active}
        if policy.kind == "expert":
            for i in active:
                s = slots[i]
                if s.frames is not None and frame_fn is not None and (
                    step_index[i] % clock.plan_every == 0
                ):
                    s.frames.append(frame_fn(s, observe_fn(s.state), None))
                control, s.state = world_lib.expert_control(s.state)
                s.held = control
        else:
            planning = [i for i in active if step_index[i] % clock.plan_every == 0]
            if planning:
                observations = [None] * batch_size
                for i in planning:
                    observations[i] = observe_fn(slots[i].state)
                new_plans = policy.plan(observations)
                for i in planning:
                    s = slots[i]
                    plan = new_plans[i]
                    s.plans += 1
                    if not plan.finite:
                        s.nan_plans += 1
                    t_start = s.state.time
                    arrival = t_start + plan_latency(s.spec.seed, plan_index[i], clock)
                    plan_index[i] += 1
                    s.pending.append(
                        _Pending(arrival, t_start, s.odometry.pose.copy(), plan,
                                 speed=float(s.state.ego.v))
                    )
                    if s.trace is not None:
                        s.plan_offsets = trace_lib.plan_lane_offsets(
                            s.state, plan.positions, _draw_times()
                        )
                    if s.frames is not None and frame_fn is not None:
                        s.frames.append(frame_fn(s, observations[i], plan))
            controlling = [i for i in active if step_index[i] % clock.control_every == 0]
            arrived = set()
            rest_speed = clock.controller.rest_speed
            for i in controlling:
                s = slots[i]
                if float(s.state.ego.v) < rest_speed:
                    s.last_rest = s.state.time
                ready = [p for p in s.pending if p.arrival <= s.state.time + 1e-9]
                if ready:
                    s.pending = [p for p in s.pending if p.arrival > s.state.time + 1e-9]
                    newest = max(ready, key=lambda p: p.t_start)
                    if s.plan is None or newest.t_start > s.plan.t_start:
                        newest.time_origin = float(tracking.plan_time_origin(
                            newest.t_start, newest.speed, s.last_rest, rest_speed))
                        s.plan = newest
                        arrived.add(i)
            if controlling:
                if clock.tracker == "async":
                    _control_async(slots, controlling, policy, clock)
                else:
                    _control_sync(slots, controlling, arrived, policy, clock)
        for i in active:
            s = slots[i]
            control = s.held if supervisor is None else supervisor.command(i, s, s.held)
            if s.trace is not None:
                row = trace_lib.trace_row(
                    s.state, control.steer, control.accel,
                    None if s.plan is None else s.state.time - s.plan.t_start,
                )
                if s.plan_offsets is not None:
                    row["plan_lane_offset_m"] = s.plan_offsets
                    s.plan_offsets = None
                s.trace.append(row)
            _advance(s, control, clock)
            if s.done:
                rec = _record(s, policy.name, clock)
                records[s.spec.episode_id] = rec
                if supervisor is not None:
                    supervisor.finish(i, s, rec)
                if on_done is not None:
                    on_done(rec, s)
                refill(i)
    return [records[s.episode_id] for s in specs]

