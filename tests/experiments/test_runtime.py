"""experiments.runtime and `cict experiment runtime`: the timed plan computes what the model
API answers, the table has every asked row, and the flags that do not apply are refused."""

import json

import jax
import numpy as np
import pytest

from cict_jax import cli
from cict_jax.models import trajectory_api as traj
from experiments import comparative, runtime, table1


@pytest.mark.parametrize("name", ["CI+CT", "DI+DT"])
def test_the_timed_plan_is_the_models_trajectory_at_33_times(name):
    model = comparative.run_config(table1.MODELS[name], comparative.BUDGETS["tiny"], "d/c",
                                   0).model
    params = traj.init(jax.random.key(0), model)
    inputs = runtime.plan_inputs(model)
    kin = runtime.make_plan(model)(params, inputs["frames"], inputs["v0"], inputs["command"])
    assert kin.position.shape == (1, runtime.PLAN_QUERIES, 2) and kin.jerk.shape == (1, 33, 2)
    cond = traj.encode(params, inputs["frames"], inputs["v0"], model)[0]
    command = None if inputs["command"] is None else inputs["command"][0]
    t = np.linspace(0.0, model.max_t, runtime.PLAN_QUERIES)
    want = traj.kinematics(params, cond, t, model, order=3, command=command)
    np.testing.assert_allclose(kin.position[0], want.position, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(kin.velocity[0], want.velocity, rtol=1e-5, atol=1e-6)


def test_runtime_table_on_tiny_networks(tmp_path, capsys):
    out = tmp_path / "runtime"
    assert cli.main(["experiment", "runtime", "--budget", "tiny", "--out", str(out),
                     "--models", "CI+CT,CI+DWA", "--no-progress"]) == 0
    saved = json.loads((out / "results.json").read_text())
    assert list(saved["rows"]) == ["CI+CT", "CI+DWA"]
    model = comparative.run_config({}, comparative.BUDGETS["tiny"], "d/c", 0).model
    params = traj.init(jax.random.key(0), model)
    leaves = jax.tree.leaves(params)
    assert saved["rows"]["CI+CT"]["num_params"] == sum(int(np.size(x)) for x in leaves)
    assert saved["rows"]["CI+DWA"]["num_params"] == 0
    assert all(row["plan_ms"] > 0 for row in saved["rows"].values())
    table = capsys.readouterr().out
    assert "| CI+CT | " in table and "| CI+DWA | 0 |" in table


def test_runtime_refuses_flags_of_the_trained_tables(tmp_path, capsys):
    rc = cli.main(["experiment", "runtime", "--out", str(tmp_path / "r"), "--seeds", "3"])
    assert rc == 2
    assert "--seeds: runtime trains nothing" in capsys.readouterr().err
    rc = cli.main(["experiment", "runtime", "--out", str(tmp_path / "r"), "--models", "XX"])
    assert rc == 2
    assert "unknown model 'XX' for runtime" in capsys.readouterr().err
