"""Fault injection: a dataset build, a training run and a closed-loop benchmark killed with
SIGKILL at a random point (drawn from a seeded generator; for training possibly during a
checkpoint save), then run again, end exactly like runs that were never interrupted. The
training variant takes minutes (slow)."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from cict_jax import cli
from cict_jax import config as config_lib
from cict_jax.pipeline import load_cict_checkpoint
from cict_jax.train import loop
from data_pipelines import build

REPO = Path(__file__).resolve().parents[1]


def _start(code_or_argv, log: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO), "TQDM_DISABLE": "1", "JAX_PLATFORMS": "cpu"}
    argv = ([sys.executable, "-c", code_or_argv] if isinstance(code_or_argv, str)
            else [sys.executable, "-m", "cict_jax.cli", *code_or_argv])
    return subprocess.Popen(argv, cwd=REPO, env=env, stdout=log.open("w"),
                            stderr=subprocess.STDOUT)


def _kill_when(proc: subprocess.Popen, ready, delay: float, timeout: float = 300.0) -> None:
    """SIGKILLs ``proc`` ``delay`` seconds after ``ready()`` first holds."""
    start = time.monotonic()
    while not ready():
        assert proc.poll() is None, "the process ended before the kill point"
        assert time.monotonic() - start < timeout, "kill point not reached"
        time.sleep(0.02)
    time.sleep(delay)
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(timeout=60) == -signal.SIGKILL, "the process ended before the kill"


def _same_records(a, b) -> None:
    assert len(a) == len(b)
    for i in range(len(a)):
        x, y = a[i], b[i]
        assert sorted(x) == sorted(y)
        for key in x:
            if isinstance(x[key], dict):
                for sub in x[key]:
                    np.testing.assert_array_equal(x[key][sub], y[key][sub])
            else:
                np.testing.assert_array_equal(x[key], y[key])


@pytest.mark.parametrize("seed", [0])
def test_a_build_killed_at_a_random_point_resumes_to_the_same_dataset(
    seed, tmp_path, synthetic_tiny_dir
):
    dataset = "synthetic_driving/tiny"
    data_dir = tmp_path / "data"
    config_dir = Path(build.get_builder(dataset, data_dir).data_dir).parent
    delay = float(np.random.default_rng(seed).uniform(0.0, 1.0))
    proc = _start(f"from data_pipelines import build; build.build({dataset!r}, {str(data_dir)!r})",
                  tmp_path / "build.log")
    # Killed while it writes the examples (tfds' temporary directory exists).
    _kill_when(proc, lambda: config_dir.is_dir() and any(config_dir.glob("incomplete.*")),
               delay)
    assert not build.is_built(dataset, data_dir)
    build.build(dataset, data_dir)  # takes over the stale lock, removes the leftovers
    assert not list(config_dir.glob("incomplete.*"))
    for split in ("train", "validation", "test"):
        _same_records(build.data_source(dataset, split, data_dir),
                      build.data_source(dataset, split, synthetic_tiny_dir))


STEPS = 4
OVERRIDES = {"num_steps": STEPS, "checkpoint_every": 1, "sample_every": 0, "log_every": 1}


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0])
def test_training_killed_at_a_random_point_resumes_to_the_same_model(
    seed, tmp_path, synthetic_tiny_dir
):
    rng = np.random.default_rng(seed)
    # Kill after the checkpoint of a random step appears, a little later (so that it may
    # land in the next step's save).
    kill_after, delay = int(rng.integers(1, STEPS)), float(rng.uniform(0.0, 0.5))
    argv = ["train", "--preset", "tiny", "--workdir", str(tmp_path / "killed"), "--data-dir",
            str(synthetic_tiny_dir), "--no-progress",
            *[a for k, v in OVERRIDES.items() for a in ("--set", f"{k}={v}")]]
    proc = _start(argv, tmp_path / "train.log")
    checkpoint = tmp_path / "killed" / "checkpoints" / str(kill_after)
    _kill_when(proc, checkpoint.is_dir, delay, timeout=600)
    assert cli.main(argv) == 0  # resumes from the newest intact checkpoint
    config = config_lib.replace(config_lib.preset("tiny"), OVERRIDES)
    loop.train_and_evaluate(config, tmp_path / "straight", data_dir=synthetic_tiny_dir,
                            progress=False)
    _, resumed, step_a = load_cict_checkpoint(tmp_path / "killed")
    _, straight, step_b = load_cict_checkpoint(tmp_path / "straight")
    assert step_a == step_b == STEPS
    for a, b in zip(jax.tree.leaves(resumed), jax.tree.leaves(straight), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)


DRIVE = ["drive", "--policy", "expert", "--suite", "carla", "--tasks", "straight", "--episodes",
         "3", "--route-length", "40", "--batch-size", "1", "--videos", "0", "--failed-videos",
         "0", "--dataset", "synthetic_driving/tiny", "--no-progress"]
def _episodes(out: Path) -> dict:
    records = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    return {r["episode_id"]: r for r in records}


@pytest.mark.parametrize("seed", [0])
def test_a_drive_killed_at_a_random_point_resumes_to_the_same_episodes(seed, tmp_path):
    delay = float(np.random.default_rng(seed).uniform(0.0, 0.5))
    killed = tmp_path / "killed"
    proc = _start([*DRIVE, "--out", str(killed)], tmp_path / "drive.log")
    jsonl = killed / "episodes.jsonl"
    _kill_when(proc, lambda: jsonl.is_file() and jsonl.read_text().count("\n") >= 1, delay)
    assert cli.main([*DRIVE, "--out", str(killed)]) == 0  # drives only what is missing
    assert cli.main([*DRIVE, "--out", str(tmp_path / "straight")]) == 0
    resumed, straight = _episodes(killed), _episodes(tmp_path / "straight")
    assert len(resumed) == 3 and resumed == straight
