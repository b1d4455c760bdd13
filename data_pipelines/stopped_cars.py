"""Stopped-car augmentation of trajectory examples: a car standing in the lane ahead, drawn
into the past potential maps as the LiDAR would see it, and the label re-timed to how the
expert brakes for it.

Recorded drives rarely hold the states that end in a rear-end collision: the expert starts
braking as soon as a standing car comes into view, so a model trained on them never sees one
close ahead at speed, and its plans drive through cars it was not shown braking for. This
transform makes such states from any example (in the manner of ChauffeurNet's synthesized
perturbations):

1. A box (a car's size, drawn per example) is placed on the label's path, its rear bumper
   ``gap`` metres ahead of the ego's front bumper, heading along the path, slightly off its
   centre. Examples whose path up to there already holds an obstacle in the newest map are
   left as they are (their label brakes for that one).
2. Each of the K past maps gets the box's LiDAR returns (``sim.lidar.cast_lidar`` of the box
   alone, from where the ego was at that frame: the ``motion_history`` positions, headings
   integrated from its yaw rates), rasterised and dilated exactly like the datasets'
   obstacles (``potential_map.obstacle_mask_from_lidar``); obstacle pixels are set to 0.
3. The label keeps its path and gets the expert's speed along it
   (``sim.expert.stopping_profile``: the expert's IDM law for a standing car, with its jerk
   limit and emergency brake, for a driver drawn by ``sim.expert.sample_driver``): positions
   at the new distances along the path, velocities along its tangent, accelerations
   tangential plus centripetal.

Pure NumPy given a ``np.random.Generator``. :func:`augment_for` makes the transform that
``cict_jax.io.input_pipeline.train_dataset(..., augment=)`` applies with grain's
``random_map``, seeded from the pipeline seed and the example's position, so an augmented
stream is reproducible and resumable. It lives beside the world simulator, whose LiDAR and
expert it uses, and the training loop passes it in.
"""

from __future__ import annotations

import math

import numpy as np

from cict_jax import potential_map as pm
from cict_jax.config import StoppedCarConfig, TrajectoryConfig
from cict_jax.sim import expert as expert_lib
from cict_jax.sim import lidar as lidar_lib
from cict_jax.sim import scene as scene_lib
from cict_jax.sim import vehicle as vehicle_lib

_EGO = vehicle_lib.VehicleParams()
EGO_FRONT = _EGO.length - _EGO.rear_overhang  # m, rear axle to front bumper
_CLEAR_FROM = 4.0  # m of path nearest the ego not checked (outside the camera's view)
_CORRIDOR = 1.0  # m either side of the path that must be free for the box to be placed
_PATH_STEP = 0.25  # m between the points of the resampled label path


def past_poses(motion_history: np.ndarray, frame_interval: float) -> np.ndarray:
    """(K, 3) poses (x, y, yaw) of the K past frames in the ego frame of the newest one, from
    the ``motion_history`` rows (x, y, speed, yaw rate): positions as recorded, headings
    integrated backwards from 0 with the trapezoid rule over the yaw rates."""
    history = np.asarray(motion_history, np.float64)
    rates = history[:, 3]
    steps = 0.5 * (rates[1:] + rates[:-1]) * frame_interval
    yaw = -np.concatenate([np.cumsum(steps[::-1])[::-1], [0.0]])
    return np.stack([history[:, 0], history[:, 1], yaw], axis=1)


def label_path(positions: np.ndarray, velocities: np.ndarray, accelerations: np.ndarray,
               valid: np.ndarray, length: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The label's path from the origin resampled every ``_PATH_STEP`` metres up to ``length``
    metres, continued straight along its last direction where it is shorter.

    Returns:
      (P, 2) points, (P, 2) unit tangents (the labels' velocity directions) and (P,)
      curvatures (1/m, > 0 turning left: (vx ay - vy ax) / |v|^3 of the labels' exact
      derivatives, 0 on the straight continuation), each interpolated along the arc length.
    """
    keep = np.asarray(valid, bool)
    pts = np.asarray(positions, np.float64)[keep]
    vel = np.asarray(velocities, np.float64)[keep]
    acc = np.asarray(accelerations, np.float64)[keep]
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    moving = np.concatenate([[True], np.diff(s) > 1e-4])
    pts, vel, acc, s = pts[moving], vel[moving], acc[moving], s[moving]
    speed = np.hypot(vel[:, 0], vel[:, 1])
    chord = np.gradient(pts, axis=0) if len(pts) > 1 else np.array([[1.0, 0.0]])
    direction = _unit(np.where((speed > 0.1)[:, None], vel, chord))
    fast = speed > 0.5
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = (vel[:, 0] * acc[:, 1] - vel[:, 1] * acc[:, 0]) / speed**3
    kappa = np.interp(s, s[fast], kappa[fast]) if fast.any() else np.zeros_like(s)
    query = np.arange(0.0, length + _PATH_STEP, _PATH_STEP)
    path = _interp(query, s, pts)
    tangent = _unit(_interp(query, s, direction))
    curvature = _interp(query, s, kappa)
    beyond = query > s[-1]
    path[beyond] = pts[-1] + (query[beyond] - s[-1])[:, None] * direction[-1]
    tangent[beyond] = direction[-1]
    curvature[beyond] = 0.0
    return path, tangent, curvature


def _interp(x, xp: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``np.interp`` of ``values`` (P,) or (P, D) given at ``xp`` (P,), column by column."""
    if values.ndim == 1:
        return np.interp(x, xp, values)
    return np.stack([np.interp(x, xp, values[:, j]) for j in range(values.shape[1])], -1)


def _along(values: np.ndarray, s) -> np.ndarray:
    """``values`` sampled every ``_PATH_STEP`` metres of a path, at arc lengths ``s``
    (clamped to the path)."""
    return _interp(s, np.arange(len(values)) * _PATH_STEP, values)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def _corridor_clear(newest_map: np.ndarray, path: np.ndarray, until: float) -> bool:
    """Whether no obstacle pixel of ``newest_map`` (uint8, 0 = obstacle) lies within
    ``_CORRIDOR`` metres of the path between ``_CLEAR_FROM`` and ``until`` metres along it."""
    s = np.arange(len(path)) * _PATH_STEP
    pts = path[(s >= _CLEAR_FROM) & (s <= until)]
    corridor = pm.dilate(pm.rasterize_points(pts), _CORRIDOR)
    return not bool((corridor & (newest_map == pm.OBSTACLE)).any())


def box_obstacle_masks(box: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """(K, H, W) bool: the dilated obstacle raster of one box (7,) (scene form, in the frame
    of ``poses``) as the LiDAR sees it from each of the K ``poses`` (x, y, yaw)."""
    scene = scene_lib.Scene(ground=None, boxes=np.asarray(box, np.float64)[None],
                            colors=np.zeros((1, 3), np.uint8),
                            kinds=np.array([scene_lib.KIND_CAR], np.int32))
    masks = np.zeros((len(poses), pm.MAP_HEIGHT, pm.MAP_WIDTH), bool)
    for k, pose in enumerate(poses):
        points = lidar_lib.cast_lidar(scene, pose, None)
        masks[k] = pm.obstacle_mask_from_lidar(points)
    return masks


def add_stopped_car(example: dict, rng: np.random.Generator, config: StoppedCarConfig,
                    frame_interval: float) -> dict:
    """``example`` (a host dict of ``input_pipeline``: ``maps`` (K, H, W) uint8, ``v0``,
    ``times``, ``positions``, ``velocities``, ``accelerations``, ``valid``,
    ``motion_history`` (K, 4)) with a standing car ahead and the expert's braking for it
    (module docstring), with probability ``config.probability``; otherwise, or when the path
    is not clear, ``example`` itself. Never modifies ``example``."""
    if config.probability <= 0 or rng.uniform() >= config.probability:
        return example
    v0 = max(float(example["v0"]), 0.0)
    valid = np.asarray(example["valid"], bool)
    if valid.sum() < 2:
        return example
    length = rng.uniform(*config.length)
    width = rng.uniform(*config.width)
    height = rng.uniform(*config.height)
    min_gap = max(config.gap[0], v0 * v0 / (2 * expert_lib.EMERGENCY_DECEL) + 0.5)
    if min_gap > config.gap[1]:
        return example
    gap = rng.uniform(min_gap, config.gap[1])
    lateral = rng.uniform(-config.lateral, config.lateral)
    driver = expert_lib.sample_driver(rng)
    centre_s = EGO_FRONT + gap + 0.5 * length
    path, tangent, curvature = label_path(example["positions"], example["velocities"],
                                          example["accelerations"], valid, centre_s + length)
    maps = np.asarray(example["maps"])
    if not _corridor_clear(maps[-1], path, centre_s + 0.5 * length):
        return example
    direction = _unit(_along(tangent, centre_s))
    normal = np.array([-direction[1], direction[0]])
    centre = _along(path, centre_s) + lateral * normal
    yaw = math.atan2(direction[1], direction[0])
    box = np.array([centre[0], centre[1], 0.0, yaw, length, width, height])
    poses = past_poses(example["motion_history"], frame_interval)
    masks = box_obstacle_masks(box, poses)
    new_maps = maps.copy()
    new_maps[masks] = pm.OBSTACLE

    times = np.asarray(example["times"], np.float64)
    a0 = float(np.asarray(example["accelerations"])[0, 0]) if valid[0] else 0.0
    horizon = float(times[valid].max())
    t_p, s_p, v_p, a_p = expert_lib.stopping_profile(driver, v0, a0, gap, max(horizon, 0.05))
    s_t = np.interp(times, t_p, s_p)
    v_t = np.interp(times, t_p, v_p)
    a_t = np.interp(times, t_p, a_p)
    pos = _along(path, s_t)
    tan = _unit(_along(tangent, s_t))
    kappa = _along(curvature, s_t)
    nrm = np.stack([-tan[:, 1], tan[:, 0]], axis=1)
    vel = tan * v_t[:, None]
    acc = tan * a_t[:, None] + nrm * (kappa * v_t**2)[:, None]
    out = dict(example)
    out["maps"] = new_maps
    out["positions"] = np.where(valid[:, None], pos, example["positions"]).astype(np.float32)
    out["velocities"] = np.where(valid[:, None], vel, example["velocities"]).astype(np.float32)
    out["accelerations"] = np.where(valid[:, None], acc,
                                    example["accelerations"]).astype(np.float32)
    return out


class StoppedCarAugment:
    """:func:`add_stopped_car` as an ``input_pipeline.ExampleAugment``: it reads the
    examples' ``motion_history``."""

    reads = ("motion_history",)

    def __init__(self, config: StoppedCarConfig, frame_interval: float):
        self.config = config
        self.frame_interval = frame_interval

    def __call__(self, example: dict, rng: np.random.Generator) -> dict:
        return add_stopped_car(example, rng, self.config, self.frame_interval)


def augment_for(config: StoppedCarConfig, model: TrajectoryConfig) -> StoppedCarAugment | None:
    """The augmentation of ``config`` for a trajectory model ``model`` (its past frames'
    interval), or None when ``config.probability`` is 0."""
    if config.probability <= 0:
        return None
    return StoppedCarAugment(config, model.past_frame_interval)
