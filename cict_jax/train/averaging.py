"""Checkpoint averaging: the weights of several checkpoints of one run, averaged into a new
checkpoint (`cict average-checkpoints`).

    summary = average_checkpoints("runs/drive", "runs/drive_avg", last=4)
    config, params, step = cict_jax.load("runs/drive_avg")      # like any trained checkpoint

With a constant learning rate the weights keep moving around a minimum, and open- and
closed-loop quality swing from one checkpoint to the next; the mean of the last few
checkpoints lies nearer the centre of that region (stochastic weight averaging, Izmailov et
al. 2018; checkpoint averaging as in machine translation). Every trained network's parameters
(G, D and the trajectory model of a hierarchical checkpoint; the trajectory model of a
trajectory checkpoint) are the arithmetic mean over the chosen steps, computed in float64 and
stored in the parameters' dtype. The rest of the state (optimizer moments, step counters,
dropout key) is the newest chosen checkpoint's, so `cict train` resumes from the average as
from that step. The networks have no running statistics (InstanceNorm, no BatchNorm), so
nothing has to be recomputed after averaging.

The output is a new workdir holding one checkpoint at the newest chosen step, with the run's
config and, in its metadata, ``averaged_steps``. It is written into a temporary directory
beside ``out`` and renamed, so an error leaves nothing behind.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from cict_jax import config as config_lib
from cict_jax.config import CICTTrainConfig, TrajectoryTrainConfig
from cict_jax.io import checkpoints, files
from cict_jax.pipeline.checkpoint import CICT_MODEL_KIND, TRAJECTORY_MODEL_KIND


def average_trees(trees: Sequence[Any]) -> Any:
    """The leaf-wise arithmetic mean of pytrees of one structure (float64 sums, each leaf
    returned in its own dtype). Raises ValueError for an empty sequence, a structure or shape
    that differs, or a leaf that is not floating point."""
    if not trees:
        raise ValueError("average_trees: expected at least one tree")
    structure = jax.tree.structure(trees[0])
    for i, tree in enumerate(trees[1:], 1):
        if jax.tree.structure(tree) != structure:
            raise ValueError(f"average_trees: tree {i} has another structure than tree 0")
    columns = zip(*(jax.tree.leaves(t) for t in trees), strict=True)
    means = []
    for column in columns:
        arrays = [np.asarray(x) for x in column]
        first = arrays[0]
        if not np.issubdtype(first.dtype, np.floating) and first.dtype.name != "bfloat16":
            raise ValueError(f"average_trees: a leaf of dtype {first.dtype} is not floating point")
        if any(a.shape != first.shape for a in arrays):
            raise ValueError(f"average_trees: leaf shapes differ: {[a.shape for a in arrays]}")
        total = np.zeros(first.shape, np.float64)
        for a in arrays:
            total += a.astype(np.float64)
        means.append((total / len(arrays)).astype(first.dtype))
    return jax.tree.unflatten(structure, means)


def training_state_template(kind: str, saved: dict, workdir: Path):
    """(config, abstract full training state) of a checkpoint's kind and saved config."""
    from cict_jax.train import combined, state

    if kind == CICT_MODEL_KIND:
        config = config_lib.from_dict(CICTTrainConfig, saved, f"{workdir} config")
        return config, jax.eval_shape(
            lambda: combined.create_cict_state(jax.random.key(0), config))
    config = config_lib.from_dict(TrajectoryTrainConfig, saved, f"{workdir} config")
    return config, jax.eval_shape(
        lambda: state.create_trajectory_state(jax.random.key(0), config.model, config.optimizer))


def _architecture(saved: dict) -> tuple:
    """What must agree between averaged checkpoints: the saved config's network shapes (G's,
    and the trajectory model's under ``trajectory`` or, for a trajectory run, ``model``)."""
    return (config_lib.architecture(saved.get("intention")),
            config_lib.architecture(saved.get("trajectory", saved.get("model"))))


def _with_averaged_params(kind: str, states: list[Any]) -> Any:
    """The newest state (last of ``states``) with every network's params replaced by the mean
    over ``states``."""
    newest = states[-1]
    if kind == CICT_MODEL_KIND:
        gan = newest.gan
        gan = gan.replace(
            generator=gan.generator.replace(
                params=average_trees([s.gan.generator.params for s in states])),
            discriminator=gan.discriminator.replace(
                params=average_trees([s.gan.discriminator.params for s in states])),
        )
        return newest.replace(
            gan=gan,
            trajectory=newest.trajectory.replace(
                params=average_trees([s.trajectory.params for s in states])),
        )
    return newest.replace(params=average_trees([s.params for s in states]))


def choose_steps(
    available: Sequence[int], steps: Sequence[int] | None, last: int | None, workdir: Path
) -> list[int]:
    """The steps to average, oldest first: ``steps`` (each must exist) or the ``last`` newest
    of ``available``; exactly one of the two is given, and at least two steps result."""
    if (steps is None) == (last is None):
        raise ValueError("choose the checkpoints by steps or by last, not both or neither")
    have = sorted(set(available))
    if steps is not None:
        chosen = sorted(set(int(s) for s in steps))
        missing = [s for s in chosen if s not in have]
        if missing:
            raise ValueError(f"{workdir}: no checkpoint at step(s) {missing}; it holds {have}")
    else:
        if last < 2:
            raise ValueError(f"last: expected >= 2 checkpoints to average, got {last}")
        if len(have) < last:
            raise ValueError(
                f"{workdir}: {len(have)} checkpoint(s) ({have}), fewer than the {last} asked "
                "for; training keeps max_to_keep of them (e.g. --set max_to_keep=8)")
        chosen = have[-last:]
    if len(chosen) < 2:
        raise ValueError(f"{workdir}: averaging needs at least two checkpoints, got {chosen}")
    return chosen


def average_checkpoints(
    workdir: str | Path,
    out: str | Path,
    *,
    steps: Sequence[int] | None = None,
    last: int | None = None,
) -> dict[str, Any]:
    """Writes the average of ``workdir``'s checkpoints at ``steps`` (or its ``last`` newest)
    as a new workdir ``out`` (module docstring). Every chosen checkpoint must be of one model
    kind and architecture. Returns ``workdir``, ``out``, ``model``, ``step`` (of the output,
    the newest chosen) and ``averaged_steps``."""
    from cict_jax.pipeline.checkpoint import check_model_kind

    workdir, out = Path(workdir), Path(out).absolute()
    files.check_new_dir(out, "--out", "average")
    chosen = choose_steps(checkpoints.all_steps(workdir), steps, last, workdir)
    items = {step: checkpoints.read_json_items(workdir, step)[1:] for step in chosen}
    saved, meta = items[chosen[-1]]
    kind = meta.get("model")
    if kind not in (CICT_MODEL_KIND, TRAJECTORY_MODEL_KIND):
        check_model_kind(workdir, meta, CICT_MODEL_KIND)
    for step, (other, other_meta) in items.items():
        if other_meta.get("model") != kind or _architecture(other) != _architecture(saved):
            raise checkpoints.CheckpointError(
                f"{workdir}: checkpoint {step} is of another model than checkpoint "
                f"{chosen[-1]}; only checkpoints of one architecture can be averaged")
    config, template = training_state_template(kind, saved, workdir)
    states = [checkpoints.restore(workdir, template, step)[1] for step in chosen]
    averaged = _with_averaged_params(kind, states)
    out_meta = {**meta, "averaged_steps": chosen, "averaged_from": str(workdir.absolute())}
    files.write_dir_atomically(
        out,
        lambda directory: checkpoints.save_workdir(directory, chosen[-1], averaged,
                                                   config_lib.to_dict(config), out_meta,
                                                   config.max_to_keep),
        "--out", "average")
    return {"workdir": str(workdir), "out": str(out), "model": kind, "step": chosen[-1],
            "averaged_steps": chosen}
