"""The hierarchical model in inference on device batches (pure; jit at the call site).

    predict = jax.jit(make_cict_predict(config))
    out = predict(params.generator, params.trajectory, host_batch, host_batch["times"])

G turns (V, R) into the intention mask I; the IPM grid of the camera maps I to the bird's-eye
view, where it is fused with the sample's obstacle raster into the current potential map C(t0);
the trajectory model reads the K - 1 past maps of the batch plus this C(t0).

The obstacle raster of a dataset sample is the zero set of its map C(t0): every builder makes C
with ``potential_map.potential_map_from_sensors``, whose zero set is exactly
``potential_map.obstacle_mask_from_lidar`` of the sample's LiDAR sweep, so the sweep itself is
not decoded per step.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp

from cict_jax import geometry
from cict_jax import potential_map as pm
from cict_jax.config import CICTTrainConfig
from cict_jax.datatypes import TrajectoryBatch, TrajectoryLabels
from cict_jax.models import trajectory_api as traj
from cict_jax.models.inputs import batch_accel0, camera_to_network_input
from cict_jax.pipeline.models import generator_model


def config_camera(config: CICTTrainConfig) -> geometry.Camera:
    """The camera of ``config`` (``config.camera``, the dataset's) at the intention image size."""
    return config.camera.to_camera(config.intention.image_height, config.intention.image_width)


def camera_ipm_grid(config: CICTTrainConfig) -> pm.IpmGrid:
    """The IPM grid of ``config``'s camera at the intention image size, with the dataset's
    supersampling, so that C(t0) from I_gt matches the dataset's maps."""
    return pm.make_ipm_grid(config_camera(config), supersample=config.camera.ipm_supersample)


def images_from_host(host: Mapping[str, jax.Array]) -> tuple[jax.Array, jax.Array, jax.Array]:
    """uint8 camera (B, H, W, 3), route (B, H, W, 3), intention (B, H, W, 1) -> float32 in
    [-1, 1] (converted on device so the host ships bytes)."""
    return tuple(pm.to_network_input(jnp.asarray(host[k]))
                 for k in ("camera", "route", "intention"))


def batch_from_host(host: Mapping[str, jax.Array]) -> TrajectoryBatch:
    """Device batch from the input pipeline's dict: uint8 maps (B, K, H, W) are converted to
    [-1, 1] here, inside the jitted step, so the host ships 4x fewer bytes; so are the uint8
    camera frames ``past_images`` (B, K, H, W, 3) to [0, 1], ``command`` (B,) to int32 and
    ``motion_history`` (B, K, 4) to float32, where the host batch has them (models that read
    them: ``io.input_pipeline``)."""
    images = host.get("past_images")
    command = host.get("command")
    motion = host.get("motion_history")
    return TrajectoryBatch(
        images=None if images is None else camera_to_network_input(jnp.asarray(images)),
        command=None if command is None else jnp.asarray(command, jnp.int32),
        motion=None if motion is None else jnp.asarray(motion, jnp.float32),
        maps=pm.to_network_input(jnp.asarray(host["maps"])),
        v0=host["v0"],
        labels=TrajectoryLabels(
            times=host["times"],
            positions=host["positions"],
            velocities=host["velocities"],
            accelerations=host["accelerations"],
            valid=host["valid"],
        ),
    )


def obstacles_from_maps(maps: jax.Array) -> jax.Array:
    """(B, K, H, W) uint8 (or [-1, 1] float) maps -> (B, H, W) bool obstacle raster of the last
    frame (its zero set: obstacles are 0 in uint8, -1 in network scale)."""
    current = maps[:, -1]
    if current.dtype == jnp.uint8:
        return current == 0
    return current <= -1.0 + 1e-6


def make_cict_predict(config: CICTTrainConfig, grid: pm.IpmGrid | None = None) -> Callable:
    """predict(g_params, traj_params, host_batch, times) -> dict, the hierarchical model in
    inference (G deterministic): ``intention`` (B, H, W, 1) in (-1, 1), ``maps`` (B, 200, 400)
    the current potential map from G in [-1, 1], ``kinematics`` (Kinematics (B, N, 2), order 3)
    at ``times`` (B, N) seconds, and ``kinematics_gt_maps`` the trajectory model on the
    dataset's maps (the oracle-intention reference). Pure; jit it."""
    grid = grid if grid is not None else camera_ipm_grid(config)
    g_model = generator_model(config.intention)
    m = config.trajectory

    def predict(g_params, traj_params, host_batch, times):
        camera, route, _ = images_from_host(host_batch)
        batch = batch_from_host(host_batch)
        obstacles = obstacles_from_maps(host_batch["maps"])
        intention = g_model.apply({"params": g_params}, camera, route, deterministic=True)
        current = pm.potential_map_jnp(intention, obstacles, grid)
        maps = jnp.concatenate([batch.maps[:, :-1], current[:, None]], axis=1)
        accel0 = batch_accel0(batch, m)
        cond = traj.encode(traj_params, maps, batch.v0, m, accel0=accel0)
        cond_gt = traj.encode(traj_params, batch.maps, batch.v0, m, accel0=accel0)
        return {
            "intention": intention,
            "maps": current,
            "kinematics": traj.batch_kinematics(traj_params, cond, times, m, order=3),
            "kinematics_gt_maps": traj.batch_kinematics(traj_params, cond_gt, times, m, order=3),
        }

    return predict


def intention_iou(predicted: jax.Array, target: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Per-sample IoU of the intention masks, thresholded at the middle of their range.

    Args:
      predicted: (B, H, W, 1) G's output in (-1, 1) (I > 0 is the path).
      target: (B, H, W, 1) I_gt in [-1, 1] (or uint8, > 127 is the path).
    Returns:
      (iou (B,), valid (B,)): valid is False where both masks are empty.
    """
    pred = predicted > 0.0
    gt = target > (127 if target.dtype == jnp.uint8 else 0.0)
    inter = jnp.sum(pred & gt, axis=(1, 2, 3))
    union = jnp.sum(pred | gt, axis=(1, 2, 3))
    return inter / jnp.maximum(union, 1), union > 0
