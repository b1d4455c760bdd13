"""Loading trained models for inference: the config saved beside the weights, the weights
themselves (without the optimizer states they were trained with), the model kind.

    config, params, step = load_checkpoint(workdir)              # either kind, by its metadata
    config, params, step = load_cict_checkpoint(workdir)         # CICTParams
    config, params, step = load_trajectory_checkpoint(workdir)   # trajectory model params
    checkpoint_kind(workdir)                                     # "cict", "trajectory" or None

Checkpoints imported from the original's PyTorch files (`cict import-torch`) are of the same
two kinds and load the same way.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax

from cict_jax import config as config_lib
from cict_jax.config import CICTTrainConfig, TrajectoryTrainConfig
from cict_jax.io import checkpoints
from cict_jax.models import trajectory_api as traj
from cict_jax.pipeline.models import CICTParams, init_generator_params

CICT_MODEL_KIND = "cict"  # written by `cict train`
TRAJECTORY_MODEL_KIND = "trajectory"  # written by `cict train-trajectory`
_WRITTEN_BY = {CICT_MODEL_KIND: "cict train", TRAJECTORY_MODEL_KIND: "cict train-trajectory"}


def check_model_kind(workdir: str | Path, meta: dict[str, Any], expected: str) -> None:
    """Raises CheckpointError unless the checkpoint metadata ``meta`` says ``expected``."""
    if meta.get("model") != expected:
        raise checkpoints.CheckpointError(
            f"{workdir}: checkpoint holds a {meta.get('model')!r} model, expected {expected!r} "
            f"(written by `{_WRITTEN_BY.get(expected, expected)}`)"
        )


def checkpoint_kind(workdir: str | Path) -> str | None:
    """The ``model`` entry of the newest checkpoint's metadata (``"cict"``, ``"trajectory"``),
    or None when ``workdir`` holds no checkpoint."""
    if checkpoints.latest_step(workdir) is None:
        return None
    return checkpoints.read_json_items(workdir)[2].get("model")


def _abstract(fn) -> Any:
    return jax.eval_shape(lambda: fn(jax.random.key(0)))


def load_cict_checkpoint(
    workdir: str | Path, step: int | None = None
) -> tuple[CICTTrainConfig, CICTParams, int]:
    """(config, CICTParams, step) of a trained hierarchical model, from the workdir alone
    (newest checkpoint unless ``step``)."""
    step, saved, meta = checkpoints.read_json_items(workdir, step)
    check_model_kind(workdir, meta, CICT_MODEL_KIND)
    config = config_lib.from_dict(CICTTrainConfig, saved, f"{workdir} config")
    target = {
        "gan": {"generator": {"params": _abstract(
            lambda k: init_generator_params(k, config.intention))}},
        "trajectory": {"params": _abstract(lambda k: traj.init(k, config.trajectory))},
    }
    step, restored = checkpoints.restore_subtree(workdir, target, step)
    params = CICTParams(generator=restored["gan"]["generator"]["params"],
                        trajectory=restored["trajectory"]["params"])
    return config, params, step


def load_trajectory_checkpoint(
    workdir: str | Path, step: int | None = None
) -> tuple[TrajectoryTrainConfig, Any, int]:
    """(config, params, step) of a trained trajectory model, from the workdir alone."""
    step, saved, meta = checkpoints.read_json_items(workdir, step)
    check_model_kind(workdir, meta, TRAJECTORY_MODEL_KIND)
    config = config_lib.from_dict(TrajectoryTrainConfig, saved, f"{workdir} config")
    target = {"params": _abstract(lambda k: traj.init(k, config.model))}
    step, restored = checkpoints.restore_subtree(workdir, target, step)
    return config, restored["params"], step


def load_checkpoint(
    workdir: str | Path, step: int | None = None
) -> tuple[CICTTrainConfig | TrajectoryTrainConfig, Any, int]:
    """(config, params, step) of any checkpoint in ``workdir`` (newest unless ``step``), by the
    model kind in its metadata: a hierarchical one (`cict train`, or imported with a
    generator) gives ``(CICTTrainConfig, CICTParams, step)``, a trajectory one (`cict
    train-trajectory`, or an imported trajectory model alone) ``(TrajectoryTrainConfig,
    params, step)``. Raises CheckpointError for a missing checkpoint or an unknown kind."""
    _, _, meta = checkpoints.read_json_items(workdir, step)
    kind = meta.get("model")
    if kind == CICT_MODEL_KIND:
        return load_cict_checkpoint(workdir, step)
    if kind == TRAJECTORY_MODEL_KIND:
        return load_trajectory_checkpoint(workdir, step)
    raise checkpoints.CheckpointError(
        f"{workdir}: checkpoint holds a {kind!r} model; expected {CICT_MODEL_KIND!r} or "
        f"{TRAJECTORY_MODEL_KIND!r}"
    )
