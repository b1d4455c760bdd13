"""Strict test settings, applied before JAX starts: 4 fake CPU devices (so sharding tests run
anywhere), XLA's backend optimisation off, rank promotion raises, float64 available on
request."""

import fcntl
import os
import pathlib
import shutil

# The suite compiles far more than it runs: the tiny preset's combined train step compiles in
# 21 s instead of 57 s without LLVM's optimisation (and runs a step in 2.0 s instead of 0.6 s),
# on a 2-core AMD EPYC. Float results change in the last bits only; the one test of recorded
# float bits recomputes them under the recorded flags (tests/models/test_trajectory_variants.py).
os.environ.setdefault(
    "XLA_FLAGS", "--xla_force_host_platform_device_count=4 --xla_backend_optimization_level=0"
)

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED_DATA = os.path.join(os.path.dirname(REPO_ROOT), "shared", "data")
# Identical programs compiled by several tests (the full-size model) are compiled once.
jax.config.update("jax_compilation_cache_dir", os.path.join(REPO_ROOT, ".jax_cache"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def _built_once(tmp_path_factory, name: str, build_into) -> pathlib.Path:
    """``build_into(path)`` run once for the whole test run, its directory shared read-only:
    under pytest-xdist the workers share one base directory and a file lock, so the first
    worker that needs it builds it and the others wait for it and read it."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent
    path, done = root / name, root / f"{name}.complete"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            shutil.rmtree(path, ignore_errors=True)
            path.mkdir()
            build_into(path)
            done.touch()
    return path


def pytest_collection_modifyitems(config, items):
    """Tests marked ``slow`` run only with CICT_RUN_SLOW=1 or an explicit ``-m slow``."""
    if os.environ.get("CICT_RUN_SLOW") == "1" or "slow" in (config.getoption("-m") or ""):
        return
    skip = pytest.mark.skip(reason="slow test: set CICT_RUN_SLOW=1 (or pass -m slow) to run")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def shared_data():
    """Path of ../shared/data (real KITTI files); tests that need it skip where it is absent."""
    if not os.path.isdir(SHARED_DATA):
        pytest.skip(f"real data not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def toy_data_dir(tmp_path_factory):
    """A tfds data dir holding toy_trajectories/tiny (built once per test run, ~1 s)."""
    from data_pipelines import build

    return _built_once(tmp_path_factory, "tfds",
                       lambda data_dir: build.build("toy_trajectories/tiny", data_dir))


@pytest.fixture(scope="session")
def synthetic_tiny_dir(tmp_path_factory):
    """A tfds data dir holding synthetic_driving/tiny (built once per test run, ~5 s); tests
    only read it."""
    from data_pipelines import build

    return _built_once(tmp_path_factory, "synthetic",
                       lambda data_dir: build.build("synthetic_driving/tiny", data_dir))


# The barely trained tiny CICT checkpoint of `cict train` (below).
TINY_CICT_STEPS = 4
TINY_CICT_SETTINGS = {"num_steps": TINY_CICT_STEPS, "checkpoint_every": 2, "sample_every": 2,
                      "intention.loss.unpaired_route": False}


@pytest.fixture(scope="session")
def tiny_cict_workdir(tmp_path_factory, synthetic_tiny_dir):
    """A workdir of ``cict train --preset tiny`` with TINY_CICT_SETTINGS given as ``--set``
    (4 steps on synthetic_driving/tiny, checkpoints and sample panels at steps 2 and 4),
    trained once per test run (~30 s) for the tests of the CLI, the notebooks and driving.
    Tests that write into a workdir copy it (``shutil.copytree``)."""
    from cict_jax import cli

    settings = [arg for key, value in TINY_CICT_SETTINGS.items()
                for arg in ("--set", f"{key}={value}")]

    def train(workdir):
        rc = cli.main(["train", "--preset", "tiny", "--workdir", str(workdir), "--data-dir",
                       str(synthetic_tiny_dir), "--no-progress", *settings])
        assert rc == 0

    return _built_once(tmp_path_factory, "cict_train", train)


@pytest.fixture
def drive_example():
    """``drive_example(v0=6.0, radius=None)``: the host example of a car driving at v0 (m/s)
    along x, or along a left circle of ``radius`` m, for the past second (10 frames, 0.1 s
    apart, with their ``motion_history``) and the 3 s label (31 times); free-space maps."""
    import numpy as np

    from cict_jax import potential_map as pm

    def make(v0: float = 6.0, radius: float | None = None) -> dict:
        k, dt = 10, 0.1
        times = np.round(np.arange(31) * dt, 6)
        s = v0 * times
        if radius is None:
            pos = np.stack([s, np.zeros_like(s)], 1)
            vel = np.tile([v0, 0.0], (31, 1))
            acc = np.zeros((31, 2))
        else:
            th = s / radius
            pos = np.stack([radius * np.sin(th), radius * (1 - np.cos(th))], 1)
            vel = v0 * np.stack([np.cos(th), np.sin(th)], 1)
            acc = v0**2 / radius * np.stack([-np.sin(th), np.cos(th)], 1)
        past_s = -v0 * dt * np.arange(k - 1, -1, -1)
        history = np.stack([past_s, np.zeros(k), np.full(k, v0), np.zeros(k)], 1)
        return {"maps": np.full((k, pm.MAP_HEIGHT, pm.MAP_WIDTH), pm.FREE, np.uint8),
                "v0": np.float32(v0), "times": times.astype(np.float32),
                "positions": pos.astype(np.float32), "velocities": vel.astype(np.float32),
                "accelerations": acc.astype(np.float32), "valid": np.ones(31, bool),
                "motion_history": history.astype(np.float32)}

    return make
