"""Recording expert drives at 10 Hz, and turning each recorded frame into sensor readings and
labels.

:func:`record_drive` runs the expert in a world and keeps what a dataset needs: true poses,
speeds, accelerations (longitudinal and world-frame vectors), the route command and every
moving box at every frame. Given an :class:`ActionNoise` it perturbs the commands the expert
executes in short seeded episodes (:func:`noise_schedule`; noise injection in the manner of
CARLA's data collection and DART) while the expert keeps driving, or holds its steering off
for a while (drift episodes), so the recording shows it recovering from off-centre, off-heading
and off-speed states that clean drives never reach.

:func:`frame_sensors` renders a frame's camera image and LiDAR sweep, the ground-truth
intention mask (the next 30 m actually driven, projected into the camera) and the potential
map C built from them (IPM of the mask plus LiDAR obstacles).
:func:`frame_labels` cuts the 3 s trajectory label of a frame (``cict_jax.labels``) and applies
the causal-stop relabelling against that frame's potential map (``cict_jax.relabel``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cict_jax import intention, labels, relabel
from cict_jax import potential_map as pm
from cict_jax import route_map as route_map_lib
from cict_jax.sim import camera as camera_lib
from cict_jax.sim import expert as expert_lib
from cict_jax.sim import gnss as gnss_lib
from cict_jax.sim import lidar as lidar_lib
from cict_jax.sim import rollout as rollout_lib
from cict_jax.sim import routing
from cict_jax.sim import scene as scene_lib
from cict_jax.sim import town as town_lib
from cict_jax.sim import world as world_lib

NOISE_SEED_TAG = 29  # keeps the noise draws apart from the world's own generators


@dataclasses.dataclass(frozen=True)
class ActionNoise:
    """Perturbation episodes added to the commands the expert executes.

    Episodes are separated by a pause drawn from ``gap`` and last a time drawn from
    ``duration``; each one adds a triangular offset (zero at its ends, largest halfway) to the
    steering angle and, with probability ``accel_probability``, one of random sign to the
    acceleration. The expert itself never sees the offsets (its memory holds its own command),
    so it reacts to the state the noise produced, which is what the recording must show.

    Attributes:
      gap: (min, max) seconds from the start of the recording or the end of an episode to
        the start of the next one.
      duration: (min, max) seconds an episode lasts.
      steer: (min, max) peak |steering offset|, rad (sign random); (0, 0) disables it.
      accel: (min, max) peak |acceleration offset|, m/s^2 (sign random: throttle or brake).
      accel_probability: probability that an episode also perturbs the acceleration.
      lateral: (min, max) peak |offset| of the lane centre the expert steers for, m (sign
        random); (0, 0) disables it. The offset grows linearly over the episode and is
        released at its end, so the first clean frames after it start up to that far from the
        lane centre: the recoveries a drifting policy needs, which steering offsets alone do
        not reach (the expert counters them within a fraction of a metre). Drawn from a
        stream of its own, so the other draws do not depend on it.
      min_speed: m/s; below it no offset is applied (a car waiting at a stop line or behind a
        queue is not pushed into it).
      drift: (min, max) |steering offset| of drift episodes, rad (sign random); (0, 0)
        disables them. Over a drift episode the executed steering is held at the expert's
        command of the episode's first step plus that constant offset, in place of the
        episode's steering and lane-centre offsets: the expert does not counter it, so the car
        turns steadily away from its path (at about v * offset / wheelbase rad/s) and is
        released with a heading error and a lateral offset that both grow with the episode's
        length. These are the states of a policy that leaves a turn a few degrees off the road
        and drives on straight; the steering and lane-centre offsets, which the expert counters
        as they come, do not reach them. Drawn from a stream of its own.
      drift_probability: probability that an episode is a drift episode (when ``drift`` is
        enabled).
      drift_release_offset: m; a drift episode ends early once the car is this far from its
        lane centre (the rest of the episode is driven clean), so drifts release the car
        metres off rather than into the kerb.
    """

    gap: tuple[float, float] = (5.0, 15.0)
    duration: tuple[float, float] = (0.5, 1.5)
    steer: tuple[float, float] = (0.04, 0.1)
    accel: tuple[float, float] = (0.5, 1.5)
    accel_probability: float = 0.5
    min_speed: float = 2.0
    lateral: tuple[float, float] = (0.0, 0.0)
    drift: tuple[float, float] = (0.0, 0.0)
    drift_probability: float = 0.5
    drift_release_offset: float = 2.5

    def __post_init__(self) -> None:
        for name in ("gap", "duration", "steer", "accel", "lateral", "drift"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ValueError(
                    f"ActionNoise.{name}: expected (min, max) with 0 <= min <= max, got "
                    f"{getattr(self, name)!r}"
                )
        if not self.gap[0] > 0 or not self.duration[0] > 0:
            raise ValueError(
                f"ActionNoise: gap and duration need a minimum > 0 seconds, got gap={self.gap!r}"
                f", duration={self.duration!r}"
            )
        for name in ("accel_probability", "drift_probability"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(
                    f"ActionNoise.{name}: expected in [0, 1], got {getattr(self, name)}"
                )
        if self.min_speed < 0:
            raise ValueError(f"ActionNoise.min_speed: expected >= 0 m/s, got {self.min_speed}")
        if not self.drift_release_offset > 0:
            raise ValueError(
                f"ActionNoise.drift_release_offset: expected > 0 m, got {self.drift_release_offset}"
            )


@dataclasses.dataclass(frozen=True)
class NoiseSchedule:
    """The perturbation episodes of one drive (E episodes, in time order, not overlapping).

    Attributes:
      starts: (E,) seconds since the start of the recording.
      durations: (E,) seconds.
      steer: (E,) signed peak steering offsets, rad.
      accel: (E,) signed peak acceleration offsets, m/s^2 (0: steering only).
      lateral: (E,) signed peak lane-centre offsets, m (> 0: left); None: none.
      drift: (E,) signed held steering offsets of drift episodes, rad (0: not a drift
        episode); None: none.
    """

    starts: np.ndarray
    durations: np.ndarray
    steer: np.ndarray
    accel: np.ndarray
    lateral: np.ndarray | None = None
    drift: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.starts)

    def episode(self, t: float) -> int:
        """Index of the episode under way at ``t`` seconds since the start of the recording,
        -1 between episodes."""
        i = int(np.searchsorted(self.starts, t, side="right")) - 1
        if i < 0 or t >= self.starts[i] + self.durations[i]:
            return -1
        return i

    def offsets(self, t: float) -> tuple[float, float, bool]:
        """(steering offset rad, acceleration offset m/s^2, inside an episode) at ``t``
        seconds since the start of the recording; (0, 0, False) between episodes."""
        i = self.episode(t)
        if i < 0:
            return 0.0, 0.0, False
        u = (t - self.starts[i]) / self.durations[i]
        ramp = 1.0 - abs(2.0 * u - 1.0)
        return float(self.steer[i] * ramp), float(self.accel[i] * ramp), True

    def lateral_offset(self, t: float) -> float:
        """The lane-centre offset (m) the expert steers for at ``t`` seconds since the start of
        the recording: rising linearly from 0 over an episode, 0 at and after its end."""
        i = self.episode(t)
        if self.lateral is None or i < 0:
            return 0.0
        return float(self.lateral[i] * (t - self.starts[i]) / self.durations[i])

    def drift_offset(self, t: float) -> float:
        """The held steering offset (rad) of the drift episode under way at ``t`` seconds
        since the start of the recording; 0 outside drift episodes."""
        i = self.episode(t)
        if self.drift is None or i < 0:
            return 0.0
        return float(self.drift[i])


def noise_schedule(noise: ActionNoise, seed: int, length: float) -> NoiseSchedule:
    """The episodes of a recording of ``length`` seconds, drawn from ``seed`` alone (the same
    seed gives the same schedule). Every episode starts before ``length``."""
    if not length >= 0:
        raise ValueError(f"noise_schedule: length must be >= 0 seconds, got {length}")
    rng = np.random.default_rng([int(seed), NOISE_SEED_TAG])
    lateral_rng = np.random.default_rng([int(seed), NOISE_SEED_TAG, 1])
    drift_rng = np.random.default_rng([int(seed), NOISE_SEED_TAG, 2])
    with_drift = noise.drift[1] > 0
    rows = []
    t = 0.0
    while True:
        # Every draw is made for every episode, so one setting does not shift the others.
        gap, duration = rng.uniform(*noise.gap), rng.uniform(*noise.duration)
        steer = rng.choice([-1.0, 1.0]) * rng.uniform(*noise.steer)
        accel = rng.choice([-1.0, 1.0]) * rng.uniform(*noise.accel)
        with_accel = rng.random() < noise.accel_probability
        lateral = lateral_rng.choice([-1.0, 1.0]) * lateral_rng.uniform(*noise.lateral)
        drift = drift_rng.choice([-1.0, 1.0]) * drift_rng.uniform(*noise.drift)
        is_drift = drift_rng.random() < noise.drift_probability
        t += gap
        if t >= length:
            break
        if with_drift and is_drift:
            steer, lateral = 0.0, 0.0
        else:
            drift = 0.0
        rows.append((t, duration, steer, accel if with_accel else 0.0, lateral, drift))
        t += duration
    table = np.array(rows, np.float64).reshape(-1, 6)
    return NoiseSchedule(
        starts=table[:, 0], durations=table[:, 1], steer=table[:, 2], accel=table[:, 3],
        lateral=table[:, 4] if noise.lateral[1] > 0 else None,
        drift=table[:, 5] if with_drift else None,
    )


def perturb_control(
    control: expert_lib.Control,
    schedule: NoiseSchedule,
    t: float,
    speed: float,
    noise: ActionNoise,
    held_steer: float | None = None,
) -> tuple[expert_lib.Control, float, float, bool]:
    """The command executed at ``t`` seconds into the recording when the expert commands
    ``control`` at ``speed`` m/s.

    Returns (executed control, steering offset rad, acceleration offset m/s^2, perturbed);
    the steering offset is executed minus commanded steering. Below ``noise.min_speed`` nothing
    is added and the step does not count as perturbed; a throttle offset is dropped while the
    expert brakes (the noise never cancels its braking). In a drift episode the executed
    steering is ``held_steer`` (the expert's command at the episode's first perturbed step;
    None: this step is that one) plus the episode's drift offset.
    """
    steer, accel, active = schedule.offsets(t)
    if not active or speed < noise.min_speed:
        return control, 0.0, 0.0, False
    if accel > 0 and control.accel < 0:
        accel = 0.0
    drift = schedule.drift_offset(t)
    if drift != 0.0:
        held = control.steer if held_steer is None else held_steer
        steer = held + drift - control.steer
    executed = expert_lib.Control(steer=control.steer + steer, accel=control.accel + accel)
    return executed, steer, accel, True


def label_overlaps_perturbation(perturbed: np.ndarray, horizon_frames: int) -> np.ndarray:
    """(T,) bool: True where frame i's label window, frames i .. i + ``horizon_frames``, holds
    a perturbed command (``perturbed[j]`` is the command over the step after frame j: it moves
    frames j + 1 on and sets the velocity and acceleration of frame j)."""
    perturbed = np.asarray(perturbed, bool)
    if perturbed.ndim != 1:
        raise ValueError(f"perturbed: expected shape (T,), got {perturbed.shape}")
    if horizon_frames < 0:
        raise ValueError(f"horizon_frames: expected >= 0, got {horizon_frames}")
    counts = np.concatenate([[0], np.cumsum(perturbed)])
    idx = np.arange(len(perturbed))
    hi = np.minimum(idx + horizon_frames + 1, len(perturbed))
    return counts[hi] - counts[idx] > 0


def seconds_since_perturbation(times: np.ndarray, perturbed: np.ndarray) -> np.ndarray:
    """(T,) seconds from the end of the last perturbation episode (the first frame driven clean
    again) to each frame; -1 before any perturbation and on perturbed frames."""
    times = np.asarray(times, np.float64)
    perturbed = np.asarray(perturbed, bool)
    if times.shape != perturbed.shape or times.ndim != 1:
        raise ValueError(
            f"times and perturbed: expected equal shapes (T,), got {times.shape} and "
            f"{perturbed.shape}"
        )
    out = np.full(len(times), -1.0)
    end = None
    for i in range(len(times)):
        if perturbed[i]:
            end = None
            continue
        if end is None and i > 0 and perturbed[i - 1]:
            end = times[i]
        if end is not None:
            out[i] = times[i] - end
    return out


@dataclasses.dataclass(frozen=True)
class DriveLog:
    """One recorded expert drive (T frames, ``dt`` apart).

    Attributes:
      town, route, seed, density, driver: where and how it was driven.
      times: (T,) seconds since the start.
      poses: (T, 3) true rear-axle (x, y, yaw), world metres / radians.
      speeds: (T,) m/s.
      accel: (T,) longitudinal acceleration over the step after each frame, m/s^2.
      steer: (T,) steering angle over the step after each frame, rad.
      velocities: (T, 2) world-frame velocity, m/s.
      accelerations: (T, 2) world-frame acceleration (longitudinal + centripetal), m/s^2.
      route_s: (T,) progress along the route, m.
      commands: (T,) int route command (``routing.COMMAND_*``) at each frame.
      dynamic_boxes: (T, D, 7) traffic cars and pedestrians at each frame (Scene form).
      dynamic_colors: (D, 3) uint8; dynamic_kinds: (D,) int32.
      collisions, lane_departures, emergencies: counts over the drive (0 for a clean drive).
      perturbed: (T,) bool, True where the command executed over the step after the frame
        carried an action-noise offset or a lane-centre offset, or ended in a collision (all
        False for a drive without noise).
      steer_offset: (T,) rad and accel_offset: (T,) m/s^2, the offsets added to the expert's
        command over the step after each frame (executed = expert + offset, before the
        vehicle's limits); zeros without noise.
      expert_rollouts: (T, K, 8) or None: per frame, the expert taking over from the car there
        and driving on (``sim.rollout``: columns ``rollout.TRACK_COLUMNS``, world frame, one
        row per world step, NaN past a collision that ended it early). Where present the
        frames' labels are these rollouts, not the recorded future (on-policy relabelling).
    """

    town: town_lib.Town
    route: routing.Route
    seed: int
    density: str
    driver: expert_lib.DriverParams
    times: np.ndarray
    poses: np.ndarray
    speeds: np.ndarray
    accel: np.ndarray
    steer: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    route_s: np.ndarray
    commands: np.ndarray
    dynamic_boxes: np.ndarray
    dynamic_colors: np.ndarray
    dynamic_kinds: np.ndarray
    collisions: int
    lane_departures: int
    emergencies: int
    perturbed: np.ndarray | None = None
    steer_offset: np.ndarray | None = None
    accel_offset: np.ndarray | None = None
    expert_rollouts: np.ndarray | None = None

    def __post_init__(self) -> None:
        # A log made without noise reads as one whose commands were never perturbed.
        n = len(self.times)
        if self.expert_rollouts is not None:
            rollouts = np.asarray(self.expert_rollouts, np.float64)
            width = len(rollout_lib.TRACK_COLUMNS)
            if rollouts.ndim != 3 or rollouts.shape[0] != n or rollouts.shape[2] != width:
                raise ValueError(
                    f"DriveLog.expert_rollouts: expected shape ({n}, K, {width}), got "
                    f"{rollouts.shape}"
                )
            object.__setattr__(self, "expert_rollouts", rollouts)
        for name, dtype in (
            ("perturbed", np.bool_),
            ("steer_offset", np.float64),
            ("accel_offset", np.float64),
        ):
            value = getattr(self, name)
            value = np.zeros(n, dtype) if value is None else np.asarray(value, dtype)
            if value.shape != (n,):
                raise ValueError(f"DriveLog.{name}: expected shape ({n},), got {value.shape}")
            object.__setattr__(self, name, value)

    def __len__(self) -> int:
        return len(self.times)

    def seconds_since_perturbation(self) -> np.ndarray:
        """(T,) seconds from the end of the last perturbation episode to each frame (0 at the
        first frame driven clean again), -1 where no perturbation has happened yet or the
        frame itself is perturbed."""
        return seconds_since_perturbation(self.times, self.perturbed)

    def future_path_world(self, index: int, length: float) -> np.ndarray:
        """The path driven from frame ``index`` on, (M, 2) world metres, at least ``length``
        metres long where the route allows: the recorded positions, continued along the
        route's lane centre beyond the end of the recording (where the expert would drive)."""
        xy = self.poses[index:, :2]
        seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        driven = float(seg.sum())
        if driven >= length:
            return xy
        route = self.route
        s_end = self.route_s[-1]
        more = (route.s > s_end + 0.25) & (route.s <= s_end + (length - driven) + 1.0)
        return np.concatenate([xy, route.points[more]])

    def expert_path_world(self, index: int, length: float) -> np.ndarray:
        """The path the expert drives from frame ``index`` on, (M, 2) world metres, at least
        ``length`` metres long where the route allows: for an on-policy log, where another
        driver made the recording, the drawn intention must be the expert's, not the driven
        future (which drifts where the learner drifted).

        With ``expert_rollouts``: that frame's rollout, then the route's lane centre beyond
        the rollout's end. Without: the recorded positions up to the first frame whose
        command was not the expert's (``perturbed``), then the route's lane centre beyond it.
        """
        route = self.route
        if self.expert_rollouts is not None:
            track = self.expert_rollouts[index]
            xy = track[np.isfinite(track[:, 0]), 1:3]
        else:
            flagged = np.flatnonzero(self.perturbed[index:])
            end = index + (int(flagged[0]) if len(flagged) else len(self) - index)
            xy = self.poses[index : max(end, index) + 1, :2]
        driven = float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())
        # Where the path's end lies along the route: the nearest lane-centre point at or
        # after the frame's progress, within the distance driven plus a margin.
        s0 = self.route_s[index]
        window = np.flatnonzero((route.s >= s0 - 2.0) & (route.s <= s0 + driven + 10.0))
        if not len(window):
            return xy
        nearest = window[np.argmin(np.linalg.norm(route.points[window] - xy[-1], axis=1))]
        s_end = route.s[nearest]
        more = (route.s > s_end + 0.25) & (route.s <= s_end + max(length - driven, 0.0) + 1.0)
        return np.concatenate([xy, route.points[more]])

    def scene(self, index: int) -> scene_lib.Scene:
        """The Scene of frame ``index`` (static town boxes plus that frame's moving boxes)."""
        town = self.town
        return scene_lib.Scene(
            ground=town.ground,
            boxes=np.concatenate([town.static_boxes, self.dynamic_boxes[index]]),
            colors=np.concatenate([town.static_colors, self.dynamic_colors]),
            kinds=np.concatenate([town.static_kinds, self.dynamic_kinds]),
        )


def record_drive(
    town: town_lib.Town,
    seed: int,
    num_frames: int,
    config: world_lib.WorldConfig | None = None,
    *,
    warmup_frames: int = 0,
    noise: ActionNoise | None = None,
) -> DriveLog:
    """Drives the expert for ``num_frames`` frames (or until its route ends) and records it.

    Args:
      town: the town.
      seed: the world seed (route, driver, traffic).
      num_frames: frames to record, ``config.dt`` apart (10 Hz by default).
      config: world settings.
      warmup_frames: steps driven before recording starts, so that the ego is under way and
        the traffic has left its random initial placement (times still count from the reset).
      noise: action noise over the recording (not the warm-up): the schedule is drawn from
        ``seed`` (:func:`noise_schedule`), so the drive stays deterministic given its seed.
        None records the clean expert.
    Returns:
      The :class:`DriveLog` (fewer frames when the route was completed earlier).
    """
    if num_frames < 1:
        raise ValueError(f"record_drive: num_frames must be >= 1, got {num_frames}")
    if warmup_frames < 0:
        raise ValueError(f"record_drive: warmup_frames must be >= 0, got {warmup_frames}")
    config = config or world_lib.WorldConfig()
    state = world_lib.reset(town, seed, config)
    for _ in range(warmup_frames):
        control, state = world_lib.expert_control(state)
        state = world_lib.step(state, control)
    schedule = None if noise is None else noise_schedule(noise, seed, num_frames * config.dt)
    record_start = state.time
    rec = {k: [] for k in ("t", "pose", "v", "a", "steer", "s", "boxes", "noise")}
    held: tuple[int, float] | None = None  # (drift episode, the expert's steering it holds)
    released = -1  # the drift episode last ended early (by drift_release_offset)
    collisions = departures = 0
    for _ in range(num_frames):
        sc = world_lib.scene(state)
        rec["t"].append(state.time)
        rec["pose"].append(state.ego_pose)
        rec["v"].append(float(state.ego.v))
        rec["s"].append(state.route_s)
        rec["boxes"].append(sc.boxes[len(town.static_boxes) :])
        lateral_offset = 0.0
        if schedule is not None and float(state.ego.v) >= noise.min_speed:
            lateral_offset = schedule.lateral_offset(state.time - record_start)
        control, state = world_lib.expert_control(state, lateral_offset)
        if schedule is not None:
            t_rel = state.time - record_start
            episode = schedule.episode(t_rel)
            drifting = schedule.drift_offset(t_rel) != 0.0
            if drifting and abs(world_lib.route_offset(state)) >= noise.drift_release_offset:
                released = episode
            if episode == released:
                steer_off, accel_off, perturbed = 0.0, 0.0, False
            else:
                if not drifting or float(state.ego.v) < noise.min_speed:
                    held = None
                elif held is None or held[0] != episode:
                    held = (episode, control.steer)
                control, steer_off, accel_off, perturbed = perturb_control(
                    control, schedule, t_rel, float(state.ego.v), noise,
                    None if held is None else held[1],
                )
            rec["noise"].append((perturbed or lateral_offset != 0.0, steer_off, accel_off))
        state = world_lib.step(state, control)
        rec["a"].append(state.ego_accel)
        rec["steer"].append(state.ego_steer)
        collided = world_lib.collided(state)
        collisions += int(collided)
        if collided and schedule is not None:
            # A perturbed drive may push the car into something: no label may teach that.
            rec["noise"][-1] = (True,) + rec["noise"][-1][1:]
        departures += int(world_lib.lane_departure(state))
        if world_lib.route_completed(state):
            break
    noise_rec = np.array(rec["noise"], np.float64).reshape(-1, 3) if schedule is not None else None
    return drive_log_from_frames(
        state, rec, collisions=collisions, lane_departures=departures, noise=noise_rec
    )


def drive_log_from_frames(
    state: world_lib.WorldState,
    frames: dict,
    *,
    collisions: int,
    lane_departures: int,
    noise: np.ndarray | None = None,
    expert_rollouts: np.ndarray | None = None,
) -> DriveLog:
    """The :class:`DriveLog` of frames recorded from one world.

    Args:
      state: the world's last state (its town, route, driver, settings and traffic colours).
      frames: lists over the T frames: ``t`` seconds, ``pose`` (3,) true (x, y, yaw), ``v``
        m/s, ``s`` route progress m, ``boxes`` (D, 7) moving boxes, and ``a`` m/s^2 and
        ``steer`` rad applied over the step after each frame.
      collisions, lane_departures: counts over the drive.
      noise: (T, 3) per frame (perturbed flag, steering offset rad, acceleration offset m/s^2),
        or None for a clean expert drive.
      expert_rollouts: (T, K, 8) per frame, the expert's rollout from it (``DriveLog``).
    """
    st = state.static
    town, route, config = st.town, st.route, st.config
    lengths = {k: len(frames[k]) for k in ("t", "pose", "v", "s", "boxes", "a", "steer")}
    if len(set(lengths.values())) != 1 or not lengths["t"]:
        raise ValueError(f"drive_log_from_frames: expected T >= 1 of every field, got {lengths}")
    if noise is not None and np.shape(noise) != (lengths["t"], 3):
        raise ValueError(
            f"drive_log_from_frames: noise must be ({lengths['t']}, 3), got {np.shape(noise)}"
        )
    sc = world_lib.scene(state)
    poses = np.array(frames["pose"], np.float64)
    speeds = np.array(frames["v"], np.float64)
    accel = np.array(frames["a"], np.float64)
    steer = np.array(frames["steer"], np.float64)
    heading = np.stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])], -1)
    normal = np.stack([-heading[:, 1], heading[:, 0]], -1)
    kappa = np.tan(steer) / config.vehicle.wheelbase
    route_s = np.array(frames["s"], np.float64)
    cmd_idx = np.clip(np.searchsorted(route.s, route_s), 0, len(route.s) - 1)
    return DriveLog(
        town=town,
        route=route,
        seed=int(st.seed),
        density=config.density,
        driver=st.driver,
        times=np.array(frames["t"], np.float64),
        poses=poses,
        speeds=speeds,
        accel=accel,
        steer=steer,
        velocities=heading * speeds[:, None],
        accelerations=heading * accel[:, None] + normal * (speeds**2 * kappa)[:, None],
        route_s=route_s,
        commands=route.commands[cmd_idx],
        dynamic_boxes=np.array(frames["boxes"]),
        dynamic_colors=sc.colors[len(town.static_boxes) :],
        dynamic_kinds=sc.kinds[len(town.static_boxes) :],
        collisions=int(collisions),
        lane_departures=int(lane_departures),
        emergencies=state.expert.emergencies,
        perturbed=noise[:, 0] > 0 if noise is not None else None,
        steer_offset=noise[:, 1] if noise is not None else None,
        accel_offset=noise[:, 2] if noise is not None else None,
        expert_rollouts=expert_rollouts,
    )


SensorRig = world_lib.SensorRig


def frame_sensors(
    log: DriveLog,
    index: int,
    rig: SensorRig,
    rng: np.random.Generator,
    lighting: camera_lib.Lighting | None = None,
    *,
    on_policy: bool = False,
) -> dict[str, np.ndarray]:
    """Sensor readings and image-space labels of one recorded frame.

    Returns a dict with ``camera`` (H, W, 3) uint8 RGB, ``lidar`` (N, 4) float32 ego-frame
    (x, y, z, intensity), ``intention`` (H, W) uint8 I_gt (255 on the path band),
    ``potential_map`` (200, 400) uint8 C, ``path`` (M, 2) the next ``rig.intention_length``
    metres driven, ego frame (:meth:`DriveLog.future_path_world`; with ``on_policy``, for a
    log another driver made, the expert's path instead, :meth:`DriveLog.expert_path_world`).
    """
    sc = log.scene(index)
    pose = log.poses[index]
    image = camera_lib.render_camera(
        sc, pose, rig.camera, lighting=lighting or camera_lib.Lighting()
    )
    points = lidar_lib.cast_lidar(sc, pose, rng, config=rig.lidar)
    future = log.expert_path_world if on_policy else log.future_path_world
    path = intention.path_ahead(future(index, rig.intention_length), pose, rig.intention_length)
    mask = intention.intention_mask(path, rig.camera, length=rig.intention_length)
    cmap = pm.potential_map_from_sensors(mask, points, rig.camera, supersample=rig.ipm_supersample)
    return {
        "camera": image,
        "lidar": points.astype(np.float32),
        "intention": mask,
        "potential_map": cmap,
        "path": path,
    }


def frame_labels(
    log: DriveLog,
    index: int,
    potential_map: np.ndarray,
    *,
    horizon: float = labels.DEFAULT_HORIZON,
    num_times: int = labels.DEFAULT_NUM_TIMES,
) -> tuple[dict[str, np.ndarray], bool]:
    """The trajectory label of frame ``index`` in its ego frame, relabelled when the recorded
    future drives into an obstacle of ``potential_map`` (docs/conventions.md, "Relabelling").

    The future is the recorded drive's, or where the log holds ``expert_rollouts`` the
    expert's rollout from that frame (``valid`` False past its end).

    Returns (labels dict of ``times``, ``positions``, ``velocities``, ``accelerations``,
    ``valid``; relabelled flag).
    """
    if log.expert_rollouts is not None:
        track = log.expert_rollouts[index]
        track = track[np.isfinite(track[:, 0])]
        lab = labels.trajectory_labels(
            track[:, 0], track[:, 1:3], track[:, 3], 0, horizon=horizon, num_times=num_times,
            velocities=track[:, 4:6], accelerations=track[:, 6:8],
        )
    else:
        lab = labels.trajectory_labels(
            log.times,
            log.poses[:, :2],
            log.poses[:, 2],
            index,
            horizon=horizon,
            num_times=num_times,
            velocities=log.velocities,
            accelerations=log.accelerations,
        )
    return relabel.relabel_causal_stop(lab, potential_map)


def complete_rollouts(log: DriveLog, horizon: float = labels.DEFAULT_HORIZON) -> np.ndarray:
    """(T,) bool: the frames whose expert rollout reaches ``horizon`` seconds (all False for a
    log without rollouts)."""
    if log.expert_rollouts is None:
        return np.zeros(len(log), bool)
    ends = np.nanmax(log.expert_rollouts[:, :, 0], axis=1, initial=-np.inf)
    return ends >= horizon - 1e-9


def gnss_track(
    log: DriveLog, rng: np.random.Generator, config: gnss_lib.GnssConfig | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Noisy GPS positions (T, 2) metres and IMU yaw (T,) radians along a drive (correlated
    errors, ``cict_jax.sim.gnss``)."""
    config = config or gnss_lib.GnssConfig()
    state = gnss_lib.init_gnss(rng, config)
    gps, yaw = np.zeros((len(log), 2)), np.zeros(len(log))
    prev_t = log.times[0]
    for i, (t, pose) in enumerate(zip(log.times, log.poses, strict=True)):
        state, reading = gnss_lib.measure(state, pose, float(t - prev_t), rng, config)
        gps[i], yaw[i] = reading.position, reading.yaw
        prev_t = t
    return gps, yaw


def route_raster(log: DriveLog) -> route_map_lib.RouteRaster:
    """The offline raster of the drive's planned route (``world.route_raster``)."""
    return world_lib.route_raster(log.town, log.route)
