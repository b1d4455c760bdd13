"""The combined step of the hierarchical model: one pure function updating the discriminator
D, the generator G and the trajectory model with L = L_intadv + L_int + L_T.

    state = create_cict_state(jax.random.key(0), config)
    mesh = parallel.make_data_mesh()
    step = parallel.jit_sharded(make_cict_train_step(config), mesh)   # state donated
    state, metrics = step(parallel.replicate(state, mesh), parallel.shard_batch(batch, mesh))

The GAN half is ``cict_jax.train.gan.gan_pass`` (G once on the paired and the unpaired routes,
D's Adam step on the detached fakes, the cotangent of G's loss). G's output I for the paired
routes goes to the bird's-eye view through the IPM grid of the camera
(``cict_jax.pm.potential_map_jnp``) and is fused with the sample's obstacle raster into the
current potential map C(t0) (``cict_jax.pipeline.predict``); the trajectory model reads the
K - 1 past maps of the dataset plus this C(t0). In ``end_to_end`` mode the cotangent of L_T
with respect to I is added to the GAN cotangent before the single backward pass through G; in
``staged`` mode the map is ``stop_gradient``-ed, so G sees no L_T.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp
import optax
from flax import struct

from cict_jax import potential_map as pm
from cict_jax.config import CICTTrainConfig
from cict_jax.datatypes import TrajectoryBatch
from cict_jax.pipeline.predict import (
    batch_from_host,
    camera_ipm_grid,
    images_from_host,
    obstacles_from_maps,
)
from cict_jax.train.gan import GANState, create_gan_state, gan_metrics, gan_pass
from cict_jax.train.optim import apply_scaled_gradients, lr_factor_schedule
from cict_jax.train.state import TrajectoryTrainState, create_trajectory_state
from cict_jax.train.steps import make_trajectory_loss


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
        trajectory=create_trajectory_state(traj_rng, config.trajectory, config.optimizer),
    )


def make_trajectory_loss_of_intention(config: CICTTrainConfig, grid: pm.IpmGrid) -> Callable:
    """loss_fn(traj_params, intention, batch, obstacles, rng) -> (L_T, (terms, predicted,
    labels)), with ``intention`` (B, H, W, 1) G's output in (-1, 1) whose potential map replaces
    the batch's current map (differentiable in ``intention`` through the jnp IPM)."""
    loss_fn = make_trajectory_loss(config.trajectory, config.loss, config.queries_per_sample)

    def fn(traj_params, intention, batch: TrajectoryBatch, obstacles, rng):
        current = pm.potential_map_jnp(intention, obstacles, grid)
        maps = jnp.concatenate([batch.maps[:, :-1], current[:, None]], axis=1)
        return loss_fn(traj_params, batch.replace(maps=maps), rng, True)

    return fn


def make_cict_train_step(config: CICTTrainConfig, grid: pm.IpmGrid | None = None) -> Callable:
    """train_step(state, host_batch) -> (state, metrics); pure, jit it at the call site
    (``parallel.jit_sharded``).

    Args of the returned function:
      state: CICTState.
      host_batch: ``camera``, ``route`` (B, H, W, 3), ``intention`` (B, H, W, 1) uint8;
        ``maps`` (B, K, 200, 400) uint8; ``v0`` (B,); ``times`` (B, N); ``positions``,
        ``velocities``, ``accelerations`` (B, N, 2); ``valid`` (B, N)
        (``cict_jax.io.input_pipeline.decode_cict_example``, batched).
    Metrics (() float32): ``loss`` (G's side of paper eq. 12: L_intadv + l1_weight L_int +
      w L_T), ``d_loss``, ``d_real``, ``d_fake``
      (``d_fake_unpaired``), ``g_loss``, ``g_adversarial``, ``g_l1`` (L_int), ``traj_loss``
      (L_T) and its ``traj_position`` / ``traj_velocity`` / ``traj_acceleration`` terms,
      ``g_grad_norm``, ``d_grad_norm``, ``traj_grad_norm``, ``intention_cotangent_norm`` (norm
      of dL_T/dI that reached G: 0 in staged mode), and ``lr_factor`` (the learning-rate
      schedule's factor of this step) where ``config.lr_schedule`` is not constant.
    """
    grid = grid if grid is not None else camera_ipm_grid(config)
    traj_loss_fn = make_trajectory_loss_of_intention(config, grid)
    end_to_end = config.mode == "end_to_end"
    use_generator_maps = config.trajectory_maps == "generator"
    dataset_loss_fn = make_trajectory_loss(
        config.trajectory, config.loss, config.queries_per_sample
    )
    weight = config.trajectory_loss_weight
    schedule = lr_factor_schedule(config.lr_schedule, config.num_steps)

    def train_step(state: CICTState, host_batch: Mapping[str, jax.Array]):
        camera, route, intention = images_from_host(host_batch)
        obstacles = obstacles_from_maps(host_batch["maps"])
        batch = batch_from_host(host_batch)
        b = camera.shape[0]
        traj_rng = jax.random.fold_in(state.trajectory.rng, state.trajectory.step)
        factor = None if schedule is None else schedule(state.trajectory.step)
        gan = gan_pass(state.gan, camera, route, intention, factor)
        fakes = gan.fakes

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
        d_fakes = gan.fakes_cotangent
        if end_to_end:
            d_intention = weight * d_intention
            pad = jnp.zeros_like(fakes[b:])
            d_fakes = d_fakes + jnp.concatenate([d_intention, pad], axis=0)
        else:
            d_intention = jnp.zeros_like(d_intention)
        (g_grads,) = gan.generator_vjp(d_fakes)
        generator = apply_scaled_gradients(state.gan.generator, g_grads, factor)
        trajectory = apply_scaled_gradients(state.trajectory, t_grads, factor)

        metrics = {
            "loss": gan.g_loss + weight * t_loss,
            **gan_metrics(gan, g_grads),
            "traj_loss": t_loss,
            **{f"traj_{k}": v for k, v in t_terms.items()},
            "traj_grad_norm": optax.tree.norm(t_grads),
            "intention_cotangent_norm": optax.tree.norm(d_intention),
        }
        if factor is not None:
            metrics["lr_factor"] = factor
        new_gan = state.gan.replace(
            generator=generator, discriminator=gan.discriminator, rng=gan.rng
        )
        return CICTState(gan=new_gan, trajectory=trajectory), metrics

    return train_step
