"""Training the baselines of the comparative study (NI+DT, DI+CT) on synthetic_driving/tiny:
a few steps of the HOS train step lower the loss, and `cict train-trajectory` / `cict eval`
run them end to end."""

import json

import jax
import numpy as np
import pytest

from cict_jax import cli
from cict_jax import config as config_lib
from cict_jax.io import input_pipeline
from cict_jax.pipeline.predict import batch_from_host
from cict_jax.train.state import create_trajectory_state
from cict_jax.train.steps import make_trajectory_loss, make_trajectory_train_step
from data_pipelines import build

TINY_CAMERA = {
    "dataset": "synthetic_driving/tiny", "batch_size": 4, "queries_per_sample": 8,
    "optimizer.learning_rate": 1e-3, "model.inputs": "camera", "model.anchor": "origin",
    "model.time_init_scale": 5.0,
}
VARIANTS = {
    "NI+DT": {"model.encoder": "stacked", "model.head": "discrete"},
    "DI+CT": {"model.branches": "command"},
    "CT anchored at a0": {"model.anchor": "origin_acceleration"},
    "CT anchored at the causal a0": {"model.anchor": "origin_acceleration",
                                     "model.accel0_source": "history"},
}


def _config(variant: str):
    return config_lib.replace(config_lib.trajectory_preset("tiny"),
                              {**TINY_CAMERA, **VARIANTS[variant]})


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_a_few_steps_lower_the_loss_of_the_camera_baselines(variant, synthetic_tiny_dir):
    config = _config(variant)
    source = build.data_source(config.dataset, "train", synthetic_tiny_dir)
    everything = batch_from_host(next(input_pipeline.eval_batches(source, len(source),
                                                                  model=config.model)))
    # The batch is an argument, not a closed-over constant (XLA would constant-fold it).
    loss_fn = jax.jit(lambda p, b: make_trajectory_loss(config.model, config.loss, 0)(
        p, b, jax.random.key(0), False)[0])
    state = create_trajectory_state(jax.random.key(0), config.model, config.optimizer)
    step = jax.jit(make_trajectory_train_step(config))
    before = float(loss_fn(state.params, everything))
    batches = input_pipeline.train_iterator(source, config.batch_size, seed=0,
                                            model=config.model)
    for _ in range(12):
        state, metrics = step(state, next(batches))
    after = float(loss_fn(state.params, everything))
    assert np.isfinite(after) and after < 0.7 * before, (before, after)


def test_cli_trains_and_evaluates_a_command_branched_camera_model(synthetic_tiny_dir,
                                                                  tmp_path, capsys):
    """DI+DT through the command line: `--set model.inputs=camera` etc., then `cict eval`
    with the same metrics as every other model."""
    workdir = tmp_path / "di_dt"
    sets = ["model.inputs=camera", "model.branches=command", "model.head=discrete",
            "model.encoder=stacked"]
    rc = cli.main(["train-trajectory", "--preset", "tiny", "--dataset",
                   "synthetic_driving/tiny", "--data-dir", str(synthetic_tiny_dir),
                   "--workdir", str(workdir), "--steps", "2", "--no-progress",
                   *[arg for s in sets for arg in ("--set", s)]])
    assert rc == 0
    saved = json.loads((workdir / "config.json").read_text())["model"]
    assert (saved["inputs"], saved["branches"], saved["head"], saved["encoder"]) == (
        "camera", "command", "discrete", "stacked")
    capsys.readouterr()
    figure = tmp_path / "figure.png"
    assert cli.main(["eval", "--workdir", str(workdir), "--data-dir", str(synthetic_tiny_dir),
                     "--split", "validation", "--batch-size", "4", "--no-progress",
                     "--figure", str(figure)]) == 0
    out = capsys.readouterr().out
    assert "| CICT (CT) |" in out
    assert figure.read_bytes().startswith(b"\x89PNG")
    rows = json.loads((workdir / "eval_validation.json").read_text())["metrics"]
    assert set(rows["CICT (CT)"]) >= {"ADE", "FDE", "S", "num_samples"}
    assert rows["CICT (CT)"]["num_samples"] == len(
        build.data_source("synthetic_driving/tiny", "validation", synthetic_tiny_dir))
    assert np.isfinite(rows["CICT (CT)"]["ADE"])
    # A camera model evaluated on a dataset without camera frames is refused by name.
    assert cli.main(["eval", "--workdir", str(workdir), "--data-dir", str(tmp_path / "none"),
                     "--dataset", "toy_trajectories/tiny", "--no-progress"]) == 2
    assert ("cict eval: error: dataset 'toy_trajectories/tiny' has no 'past_images' feature"
            in capsys.readouterr().err)


def test_cli_trains_and_evaluates_a_model_anchored_at_the_measured_acceleration(
        synthetic_tiny_dir, tmp_path, capsys):
    """`--set model.anchor=origin_acceleration` end to end: the condition reads a0 from the
    labels in training and in `cict eval`, and the evaluated trajectories start with it."""
    from cict_jax import pipeline
    from cict_jax.models import trajectory_api as traj

    workdir = tmp_path / "ct_a0"
    rc = cli.main(["train-trajectory", "--preset", "tiny", "--dataset",
                   "synthetic_driving/tiny", "--data-dir", str(synthetic_tiny_dir),
                   "--workdir", str(workdir), "--steps", "2", "--no-progress",
                   "--set", "model.anchor=origin_acceleration"])
    assert rc == 0
    capsys.readouterr()
    assert cli.main(["eval", "--workdir", str(workdir), "--data-dir", str(synthetic_tiny_dir),
                     "--split", "validation", "--batch-size", "4", "--no-progress"]) == 0
    rows = json.loads((workdir / "eval_validation.json").read_text())["metrics"]
    assert {"CICT (CT)", "CTRA"} <= set(rows) and np.isfinite(rows["CICT (CT)"]["ADE"])
    train_config, params, _ = pipeline.load_trajectory_checkpoint(workdir)
    model_config = train_config.model
    assert model_config.anchor == "origin_acceleration"
    source = build.data_source("synthetic_driving/tiny", "validation", synthetic_tiny_dir)
    batch = batch_from_host(next(input_pipeline.eval_batches(source, 4, model=model_config)))
    cond = traj.encode_batch(params, batch, model_config)
    kin = traj.batch_kinematics(params, cond, jax.numpy.zeros((4, 1)), model_config)
    np.testing.assert_allclose(kin.acceleration[:, 0], batch.labels.accelerations[:, 0],
                               atol=1e-4)
