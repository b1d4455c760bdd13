"""Checkpoints through orbax ``CheckpointManager``: the train state, the config as JSON beside
it, and metadata (dataset, seed, model kind), so ``restore -> predict`` needs nothing else.

Orbax writes every step into a temporary directory and renames it when complete, so a save
that fails (or a process killed mid-save) leaves the previous checkpoint intact.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax
import orbax.checkpoint as ocp


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt, or of another model / config."""


def checkpoint_dir(workdir: str | Path) -> Path:
    return Path(workdir).absolute() / "checkpoints"


def create_manager(workdir: str | Path, max_to_keep: int = 3) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(
        max_to_keep=max_to_keep, create=True, enable_async_checkpointing=False
    )
    return ocp.CheckpointManager(
        checkpoint_dir(workdir), options=options, item_names=("state", "config", "meta")
    )


def save(
    manager: ocp.CheckpointManager,
    step: int,
    state: Any,
    config: dict[str, Any],
    meta: dict[str, Any],
) -> None:
    """Saves ``state`` (any pytree), ``config`` and ``meta`` (JSON dicts) at ``step``."""
    manager.save(
        int(step),
        args=ocp.args.Composite(
            state=ocp.args.StandardSave(state),
            config=ocp.args.JsonSave(config),
            meta=ocp.args.JsonSave(meta),
        ),
        force=True,
    )
    manager.wait_until_finished()


def latest_step(workdir: str | Path) -> int | None:
    """The newest complete checkpoint step in ``workdir``, or None."""
    path = checkpoint_dir(workdir)
    if not path.exists():
        return None
    with create_manager(workdir) as manager:
        return manager.latest_step()


def all_steps(workdir: str | Path) -> list[int]:
    """The complete checkpoint steps in ``workdir``, newest first (empty when none)."""
    path = checkpoint_dir(workdir)
    if not path.exists():
        return []
    with create_manager(workdir) as manager:
        return sorted(manager.all_steps(), reverse=True)


def quarantine(workdir: str | Path, step: int) -> Path:
    """Moves checkpoint ``step`` out of the checkpoint directory, to
    ``workdir/corrupt_checkpoints/STEP`` (never deleted: the user decides), so that resuming,
    retention and ``latest_step`` see only the intact ones. Returns the new path."""
    source = checkpoint_dir(workdir) / str(step)
    target_dir = Path(workdir).absolute() / "corrupt_checkpoints"
    target_dir.mkdir(parents=True, exist_ok=True)
    target = target_dir / str(step)
    n = 1
    while target.exists():
        target = target_dir / f"{step}.{n}"
        n += 1
    source.rename(target)
    return target


def read_json_items(workdir: str | Path, step: int | None = None) -> tuple[int, dict, dict]:
    """(step, config, meta) of a checkpoint without restoring the state."""
    step = _resolve_step(workdir, step)
    base = checkpoint_dir(workdir) / str(step)
    try:
        config = json.loads((base / "config" / "metadata").read_text())
        meta = json.loads((base / "meta" / "metadata").read_text())
    except (OSError, ValueError) as err:  # ValueError: not JSON, or not UTF-8 text
        raise CheckpointError(
            f"checkpoint {base}: cannot read its config/meta JSON ({err}); the checkpoint is "
            "corrupt or was not written by cict_jax"
        ) from err
    return step, config, meta


def _resolve_step(workdir: str | Path, step: int | None) -> int:
    path = checkpoint_dir(workdir)
    if not path.is_dir():
        raise CheckpointError(f"no checkpoints in {path}: expected a directory written by training")
    if step is None:
        step = latest_step(workdir)
        if step is None:
            raise CheckpointError(f"no complete checkpoint in {path}")
    if not (path / str(step)).is_dir():
        raise CheckpointError(f"checkpoint step {step} not found in {path}")
    return int(step)


def _restore_state(workdir: str | Path, step: int, args: Any, what: str) -> Any:
    """The ``state`` item of checkpoint ``step`` restored with orbax ``args``; any orbax error
    becomes a CheckpointError naming the checkpoint and ``what`` was restored."""
    with create_manager(workdir) as manager:
        try:
            restored = manager.restore(step, args=ocp.args.Composite(state=args))
        except Exception as err:  # orbax raises many types for damaged or mismatched trees
            raise CheckpointError(
                f"checkpoint {checkpoint_dir(workdir) / str(step)}: cannot restore {what} "
                f"({type(err).__name__}: {str(err)[:300]}); it is corrupt or of another model "
                "configuration"
            ) from err
    return restored.state


def restore(workdir: str | Path, abstract_state: Any, step: int | None = None) -> tuple[int, Any]:
    """Restores the state at ``step`` (default: latest) onto the structure of
    ``abstract_state`` (a state created from the checkpoint's config, or its
    ``jax.eval_shape``). Raises :class:`CheckpointError` naming what does not match."""
    step = _resolve_step(workdir, step)
    target = jax.tree.map(ocp.utils.to_shape_dtype_struct, abstract_state)
    return step, _restore_state(workdir, step, ocp.args.StandardRestore(target), "the state")


def restore_subtree(
    workdir: str | Path, abstract_subtree: Any, step: int | None = None
) -> tuple[int, Any]:
    """Restores only the part of the saved state that ``abstract_subtree`` names (a nested dict
    keyed like the saved state, e.g. ``{"trajectory": {"params": abstract_params}}``), so
    inference loads the weights without building the optimizer states they were trained with.
    Raises :class:`CheckpointError` naming what does not match."""
    step = _resolve_step(workdir, step)
    # Onto the default device: the saved arrays may carry no sharding (host NumPy state).
    device = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    target = jax.tree.map(
        lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=device), abstract_subtree
    )
    args = ocp.args.PyTreeRestore(
        item=target, restore_args=ocp.checkpoint_utils.construct_restore_args(target),
        partial_restore=True,
    )
    return step, _restore_state(workdir, step, args, str(sorted(abstract_subtree)))
