"""Command branches of the trajectory head (``TrajectoryConfig.branches == "command"``):
conditional imitation learning (Codevilla et al. 2018), the discrete-intention baselines DI+DT
and DI+CT of the paper's comparative study. One shared encoder, one head per route command
(``config.ROUTE_COMMANDS``: left, straight, right, follow); the example's command selects the
branch whose trajectory is the output, so the loss trains that branch only.

Parameters: ``params["head"]`` is the unbranched head's parameter tree with a leading axis of
size ``num_branches`` on every leaf (branch i = command i), each branch initialised from its
own key. :func:`select_branch` gathers one branch's parameters, which then run through the
unchanged head functions (``trajectory.head_kinematics``): the output is exactly that
branch's, and the gradient of anything computed from it reaches that branch's slice only
(the gather's transpose scatters into it).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from cict_jax.config import ROUTE_COMMANDS, TrajectoryConfig
from cict_jax.models.trajectory import HEADS


def make_head(config: TrajectoryConfig) -> nn.Module:
    """The head module of ``config``: ``HEADS[config.head]``, or with command branches the
    same head vmapped over ``num_branches`` parameter sets (called on one condition it
    returns every branch's output, (num_branches, *S, 2))."""
    head = HEADS[config.head]
    if config.branches == "none":
        return head(config)
    branched = nn.vmap(head, variable_axes={"params": 0}, split_rngs={"params": True},
                       in_axes=None, out_axes=0, axis_size=config.num_branches)
    return branched(config)


def branch_config(config: TrajectoryConfig) -> TrajectoryConfig:
    """The config of one branch: ``config`` without branches (its head parameters are one
    slice of the branched head's)."""
    return dataclasses.replace(config, branches="none")


def select_branch(head_params: Any, command: jax.Array) -> Any:
    """The parameters of branch ``command`` (() int) of the branched head parameters (each
    leaf (num_branches, ...)); under ``jax.vmap`` over a batch of commands, one set per
    sample."""
    return jax.tree.map(lambda leaf: leaf[command], head_params)


def check_command(command: Any, config: TrajectoryConfig, shape: tuple[int, ...],
                  name: str = "command") -> None:
    """Raises ValueError unless ``command`` fits ``config``: None without branches; with
    branches an integer array of ``shape`` with values (when known) in 0..num_branches - 1,
    the indices of ``ROUTE_COMMANDS``."""
    expected = (f"an int array of shape {shape}, route command indices 0..{len(ROUTE_COMMANDS) - 1}"
                f" ({', '.join(f'{i} {c}' for i, c in enumerate(ROUTE_COMMANDS))})")
    if config.branches == "none":
        if command is not None:
            raise ValueError(
                f"{name}: the model has one head (TrajectoryConfig.branches='none'); a route "
                "command selects a branch only with branches='command'; pass none"
            )
        return
    if command is None:
        raise ValueError(f"{name}: the model has command branches (branches='command'); "
                         f"expected {expected}, got None")
    if tuple(np.shape(command)) != tuple(shape) or not jnp.issubdtype(
            jnp.result_type(command), jnp.integer):
        raise ValueError(f"{name}: expected {expected}, got {jnp.result_type(command)} "
                         f"{tuple(np.shape(command))}")
    if not isinstance(command, jax.core.Tracer):
        values = np.asarray(command)
        if values.size and (values.min() < 0 or values.max() >= config.num_branches):
            seen = sorted(set(values.ravel().tolist()))
            raise ValueError(f"{name}: expected {expected}, got values {seen}")
