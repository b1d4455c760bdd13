"""The combined step of the hierarchical model (SPEC section 8): one pure function updating the
discriminator D, the generator G and the trajectory model with L = L_intadv + L_int + L_T.

    state = create_cict_state(jax.random.key(0), config)
    mesh = parallel.make_data_mesh()
    step = parallel.jit_sharded(make_cict_train_step(config), mesh)   # state donated
    state, metrics = step(parallel.replicate(state, mesh), parallel.shard_batch(batch, mesh))

G runs once per step on the paired and the unpaired routes (as ``cict_jax.train.gan``); D takes
an Adam step on the detached fakes; G's output I for the paired routes goes to the bird's-eye
view through the fixed IPM grid of the camera (``cict_jax.ipm.potential_maps_jnp``) and is fused
with the sample's obstacle raster into the current potential map C(t0); the trajectory model
reads the K - 1 cached past maps of the dataset plus this C(t0). In ``end_to_end`` mode the
cotangent of L_T with respect to I is added to the GAN cotangent before the single backward
pass through G; in ``staged`` mode the map is ``stop_gradient``-ed, so G sees no L_T.

The obstacle raster of a training sample is the zero set of its dataset map C(t0): the
dataset builds C with ``potential_map_from_sensors``, whose zero set is exactly
``potential_map.obstacle_mask_from_lidar`` of the sample's LiDAR sweep, so the 150 kB sweep is
not decoded per step. The planner (``cict_jax.planner``) rasterises the LiDAR itself.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from cict_jax import geometry, ipm
from cict_jax import metrics as metrics_lib
from cict_jax import trajectory as traj
from cict_jax.cict_config import CICTTrainConfig
from cict_jax.datatypes import TrajectoryBatch
from cict_jax.losses import gan_discriminator_loss, intention_generator_loss, unpaired_routes
from cict_jax.train.gan import GANState, create_gan_state
from cict_jax.train.state import TrajectoryTrainState, create_trajectory_state
from cict_jax.train.steps import batch_from_host, make_trajectory_loss

# The synthetic dataset builds its maps with this IPM supersampling (cict_jax.sim.world
# SensorRig.ipm_supersample); the jnp grid uses the same so C(t0) from I_gt matches the dataset.
IPM_SUPERSAMPLE = 2
IMAGE_KEYS = ("camera", "route", "intention")


@struct.dataclass
class CICTState:
    """The whole hierarchical model in training.

    Attributes:
      gan: G and D (``cict_jax.train.gan.GANState``).
      trajectory: the trajectory model (``cict_jax.train.state.TrajectoryTrainState``).
    """

    gan: GANState
    trajectory: TrajectoryTrainState

    @property
    def step(self) -> jax.Array:
        return self.trajectory.step


def create_cict_state(rng: jax.Array, config: CICTTrainConfig) -> CICTState:
    """Fresh G, D and trajectory parameters and optimizer states (deterministic given rng)."""
    gan_rng, traj_rng = jax.random.split(rng)
    return CICTState(
        gan=create_gan_state(gan_rng, config.intention),
        trajectory=create_trajectory_state(traj_rng, config.trajectory_train_config()),
    )


def camera_ipm_grid(config: CICTTrainConfig) -> ipm.IpmGrid:
    """The IPM grid of the synthetic dataset's camera (CARLA rig) at the intention image
    size."""
    camera = geometry.carla_camera(config.intention.image_height, config.intention.image_width)
    return ipm.make_ipm_grid(camera, supersample=IPM_SUPERSAMPLE)


def images_from_host(host: Mapping[str, jax.Array]) -> tuple[jax.Array, jax.Array, jax.Array]:
    """uint8 camera (B, H, W, 3), route (B, H, W, 3), intention (B, H, W, 1) -> float32 in
    [-1, 1] (converted on device so the host ships bytes)."""

    def unit(x):
        x = jnp.asarray(x)
        return x.astype(jnp.float32) / 127.5 - 1.0 if x.dtype == jnp.uint8 else x

    return unit(host["camera"]), unit(host["route"]), unit(host["intention"])


def check_host_batch(host: Mapping[str, Any], config: CICTTrainConfig) -> None:
    """Raises ValueError/KeyError naming the field when a batch does not fit ``config``."""
    h, w = config.intention.image_height, config.intention.image_width
    missing = [k for k in (*IMAGE_KEYS, "maps", "v0", "times") if k not in host]
    if missing:
        raise KeyError(f"batch: missing field(s) {missing}")
    b = host["camera"].shape[0]
    for key, channels in (("camera", 3), ("route", 3), ("intention", 1)):
        expected = (b, h, w, channels)
        if tuple(host[key].shape) != expected:
            raise ValueError(
                f"batch[{key!r}]: expected shape {expected} (B, H, W, C) uint8, got "
                f"{tuple(host[key].shape)}"
            )
    m = config.trajectory
    expected = (b, m.num_frames, m.map_height, m.map_width)
    if tuple(host["maps"].shape) != expected:
        raise ValueError(
            f"batch['maps']: expected shape {expected} uint8 past potential maps, got "
            f"{tuple(host['maps'].shape)}"
        )


def obstacles_from_maps(maps: jax.Array) -> jax.Array:
    """(B, K, H, W) uint8 (or [-1, 1] float) maps -> (B, H, W) bool obstacle raster of the last
    frame (its zero set: obstacles are 0 in uint8, -1 in network scale)."""
    current = maps[:, -1]
    if current.dtype == jnp.uint8:
        return current == 0
    return current <= -1.0 + 1e-6


def make_trajectory_loss_of_intention(config: CICTTrainConfig, grid: ipm.IpmGrid) -> Callable:
    """loss_fn(traj_params, intention, batch, obstacles, rng) -> (L_T, (terms, predicted,
    labels)), with ``intention`` (B, H, W, 1) G's output in (-1, 1) whose potential map replaces
    the batch's current map (differentiable in ``intention`` through the jnp IPM)."""
    loss_fn = make_trajectory_loss(config.trajectory_train_config())

    def fn(traj_params, intention, batch: TrajectoryBatch, obstacles, rng):
        current = ipm.potential_maps_jnp(intention, obstacles, grid)
        maps = jnp.concatenate([batch.maps[:, :-1], current[:, None]], axis=1)
        return loss_fn(traj_params, batch.replace(maps=maps), rng, True)

    return fn


def make_cict_train_step(config: CICTTrainConfig, grid: ipm.IpmGrid | None = None) -> Callable:
    """train_step(state, host_batch) -> (state, metrics); pure, jit it at the call site
    (``parallel.jit_sharded``).

    Args of the returned function:
      state: CICTState.
      host_batch: ``camera``, ``route`` (B, H, W, 3), ``intention`` (B, H, W, 1) uint8;
        ``maps`` (B, K, 200, 400) uint8; ``v0`` (B,); ``times`` (B, N); ``positions``,
        ``velocities``, ``accelerations`` (B, N, 2); ``valid`` (B, N)
        (``cict_jax.train.cict_loop.decode_cict_example``, batched).
    Metrics (() float32): ``loss`` (G's side of paper eq. 12: L_intadv + l1_weight L_int +
      w L_T), ``d_loss``, ``d_real``, ``d_fake``
      (``d_fake_unpaired``), ``g_loss``, ``g_adversarial``, ``g_l1`` (L_int), ``traj_loss``
      (L_T) and its ``traj_position`` / ``traj_velocity`` / ``traj_acceleration`` terms,
      ``g_grad_norm``, ``d_grad_norm``, ``traj_grad_norm``, ``intention_cotangent_norm`` (norm
      of dL_T/dI that reached G: 0 in staged mode).
    """
    grid = grid if grid is not None else camera_ipm_grid(config)
    traj_loss_fn = make_trajectory_loss_of_intention(config, grid)
    loss_cfg = config.intention.loss
    end_to_end = config.mode == "end_to_end"
    use_generator_maps = config.trajectory_maps == "generator"
    dataset_loss_fn = make_trajectory_loss(config.trajectory_train_config())
    weight = config.trajectory_loss_weight

    def train_step(state: CICTState, host_batch: Mapping[str, jax.Array]):
        camera, route, intention = images_from_host(host_batch)
        obstacles = obstacles_from_maps(host_batch["maps"])
        batch = batch_from_host(dict(host_batch))
        b = camera.shape[0]
        gan = state.gan
        rng, dropout_rng = jax.random.split(gan.rng)
        traj_rng = jax.random.fold_in(state.trajectory.rng, state.trajectory.step)

        if loss_cfg.unpaired_route:
            g_camera = jnp.concatenate([camera, camera], axis=0)
            g_route = jnp.concatenate([route, unpaired_routes(route)], axis=0)
        else:
            g_camera, g_route = camera, route

        def generate(params):
            return gan.generator.apply_fn(
                {"params": params}, g_camera, g_route, deterministic=False,
                rngs={"dropout": dropout_rng},
            )

        fakes, generator_vjp = jax.vjp(generate, gan.generator.params)

        def split(logits):
            return (logits[:b], logits[b:]) if loss_cfg.unpaired_route else (logits, None)

        # D: one Adam step on the detached fakes.
        def discriminator_loss(params):
            logits = gan.discriminator.apply_fn(
                {"params": params},
                jnp.concatenate([intention, jax.lax.stop_gradient(fakes)], axis=0),
                jnp.concatenate([camera, g_camera], axis=0),
                jnp.concatenate([route, g_route], axis=0),
            )
            fake, fake_unpaired = split(logits[b:])
            return gan_discriminator_loss(logits[:b], fake, fake_unpaired,
                                          gan_form=loss_cfg.gan_form)

        (d_loss, d_terms), d_grads = jax.value_and_grad(discriminator_loss, has_aux=True)(
            gan.discriminator.params
        )
        discriminator = gan.discriminator.apply_gradients(grads=d_grads)

        # G's GAN loss under the updated D, as a function of its output.
        def generator_loss(out):
            logits = discriminator.apply_fn({"params": discriminator.params}, out, g_camera,
                                            g_route)
            fake, fake_unpaired = split(logits)
            return intention_generator_loss(out[:b], intention, fake, fake_unpaired,
                                            config=loss_cfg)

        (g_loss, g_terms), d_fakes = jax.value_and_grad(generator_loss, has_aux=True)(fakes)

        # Trajectory model: L_T on the maps of G (or of the dataset).
        if use_generator_maps:
            paired = fakes[:b] if end_to_end else jax.lax.stop_gradient(fakes[:b])
            (t_loss, (t_terms, _, _)), (t_grads, d_intention) = jax.value_and_grad(
                traj_loss_fn, argnums=(0, 1), has_aux=True
            )(state.trajectory.params, paired, batch, obstacles, traj_rng)
        else:
            (t_loss, (t_terms, _, _)), t_grads = jax.value_and_grad(
                dataset_loss_fn, has_aux=True
            )(state.trajectory.params, batch, traj_rng, True)
            d_intention = jnp.zeros_like(fakes[:b])
        if end_to_end:
            d_intention = weight * d_intention
            pad = jnp.zeros_like(fakes[b:])
            d_fakes = d_fakes + jnp.concatenate([d_intention, pad], axis=0)
        else:
            d_intention = jnp.zeros_like(d_intention)
        (g_grads,) = generator_vjp(d_fakes)
        generator = gan.generator.apply_gradients(grads=g_grads)
        trajectory = state.trajectory.apply_gradients(grads=t_grads)

        metrics = {
            "loss": g_loss + weight * t_loss,
            "d_loss": d_loss,
            **{f"d_{k}": v for k, v in d_terms.items()},
            "g_loss": g_loss,
            **{f"g_{k}": v for k, v in g_terms.items()},
            "traj_loss": t_loss,
            **{f"traj_{k}": v for k, v in t_terms.items()},
            "g_grad_norm": optax.tree.norm(g_grads),
            "d_grad_norm": optax.tree.norm(d_grads),
            "traj_grad_norm": optax.tree.norm(t_grads),
            "intention_cotangent_norm": optax.tree.norm(d_intention),
        }
        new_gan = gan.replace(generator=generator, discriminator=discriminator, rng=rng)
        return CICTState(gan=new_gan, trajectory=trajectory), metrics

    return train_step


def make_cict_predict(config: CICTTrainConfig, grid: ipm.IpmGrid | None = None) -> Callable:
    """predict(g_params, traj_params, host_batch, times) -> dict, the hierarchical model in
    inference (G deterministic): ``intention`` (B, H, W, 1) in (-1, 1), ``maps`` (B, 200, 400)
    the current potential map from G in [-1, 1], ``kinematics`` (Kinematics (B, N, 2), order 3)
    at ``times`` (B, N) seconds, and ``kinematics_gt_maps`` the trajectory model on the
    dataset's maps (the oracle-intention reference). Pure; jit it."""
    grid = grid if grid is not None else camera_ipm_grid(config)
    g_model = _generator(config)
    m = config.trajectory

    def predict(g_params, traj_params, host_batch, times):
        camera, route, _ = images_from_host(host_batch)
        batch = batch_from_host(dict(host_batch))
        obstacles = obstacles_from_maps(host_batch["maps"])
        intention = g_model.apply({"params": g_params}, camera, route, deterministic=True)
        current = ipm.potential_maps_jnp(intention, obstacles, grid)
        maps = jnp.concatenate([batch.maps[:, :-1], current[:, None]], axis=1)
        cond = traj.encode(traj_params, maps, batch.v0, m)
        cond_gt = traj.encode(traj_params, batch.maps, batch.v0, m)
        return {
            "intention": intention,
            "maps": current,
            "kinematics": traj.batch_kinematics(traj_params, cond, times, m, order=3),
            "kinematics_gt_maps": traj.batch_kinematics(traj_params, cond_gt, times, m, order=3),
        }

    return predict


def _generator(config: CICTTrainConfig):
    from cict_jax.train.gan import generator_model

    return generator_model(config.intention)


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


def make_cict_eval_step(config: CICTTrainConfig, grid: ipm.IpmGrid | None = None) -> Callable:
    """eval_step(g_params, traj_params, host_batch) -> per-sample metrics of the hierarchical
    model (``CI+CT``: ADE, FDE, E_x, E_y, E_v, S exact jerk, ``valid``), of the trajectory
    model on the dataset's maps (keys prefixed ``gt_maps/``) and ``iou`` / ``iou_valid``."""
    predict = make_cict_predict(config, grid)

    def eval_step(g_params, traj_params, host_batch):
        out = predict(g_params, traj_params, host_batch, host_batch["times"])
        labels = batch_from_host(dict(host_batch)).labels
        model = metrics_lib.trajectory_metrics(out["kinematics"], labels)
        oracle = metrics_lib.trajectory_metrics(out["kinematics_gt_maps"], labels)
        iou, iou_valid = intention_iou(out["intention"], host_batch["intention"])
        any_valid = jnp.any(labels.valid, axis=-1)
        return {
            **model,
            **{f"gt_maps/{k}": v for k, v in oracle.items()},
            "iou": iou,
            "iou_valid": iou_valid & any_valid,
        }

    return eval_step
