import jax
import numpy as np
import pytest

from cict_jax import config as config_lib
from cict_jax.io import checkpoints, writers
from cict_jax.pipeline import load_trajectory_checkpoint
from cict_jax.train import loop

# The tiny preset's networks (what resuming and checkpointing do does not depend on the width).
CONFIG = config_lib.replace(
    config_lib.trajectory_preset("tiny"),
    {
        "dataset": "toy_trajectories/tiny",
        "batch_size": 4,
        "num_steps": 4,
        "checkpoint_every": 2,
        "log_every": 1,
        "eval_every": 0,
    },
)


def leaves(params):
    return [np.asarray(x) for x in jax.tree.leaves(params)]


def test_resume_after_stop_is_bit_identical(toy_data_dir, tmp_path):
    straight = tmp_path / "straight"
    loop.train_and_evaluate(CONFIG, straight, data_dir=toy_data_dir, progress=False)
    resumed = tmp_path / "resumed"
    first = loop.train_and_evaluate(
        CONFIG, resumed, data_dir=toy_data_dir, progress=False, stop_after=2
    )
    assert first["step"] == 2 and checkpoints.latest_step(resumed) == 2
    second = loop.train_and_evaluate(CONFIG, resumed, data_dir=toy_data_dir, progress=False)
    assert second["start_step"] == 2 and second["step"] == 4
    _, params_a, step_a = load_trajectory_checkpoint(straight)
    config_b, params_b, step_b = load_trajectory_checkpoint(resumed)
    assert step_a == step_b == 4 and config_b == CONFIG
    for a, b in zip(leaves(params_a), leaves(params_b), strict=False):
        np.testing.assert_array_equal(a, b)
    records = writers.read_jsonl(resumed / "metrics.jsonl")
    losses_resumed = {r["step"]: r["loss"] for r in records if r["split"] == "train"}
    losses_straight = {r["step"]: r["loss"] for r in writers.read_jsonl(straight / "metrics.jsonl")}
    assert losses_resumed == losses_straight
    assert (straight / "tensorboard" / "train").is_dir()
    # Without evaluations, the sample panel is drawn at the end: PNG and TensorBoard image.
    (panel_path,) = (straight / "samples").glob("step_*.png")
    assert panel_path.name == "step_000004.png"
    images = writers.read_tensorboard_images(straight / "tensorboard" / "validation")
    assert [step for step, _ in images[loop.SAMPLE_IMAGE_TAG]] == [4]


def test_the_trajectory_sample_panel_draws_prediction_and_label_on_the_map():
    from cict_jax import potential_map as pm
    from cict_jax.train.tasks import trajectory_sample_panel

    maps = np.full((1, 2, pm.MAP_HEIGHT, pm.MAP_WIDTH), 127, np.uint8)
    times = np.linspace(0.0, 3.0, 7, dtype=np.float32)[None]
    label = np.stack([times[0] * 5.0, np.zeros(7)], -1)[None]           # straight ahead
    predicted = np.stack([times[0] * 5.0, times[0] * 2.0], -1)[None]    # drifting left
    host = {"maps": maps, "positions": label, "valid": np.ones((1, 7), bool)}
    panel = trajectory_sample_panel(host, predicted)
    red = np.all(panel == (230, 0, 0), axis=-1)
    green = np.all(panel == (0, 200, 0), axis=-1)
    assert red.sum() > 20 and green.sum() > 20
    # The label runs straight up the middle; the prediction leaves it towards the left.
    green_cols, red_cols = np.nonzero(green)[1], np.nonzero(red)[1]
    assert np.ptp(green_cols) <= 6 and abs(np.median(green_cols) - 200) <= 2
    assert red_cols.min() < green_cols.min() - 10


def test_checkpoint_of_another_model_config_is_refused(toy_data_dir, tmp_path):
    loop.train_and_evaluate(CONFIG, tmp_path, data_dir=toy_data_dir, progress=False, stop_after=2)
    other = config_lib.replace(CONFIG, {"model.activation": "relu"})
    with pytest.raises(checkpoints.CheckpointError, match="differs"):
        loop.train_and_evaluate(other, tmp_path, data_dir=toy_data_dir, progress=False)


def test_resume_after_the_process_is_killed(toy_data_dir, tmp_path):
    """A training process killed with SIGKILL resumes from its last complete checkpoint and
    ends with the same parameters as an uninterrupted run."""
    import os
    import signal
    import subprocess
    import sys
    import time

    killed = tmp_path / "killed"
    cmd = [
        sys.executable, "-m", "cict_jax.cli", "train-trajectory", "--preset", "tiny",
        "--dataset", "toy_trajectories/tiny", "--data-dir", str(toy_data_dir),
        "--workdir", str(killed), "--steps", "400", "--batch-size", "4",
        "--set", "checkpoint_every=2", "--set", "eval_every=0", "--set", "log_every=1",
        "--no-progress",
    ]
    # The child shares the suite's compilation cache: the resumed and the straight runs below
    # then load its train step instead of compiling it.
    env = dict(os.environ, JAX_PLATFORMS="cpu",
               JAX_COMPILATION_CACHE_DIR=str(jax.config.jax_compilation_cache_dir),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0.5")
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    try:
        while checkpoints.latest_step(killed) is None or checkpoints.latest_step(killed) < 4:
            assert proc.poll() is None, "training exited before it was killed"
            assert time.time() < deadline, "no checkpoint within 300 s"
            time.sleep(0.5)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    saved = checkpoints.latest_step(killed)
    assert saved is not None and saved >= 4
    target = saved + 2
    resumed_cfg = config_lib.replace(CONFIG, {"num_steps": target})
    summary = loop.train_and_evaluate(resumed_cfg, killed, data_dir=toy_data_dir, progress=False)
    assert summary["start_step"] == saved and summary["step"] == target
    straight = tmp_path / "straight"
    loop.train_and_evaluate(resumed_cfg, straight, data_dir=toy_data_dir, progress=False)
    _, params_a, _ = load_trajectory_checkpoint(straight)
    _, params_b, _ = load_trajectory_checkpoint(killed)
    for a, b in zip(leaves(params_a), leaves(params_b), strict=True):
        np.testing.assert_array_equal(a, b)
    # The killed run's records after its checkpoint are replaced, not repeated.
    steps = [r["step"] for r in writers.read_jsonl(killed / "metrics.jsonl")
             if r["split"] == "train"]
    assert steps == list(range(1, target + 1))
    straight_losses = [r["loss"] for r in writers.read_jsonl(straight / "metrics.jsonl")]
    assert [r["loss"] for r in writers.read_jsonl(killed / "metrics.jsonl")] == straight_losses


def test_the_hierarchical_task_takes_the_datasets_camera(synthetic_tiny_dir):
    from cict_jax import geometry
    from data_pipelines import build

    low = geometry.carla_camera(z=1.6)
    config = config_lib.replace(config_lib.preset("tiny"), {"camera.translation": low.t.tolist()})
    task = loop.make_task(config, synthetic_tiny_dir)
    assert task.config.camera == build.dataset_camera("synthetic_driving/tiny", synthetic_tiny_dir)
    assert task.config.camera != config.camera
    assert task.model_kind == "cict" and task.config.intention == config.intention
    with pytest.raises(TypeError, match="TrajectoryTrainConfig or a CICTTrainConfig"):
        loop.make_task(object())


def test_a_hierarchical_task_refuses_a_dataset_without_a_camera(synthetic_tiny_dir,
                                                                 monkeypatch):
    from data_pipelines import build

    # As a build that records no camera reads (no metadata 'camera').
    monkeypatch.setattr(build, "dataset_camera", lambda dataset, data_dir=None: None)
    with pytest.raises(ValueError, match="records no camera"):
        loop.make_task(config_lib.preset("tiny"), synthetic_tiny_dir)


def _saved_dtypes(workdir, step):
    """The dtypes of the state's arrays as written on disk (orbax metadata, nothing cast)."""
    import orbax.checkpoint as ocp

    path = checkpoints.checkpoint_dir(workdir) / str(step) / "state"
    metadata = ocp.StandardCheckpointer().metadata(path)
    tree = getattr(metadata, "item_metadata", metadata)
    return {str(np.dtype(leaf.dtype)) for leaf in jax.tree.leaves(tree) if hasattr(leaf, "dtype")}


def test_a_checkpoint_trained_in_bfloat16_resumes_and_runs_in_float32(toy_data_dir, tmp_path):
    from cict_jax.models import trajectory_api as traj

    small = CONFIG  # its float32 train step is the one the other tests compile
    fast = config_lib.replace(small, {"model.compute_dtype": "bfloat16"})
    loop.train_and_evaluate(fast, tmp_path, data_dir=toy_data_dir, progress=False, stop_after=2)
    assert "float32" in _saved_dtypes(tmp_path, 2)
    assert not {"bfloat16", "float16"} & _saved_dtypes(tmp_path, 2)
    # Resuming in float32 is allowed: the precision does not change the parameters.
    second = loop.train_and_evaluate(small, tmp_path, data_dir=toy_data_dir, progress=False)
    assert second["start_step"] == 2 and second["step"] == 4
    config, params, _ = load_trajectory_checkpoint(tmp_path)
    assert config.model.compute_dtype == "float32"
    assert {x.dtype for x in jax.tree.leaves(params)} == {np.dtype("float32")}
    # ... and the float32-trained parameters run in bfloat16.
    rng = np.random.default_rng(0)
    m = config.model
    maps = rng.uniform(-1, 1, (2, m.num_frames, m.map_height, m.map_width)).astype(np.float32)
    v0 = np.asarray([2.0, 6.0], np.float32)
    exact = traj.encode(params, maps, v0, m)
    approx = traj.encode(params, maps, v0, fast.model)
    assert np.all(np.isfinite(approx))
    assert float(np.max(np.abs(approx - exact))) < 0.05 * float(np.max(np.abs(exact))) + 1e-3


def test_a_corrupt_newest_checkpoint_falls_back_to_the_newest_intact_one(toy_data_dir,
                                                                          tmp_path):
    import shutil

    straight = tmp_path / "straight"
    loop.train_and_evaluate(CONFIG, straight, data_dir=toy_data_dir, progress=False)
    work = tmp_path / "work"
    loop.train_and_evaluate(CONFIG, work, data_dir=toy_data_dir, progress=False)
    assert checkpoints.all_steps(work) == [4, 2]
    shutil.rmtree(checkpoints.checkpoint_dir(work) / "4" / "state" / "d")  # damaged weights
    with pytest.warns(UserWarning, match=r"checkpoints/4 is corrupt .*corrupt_checkpoints/4"):
        summary = loop.train_and_evaluate(CONFIG, work, data_dir=toy_data_dir, progress=False)
    # Resumed from step 2 and trained again to 4, as the uninterrupted run did.
    assert summary["start_step"] == 2 and summary["step"] == 4
    assert (work / "corrupt_checkpoints" / "4" / "state").is_dir()  # kept, not deleted
    _, params_a, _ = load_trajectory_checkpoint(straight)
    _, params_b, _ = load_trajectory_checkpoint(work)
    for a, b in zip(leaves(params_a), leaves(params_b), strict=True):
        np.testing.assert_array_equal(a, b)


def test_every_checkpoint_corrupt_is_one_clear_error(toy_data_dir, tmp_path):
    loop.train_and_evaluate(CONFIG, tmp_path, data_dir=toy_data_dir, progress=False)
    for step in (2, 4):
        (checkpoints.checkpoint_dir(tmp_path) / str(step) / "meta" / "metadata").write_text("{")
    with pytest.warns(UserWarning), pytest.raises(checkpoints.CheckpointError,
                                                  match="every checkpoint is corrupt"):
        loop.train_and_evaluate(CONFIG, tmp_path, data_dir=toy_data_dir, progress=False)


def test_two_runs_on_one_workdir_are_refused(toy_data_dir, tmp_path):
    from cict_jax.io import locks

    with locks.exclusive(tmp_path, "training workdir"):
        with pytest.raises(locks.DirectoryLockedError, match="in use by process"):
            loop.train_and_evaluate(CONFIG, tmp_path, data_dir=toy_data_dir, progress=False)
    assert not (tmp_path / "checkpoints").exists()  # nothing was written


def test_keeping_no_checkpoint_is_refused():
    with pytest.raises(config_lib.ConfigError, match="max_to_keep"):
        config_lib.replace(CONFIG, {"max_to_keep": 0})
    with pytest.raises(config_lib.ConfigError, match="max_to_keep"):
        config_lib.replace(config_lib.preset("tiny"), {"max_to_keep": 0})
