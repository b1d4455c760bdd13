import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cict_jax import config as config_lib
from cict_jax.config import TrajectoryTrainConfig
from cict_jax.evaluate import make_trajectory_eval_step
from cict_jax.io import input_pipeline
from cict_jax.train.state import create_trajectory_state
from cict_jax.train.steps import make_trajectory_train_step
from data_pipelines import build

CONFIG = config_lib.replace(
    TrajectoryTrainConfig(), {"batch_size": 4, "optimizer.learning_rate": 1e-3}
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
    step = make_trajectory_train_step(CONFIG)
    state = create_trajectory_state(jax.random.key(0), CONFIG.model, CONFIG.optimizer)
    a = jax.jit(step)(state, batch)[1]["loss"]
    b = jax.jit(step)(state, batch)[1]["loss"]
    assert float(a) == float(b)


def test_eval_step_reports_every_metric(batch):
    state = create_trajectory_state(jax.random.key(0), CONFIG.model, CONFIG.optimizer)
    out = jax.jit(make_trajectory_eval_step(CONFIG))(state.params, jax.tree.map(jnp.asarray, batch))
    assert set(out) == {"ADE", "FDE", "E_x", "E_y", "E_v", "S", "valid"}
    assert out["ADE"].shape == (CONFIG.batch_size,) and bool(out["valid"].all())
