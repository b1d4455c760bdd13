"""`cict import-torch` / `cict export-torch` without PyTorch: the ``.pth`` reader is replaced by
NumPy state dicts of the original's names and layouts (the PyTorch-backed tests are in
test_torch_checkpoints_pytorch.py), so what is written, what every loader reads back, fine-tuning
and the errors are checked everywhere."""

import dataclasses
import hashlib
import json
import sys

import jax
import numpy as np
import pytest

import cict_jax
from cict_jax import cli
from cict_jax import config as config_lib
from cict_jax.io import checkpoints, torch_files
from cict_jax.models import trajectory_api as traj
from cict_jax.pipeline import (
    checkpoint_kind,
    init_generator_params,
    load_cict_checkpoint,
    torch_weights,
)
from cict_jax.train import combined, loop
from cict_jax.train import torch_checkpoints as tc

TINY = config_lib.preset("tiny")
MODEL = dataclasses.replace(TINY.trajectory, anchor="none")


def random_params(init, seed):
    rng = np.random.default_rng(seed)
    abstract = jax.eval_shape(lambda: init(jax.random.key(0)))
    return jax.tree.map(lambda s: rng.normal(0.0, 0.1, s.shape).astype(np.float32), abstract)


@pytest.fixture
def original_files(tmp_path, monkeypatch):
    """g.pth and model.pth as the reader returns them: the generator bare, the trajectory
    model under {"state_dict": ...} with DataParallel names. Returns (paths, params)."""
    g_params = random_params(lambda k: init_generator_params(k, TINY.intention), 1)
    t_params = random_params(lambda k: traj.init(k, MODEL), 2)
    contents = {
        "g.pth": torch_weights.generator_state_dict(g_params),
        "model.pth": {"epoch": 9, "state_dict": {
            f"module.{k}": v for k, v in
            torch_weights.trajectory_state_dict(t_params, MODEL).items()}},
    }
    paths = {}
    for name in contents:
        paths[name] = tmp_path / name
        paths[name].write_bytes(name.encode())  # hashed into the metadata
    monkeypatch.setattr(torch_files, "read_torch_file",
                        lambda path: contents[str(path).rsplit("/", 1)[-1]])
    return paths, {"generator": g_params, "trajectory": t_params}


def assert_same(a, b, rtol=0.0):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol)


def test_a_trajectory_model_alone_gives_a_trajectory_checkpoint_that_fine_tunes(
        original_files, tmp_path, toy_data_dir):
    paths, params = original_files
    workdir = tmp_path / "imported"
    summary = tc.import_torch(workdir, trajectory=paths["model.pth"], preset="tiny")
    assert summary["model"] == "trajectory" and summary["step"] == 0
    assert len(summary["dropped"]) == 15 and summary["initialised"] == []
    assert summary["imported"]["trajectory"]["sha256"] == hashlib.sha256(b"model.pth").hexdigest()
    config, loaded, step = cict_jax.load(workdir)
    assert isinstance(config, config_lib.TrajectoryTrainConfig) and step == 0
    assert config.model == MODEL
    assert json.loads((workdir / "config.json").read_text()) == config_lib.to_dict(config)
    # The file was written from these parameters in the original's units (export), so the
    # import gives them back (up to the rounding of the v0 weight's x 10 / 10).
    assert_same(loaded, params["trajectory"], rtol=1e-6)
    _, _, meta = checkpoints.read_json_items(workdir)
    assert meta["imported"]["trajectory"]["path"] == str(paths["model.pth"])
    # `cict eval` reads it like a trained checkpoint.
    assert cli.main(["eval", "--workdir", str(workdir), "--dataset", "toy_trajectories/tiny",
                     "--data-dir", str(toy_data_dir), "--split", "test", "--limit", "4",
                     "--batch-size", "2"]) == 0
    assert json.loads((workdir / "eval_test.json").read_text())["step"] == 0
    # `cict train-trajectory` resumes it: step 0, the imported weights, then trains on.
    tuned = config_lib.replace(config, {"dataset": "toy_trajectories/tiny", "batch_size": 2,
                                        "num_steps": 1, "eval_every": 0, "log_every": 1})
    summary = loop.train_and_evaluate(tuned, workdir, data_dir=toy_data_dir, progress=False)
    assert summary["start_step"] == 0 and summary["step"] == 1 and summary["params_finite"]


def test_a_generator_gives_a_hierarchical_checkpoint_with_the_rest_from_the_seed(
        original_files, tmp_path, capsys):
    paths, params = original_files
    workdir = tmp_path / "g_only"
    assert cli.main(["import-torch", "--generator", str(paths["g.pth"]), "--workdir",
                     str(workdir), "--config", "tiny", "--set", "dataset=synthetic_driving/x"]) == 0
    out = capsys.readouterr().out
    assert "no file for the discriminator" in out and "no file for the trajectory" in out
    assert checkpoint_kind(workdir) == "cict"
    config, loaded, step = load_cict_checkpoint(workdir)
    assert step == 0 and config.dataset == "synthetic_driving/x"
    assert config.trajectory.anchor == "none"  # the original's head, whatever the preset's
    assert_same(loaded.generator, params["generator"])
    # The whole training state restores, as `cict train` would resume it.
    abstract = jax.eval_shape(lambda: combined.create_cict_state(jax.random.key(0), config))
    _, state = checkpoints.restore(workdir, abstract)
    assert_same(state.gan.generator.params, params["generator"])
    assert int(state.gan.generator.step) == 0


def test_generator_and_trajectory_give_one_hierarchical_checkpoint(original_files, tmp_path):
    paths, params = original_files
    workdir = tmp_path / "both"
    summary = tc.import_torch(workdir, generator=paths["g.pth"], trajectory=paths["model.pth"],
                              preset="tiny")
    assert summary["initialised"] == ["discriminator"]
    config, loaded, _ = cict_jax.load(workdir)
    assert isinstance(config, config_lib.CICTTrainConfig)
    assert_same(loaded.generator, params["generator"])
    assert_same(loaded.trajectory, params["trajectory"], rtol=1e-6)


def test_errors_write_nothing(original_files, tmp_path, monkeypatch):
    paths, _ = original_files
    workdir = tmp_path / "never"
    # Both files swapped: both mismatches in one error.
    with pytest.raises(torch_weights.StateDictError) as err:
        tc.import_torch(workdir, generator=paths["model.pth"], trajectory=paths["g.pth"],
                        preset="tiny")
    text = str(err.value)
    assert "names are those of the original's trajectory model" in text
    assert "names are those of the original's generator" in text
    assert "missing: down1.model.0.weight, expected (8, 6, 4, 4)" in text
    assert "missing: cnn.conv1.weight, expected (8, 1, 5, 5)" in text
    with pytest.raises(ValueError, match="nothing to import"):
        tc.import_torch(workdir)
    with pytest.raises(ValueError, match="imported with its generator"):
        tc.import_torch(workdir, discriminator=paths["g.pth"], trajectory=paths["model.pth"])
    with pytest.raises(ValueError, match="no counterpart of anchor='origin'"):
        tc.import_torch(workdir, trajectory=paths["model.pth"], preset="tiny",
                        overrides={"model.anchor": "origin"})
    # A failure while writing (after everything was read and mapped) leaves nothing either.
    monkeypatch.setattr(checkpoints, "save", lambda *a, **k: (_ for _ in ()).throw(
        OSError("disk full")))
    with pytest.raises(OSError, match="disk full"):
        tc.import_torch(workdir, trajectory=paths["model.pth"], preset="tiny")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.pth", "model.pth"]
    # An existing directory with files in it is never written into.
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="exists and is not empty"):
        tc.import_torch(tmp_path / "full", trajectory=paths["model.pth"], preset="tiny")


def test_without_pytorch_the_commands_say_how_to_install_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", None)  # `import torch` raises ImportError
    (tmp_path / "g.pth").write_bytes(b"x")
    code = cli.main(["import-torch", "--generator", str(tmp_path / "g.pth"), "--workdir",
                     str(tmp_path / "w")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert "needs PyTorch" in err and "pip install -e '.[torch]'" in err
    assert not (tmp_path / "w").exists()
    with pytest.raises(torch_files.TorchNotInstalledError, match="writing"):
        torch_files.write_state_dict(tmp_path / "m.pth", {})
