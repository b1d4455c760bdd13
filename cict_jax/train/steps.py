"""Pure train step of the trajectory model (its eval step is ``cict_jax.evaluate``). The
caller jits it:

step = jax.jit(make_trajectory_train_step(config), donate_argnums=0)
state, metrics = step(state, batch)
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import optax

from cict_jax import losses
from cict_jax.config import HOSLossConfig, TrajectoryConfig, TrajectoryTrainConfig
from cict_jax.datatypes import TrajectoryBatch
from cict_jax.models import trajectory_api as traj
from cict_jax.models.inputs import batch_command
from cict_jax.pipeline.predict import batch_from_host
from cict_jax.train.optim import apply_scaled_gradients, lr_factor_schedule
from cict_jax.train.state import TrajectoryTrainState


def _select_queries(rng, labels, count: int):
    """A random subset of ``count`` label times per sample (all of them when count <= 0 or
    count >= N): the head is supervised at any sampling of times without new parameters."""
    n = labels.times.shape[-1]
    if count <= 0 or count >= n:
        return labels
    keys = jax.random.split(rng, labels.times.shape[0])
    idx = jax.vmap(lambda k: jax.random.choice(k, n, (count,), replace=False))(keys)
    take = lambda a: jnp.take_along_axis(a, idx.reshape(idx.shape + (1,) * (a.ndim - 2)), axis=1)
    return jax.tree.map(take, labels)


def make_trajectory_loss(
    model_cfg: TrajectoryConfig, loss_cfg: HOSLossConfig, queries_per_sample: int
) -> Callable:
    """loss_fn(params, batch, rng, train) -> (loss, (terms, predicted Kinematics, labels)):
    the HOS loss ``loss_cfg`` at ``queries_per_sample`` random label times per example
    (all of them when not training). The encoder reads the batch's maps or camera frames
    (``model_cfg.inputs``); a command-branched head is evaluated (and trained) on each
    example's command branch only."""

    def loss_fn(params, batch: TrajectoryBatch, rng, train: bool):
        dropout_rng, query_rng = jax.random.split(rng)
        conditions = traj.encode_batch(params, batch, model_cfg, train=train, rng=dropout_rng)
        labels = _select_queries(query_rng, batch.labels, queries_per_sample if train else 0)
        # Nested jvp differentiates faster than the Taylor stack inside the training gradient
        # (measured by `cict bench`); both are exact.
        predicted = traj.batch_kinematics(
            params, conditions, labels.times, model_cfg, order=2, method="jvp",
            command=batch_command(batch, model_cfg),
        )
        loss, terms = losses.hos_loss(
            predicted,
            labels.positions,
            labels.velocities,
            labels.accelerations,
            labels.valid,
            max_dist=model_cfg.max_dist,
            max_t=model_cfg.max_t,
            config=loss_cfg,
        )
        return loss, (terms, predicted, labels)

    return loss_fn


def make_trajectory_train_step(config: TrajectoryTrainConfig) -> Callable:
    """train_step(state, host_batch) -> (state, metrics); pure, jit it at the call site.

    Metrics: ``loss``, ``loss_position``, ``loss_velocity``, ``loss_acceleration``,
    ``grad_norm``, ``param_norm``, ``learning_rate`` (Adam's step size times the schedule's
    factor).
    """
    loss_fn = make_trajectory_loss(config.model, config.loss, config.queries_per_sample)
    schedule = lr_factor_schedule(config.lr_schedule, config.num_steps)

    def train_step(state: TrajectoryTrainState, host_batch: dict):
        batch = batch_from_host(host_batch)
        rng = jax.random.fold_in(state.rng, state.step)
        (loss, (terms, _, _)), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            state.params, batch, rng, True
        )
        factor = None if schedule is None else schedule(state.step)
        new_state = apply_scaled_gradients(state, grads, factor)
        learning_rate = jnp.asarray(new_state.opt_state[-1].hyperparams["learning_rate"])
        out = {
            "loss": loss,
            **{f"loss_{k}": v for k, v in terms.items()},
            "grad_norm": optax.tree.norm(grads),
            "param_norm": optax.tree.norm(new_state.params),
            "learning_rate": learning_rate if factor is None else learning_rate * factor,
        }
        return new_state, out

    return train_step
