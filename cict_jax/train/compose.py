"""A hierarchical checkpoint composed of the intention module (G and D) of one `cict train`
checkpoint and a trajectory model trained on its own by `cict train-trajectory`
(`cict compose`).

    summary = compose_checkpoint("runs/drive", "runs/traj", "runs/drive_traj")
    config, params, step = cict_jax.load("runs/drive_traj")      # like any trained checkpoint

The trajectory model alone trains about ten times faster than the hierarchical model (no G
forward and backward pass per step), on the dataset's potential maps made from I_gt. So the
two stages can be trained apart: G once, the trajectory model as often as its data changes
(DAgger iterations), and the pair composed for `cict drive`, `cict eval` and `cict plan`.

The output's training state is G's and D's (parameters, optimizer states, step) from the
hierarchical checkpoint and the trajectory model's (parameters, optimizer state, step, dropout
key) from the trajectory checkpoint; its config is the hierarchical one with the trajectory
model's architecture, loss and optimizer in place of its own, and its step is the trajectory
model's, so `cict train` resumes from it as from that step. The trajectory model must read
potential maps of the hierarchical model's map size. The output is written into a temporary
directory beside ``out`` and renamed, so an error leaves nothing behind.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from cict_jax import config as config_lib
from cict_jax.config import CICTTrainConfig, ConfigError, TrajectoryTrainConfig
from cict_jax.io import checkpoints, files
from cict_jax.pipeline.checkpoint import CICT_MODEL_KIND, TRAJECTORY_MODEL_KIND, check_model_kind


def composed_config(cict: CICTTrainConfig, trajectory: TrajectoryTrainConfig,
                    where: str = "--trajectory") -> CICTTrainConfig:
    """``cict`` with the trajectory model, loss and optimizer of ``trajectory``. Raises
    ConfigError where the trajectory model cannot sit behind G: it must read potential maps
    of ``cict``'s map size."""
    model = trajectory.model
    if model.inputs != "potential_maps":
        raise ConfigError(f"{where}: the trajectory model reads {model.inputs!r}; behind G it "
                          "must read 'potential_maps'")
    ours, theirs = ((c.map_height, c.map_width) for c in (cict.trajectory, model))
    if ours != theirs:
        raise ConfigError(f"{where}: the trajectory model reads {theirs[0]} x {theirs[1]} "
                          f"potential maps; the hierarchical model makes {ours[0]} x {ours[1]}")
    try:
        return dataclasses.replace(cict, trajectory=model, loss=trajectory.loss,
                                   optimizer=trajectory.optimizer)
    except ConfigError as err:
        raise ConfigError(f"{where}: {err}") from None


def _restore(workdir: Path, kind: str) -> tuple[Any, Any, int, dict]:
    """(config, full training state, step, metadata) of ``workdir``'s newest checkpoint."""
    from cict_jax.train.averaging import training_state_template

    step, saved, meta = checkpoints.read_json_items(workdir)
    check_model_kind(workdir, meta, kind)
    config, template = training_state_template(kind, saved, workdir)
    return config, checkpoints.restore(workdir, template, step)[1], step, meta


def compose_checkpoint(generator: str | Path, trajectory: str | Path,
                       out: str | Path) -> dict[str, Any]:
    """Writes ``out``: G and D of the `cict train` checkpoint in ``generator`` and the
    trajectory model of the `cict train-trajectory` checkpoint in ``trajectory`` (newest
    checkpoints; module docstring). Returns ``out``, ``step`` and the two sources with their
    steps."""
    generator, trajectory = Path(generator), Path(trajectory)
    out = Path(out).absolute()
    files.check_new_dir(out, "--out", "compose")
    for path, flag in ((generator, "--generator"), (trajectory, "--trajectory")):
        if checkpoints.latest_step(path) is None:
            raise checkpoints.CheckpointError(f"{flag} {path}: no checkpoint found")
    cict_config, cict_state, g_step, meta = _restore(generator, CICT_MODEL_KIND)
    traj_config, traj_state, t_step, _ = _restore(trajectory, TRAJECTORY_MODEL_KIND)
    config = composed_config(cict_config, traj_config, f"--trajectory {trajectory}")
    state = dataclasses.replace(cict_state, trajectory=traj_state)
    sources = {"generator": str(generator.absolute()), "generator_step": int(g_step),
               "trajectory": str(trajectory.absolute()), "trajectory_step": int(t_step)}
    out_meta = {**meta, "composed_from": sources}
    files.write_dir_atomically(
        out,
        lambda directory: checkpoints.save_workdir(directory, int(t_step), state,
                                                   config_lib.to_dict(config), out_meta,
                                                   config.max_to_keep),
        "--out", "compose")
    return {"out": str(out), "step": int(t_step), **sources}
