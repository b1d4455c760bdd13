"""Data parallelism through ``jax.sharding``: one mesh axis ``data``, the batch split along it,
the train state replicated. The same code runs on one CPU, N local devices, or N processes
(``jax.distributed.initialize`` first, then every process calls the same functions with its
own slice of the batch):

    mesh = make_data_mesh()
    state = replicate(create_gan_state(jax.random.key(0), config), mesh)
    step = jit_sharded(gan_train_step, mesh)
    for local_batch in loader:                        # this process's examples (NumPy)
        state, metrics = step(state, shard_batch(local_batch, mesh))

Gradients are averaged over the whole global batch by XLA's collectives (the losses are means
over the batch axis), so the result equals one device's step on the global batch.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

DATA_AXIS = "data"


def make_data_mesh(devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A 1-D mesh over ``devices`` (default: every device of every process) named ``data``.

    The axis is ``Auto`` (GSPMD propagation), so steps written for one device (batch slicing,
    concatenation, rolls along the batch) need no sharding annotations.
    """
    devices = list(jax.devices() if devices is None else devices)
    return jax.make_mesh(
        (len(devices),),
        (DATA_AXIS,),
        axis_types=(jax.sharding.AxisType.Auto,),
        devices=devices,
    )


def batch_sharding(mesh: Mesh) -> NamedSharding:
    """Leading (batch) axis split over ``data``, other axes whole."""
    return NamedSharding(mesh, P(DATA_AXIS))


def replicated_sharding(mesh: Mesh) -> NamedSharding:
    """Every device holds the whole array."""
    return NamedSharding(mesh, P())


def shard_batch(batch: Any, mesh: Mesh) -> Any:
    """Assembles global arrays sharded along the batch axis from this process's examples.

    Args:
      batch: pytree of host arrays, each (B_local, ...), B_local divisible by this process's
        device count on the mesh; processes pass different examples.
    Returns:
      The same pytree of global ``jax.Array`` of shape (B_local * process_count, ...).
    """
    sharding = batch_sharding(mesh)
    local_devices = sum(1 for d in mesh.devices.flat if d.process_index == jax.process_index())

    def put(path: Any, leaf: Any) -> jax.Array:
        leaf = np.asarray(leaf)
        if leaf.ndim == 0 or leaf.shape[0] % local_devices:
            raise ValueError(
                f"shard_batch: {jax.tree_util.keystr(path) or 'batch'} has shape {leaf.shape}; "
                f"its leading (batch) axis must be divisible by this process's "
                f"{local_devices} device(s) on the mesh"
            )
        return jax.make_array_from_process_local_data(sharding, leaf)

    return jax.tree_util.tree_map_with_path(put, batch)


def replicate(tree: Any, mesh: Mesh) -> Any:
    """Places ``tree`` (e.g. a train state, identical in every process) on every device of the
    mesh, including other processes' (each process supplies its own, equal, copy)."""
    sharding = replicated_sharding(mesh)

    def put(leaf: Any) -> jax.Array:
        if isinstance(leaf, jax.Array) and jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            data = put(jax.random.key_data(leaf))
            return jax.random.wrap_key_data(data, impl=jax.random.key_impl(leaf))
        value = np.asarray(leaf)
        return jax.make_array_from_callback(value.shape, sharding, lambda index: value[index])

    return jax.tree.map(put, tree)


def jit_sharded(
    step: Callable[[Any, Any], tuple[Any, Any]], mesh: Mesh, *, donate: bool = True
) -> Callable[[Any, Any], tuple[Any, Any]]:
    """``step(state, batch) -> (state, metrics)`` jitted for data parallelism: state replicated,
    batch sharded along ``data``, outputs replicated, and the input state donated (its buffers
    are reused for the new state; do not use the old state after the call)."""
    replicated, data = replicated_sharding(mesh), batch_sharding(mesh)
    return jax.jit(
        step,
        in_shardings=(replicated, data),
        out_shardings=(replicated, replicated),
        donate_argnums=(0,) if donate else (),
    )
