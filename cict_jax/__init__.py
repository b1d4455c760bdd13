"""cict_jax: CICT (continuous intention to continuous trajectory) in JAX/Flax.

    import cict_jax
    config, params, step = cict_jax.load("runs/demo")   # any checkpoint, trained or imported
"""

from __future__ import annotations

from importlib import metadata as _metadata
from os import PathLike as _PathLike
from typing import Any as _Any

try:
    __version__ = _metadata.version("cict_jax")
except _metadata.PackageNotFoundError:  # imported from a source tree that is not installed
    __version__ = "0.0.0+unknown"


def load(workdir: str | _PathLike[str], step: int | None = None) -> tuple[_Any, _Any, int]:
    """(config, params, step) of the checkpoint in ``workdir`` (newest unless ``step``), for
    notebooks and scripts: ``(CICTTrainConfig, CICTParams, step)`` for a hierarchical model
    (`cict train`, or `cict import-torch` with a generator), ``(TrajectoryTrainConfig, params,
    step)`` for a trajectory model (`cict train-trajectory`, or an imported trajectory model
    alone). See ``cict_jax.pipeline.load_checkpoint``."""
    from cict_jax.pipeline.checkpoint import load_checkpoint

    return load_checkpoint(workdir, step)
