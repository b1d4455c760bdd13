"""Checkpoint averaging: the mean against hand-worked values and against NumPy means of the
restored checkpoints, the rest of the state from the newest step, and the refusals."""

import shutil

import jax
import ml_dtypes
import numpy as np
import pytest

from cict_jax import cli
from cict_jax.io import checkpoints
from cict_jax.pipeline import checkpoint as ckpt
from cict_jax.train import averaging


def test_the_mean_of_two_trees_by_hand():
    a = {"w": np.array([1.0, 2.0], np.float32), "b": {"c": np.array(3.0, np.float32)}}
    b = {"w": np.array([3.0, 6.0], np.float32), "b": {"c": np.array(-1.0, np.float32)}}
    mean = averaging.average_trees([a, b])
    np.testing.assert_array_equal(mean["w"], [2.0, 4.0])
    assert mean["b"]["c"] == 1.0 and mean["w"].dtype == np.float32


def test_the_mean_keeps_a_bfloat16_leaf_s_dtype_and_sums_in_float64():
    x = np.array([1.0, 1.0 + 2**-7], ml_dtypes.bfloat16)
    mean = averaging.average_trees([{"x": x}] * 3)
    assert mean["x"].dtype == ml_dtypes.bfloat16
    np.testing.assert_array_equal(mean["x"], x)
    # Summed in float64: 60000 + 60000 overflows float16 (max 65504).
    y = averaging.average_trees([np.array([60000.0], np.float16)] * 2)
    assert np.isfinite(y).all() and y[0] == np.float16(60000.0)


@pytest.mark.parametrize("trees, message", [
    ([], "at least one"),
    ([{"a": np.zeros(2)}, {"b": np.zeros(2)}], "another structure"),
    ([np.zeros(2), np.zeros(3)], "shapes differ"),
    ([np.zeros(2, np.int32), np.zeros(2, np.int32)], "not floating point"),
])
def test_bad_trees_are_refused(trees, message):
    with pytest.raises(ValueError, match=message):
        averaging.average_trees(trees)


@pytest.mark.parametrize("steps, last, message", [
    (None, None, "not both or neither"),
    ([2, 4], 2, "not both or neither"),
    ([2, 6], None, r"no checkpoint at step\(s\) \[6\]"),
    ([4], None, "at least two"),
    (None, 3, "max_to_keep"),
    (None, 1, ">= 2"),
])
def test_the_choice_of_steps_is_checked(steps, last, message, tmp_path):
    with pytest.raises(ValueError, match=message):
        averaging.choose_steps([4, 2], steps, last, tmp_path)


def test_the_last_n_are_the_newest_oldest_first(tmp_path):
    assert averaging.choose_steps([750, 250, 1000, 500], None, 3, tmp_path) == [500, 750, 1000]


def _leaves_mean(*trees):
    return jax.tree.map(lambda *xs: np.mean(np.stack([np.asarray(x, np.float64) for x in xs]),
                                            axis=0), *trees)


def test_a_hierarchical_run_averages_g_and_the_trajectory_model(tiny_cict_workdir, tmp_path):
    out = tmp_path / "avg"
    assert cli.main(["average-checkpoints", "--workdir", str(tiny_cict_workdir), "--last", "2",
                     "--out", str(out)]) == 0
    config, params, step = ckpt.load_cict_checkpoint(out)
    assert step == 4
    _, p2, _ = ckpt.load_cict_checkpoint(tiny_cict_workdir, 2)
    _, p4, _ = ckpt.load_cict_checkpoint(tiny_cict_workdir, 4)
    expected = _leaves_mean(p2, p4)
    for got, want in zip(jax.tree.leaves(params), jax.tree.leaves(expected), strict=True):
        assert got.dtype == np.float32
        np.testing.assert_allclose(np.asarray(got), want, rtol=1e-6, atol=1e-7)
    # The checkpoints differ, so the mean is neither of them.
    assert any(not np.array_equal(a, b) for a, b in zip(jax.tree.leaves(p2), jax.tree.leaves(p4),
                                                         strict=True))
    _, _, meta = checkpoints.read_json_items(out)
    assert meta["averaged_steps"] == [2, 4] and meta["model"] == "cict"
    assert (out / "config.json").is_file()
    # The optimizer state is the newest step's: the trajectory model's Adam moments match.
    saved = checkpoints.read_json_items(out)[1]
    template = averaging.training_state_template("cict", saved, out)[1]
    _, avg_state = checkpoints.restore(out, template, 4)
    _, newest = checkpoints.restore(tiny_cict_workdir, template, 4)
    for got, want in zip(jax.tree.leaves(avg_state.trajectory.opt_state),
                         jax.tree.leaves(newest.trajectory.opt_state), strict=True):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    del config


def test_a_trajectory_run_averages_its_model(toy_data_dir, tmp_path):
    run = tmp_path / "traj"
    assert cli.main(["train-trajectory", "--preset", "tiny", "--workdir", str(run), "--data-dir",
                     str(toy_data_dir), "--no-progress", "--set", "num_steps=6",
                     "--set", "checkpoint_every=2", "--set", "max_to_keep=3"]) == 0
    out = tmp_path / "avg"
    assert cli.main(["average-checkpoints", "--workdir", str(run), "--steps", "2,6",
                     "--out", str(out)]) == 0
    _, params, step = ckpt.load_trajectory_checkpoint(out)
    assert step == 6
    want = _leaves_mean(ckpt.load_trajectory_checkpoint(run, 2)[1],
                        ckpt.load_trajectory_checkpoint(run, 6)[1])
    for got, expected in zip(jax.tree.leaves(params), jax.tree.leaves(want), strict=True):
        np.testing.assert_allclose(np.asarray(got), expected, rtol=1e-6, atol=1e-7)


def test_a_non_empty_output_is_refused_and_left_alone(tiny_cict_workdir, tmp_path):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="exists and is not empty"):
        averaging.average_checkpoints(tiny_cict_workdir, out, last=2)
    assert [p.name for p in out.iterdir()] == ["notes.txt"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".taken")]


def test_too_few_checkpoints_name_max_to_keep(tiny_cict_workdir, tmp_path, capsys):
    rc = cli.main(["average-checkpoints", "--workdir", str(tiny_cict_workdir), "--last", "3",
                   "--out", str(tmp_path / "o")])
    assert rc == 2
    assert "max_to_keep" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_checkpoints_of_two_architectures_are_refused(tiny_cict_workdir, tmp_path):
    run = tmp_path / "mixed"
    shutil.copytree(tiny_cict_workdir, run)
    meta_file = checkpoints.checkpoint_dir(run) / "2" / "config" / "metadata"
    meta_file.write_text(meta_file.read_text().replace('"gru_hidden": 32', '"gru_hidden": 33'))
    with pytest.raises(checkpoints.CheckpointError, match="another model"):
        averaging.average_checkpoints(run, tmp_path / "o", last=2)


@pytest.mark.parametrize("args, message", [
    (["--last", "1"], "expected an integer >= 2"),
    (["--steps", "4"], "at least two"),
    (["--steps", "a,b"], "comma-separated"),
    (["--last", "2", "--steps", "2,4"], "not allowed with"),
])
def test_bad_arguments_are_one_line_errors(args, message, tiny_cict_workdir, tmp_path, capsys):
    rc = cli.main(["average-checkpoints", "--workdir", str(tiny_cict_workdir), "--out",
                   str(tmp_path / "o"), *args])
    assert rc == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
