import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cict_jax import config as config_lib
from cict_jax.evaluate import make_trajectory_eval_step
from cict_jax.io import input_pipeline
from cict_jax.train.state import create_trajectory_state
from cict_jax.train.steps import make_trajectory_train_step
from data_pipelines import build

# The tiny preset's narrow networks: the step's contract does not depend on their width.
CONFIG = config_lib.replace(
    config_lib.trajectory_preset("tiny"), {"batch_size": 4, "optimizer.learning_rate": 1e-3}
)


@pytest.fixture(scope="module")
def batch(toy_data_dir):
    src = build.data_source("toy_trajectories/tiny", "train", toy_data_dir)
    return input_pipeline.train_dataset(src, CONFIG.batch_size, seed=0)[0]


def test_train_step_lowers_the_loss_without_recompiling(batch):
    traces = []

    def counted(state, b):
        traces.append(1)
        return make_trajectory_train_step(CONFIG)(state, b)

    step = jax.jit(counted, donate_argnums=0)
    state = create_trajectory_state(jax.random.key(0), CONFIG.model, CONFIG.optimizer)
    losses = []
    for _ in range(8):
        state, metrics = step(state, batch)
        losses.append(float(metrics["loss"]))
    assert len(traces) == 1, "the second call must not retrace / recompile"
    assert losses[-1] < 0.6 * losses[0], losses
    assert int(state.step) == 8
    for key in ("loss_position", "loss_velocity", "loss_acceleration", "grad_norm", "param_norm"):
        assert np.isfinite(float(metrics[key]))


def test_train_step_is_pure(batch):
    """Same state and batch in, the same new state and metrics out (every leaf, bit for bit),
    and the input state is left as it was."""
    def values(tree):  # PRNG keys compare by their key data
        is_key = lambda x: isinstance(x, jax.Array) and jax.dtypes.issubdtype(
            x.dtype, jax.dtypes.prng_key)
        return [np.asarray(jax.random.key_data(x) if is_key(x) else x)
                for x in jax.tree.leaves(tree)]

    step = jax.jit(make_trajectory_train_step(CONFIG))
    state = create_trajectory_state(jax.random.key(0), CONFIG.model, CONFIG.optimizer)
    before = values(state)
    first, second = step(state, batch), step(state, batch)
    for a, b in zip(values(first), values(second), strict=True):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(before, values(state), strict=True):
        np.testing.assert_array_equal(a, b)
    new_params = jax.tree.leaves(first[0].params)
    assert any(not np.array_equal(np.asarray(a), np.asarray(b))
               for a, b in zip(new_params, jax.tree.leaves(state.params), strict=True))
    assert int(first[0].step) == int(state.step) + 1


def test_eval_step_reports_every_metric(batch):
    state = create_trajectory_state(jax.random.key(0), CONFIG.model, CONFIG.optimizer)
    out = jax.jit(make_trajectory_eval_step(CONFIG))(state.params, jax.tree.map(jnp.asarray, batch))
    assert set(out) == {"ADE", "FDE", "E_x", "E_y", "B_y", "E_v", "S", "valid"}
    assert out["ADE"].shape == (CONFIG.batch_size,) and bool(out["valid"].all())
