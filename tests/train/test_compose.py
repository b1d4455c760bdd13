"""`cict compose`: G and D of a hierarchical checkpoint with the trajectory model of a
trajectory checkpoint, restored bit for bit, resumable by `cict train`, and the refusals."""

import dataclasses
import json
import shutil

import jax
import numpy as np
import pytest

from cict_jax import cli
from cict_jax import config as config_lib
from cict_jax.config import ConfigError, TrajectoryConfig
from cict_jax.io import checkpoints
from cict_jax.pipeline import checkpoint as ckpt
from cict_jax.train import compose


def _equal(a, b) -> bool:
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(np.array_equal(x, y) for x, y in zip(la, lb, strict=True))


@pytest.fixture(scope="module")
def trajectory_workdir(tmp_path_factory, synthetic_tiny_dir):
    """The tiny trajectory model, wider than the tiny hierarchical model's and with coordinate
    channels, trained 3 steps on synthetic_driving/tiny's I_gt maps."""
    workdir = tmp_path_factory.mktemp("compose") / "trajectory"
    rc = cli.main(["train-trajectory", "--preset", "tiny", "--dataset", "synthetic_driving/tiny",
                   "--data-dir", str(synthetic_tiny_dir), "--workdir", str(workdir),
                   "--steps", "3", "--batch-size", "2", "--no-progress",
                   "--set", "model.gru_hidden=48", "--set", "model.coord_channels=true",
                   "--set", "model.anchor=origin", "--set", "model.time_init_scale=5",
                   "--set", "eval_every=0"])
    assert rc == 0
    return workdir


def test_the_composed_checkpoint_holds_both_models_and_trains_on(
        tiny_cict_workdir, trajectory_workdir, synthetic_tiny_dir, tmp_path, capsys):
    out = tmp_path / "composed"
    assert cli.main(["compose", "--generator", str(tiny_cict_workdir), "--trajectory",
                     str(trajectory_workdir), "--out", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["step"] == summary["trajectory_step"] == 3
    assert summary["generator_step"] == checkpoints.latest_step(tiny_cict_workdir)

    config, params, step = ckpt.load_cict_checkpoint(out)
    g_config, g_params, _ = ckpt.load_cict_checkpoint(tiny_cict_workdir)
    t_config, t_params, _ = ckpt.load_trajectory_checkpoint(trajectory_workdir)
    assert step == 3
    assert _equal(params.generator, g_params.generator)
    assert _equal(params.trajectory, t_params)
    assert config.trajectory == t_config.model and config.trajectory.gru_hidden == 48
    assert (config.loss, config.optimizer) == (t_config.loss, t_config.optimizer)
    assert config.intention == g_config.intention and config.dataset == g_config.dataset
    meta = checkpoints.read_json_items(out)[2]
    assert meta["model"] == ckpt.CICT_MODEL_KIND
    assert meta["composed_from"]["trajectory"] == str(trajectory_workdir.absolute())

    # The whole training state is there: `cict train` resumes from it.
    resumed = tmp_path / "resumed"
    shutil.copytree(out, resumed)
    assert cli.main(["train", "--workdir", str(resumed), "--data-dir", str(synthetic_tiny_dir),
                     "--preset", "tiny", "--steps", "4", "--no-progress",
                     "--set", "trajectory.gru_hidden=48",
                     "--set", "trajectory.coord_channels=true",
                     "--set", "intention.loss.unpaired_route=false"]) == 0
    assert checkpoints.latest_step(resumed) == 4


def test_swapped_or_missing_workdirs_are_refused_and_leave_nothing(
        tiny_cict_workdir, trajectory_workdir, tmp_path):
    with pytest.raises(checkpoints.CheckpointError, match="holds a 'trajectory' model, "
                                                          "expected 'cict'"):
        compose.compose_checkpoint(trajectory_workdir, trajectory_workdir, tmp_path / "a")
    with pytest.raises(checkpoints.CheckpointError, match="holds a 'cict' model, "
                                                          "expected 'trajectory'"):
        compose.compose_checkpoint(tiny_cict_workdir, tiny_cict_workdir, tmp_path / "b")
    (tmp_path / "empty").mkdir()
    with pytest.raises(checkpoints.CheckpointError, match="--trajectory .*empty: no checkpoint"):
        compose.compose_checkpoint(tiny_cict_workdir, tmp_path / "empty", tmp_path / "c")
    assert not any((tmp_path / name).exists() for name in "abc")


@pytest.mark.parametrize("model, message", [
    (dict(inputs="camera"), "reads 'camera'; behind G it must read 'potential_maps'"),
    (dict(map_height=128, map_width=128), "reads 128 x 128 potential maps; the hierarchical "
                                          "model makes 200 x 400"),
    (dict(anchor="origin_acceleration"), "accel0_source"),
])
def test_a_trajectory_model_that_cannot_sit_behind_g_is_refused(model, message):
    cict = config_lib.preset("tiny")
    trajectory = config_lib.trajectory_preset("tiny")
    trajectory = dataclasses.replace(trajectory, model=TrajectoryConfig(
        **{**dataclasses.asdict(trajectory.model), **model}))
    with pytest.raises(ConfigError, match=message):
        compose.composed_config(cict, trajectory, "--trajectory T")


def test_the_drive_trajectory_preset_is_the_drive_preset_s_trajectory_model():
    cict = config_lib.preset("drive")
    trajectory = config_lib.trajectory_preset("drive")
    assert trajectory.model == cict.trajectory
    assert trajectory.dataset == "synthetic_driving/drive_relabel"
    assert trajectory.lr_schedule.kind == "cosine" and trajectory.num_steps == 1500
    assert trajectory.stopped_cars.probability == 0.25
    assert compose.composed_config(cict, trajectory).trajectory == cict.trajectory
