"""The original PyTorch release's ``.pth`` files as checkpoints of this project, and back
(`cict import-torch`, `cict export-torch`).

    summary = import_torch("runs/original", generator="g_100000.pth",
                           trajectory="model_100000.pth")
    config, params, step = cict_jax.load("runs/original")       # like any trained checkpoint
    paths = export_torch("runs/mine", "exported/")               # g_<step>.pth, model_<step>.pth

An import writes what training writes (a training state at step 0 with fresh optimizer
states, the config as JSON beside it and in ``workdir/config.json``, the metadata with the
model kind), so `cict eval`, `cict plan`, `cict drive`, the planner and ``cict_jax.load``
read it unchanged and `cict train` / `cict train-trajectory` fine-tune it. A generator alone
or with a trajectory model gives a hierarchical (``"cict"``) checkpoint, a trajectory model
alone a trajectory checkpoint; a part without a file (D, or the trajectory model next to a
generator alone) starts from the config's seed and is listed in the metadata as
``initialised``. Every file is read and mapped before anything is written, the checkpoint is
written into a temporary directory beside ``workdir`` and renamed, so an error leaves no
``workdir`` behind.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax

from cict_jax import config as config_lib
from cict_jax.config import CICTTrainConfig, TrajectoryConfig, TrajectoryTrainConfig
from cict_jax.io import checkpoints, files, torch_files
from cict_jax.models import trajectory_api as traj
from cict_jax.pipeline import torch_weights
from cict_jax.pipeline.checkpoint import (
    CICT_MODEL_KIND,
    TRAJECTORY_MODEL_KIND,
    load_cict_checkpoint,
    load_trajectory_checkpoint,
)
from cict_jax.pipeline.models import init_discriminator_params
from cict_jax.train.state import create_trajectory_state
from cict_jax.train.tasks import create_cict_state

IMPORTED_STEP = 0
# The trajectory fields whose only value the original has (the neural head, not anchored, with
# the cos basis, reading v0); its sizes come from the preset and are checked against the files.
ORIGINAL_TRAJECTORY = {"head": "neural", "anchor": "none", "activation": "cos", "use_v0": True}


def original_config(
    kind: str,
    preset: str = "paper",
    overrides: Mapping[str, Any] | None = None,
    where: str = "override",
) -> CICTTrainConfig | TrajectoryTrainConfig:
    """The config of an imported checkpoint: the `cict train` preset ``preset`` (``paper``:
    the original's sizes), its trajectory model with the original's head
    (:data:`ORIGINAL_TRAJECTORY`), then ``overrides`` (dotted keys of the resulting config:
    ``trajectory.*`` for ``kind="cict"``, ``model.*`` for ``kind="trajectory"``)."""
    base = config_lib.preset(preset)
    model = dataclasses.replace(base.trajectory, **ORIGINAL_TRAJECTORY)
    if kind == CICT_MODEL_KIND:
        config: Any = dataclasses.replace(base, trajectory=model)
    elif kind == TRAJECTORY_MODEL_KIND:
        config = TrajectoryTrainConfig(model=model, loss=base.loss, optimizer=base.optimizer)
    else:
        raise ValueError(f"kind: expected {CICT_MODEL_KIND!r} or {TRAJECTORY_MODEL_KIND!r}, "
                         f"got {kind!r}")
    return config_lib.replace(config, dict(overrides or {}), where=where)


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _read_state_dict(path: str | Path) -> dict:
    return torch_weights.unwrap_state_dict(torch_files.read_torch_file(path), str(path))


def import_torch(
    workdir: str | Path,
    *,
    generator: str | Path | None = None,
    trajectory: str | Path | None = None,
    discriminator: str | Path | None = None,
    preset: str = "paper",
    overrides: Mapping[str, Any] | None = None,
    where: str = "override",
) -> dict[str, Any]:
    """Writes the original's weights as a checkpoint at step 0 in the new directory
    ``workdir`` (module docstring).

    Args:
      generator, discriminator: the original's ``g_*.pth`` / ``d_*.pth`` (D needs G).
      trajectory: its ``model_*.pth``.
      preset, overrides: the config (:func:`original_config`); the files' shapes must match it.
      where: how override errors name their source (the CLI passes ``"--set"``).
    Returns:
      a summary: ``workdir``, ``model`` (kind), ``step``, ``imported`` (part -> path and
      sha256), ``initialised`` (parts from the seed), ``dropped`` (the unused ``cnn.bn*``
      names), ``parameters`` (part -> count).
    Raises:
      ValueError (a :class:`torch_weights.StateDictError` listing every mismatch), OSError,
      ``torch_files.TorchNotInstalledError``; nothing is written then.
    """
    if generator is None and trajectory is None:
        raise ValueError("nothing to import: give a generator (g_*.pth) and/or a trajectory "
                         "model (model_*.pth)")
    if discriminator is not None and generator is None:
        raise ValueError("a discriminator (d_*.pth) is imported with its generator (g_*.pth)")
    workdir = Path(workdir).absolute()
    files.check_new_dir(workdir, "--workdir", "import")
    kind = CICT_MODEL_KIND if generator is not None else TRAJECTORY_MODEL_KIND
    config = original_config(kind, preset, overrides, where)
    model: TrajectoryConfig = config.trajectory if kind == CICT_MODEL_KIND else config.model
    torch_weights.check_original_trajectory_config(model)

    sources = {"generator": generator, "discriminator": discriminator, "trajectory": trajectory}
    sources = {part: Path(path) for part, path in sources.items() if path is not None}
    params: dict[str, Any] = {}
    dropped: list[str] = []
    mismatches = []  # of every file, so that one run lists everything to fix
    for part, path in sources.items():
        state_dict = _read_state_dict(path)
        try:
            if part == "generator":
                params[part] = torch_weights.generator_params_from_torch(
                    state_dict, config.intention, str(path))
            elif part == "discriminator":
                params[part] = torch_weights.discriminator_params_from_torch(
                    state_dict, config.intention, str(path))
            else:
                params[part], dropped = torch_weights.trajectory_params_from_torch(
                    state_dict, model, str(path))
        except torch_weights.StateDictError as err:
            mismatches.append(str(err))
    if mismatches:
        raise torch_weights.StateDictError("\n".join(mismatches))
    imported = {part: {"path": str(path.absolute()), "sha256": _sha256(path)}
                for part, path in sources.items()}

    if kind == CICT_MODEL_KIND:
        state = create_cict_state(config)
        gan = state.gan.replace(generator=state.gan.generator.replace(params=params["generator"]))
        if "discriminator" in params:
            gan = gan.replace(
                discriminator=gan.discriminator.replace(params=params["discriminator"]))
        trajectory_state = state.trajectory
        if "trajectory" in params:
            trajectory_state = trajectory_state.replace(params=params["trajectory"])
        state = state.replace(gan=gan, trajectory=trajectory_state)
        parts = ("generator", "discriminator", "trajectory")
    else:
        # jit-compiled: eager initialisation dispatches every small op on its own
        create = jax.jit(lambda: create_trajectory_state(jax.random.key(config.seed),
                                                         config.model, config.optimizer))
        state = create().replace(params=params["trajectory"])
        parts = ("trajectory",)
    initialised = [part for part in parts if part not in params]
    meta = {"model": kind, "dataset": config.dataset, "seed": config.seed,
            "data_position": IMPORTED_STEP, "imported": imported, "initialised": initialised}
    files.write_dir_atomically(
        workdir,
        lambda directory: checkpoints.save_workdir(directory, IMPORTED_STEP, state,
                                                   config_lib.to_dict(config), meta,
                                                   config.max_to_keep),
        "--workdir", "import")
    counts = {part: traj.num_params(value) for part, value in params.items()}
    return {"workdir": str(workdir), "model": kind, "step": IMPORTED_STEP,
            "imported": imported, "initialised": initialised, "dropped": dropped,
            "parameters": counts}


def export_torch(
    workdir: str | Path, out_dir: str | Path, step: int | None = None
) -> dict[str, Path]:
    """Writes the checkpoint of ``workdir`` (newest unless ``step``) as the original's files:
    ``out_dir/g_<step>.pth`` and ``d_<step>.pth`` (hierarchical checkpoints) and
    ``model_<step>.pth``, state dicts that the original's modules load with
    ``load_state_dict`` and run with its units (``torch_weights.trajectory_state_dict``).
    Everything is converted before the first file is written. Returns part -> path."""
    out_dir = Path(out_dir)
    step, saved, meta = checkpoints.read_json_items(workdir, step)
    # A head without a PyTorch counterpart is refused before anything else (torch included).
    if meta.get("model") == CICT_MODEL_KIND:
        model = config_lib.from_dict(CICTTrainConfig, saved, f"{workdir} config").trajectory
    else:
        model = config_lib.from_dict(TrajectoryTrainConfig, saved, f"{workdir} config").model
    torch_weights.check_original_trajectory_config(model)
    torch_files.import_torch(f"writing {out_dir}")  # before the (slow) loading
    state_dicts: dict[str, dict] = {}
    if meta.get("model") == CICT_MODEL_KIND:
        config, params, step = load_cict_checkpoint(workdir, step)
        target = {"gan": {"discriminator": {"params": jax.eval_shape(
            lambda: init_discriminator_params(jax.random.key(0), config.intention))}}}
        _, restored = checkpoints.restore_subtree(workdir, target, step)
        state_dicts["g"] = torch_weights.generator_state_dict(params.generator)
        state_dicts["d"] = torch_weights.discriminator_state_dict(
            restored["gan"]["discriminator"]["params"])
        state_dicts["model"] = torch_weights.trajectory_state_dict(params.trajectory,
                                                                   config.trajectory)
    else:
        config, params, step = load_trajectory_checkpoint(workdir, step)
        state_dicts["model"] = torch_weights.trajectory_state_dict(params, config.model)
    return {name: torch_files.write_state_dict(out_dir / f"{name}_{step}.pth", state_dict)
            for name, state_dict in state_dicts.items()}
