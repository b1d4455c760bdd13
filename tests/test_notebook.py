"""experiments/notebooks/quickstart.ipynb runs top to bottom on a tiny trained checkpoint (so
it cannot rot): it plans, prints a vmapped batch of kinematics and draws its figure;
experiments/notebooks/trajectory_queries.ipynb runs on an initialised model and its exact
derivatives agree with finite differences. The documentation site renders the outputs stored
in the notebooks (tests/test_docs.py checks that they are stored)."""

import ast
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

from cict_jax.io import checkpoints  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK = ROOT / "experiments" / "notebooks" / "quickstart.ipynb"


def execute(notebook, tmp_path, monkeypatch):
    """Runs ``notebook`` in a fresh kernel (in ``tmp_path``); asserts no cell failed and returns
    (every output of its code cells, their stream text)."""
    # Share the test suite's compilation cache with the kernel.
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(ROOT / ".jax_cache"))
    monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
    nb = nbformat.read(notebook, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=240, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    text = "".join(o.get("text", "") for o in outputs if o.get("output_type") == "stream")
    return outputs, text


def test_quickstart_notebook_runs(tiny_cict_workdir, synthetic_tiny_dir, tmp_path, monkeypatch):
    # The session's tiny checkpoint (tests/conftest.py), copied: the notebook gets a workdir
    # of its own.
    workdir = tmp_path / "model"
    shutil.copytree(tiny_cict_workdir, workdir)
    monkeypatch.setenv("CICT_WORKDIR", str(workdir))
    monkeypatch.setenv("CICT_DATA_DIR", str(synthetic_tiny_dir))
    outputs, text = execute(NOTEBOOK, tmp_path, monkeypatch)
    step = checkpoints.latest_step(workdir)
    assert step is not None and f"step {step}," in text and "positions (3, 6, 2)" in text
    assert any("image/png" in o.get("data", {}) for o in outputs)


TRAJECTORY_NOTEBOOK = ROOT / "experiments" / "notebooks" / "trajectory_queries.ipynb"


def test_trajectory_queries_notebook_runs_and_its_derivatives_match_finite_differences(
        tmp_path, monkeypatch):
    outputs, text = execute(TRAJECTORY_NOTEBOOK, tmp_path, monkeypatch)
    assert "jerk         (4, 61, 2)" in text
    assert "times (B, 5) -> positions (4, 5, 2)" in text
    # The anchor pins y(0) = 0 and y'(0) = (v0, 0), v0 = 3, 6, 9, 12 m/s of the four samples.
    start = np.array(ast.literal_eval(re.search(r"^y\(0\) = (.*)$", text, re.M).group(1)))
    start_velocity = ast.literal_eval(re.search(r"^y'\(0\) = (\[\[.*?\]\])", text, re.M).group(1))
    np.testing.assert_allclose(start, np.zeros((4, 2)), atol=1e-3)
    np.testing.assert_allclose(start_velocity, [[3, 0], [6, 0], [9, 0], [12, 0]], atol=1e-3)
    errors = [float(x) for x in re.findall(r"finite difference of [yv]\|\s+= (\S+)", text)]
    assert len(errors) == 2 and max(errors) < 1e-3
    assert any("image/png" in o.get("data", {}) for o in outputs)
