"""Recording expert drives at 10 Hz, and turning each recorded frame into sensor readings and
labels.

:func:`record_drive` runs the expert in a world and keeps what a dataset needs: true poses,
speeds, accelerations (longitudinal and world-frame vectors), the route command and every
moving box at every frame. :func:`frame_sensors` renders a frame's camera image and LiDAR
sweep, the ground-truth intention mask (the next 30 m actually driven, projected into the
camera) and the potential map C built from them (IPM of the mask plus LiDAR obstacles).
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
from cict_jax.sim import routing
from cict_jax.sim import scene as scene_lib
from cict_jax.sim import town as town_lib
from cict_jax.sim import world as world_lib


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

    def __len__(self) -> int:
        return len(self.times)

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
) -> DriveLog:
    """Drives the expert for ``num_frames`` frames (or until its route ends) and records it.

    Args:
      town: the town.
      seed: the world seed (route, driver, traffic).
      num_frames: frames to record, ``config.dt`` apart (10 Hz by default).
      config: world settings.
      warmup_frames: steps driven before recording starts, so that the ego is under way and
        the traffic has left its random initial placement (times still count from the reset).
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
    route = state.static.route
    rec = {k: [] for k in ("t", "pose", "v", "a", "steer", "s", "boxes")}
    collisions = departures = 0
    for _ in range(num_frames):
        sc = world_lib.scene(state)
        rec["t"].append(state.time)
        rec["pose"].append(state.ego_pose)
        rec["v"].append(float(state.ego.v))
        rec["s"].append(state.route_s)
        rec["boxes"].append(sc.boxes[len(town.static_boxes) :])
        control, state = world_lib.expert_control(state)
        state = world_lib.step(state, control)
        rec["a"].append(state.ego_accel)
        rec["steer"].append(state.ego_steer)
        collisions += int(world_lib.collided(state))
        departures += int(world_lib.lane_departure(state))
        if world_lib.route_completed(state):
            break
    sc = world_lib.scene(state)
    poses = np.array(rec["pose"])
    speeds = np.array(rec["v"])
    accel = np.array(rec["a"])
    steer = np.array(rec["steer"])
    heading = np.stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])], -1)
    normal = np.stack([-heading[:, 1], heading[:, 0]], -1)
    kappa = np.tan(steer) / config.vehicle.wheelbase
    route_s = np.array(rec["s"])
    cmd_idx = np.clip(np.searchsorted(route.s, route_s), 0, len(route.s) - 1)
    return DriveLog(
        town=town,
        route=route,
        seed=int(seed),
        density=config.density,
        driver=state.static.driver,
        times=np.array(rec["t"]),
        poses=poses,
        speeds=speeds,
        accel=accel,
        steer=steer,
        velocities=heading * speeds[:, None],
        accelerations=heading * accel[:, None] + normal * (speeds**2 * kappa)[:, None],
        route_s=route_s,
        commands=route.commands[cmd_idx],
        dynamic_boxes=np.array(rec["boxes"]),
        dynamic_colors=sc.colors[len(town.static_boxes) :],
        dynamic_kinds=sc.kinds[len(town.static_boxes) :],
        collisions=collisions,
        lane_departures=departures,
        emergencies=state.expert.emergencies,
    )


SensorRig = world_lib.SensorRig


def frame_sensors(
    log: DriveLog,
    index: int,
    rig: SensorRig,
    rng: np.random.Generator,
    lighting: camera_lib.Lighting | None = None,
) -> dict[str, np.ndarray]:
    """Sensor readings and image-space labels of one recorded frame.

    Returns a dict with ``camera`` (H, W, 3) uint8 RGB, ``lidar`` (N, 4) float32 ego-frame
    (x, y, z, intensity), ``intention`` (H, W) uint8 I_gt (255 on the path band),
    ``potential_map`` (200, 400) uint8 C, ``path`` (M, 2) the next ``rig.intention_length``
    metres driven, ego frame (:meth:`DriveLog.future_path_world`).
    """
    sc = log.scene(index)
    pose = log.poses[index]
    image = camera_lib.render_camera(
        sc, pose, rig.camera, lighting=lighting or camera_lib.Lighting()
    )
    points = lidar_lib.cast_lidar(sc, pose, rng, config=rig.lidar)
    path = intention.path_ahead(
        log.future_path_world(index, rig.intention_length), pose, rig.intention_length
    )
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

    Returns (labels dict of ``times``, ``positions``, ``velocities``, ``accelerations``,
    ``valid``; relabelled flag).
    """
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
