"""Checkpoints through orbax ``CheckpointManager``: the train state, the config as JSON beside
it, and metadata (dataset, seed, model kind), so ``restore -> predict`` needs nothing else.

Orbax writes every step into a temporary directory and renames it when complete, so a save
that fails (or a process killed mid-save) leaves the previous checkpoint intact.
"""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import os
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import jax
import orbax.checkpoint as ocp

from cict_jax.io import files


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


@contextlib.contextmanager
def _background_error_copies_dropped() -> Iterator[None]:
    """Orbax writes on threads of its own. A failed write reaches the caller as the save's
    exception, but each thread also prints its traceback and absl logs it again: pages of
    output for one error. While saving, those copies are dropped (``CICT_DEBUG=1`` keeps
    them)."""
    if os.environ.get("CICT_DEBUG"):
        yield
        return
    previous = threading.excepthook, sys.excepthook, sys.unraisablehook
    absl_logger = logging.getLogger("absl")
    previous_level = absl_logger.level
    threading.excepthook = lambda args: None
    _drop_closed_loop_errors()
    absl_logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        threading.excepthook, sys.excepthook, sys.unraisablehook = previous
        absl_logger.setLevel(previous_level)


def _is_closed_loop_error(value: BaseException | None) -> bool:
    return isinstance(value, RuntimeError) and str(value) == "Event loop is closed"


def _is_orbax_coroutine(obj: Any) -> bool:
    code = getattr(obj, "cr_code", None)
    return code is not None and f"{os.sep}orbax{os.sep}" in code.co_filename


def _drop_closed_loop_errors() -> None:
    """After a failed write or read, tensorstore's pending callbacks keep calling into the
    event loop orbax has closed, and orbax's abandoned coroutines are closed at garbage
    collection; each prints a traceback. Those (and only those) are dropped from then on."""
    if getattr(sys.excepthook, "drops_closed_loop_errors", False):
        return
    excepthook, unraisablehook = sys.excepthook, sys.unraisablehook

    def quiet_excepthook(kind, value, tb):
        if not _is_closed_loop_error(value):
            excepthook(kind, value, tb)

    def quiet_unraisablehook(unraisable):
        if not (_is_closed_loop_error(unraisable.exc_value)
                or _is_orbax_coroutine(unraisable.object)):
            unraisablehook(unraisable)

    quiet_excepthook.drops_closed_loop_errors = True
    sys.excepthook, sys.unraisablehook = quiet_excepthook, quiet_unraisablehook


def save(
    manager: ocp.CheckpointManager,
    step: int,
    state: Any,
    config: dict[str, Any],
    meta: dict[str, Any],
) -> None:
    """Saves ``state`` (any pytree), ``config`` and ``meta`` (JSON dicts) at ``step``.

    Raises:
      OSError: the disk is full (``errno.ENOSPC``, naming the checkpoint directory); the
        previous checkpoints stay intact.
    """
    try:
        with _background_error_copies_dropped():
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
    except Exception as err:
        if not os.environ.get("CICT_DEBUG"):
            _drop_closed_loop_errors()
        text = str(err)
        if "No space left on device" in text or "RESOURCE_EXHAUSTED" in text:
            raise OSError(
                errno.ENOSPC,
                f"checkpoint {int(step)} in {manager.directory}: no space left on device (the "
                "previous checkpoints are intact)",
            ) from None
        raise


def save_workdir(
    workdir: str | Path,
    step: int,
    state: Any,
    config: dict[str, Any],
    meta: dict[str, Any],
    max_to_keep: int,
) -> None:
    """Writes a workdir holding one checkpoint, ``state`` at ``step``, and the run's
    ``config.json`` beside it: a workdir made by a command rather than by training (an
    imported or an averaged one), which every command then loads like a trained one."""
    with create_manager(workdir, max_to_keep=max(1, max_to_keep)) as manager:
        save(manager, step, jax.device_get(state), config, meta)
    files.write_json(Path(workdir) / "config.json", config)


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
            with _background_error_copies_dropped():
                restored = manager.restore(step, args=ocp.args.Composite(state=args))
        except Exception as err:  # orbax raises many types for damaged or mismatched trees
            if not os.environ.get("CICT_DEBUG"):
                _drop_closed_loop_errors()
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
