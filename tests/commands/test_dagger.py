"""`cict dagger` end to end on the tiny model: one iteration collects relabelled drives,
builds tiny_relabel from them, trains a copy of the base and drives it; a rerun resumes
without redoing a finished stage (also after a kill between stages), other settings are
refused, and the base workdir is not touched."""

import json
import shutil

import jax
import pytest

from cict_jax import cli
from cict_jax.closed_loop import runner
from cict_jax.commands import dagger
from cict_jax.io import checkpoints
from cict_jax.pipeline import checkpoint
from cict_jax.sim import takeover_log
from data_pipelines.synthetic_driving import synthetic_driving_dataset_builder as sd

ARGS = dict(iterations=1, steps=2, episodes=1, tasks="empty", route_length=35.0,
            dataset_config="tiny_relabel", drive_episodes=1, batch_size=1, precision="float32",
            progress=False)


def _tree(path):
    return sorted((str(p.relative_to(path)), p.stat().st_mtime_ns)
                  for p in path.rglob("*") if p.is_file() and p.name != ".lock")


def test_one_iteration_collects_builds_trains_and_drives(tiny_cict_workdir, tmp_path):
    base = tmp_path / "base"
    shutil.copytree(tiny_cict_workdir, base)
    base_files = _tree(base)
    base_step = checkpoints.latest_step(base)
    out = tmp_path / "dagger"
    state = dagger.run_dagger(base, out, **ARGS)

    assert _tree(base) == base_files
    (record,) = state["iterations"]
    collection = record["collection"]
    logs = sorted((out / "collections" / "iter1" / "logs").glob("*.npz"))
    assert collection["episodes"] == len(logs) == 1 and collection["frames"] > 0
    assert collection["learner_share"] == 1.0
    # tiny_relabel: tiny's 12 examples of its one training drive, plus the log's frames with
    # a complete rollout and ten past frames.
    spec = takeover_log.read_spec(logs[0])
    _, log = takeover_log.load_log(logs[0], sd.TINY_TOWN)
    assert spec.town_seed in dagger.drive_command.dataset_towns("synthetic_driving/tiny")[0]
    is_example, _ = sd.example_frames(log.perturbed, sd.ft.DEFAULT_NUM_FRAMES,
                                      sd.drive_lib.complete_rollouts(log))
    assert is_example.sum() > 0
    assert record["dataset"]["train_examples"] == 12 + is_example.sum()
    # Model 1 is the base trained 2 steps more on the built dataset.
    model = out / "models" / "iter1"
    config, _, step = checkpoint.load_cict_checkpoint(model)
    assert step == record["model"]["step"] == base_step + 2
    assert config.dataset == "synthetic_driving/tiny_relabel"
    assert max(checkpoints.all_steps(model)) == base_step + 2
    assert sorted(state["base"]) == ["drive", "step"] and state["base"]["step"] == base_step
    for name in ("base", "iter1"):
        summary = json.loads((out / "drives" / name / "summary.json").read_text())
        assert summary["tasks"].keys() == {"empty", "regular", "dense"}
    assert state["iterations"][0]["drive"]["overall"]["success_rate"] in (0.0, 100 / 3,
                                                                        200 / 3, 100.0)
    assert json.loads((out / dagger.STATE_FILE).read_text()) == state
    table = (out / dagger.TABLE_FILE).read_text().splitlines()
    assert table[2].startswith(f"| base | {base_step} |  | ")
    examples = record["dataset"]["train_examples"]
    assert table[3].startswith(f"| iter1 | {base_step + 2} | {examples} | ")

    # A rerun finds every stage done and changes nothing.
    done = _tree(out)
    assert dagger.run_dagger(base, out, **ARGS) == state
    assert [f for f in _tree(out) if f[0] not in (dagger.STATE_FILE, dagger.TABLE_FILE)] == [
        f for f in done if f[0] not in (dagger.STATE_FILE, dagger.TABLE_FILE)]
    with pytest.raises(runner.RunMismatchError, match="steps: 2 there, 3 now"):
        dagger.run_dagger(base, out, **{**ARGS, "steps": 3})

    # Killed after model 1 trained, before its drive was recorded: the rerun drives it again
    # (the same episodes, so the same scores) and leaves the collection, data and model alone.
    killed = json.loads((out / dagger.STATE_FILE).read_text())
    del killed["iterations"][0]["drive"]
    (out / dagger.STATE_FILE).write_text(json.dumps(killed))
    shutil.rmtree(out / "drives" / "iter1")
    kept = [f for f in _tree(out) if f[0].split("/")[0] in ("collections", "data", "models")]
    assert dagger.run_dagger(base, out, **ARGS) == state
    assert [f for f in _tree(out)
            if f[0].split("/")[0] in ("collections", "data", "models")] == kept
    assert (out / "drives" / "iter1" / "summary.json").exists()


def test_a_config_of_other_towns_or_not_of_relabelled_logs_is_refused(tiny_cict_workdir,
                                                                       tmp_path, capsys):
    with pytest.raises(ValueError, match="training towns are not those of the base model's "
                                         "dataset synthetic_driving/tiny"):
        dagger.run_dagger(tiny_cict_workdir, tmp_path / "a", iterations=1, steps=1, episodes=1,
                          dataset_config="drive_relabel")
    assert cli.main(["dagger", "--workdir", str(tiny_cict_workdir), "--out",
                     str(tmp_path / "b"), "--dataset-config", "drive_takeover"]) == 2
    assert "one of ['drive_relabel', 'tiny_relabel']" in capsys.readouterr().err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_cosine_decay_runs_each_iteration_from_the_full_rate_to_zero():
    from cict_jax import config as config_lib
    from cict_jax.train.optim import lr_factor_schedule

    base = config_lib.preset("tiny")
    constant = dagger.iteration_config(base, 500, 200, "synthetic_driving/tiny_relabel")
    assert constant.lr_schedule == base.lr_schedule and constant.num_steps == 700
    assert constant.dataset == "synthetic_driving/tiny_relabel"
    cosine = dagger.iteration_config(base, 500, 200, "synthetic_driving/tiny_relabel", "cosine")
    factor = lr_factor_schedule(cosine.lr_schedule, cosine.num_steps)
    # cos decay: 0.5 (1 + cos(pi (s - 500) / 200)) after step 500, 1 before it.
    for s, expected in ((0, 1.0), (500, 1.0), (550, 0.5 * (1 + 2 ** -0.5)), (600, 0.5),
                        (700, 0.0), (800, 0.0)):
        assert float(factor(s)) == pytest.approx(expected, abs=1e-6), s


def test_a_run_written_before_lr_decay_and_retrain_existed_resumes_as_constant_chain(tmp_path):
    # ... and without stopped cars, a setting added later still
    settings = dict(base="/b", steps=2, episodes=1, tasks=None, seed=1, route_length=None,
                    dataset_config="tiny_relabel", precision="auto", batch_size=1,
                    drive_episodes=0)  # no lr_decay, no retrain: written before they existed
    (tmp_path / dagger.STATE_FILE).write_text(json.dumps(
        {"settings": settings, "base": {}, "iterations": []}))
    now = {**settings, "lr_decay": "constant", "retrain": "chain", "stopped_cars": 0.0}
    state = dagger._read_state(tmp_path, now)
    assert state["iterations"] == []
    with pytest.raises(runner.RunMismatchError, match="lr_decay: 'constant' there, 'cosine' now"):
        dagger._read_state(tmp_path, {**now, "lr_decay": "cosine"})
    with pytest.raises(runner.RunMismatchError, match="stopped_cars: 0.0 there, 0.3 now"):
        dagger._read_state(tmp_path, {**now, "stopped_cars": 0.3})
    with pytest.raises(ValueError, match="--lr-decay linear: expected one of constant, cosine"):
        dagger.run_dagger("/nonexistent", tmp_path / "x", iterations=1, steps=1, episodes=1,
                          lr_decay="linear")
    with pytest.raises(ValueError, match="--stopped-cars 0.3: .* needs --retrain trajectory"):
        dagger.run_dagger("/nonexistent", tmp_path / "x", iterations=1, steps=1, episodes=1,
                          stopped_cars=0.3)


def test_retraining_the_trajectory_model_alone_composes_it_with_the_base_g(tiny_cict_workdir,
                                                                          tmp_path):
    base = tmp_path / "base"
    shutil.copytree(tiny_cict_workdir, base)
    out = tmp_path / "dagger"
    retrain = {**ARGS, "drive_episodes": 0, "steps": 3, "retrain": "trajectory",
               "lr_decay": "cosine", "stopped_cars": 0.5}
    state = dagger.run_dagger(base, out, **retrain)
    (record,) = state["iterations"]
    assert record["model"]["step"] == 3 and "drive" not in record
    trajectory = out / "trajectories" / "iter1"
    t_config, t_params, t_step = checkpoint.load_trajectory_checkpoint(trajectory)
    b_config, b_params, _ = checkpoint.load_cict_checkpoint(base)
    assert t_step == 3 and t_config.model == b_config.trajectory
    assert t_config.lr_schedule.kind == "cosine" and t_config.dataset.endswith("tiny_relabel")
    assert t_config.stopped_cars.probability == 0.5
    config, params, step = checkpoint.load_cict_checkpoint(out / "models" / "iter1")
    assert step == 3 and config.trajectory == b_config.trajectory
    leaves = lambda tree: [a.tobytes() for a in jax.tree.leaves(tree)]  # noqa: E731
    assert leaves(params.generator) == leaves(b_params.generator)
    assert leaves(params.trajectory) == leaves(t_params)
    assert leaves(params.trajectory) != leaves(b_params.trajectory)
    # A rerun finds the iteration done.
    assert dagger.run_dagger(base, out, **retrain) == state
    with pytest.raises(runner.RunMismatchError, match="retrain: 'trajectory' there, 'chain' now"):
        dagger.run_dagger(base, out, **{**retrain, "retrain": "chain", "stopped_cars": 0.0})
