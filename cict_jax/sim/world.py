"""The steppable driving world: town, traffic, pedestrians and the ego car.

Pure interface for closed-loop use::

    state = world.reset(town, seed=0, config=WorldConfig(density="regular"))
    while not world.route_completed(state):
        control = my_policy(world.observe(state))  # Control(steer=rad, accel=m/s^2)
        # or, to let the expert drive: control, state = world.expert_control(state)
        state = world.step(state, control)
        if world.collided(state) or world.lane_departure(state): ...

``step`` never mutates its input; given the seed, the whole run is deterministic (each step
draws from a generator seeded by (seed, step index)). Traffic cars and pedestrians advance
themselves; the ego follows the kinematic bicycle (``cict_jax.sim.vehicle``) under the given
control. The ego takes part in the junction right of way like any car (it requests and holds
connectors of its route), so traffic yields to it; whether the ego respects its own right of
way is up to its driver (the expert does).
"""

from __future__ import annotations

import bisect
import dataclasses

import numpy as np

from cict_jax import geometry, intention
from cict_jax import route_map as route_map_lib
from cict_jax.sim import camera as camera_lib
from cict_jax.sim import expert as expert_lib
from cict_jax.sim import frozen, kernels, routing
from cict_jax.sim import gnss as gnss_lib
from cict_jax.sim import imu as imu_lib
from cict_jax.sim import lidar as lidar_lib
from cict_jax.sim import scene as scene_lib
from cict_jax.sim import streams as streams_lib
from cict_jax.sim import town as town_lib
from cict_jax.sim import traffic as traffic_lib
from cict_jax.sim import vehicle as vehicle_lib

LANE_DEPARTURE_OFFSET = 1.2  # metres of rear-axle offset from the route's lane centre
ROUTE_END_MARGIN = 10.0  # metres before the route end that count as arrived
EGO_START_S = 4.0  # metres into the route where the ego starts
# Distances ahead of the rear axle at which the expert reads the route curvature, metres.
_EXPERT_AHEAD_D = np.arange(0.0, traffic_lib.LOOKAHEAD, traffic_lib.LOOKAHEAD_STEP)
_EXPERT_AHEAD_D.setflags(write=False)
_PEDESTRIAN_DIAGONAL = float(np.hypot(traffic_lib.PED_SIZE[0], traffic_lib.PED_SIZE[1]))


@dataclasses.dataclass(frozen=True)
class SensorRig:
    """The ego's sensors.

    Attributes:
      camera: the front camera (default: the CARLA rig, 128 x 256, HFOV 120 deg, 2.5 m high,
        0.5 m ahead of the rear axle, level).
      lidar: the LiDAR (32 beams, 360 deg, 50 m).
      gnss: GPS and IMU yaw noise.
      imu: the IMU accelerometer's noise.
      ipm_supersample: IPM sub-samples per potential-map pixel side (datasets).
      intention_length: metres of future path in I_gt (datasets).
    """

    camera: geometry.Camera = dataclasses.field(default_factory=geometry.carla_camera)
    lidar: lidar_lib.LidarConfig = dataclasses.field(default_factory=lidar_lib.LidarConfig)
    gnss: gnss_lib.GnssConfig = dataclasses.field(default_factory=gnss_lib.GnssConfig)
    imu: imu_lib.ImuConfig = dataclasses.field(default_factory=imu_lib.ImuConfig)
    ipm_supersample: int = 2
    intention_length: float = intention.INTENTION_LENGTH


@dataclasses.dataclass(frozen=True)
class WorldConfig:
    """Settings of a world (the town itself is generated separately).

    Attributes:
      density: traffic density, one of ``traffic.DENSITIES``.
      dt: default step, seconds.
      route_min_length: metres of route planned for the ego.
      vehicle: ego vehicle geometry and limits.
      pedestrian_cross_rate: probability per second that a walking pedestrian wants to cross.
      sensors: what :func:`observe` renders.
    """

    density: str = "regular"
    dt: float = 0.1
    route_min_length: float = 400.0
    vehicle: vehicle_lib.VehicleParams = dataclasses.field(
        default_factory=vehicle_lib.VehicleParams
    )
    pedestrian_cross_rate: float = 0.02
    sensors: SensorRig = dataclasses.field(default_factory=SensorRig)

    def __post_init__(self) -> None:
        traffic_lib.check_density(self.density)
        if not self.dt > 0:
            raise ValueError(f"WorldConfig.dt: expected > 0 seconds, got {self.dt}")
        if not self.route_min_length > 0:
            raise ValueError(
                f"WorldConfig.route_min_length: expected > 0 m, got {self.route_min_length}"
            )


@dataclasses.dataclass(frozen=True)
class WorldStatic:
    """The parts of a world that do not change while it runs."""

    town: town_lib.Town
    table: traffic_lib.LaneTable
    route: routing.Route
    config: WorldConfig
    seed: int
    driver: expert_lib.DriverParams
    connector_route_index: np.ndarray  # (len(route.lanes),) True for connectors
    route_lane_start: np.ndarray  # (len(route.lanes),) route arc length at each lane start
    route_raster: route_map_lib.RouteRaster  # the offline route map of the town
    lighting: camera_lib.Lighting
    # Derived once per world for the per-step work (init=False: computed here):
    # (S,) ground-footprint diagonal of every ``town.static_boxes`` row, m (collision prefilter).
    static_box_diagonal: np.ndarray = dataclasses.field(init=False, repr=False, compare=False)
    # (S,) x and y of the static boxes' centres, contiguous (collision prefilter).
    static_box_x: np.ndarray = dataclasses.field(init=False, repr=False, compare=False)
    static_box_y: np.ndarray = dataclasses.field(init=False, repr=False, compare=False)
    # (M,) the route's x and y, contiguous (np.interp copies strided columns on every call).
    route_x: np.ndarray = dataclasses.field(init=False, repr=False, compare=False)
    route_y: np.ndarray = dataclasses.field(init=False, repr=False, compare=False)
    # ``route_lane_start`` as floats, for bisect.
    route_lane_start_list: list = dataclasses.field(init=False, repr=False, compare=False)
    # For each route lane index, the index of the first connector at or after it (-1: none).
    next_connector: tuple = dataclasses.field(init=False, repr=False, compare=False)
    # (D,) distances ahead of the rear axle at which the expert watches for leaders, m, and
    # the same measured from the front bumper.
    leader_path_d: np.ndarray = dataclasses.field(init=False, repr=False, compare=False)
    leader_gap_d: np.ndarray = dataclasses.field(init=False, repr=False, compare=False)
    # Ground-footprint diagonal of the ego body, m, and the collision prefilter's reach of
    # each static box (half the sum of the diagonals).
    ego_box_diagonal: float = dataclasses.field(init=False, repr=False, compare=False)
    static_box_reach: np.ndarray = dataclasses.field(init=False, repr=False, compare=False)
    # {tag: the per-step random stream ``_rng(seed, step, tag)``}, cheap to open each step.
    streams: dict = dataclasses.field(init=False, repr=False, compare=False)
    # (2,) the accelerometer's constant bias in this world, m/s^2 (its own stream: drawing
    # it changes no other draw).
    imu_accel_bias: np.ndarray = dataclasses.field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        def derive(name, value):
            if isinstance(value, np.ndarray):
                value.setflags(write=False)
            object.__setattr__(self, name, value)

        boxes = self.town.static_boxes
        derive("static_box_diagonal", np.hypot(boxes[:, 4], boxes[:, 5]))
        derive("static_box_x", np.ascontiguousarray(boxes[:, 0]))
        derive("static_box_y", np.ascontiguousarray(boxes[:, 1]))
        derive("route_x", np.ascontiguousarray(self.route.points[:, 0]))
        derive("route_y", np.ascontiguousarray(self.route.points[:, 1]))
        derive("route_lane_start_list", [float(v) for v in self.route_lane_start])
        nxt, following = [], -1
        for i in range(len(self.connector_route_index) - 1, -1, -1):
            if self.connector_route_index[i]:
                following = i
            nxt.append(following)
        derive("next_connector", tuple(nxt[::-1]))
        vp = self.config.vehicle
        front = vp.length - vp.rear_overhang
        d = np.arange(front, front + traffic_lib.LOOKAHEAD, traffic_lib.LOOKAHEAD_STEP)
        derive("leader_path_d", d)
        derive("leader_gap_d", d - front)
        ego_diag = np.hypot(vp.length, vp.width)
        derive("ego_box_diagonal", ego_diag)
        derive("static_box_reach", 0.5 * (self.static_box_diagonal + ego_diag))
        derive("streams", {tag: streams_lib.StepStreams(self.seed, tag) for tag in _STEP_TAGS})
        derive("imu_accel_bias",
               imu_lib.draw_bias(_rng(self.seed, -1, _IMU_TAG), self.config.sensors.imu))


@dataclasses.dataclass(frozen=True)
class WorldState:
    """One instant of a world.

    Attributes:
      static: the unchanging parts (town, route, driver, ...).
      step_index: steps taken since reset; time = step_index * dt when dt is constant.
      time: seconds since reset.
      ego: the ego vehicle state (rear axle pose, speed).
      ego_accel: acceleration applied over the last step, m/s^2.
      ego_steer: steering angle applied over the last step, rad.
      route_s: arc length of the ego's projection onto its route, metres.
      ego_granted: index into ``static.route.lanes`` of the connector the ego holds, -1 none.
      cars, pedestrians: the other road users.
      expert: the expert driver's memory (used when the expert drives).
      gnss: the correlated GPS / IMU yaw errors.
    """

    static: WorldStatic
    step_index: int
    time: float
    ego: vehicle_lib.VehicleState
    ego_accel: float
    ego_steer: float
    route_s: float
    ego_granted: int
    cars: traffic_lib.Cars
    pedestrians: traffic_lib.Pedestrians
    expert: expert_lib.ExpertMemory
    gnss: gnss_lib.GnssState
    # Values derived from the (immutable) state, computed once per state:
    # {"projection": routing.project(...) of the rear axle around route_s,
    #  "leaders": what the traffic cars (and the expert) see ahead, see ``_leaders``}.
    _derived: dict = dataclasses.field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    @property
    def ego_pose(self) -> np.ndarray:
        """(3,) float64 (x, y, yaw) of the rear axle, world frame."""
        return np.array([float(self.ego.x), float(self.ego.y), float(self.ego.yaw)])


_UINT32_MAX = 2**32 - 1


def _rng(seed: int, step_index: int, tag: int) -> np.random.Generator:
    words = [int(seed), int(step_index) + 1, int(tag)]
    if all(0 <= w <= _UINT32_MAX for w in words):
        # The same entropy as the list (a SeedSequence turns each int below 2**32 into one
        # uint32 word), handed over ready-made: a third cheaper to seed.
        return np.random.Generator(
            np.random.PCG64(np.random.SeedSequence(np.array(words, np.uint32)))
        )
    return np.random.default_rng(words)


# The per-step streams: 1 traffic cars' turns, 2 pedestrians, 3 the expert, 4 observe,
# 5 the GNSS errors, 6 measure, 7 the accelerometer (0 is the reset's).
_IMU_TAG = 7
_STEP_TAGS = (1, 2, 3, 4, 5, 6, _IMU_TAG)


def _step_rng(static: WorldStatic, step_index: int, tag: int) -> np.random.Generator:
    """``_rng(static.seed, step_index, tag)``, opened from the world's stream (the same draws;
    draw from it before opening the same tag again)."""
    return static.streams[tag].generator(step_index)


class _DeferredRng:
    """Stands for ``_rng(seed, step_index, tag)`` and opens it on first use (from ``static``'s
    stream when given): most steps draw nothing from some streams (a traffic car's next turn
    is drawn only when it changes lanes)."""

    def __init__(self, seed: int, step_index: int, tag: int, static: WorldStatic | None = None):
        self._key = (seed, step_index, tag)
        self._static = static
        self._generator: np.random.Generator | None = None

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)
        if self._generator is None:
            seed, step_index, tag = self._key
            self._generator = (
                _rng(seed, step_index, tag)
                if self._static is None
                else _step_rng(self._static, step_index, tag)
            )
        return getattr(self._generator, name)


def _ego_projection(state: WorldState) -> tuple[float, float, float, int]:
    """``routing.project`` of the rear axle onto the route around ``state.route_s``: (s m,
    lateral m left +, route heading rad, segment index). Computed once per state (the runner's
    lane check and the expert both need it)."""
    cached = state._derived.get("projection")
    if cached is None:
        route = state.static.route
        cached = routing.project(
            route.points,
            route.heading,
            route.s,
            np.array([state.ego.x, state.ego.y]),
            s_hint=state.route_s,
        )
        state._derived["projection"] = cached
    return cached


def reset(
    town: town_lib.Town,
    seed: int,
    config: WorldConfig | None = None,
    *,
    route: routing.Route | None = None,
    lighting: camera_lib.Lighting | None = None,
) -> WorldState:
    """A new world in ``town``: a random route, driver, traffic and pedestrians from ``seed``.

    The ego starts at rest ``EGO_START_S`` metres into its route, on the lane centre.

    Args:
      route: the ego's route (default: a random route of ``config.route_min_length`` metres).
      lighting: the camera's lighting (default: drawn by ``camera.random_lighting``).
    """
    config = config or WorldConfig()
    rng = _rng(seed, -1, 0)
    table = traffic_lib.LaneTable(town)
    # Drawn even when a route is given, so traffic and driver do not depend on that choice.
    random_route = routing.random_route(town, rng, min_length=config.route_min_length)
    route = random_route if route is None else route
    if route.length <= EGO_START_S + ROUTE_END_MARGIN:
        raise ValueError(
            f"reset: route of {route.length:.1f} m is too short; expected > "
            f"{EGO_START_S + ROUTE_END_MARGIN} m (start offset plus arrival margin)"
        )
    driver = expert_lib.sample_driver(rng, config.dt)
    i = int(np.searchsorted(route.s, EGO_START_S))
    ego = vehicle_lib.VehicleState(
        x=float(route.points[i, 0]), y=float(route.points[i, 1]), yaw=float(route.heading[i]), v=0.0
    )
    cars, peds = traffic_lib.spawn(
        town, table, config.density, rng, keep_clear=route.points[: i + 80]
    )
    is_conn = np.array([town.lanes[lid].kind != town_lib.ROAD for lid in route.lanes])
    static = WorldStatic(
        town=town,
        table=table,
        route=route,
        config=config,
        seed=int(seed),
        driver=driver,
        connector_route_index=is_conn,
        route_lane_start=route.lane_start_s(),
        route_raster=route_raster(town, route),
        lighting=camera_lib.random_lighting(rng) if lighting is None else lighting,
    )
    return WorldState(
        static=static,
        step_index=0,
        time=0.0,
        ego=ego,
        ego_accel=0.0,
        ego_steer=0.0,
        route_s=float(route.s[i]),
        ego_granted=-1,
        cars=cars,
        pedestrians=peds,
        expert=expert_lib.initial_memory(driver),
        gnss=gnss_lib.init_gnss(rng, config.sensors.gnss),
    )


def _ego_route_lane(state: WorldState) -> int:
    """Index into route.lanes of the lane the ego's projection is on."""
    return bisect.bisect_right(state.static.route_lane_start_list, state.route_s) - 1


def _ego_next_connector(state: WorldState) -> tuple[int, float]:
    """(route lane index of the next connector at or after the ego's lane, distance from the
    ego's front bumper to its start in metres); (-1, inf) when none is left."""
    st = state.static
    cur = _ego_route_lane(state)
    # cur = -1 (route_s before the route's start) keeps its old reading: j = -1 with the
    # distance to the last lane when that is a connector.
    j = st.next_connector[cur] if cur >= 0 else (-1 if st.connector_route_index[-1] else -2)
    if j == -2 or (j < 0 and cur >= 0):
        return -1, np.inf
    front = state.route_s + st.config.vehicle.length - st.config.vehicle.rear_overhang
    return j, float(st.route_lane_start_list[j] - front)


def _ego_centre(state: WorldState) -> np.ndarray:
    return np.array(_ego_centre_xy(state))


def _ego_centre_xy(state: WorldState) -> tuple[float, float]:
    c = state.static.config.vehicle.centre_offset
    return (
        float(state.ego.x + c * np.cos(state.ego.yaw)),
        float(state.ego.y + c * np.sin(state.ego.yaw)),
    )


def _leaders(state: WorldState, with_ego: bool) -> tuple:
    """What the road users see ahead now: (gap (C,), leader speed (C,), path curvature (C, D))
    of the traffic cars (``traffic.advance_cars``'s inputs; None when there are none), and,
    with ``with_ego``, the expert's (leader gap m from the front bumper, leader speed m/s);
    else (None, None). One ``traffic.nearest_leaders`` call serves the cars and the ego (each
    follower's result depends on its own path only); computed once per state."""
    cached = state._derived.get("leaders")
    if cached is not None and (cached[3] is not None or not with_ego):
        return cached
    st = state.static
    table, vp = st.table, st.config.vehicle
    cars, peds = state.cars, state.pedestrians
    c = len(cars)
    if c == 0 and not with_ego:
        return None, None, None, None, None
    # Agents: the cars (follower c ignores agent c), the ego, the pedestrians.
    cx, cy, _ = traffic_lib.car_poses(table, cars)
    px, py, _ = traffic_lib.pedestrian_poses(st.town, peds)
    ego_x, ego_y = _ego_centre_xy(state)
    agents_x = np.concatenate([cx, [ego_x], px])
    agents_y = np.concatenate([cy, [ego_y], py])
    agents_v = np.concatenate([cars.v, [float(state.ego.v)], np.zeros(len(px))])
    agents_half = np.concatenate([cars.length / 2, [vp.length / 2], np.full(len(px), 0.3)])
    corridor = np.concatenate(
        [
            np.full(c + 1, traffic_lib.VEHICLE_CORRIDOR),
            np.where(peds.crossing, traffic_lib.PEDESTRIAN_CORRIDOR, 0.0),
        ]
    )
    car_k = None
    if c:
        path_x, path_y, car_k, _, _ = table.path_ahead(
            cars.lane, cars.s, cars.plan, traffic_lib.PATH_D
        )
        path_d = traffic_lib.PATH_D
    if with_ego:
        s = np.minimum(state.route_s + st.leader_path_d, st.route.length)
        ego_path_x = np.interp(s, st.route.s, st.route_x)
        ego_path_y = np.interp(s, st.route.s, st.route_y)
        if c:
            path_x = np.concatenate([path_x, ego_path_x[None]])
            path_y = np.concatenate([path_y, ego_path_y[None]])
            path_d = np.empty(path_x.shape)
            path_d[:c] = traffic_lib.PATH_D
            path_d[c] = st.leader_gap_d
        else:
            path_x, path_y, path_d = ego_path_x[None], ego_path_y[None], st.leader_gap_d
    gap, v_lead = traffic_lib.nearest_leaders(
        path_x, path_y, path_d, agents_x, agents_y, agents_v, agents_half, corridor,
        exclude_own_index=True,
    )
    ego_gap = ego_v = None
    if with_ego:
        ego_gap, ego_v = float(gap[c]), float(v_lead[c])
    leaders = (gap[:c], v_lead[:c], car_k, ego_gap, ego_v) if c else (
        None, None, None, ego_gap, ego_v
    )
    state._derived["leaders"] = leaders
    return leaders


def step(state: WorldState, control: expert_lib.Control, dt: float | None = None) -> WorldState:
    """Advances the world by ``dt`` seconds (default ``config.dt``) under the ego ``control``.

    Args:
      state: current world.
      control: ego steering angle (rad) and acceleration (m/s^2) held over the step.
    Returns:
      The next state (the input is unchanged).
    """
    st = state.static
    dt = st.config.dt if dt is None else float(dt)
    table, town = st.table, st.town
    rng_cars = _DeferredRng(st.seed, state.step_index, 1, st)
    cars, peds = state.cars, state.pedestrians
    vp = st.config.vehicle
    route_lanes = st.route.lanes

    # --- right of way at junctions ---
    granted = cars.granted
    holders = set(granted[granted >= 0].tolist())
    if state.ego_granted >= 0:
        holders.add(route_lanes[state.ego_granted])
    requests = []
    exit_blocked = set()
    if len(cars):
        on_road = ~table.is_connector[cars.lane]
        nxt = cars.plan[:, 0]
        dist = table.length[cars.lane] - cars.s
        asking = np.nonzero(
            on_road & (nxt >= 0) & (granted != nxt) & (dist < traffic_lib.REQUEST_DISTANCE)
        )[0]
        if len(asking):
            time_to_line = dist[asking] / np.maximum(cars.v[asking], 1.0)
            requests = list(
                zip(time_to_line.tolist(), asking.tolist(), nxt[asking].tolist(), strict=True)
            )
        exit_blocked = set(cars.lane[(cars.s < cars.length + 3.0) & on_road].tolist())
    j_next, dist_next = _ego_next_connector(state)
    if j_next >= 0 and state.ego_granted != j_next and dist_next < traffic_lib.REQUEST_DISTANCE:
        requests.append(
            (max(dist_next, 0.0) / max(float(state.ego.v), 1.0), -1, route_lanes[j_next])
        )
    ego_lane_index = _ego_route_lane(state)
    ego_lane_now = route_lanes[ego_lane_index]
    ego_lane_s = state.route_s - st.route_lane_start_list[ego_lane_index]
    if not table.is_connector[ego_lane_now] and ego_lane_s < vp.length + 3.0:
        exit_blocked.add(int(ego_lane_now))
    grants = traffic_lib.grant_right_of_way(table, town, requests, holders, exit_blocked)
    ego_granted = state.ego_granted
    if -1 in grants:
        ego_granted = j_next
        grants = {k: v for k, v in grants.items() if k != -1}

    # --- traffic cars (see the ego and crossing pedestrians) ---
    car_gap, car_v_lead, car_k, _, _ = _leaders(state, with_ego=False)
    new_cars = traffic_lib.advance_cars(
        table, cars, car_gap, car_v_lead, car_k, grants, dt, rng_cars
    )

    # --- pedestrians (see all vehicles) ---
    ego_x, ego_y = _ego_centre_xy(state)
    cx, cy, cyaw = traffic_lib.car_poses(table, cars)
    c = len(cars)
    veh_xy = np.empty((c + 1, 2))
    veh_xy[:c, 0] = cx
    veh_xy[:c, 1] = cy
    veh_xy[c] = ego_x, ego_y
    veh_yaw = np.concatenate([cyaw, [float(state.ego.yaw)]])
    veh_v = np.concatenate([cars.v, [float(state.ego.v)]])
    new_peds = traffic_lib.step_pedestrians(
        town, peds, veh_xy, veh_yaw, veh_v, dt, _step_rng(st, state.step_index, 2),
        cross_rate=st.config.pedestrian_cross_rate,
    )

    # --- ego ---
    ego = vehicle_lib.step_one(state.ego, control.steer, control.accel, dt, vp)
    accel = (float(ego.v) - float(state.ego.v)) / dt
    # The new route_s, and the projection the next state will be asked for (around route_s).
    (route_s, _, _, _), next_projection = routing.project_and_reproject(
        st.route.points,
        st.route.heading,
        st.route.s,
        np.array([ego.x, ego.y]),
        s_hint=state.route_s,
    )
    # Release the ego's junction once it is a few metres past the connector.
    if ego_granted >= 0:
        end_s = (
            st.route_lane_start_list[ego_granted + 1]
            if ego_granted + 1 < len(route_lanes)
            else st.route.length
        )
        if route_s - end_s > traffic_lib.RELEASE_DISTANCE:
            ego_granted = -1
    new_state = frozen.replace(
        state,
        step_index=state.step_index + 1,
        time=state.time + dt,
        ego=ego,
        ego_accel=accel,
        ego_steer=min(max(float(control.steer), -vp.max_steer), vp.max_steer),
        route_s=route_s,
        cars=new_cars,
        pedestrians=new_peds,
        ego_granted=ego_granted,
        gnss=gnss_lib.step_gnss(
            state.gnss, dt, _step_rng(st, state.step_index, 5), st.config.sensors.gnss
        ),
    )
    new_state._derived["projection"] = next_projection
    return new_state


def _route_curvature_fn(route: routing.Route):
    return lambda s: np.interp(s, route.s, route.curvature)


def ego_perception(state: WorldState) -> tuple[float, float, float]:
    """What the expert sees: (leader gap m, leader speed m/s, stop gap m) along its route.

    The leader is the nearest car or crossing pedestrian within the corridor of the route ahead;
    gaps are from the ego's front bumper; the stop gap is to the next stop line where the ego has
    no right of way yet, or to the route end.
    """
    st = state.static
    vp = st.config.vehicle
    front = vp.length - vp.rear_overhang
    _, _, _, gap, v_lead = _leaders(state, with_ego=True)
    stop = st.route.length - (state.route_s + front)
    j_next, dist_next = _ego_next_connector(state)
    if j_next >= 0 and state.ego_granted != j_next:
        stop = min(stop, dist_next)
    return gap, v_lead, float(stop)


def expert_control(
    state: WorldState, lateral_offset: float = 0.0
) -> tuple[expert_lib.Control, WorldState]:
    """The expert's control for this instant and the state with its updated memory.

    ``lateral_offset``: metres (> 0: left) by which the lane centre the expert steers for is
    moved (recordings with lateral perturbations, ``sim.drive.ActionNoise.lateral``).
    """
    st = state.static
    route = st.route
    _, lateral, hd, _ = _ego_projection(state)
    lateral = lateral - lateral_offset
    heading_error = float((state.ego.yaw - hd + np.pi) % (2 * np.pi) - np.pi)
    d = _EXPERT_AHEAD_D
    ahead_k = np.interp(np.minimum(state.route_s + d, route.length), route.s, route.curvature)
    gap, v_lead, stop = ego_perception(state)
    control, memory = expert_lib.act(
        st.driver,
        state.expert,
        state.ego,
        st.config.vehicle,
        state.route_s,
        lateral,
        heading_error,
        _route_curvature_fn(route),
        ahead_k,
        d,
        gap,
        v_lead,
        stop,
        st.config.dt,
        _step_rng(st, state.step_index, 3),
    )
    new_state = frozen.replace(state, expert=memory)
    new_state._derived.update(state._derived)  # derived from the unchanged ego and route_s
    return control, new_state


def scene(state: WorldState) -> scene_lib.Scene:
    """What the ego's sensors see: the town's ground, buildings, parked cars, traffic cars and
    pedestrians (the ego's own body is not included)."""
    st = state.static
    town = st.town
    car_b = traffic_lib.car_boxes(st.table, state.cars)
    ped_b, ped_c = traffic_lib.pedestrian_boxes(town, state.pedestrians)
    boxes = np.concatenate([town.static_boxes, car_b, ped_b])
    colors = np.concatenate([town.static_colors, state.cars.color, ped_c]).astype(np.uint8)
    kinds = np.concatenate([town.static_kinds, traffic_lib.kinds(len(car_b), len(ped_b))]).astype(
        np.int32
    )
    return scene_lib.Scene(ground=town.ground, boxes=boxes, colors=colors, kinds=kinds)


def ego_box(state: WorldState) -> np.ndarray:
    """(7,) the ego body box in Scene form."""
    return vehicle_lib.body_box(state.ego, state.static.config.vehicle)


def boxes_overlap(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Which ground footprints of ``boxes`` (N, 7) overlap that of ``box`` (7,): separating
    axis test on oriented rectangles. Returns (N,) bool."""
    if len(boxes) == 0:
        return np.zeros(0, bool)
    return kernels.footprints_overlap(
        np.asarray(box, np.float64), np.ascontiguousarray(boxes, np.float64)
    )


def collided(state: WorldState) -> bool:
    """True when the ego body overlaps a building, parked car, traffic car or pedestrian."""
    return len(collision_kinds(state)) > 0


def collision_kinds(state: WorldState) -> np.ndarray:
    """(K,) int32 ``scene.KIND_*`` of every box the ego body overlaps now (empty: no
    collision), in scene order (buildings and parked cars, traffic cars, pedestrians)."""
    return collisions(state).kinds


@dataclasses.dataclass(frozen=True)
class Collisions:
    """What the ego body overlaps now, in scene order (buildings and parked cars, traffic
    cars, pedestrians): ``boxes`` (K, 7) in Scene form, ``kinds`` (K,) int32 ``scene.KIND_*``,
    ``speeds`` (K,) m/s along each box's heading (0 for buildings and parked cars)."""

    boxes: np.ndarray
    kinds: np.ndarray
    speeds: np.ndarray


def collisions(state: WorldState) -> Collisions:
    """Every box the ego body overlaps now (none: a collision-free state)."""
    st = state.static
    town = st.town
    box = ego_box(state)
    bx, by = box[0], box[1]
    ego_diag = st.ego_box_diagonal
    # Bounding-circle prefilter per group; only boxes within reach get the exact overlap test
    # (the static reaches are computed once per world).
    near_static = np.hypot(st.static_box_x - bx, st.static_box_y - by) < st.static_box_reach
    cars = state.cars
    cx, cy, cyaw = traffic_lib.car_poses(st.table, cars)
    near_car = np.hypot(cx - bx, cy - by) < 0.5 * (np.hypot(cars.length, cars.width) + ego_diag)
    px, py, pyaw = traffic_lib.pedestrian_poses(town, state.pedestrians)
    near_ped = np.hypot(px - bx, py - by) < 0.5 * (_PEDESTRIAN_DIAGONAL + ego_diag)
    if not (near_static.any() or near_car.any() or near_ped.any()):
        return Collisions(np.zeros((0, 7)), np.zeros(0, np.int32), np.zeros(0))
    car_i = np.nonzero(near_car)[0]
    ped_i = np.nonzero(near_ped)[0]
    car_b = np.stack(
        [cx[car_i], cy[car_i], np.zeros(len(car_i)), cyaw[car_i], cars.length[car_i],
         cars.width[car_i], cars.height[car_i]], 1
    )  # traffic.car_boxes of the near cars
    ped_b = traffic_lib.pedestrian_boxes(town, state.pedestrians)[0][ped_i]
    near_boxes = np.concatenate([town.static_boxes[near_static], car_b, ped_b])
    near_kinds = np.concatenate(
        [
            town.static_kinds[near_static].astype(np.int32),
            traffic_lib.kinds(len(car_i), len(ped_i)),
        ]
    )
    near_speeds = np.concatenate(
        [
            np.zeros(int(near_static.sum())),
            np.asarray(cars.v, float)[car_i],
            np.asarray(state.pedestrians.speed, float)[ped_i],
        ]
    )
    hit = boxes_overlap(box, near_boxes)
    return Collisions(near_boxes[hit], near_kinds[hit].astype(np.int32), near_speeds[hit])


def ego_in_junction(state: WorldState) -> tuple[bool, bool]:
    """(whether the ego's route position is on a junction connector, whether it holds that
    connector's right of way)."""
    i = _ego_route_lane(state)
    if i < 0:
        return False, False
    on_connector = bool(state.static.table.is_connector[state.static.route.lanes[i]])
    return on_connector, on_connector and state.ego_granted == i


def measure(state: WorldState) -> dict:
    """The ego's cheap sensors without rendering: ``speed`` m/s (wheel odometry), ``imu_yaw``
    rad and ``gps`` (2,) m (the same correlated errors as :func:`observe`, its own white-noise
    draw), ``time`` s. Deterministic given the seed and the step. (The accelerometer,
    :func:`imu_acceleration`, is read where a plan is made: :func:`observe`.)"""
    st = state.static
    rng = _step_rng(st, state.step_index, 6)
    reading = gnss_lib.read_gnss(state.gnss, state.ego_pose, rng, st.config.sensors.gnss)
    return {
        "speed": float(state.ego.v),
        "imu_yaw": reading.yaw,
        "gps": reading.position,
        "time": state.time,
    }


def imu_acceleration(state: WorldState) -> np.ndarray:
    """(2,) the IMU accelerometer's reading now, ego frame (forward, left), m/s^2: the
    acceleration and the centripetal v^2 tan(steer) / L of the last step (``sim.imu``) plus
    the world's constant bias and white noise (its own stream, so reading it changes no other
    draw). Deterministic given the seed and the step."""
    st = state.static
    truth = imu_lib.true_acceleration(state.ego.v, state.ego_accel, state.ego_steer,
                                      st.config.vehicle.wheelbase)
    return imu_lib.read_accelerometer(truth, st.imu_accel_bias,
                                      _step_rng(st, state.step_index, _IMU_TAG),
                                      st.config.sensors.imu)


def route_projection(state: WorldState) -> tuple[float, float, float, int]:
    """The rear axle projected onto the route: (arc length s m, lateral offset m (left +),
    the route's heading there rad, segment index)."""
    return _ego_projection(state)


def route_offset(state: WorldState) -> float:
    """Signed lateral offset of the rear axle from the route's lane centre, metres (left +)."""
    return _ego_projection(state)[1]


def gnss_error_ego(state: WorldState) -> np.ndarray:
    """(2,) the GPS's correlated position error now (measured minus true, without the
    per-reading white noise) in the ego frame: (forward, left) metres. Ground truth for
    diagnosis: the route map is cropped this far from where the car is."""
    error = np.asarray(state.gnss.position_error, np.float64)
    return geometry.rotation_2d(float(state.ego.yaw)).T @ error


def gnss_error_track(state: WorldState, steps: int, dt: float | None = None) -> np.ndarray:
    """(steps + 1, 2) the GPS's correlated position error (world frame, metres) now and after
    each of the next ``steps`` steps of ``dt`` seconds (default ``config.dt``), exactly as
    :func:`step` evolves it. The error has its own random stream, so it does not depend on
    how anything drives: a finished episode's errors come back from its initial world."""
    if steps < 0:
        raise ValueError(f"steps: expected >= 0, got {steps}")
    st = state.static
    dt = st.config.dt if dt is None else dt
    errors = np.empty((steps + 1, 2))
    gnss = state.gnss
    errors[0] = gnss.position_error
    for k in range(steps):
        gnss = gnss_lib.step_gnss(gnss, dt, _step_rng(st, state.step_index + k, 5),
                                  st.config.sensors.gnss)
        errors[k + 1] = gnss.position_error
    return errors


def lane_departure(state: WorldState) -> bool:
    """True when the ego is more than ``LANE_DEPARTURE_OFFSET`` from its lane centre."""
    return abs(route_offset(state)) > LANE_DEPARTURE_OFFSET


def route_completed(state: WorldState) -> bool:
    """True when the ego is within ``ROUTE_END_MARGIN`` metres of its route end."""
    return state.route_s >= state.static.route.length - ROUTE_END_MARGIN


def route_raster(town: town_lib.Town, route: routing.Route) -> route_map_lib.RouteRaster:
    """The offline raster of a planned route over the town's roads (docs/conventions.md, "Route
    map"), covering
    the town's ground texture."""
    g = town.ground
    h, w = g.image.shape[:2]
    x0, y0 = g.origin
    bounds = (x0, y0, x0 + (w - 1) * g.resolution, y0 + (h - 1) * g.resolution)
    roads = tuple(town.nodes[[a, b]] for a, b in town.links)
    return route_map_lib.route_raster(
        route.points, bounds=bounds, roads=roads, road_width=2 * town.config.lane_width
    )


# Where the oracle intention rejoins the lane centre, metres ahead along the route: about the
# distance over which the expert steers back from an offset.
ORACLE_JOIN_DISTANCE = 8.0


def route_intention(state: WorldState, join: float = ORACLE_JOIN_DISTANCE) -> np.ndarray:
    """The intention an ideal perception would draw now: the route's lane centre from ``join``
    metres ahead of the ego's projection onto the route, joined by a straight segment to the
    ego, the first ``intention_length`` metres rendered as I_gt is (255 on the band, 0
    elsewhere, the camera's (H, W) uint8). Privileged (it reads the true pose): for oracle
    ablations, never for a driving policy under test."""
    if not join >= 0:
        raise ValueError(f"route_intention: join must be >= 0 metres, got {join}")
    st = state.static
    rig = st.config.sensors
    route = st.route
    s_now = _ego_projection(state)[0]
    ahead = (route.s >= s_now + join) & (route.s <= s_now + join + rig.intention_length)
    points = np.concatenate([np.array([[state.ego.x, state.ego.y]]), route.points[ahead]])
    path = intention.path_ahead(points, state.ego_pose, rig.intention_length)
    return intention.intention_mask(path, rig.camera, length=rig.intention_length)


def observe_with_intention(state: WorldState) -> dict:
    """:func:`observe` plus ``intention``: :func:`route_intention` (privileged)."""
    return {**observe(state), "intention": route_intention(state)}


def observe(state: WorldState) -> dict:
    """What the ego's sensors read now (deterministic given the world seed).

    Returns a dict: ``camera`` (H, W, 3) uint8 RGB; ``lidar`` (N, 4) float32 ego-frame
    (x, y, z, intensity); ``gps`` (2,) noisy world position, m; ``imu_yaw`` noisy yaw, rad;
    ``imu_accel`` (2,) noisy ego-frame acceleration (forward, left), m/s^2; ``route_map``
    (H, W, 3) uint8 R cropped with the noisy GPS / yaw; ``speed`` m/s;
    ``time`` s; ``command`` the route command at the ego (``routing.COMMAND_*``); and
    ``true_pose`` (3,) for evaluation only (a driving policy must not use it).
    """
    st = state.static
    rig = st.config.sensors
    sc = scene(state)
    pose = state.ego_pose
    rng = _step_rng(st, state.step_index, 4)
    image = camera_lib.render_camera(sc, pose, rig.camera, lighting=st.lighting)
    points = lidar_lib.cast_lidar(sc, pose, rng, config=rig.lidar)
    reading = gnss_lib.read_gnss(state.gnss, pose, rng, rig.gnss)
    route_img = route_map_lib.crop_route_map(st.route_raster, reading.position, reading.yaw)
    i = min(int(np.searchsorted(st.route.s, state.route_s)), len(st.route.s) - 1)
    return {
        "camera": image,
        "lidar": points.astype(np.float32),
        "gps": reading.position,
        "imu_yaw": reading.yaw,
        "imu_accel": imu_acceleration(state),
        "route_map": route_img,
        "speed": float(state.ego.v),
        "time": state.time,
        "command": int(st.route.commands[i]),
        "true_pose": pose,
    }
