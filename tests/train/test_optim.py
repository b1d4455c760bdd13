"""The learning-rate schedule: its factor against the closed-form cosine and line, the scaled
update against Adam's unscaled one, the config's checks, and the train steps of both trainers
applying it to every optimizer (a factor of 0 leaves G, D and the trajectory model unmoved)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax.training import train_state

from cict_jax import config as config_lib
from cict_jax.config import ConfigError, LRScheduleConfig, TrajectoryTrainConfig, preset
from cict_jax.io import input_pipeline
from cict_jax.train import combined
from cict_jax.train.optim import apply_scaled_gradients, lr_factor_schedule
from cict_jax.train.state import create_trajectory_state
from cict_jax.train.steps import make_trajectory_train_step
from cict_jax.train.tasks import create_cict_state
from data_pipelines import build


def _factor(schedule: LRScheduleConfig, num_steps: int, step: int) -> float:
    return float(lr_factor_schedule(schedule, num_steps)(jnp.asarray(step)))


def test_constant_schedule_has_no_factor():
    assert lr_factor_schedule(LRScheduleConfig(), 100) is None
    cosine = lr_factor_schedule(LRScheduleConfig(kind="cosine"), 100)
    assert cosine(jnp.asarray(3)).dtype == jnp.float32


@pytest.mark.parametrize("final_scale", [0.0, 0.1])
def test_cosine_factor_matches_the_closed_form(final_scale):
    schedule = LRScheduleConfig(kind="cosine", decay_start=200, decay_end=600,
                                final_scale=final_scale)
    for step in (0, 100, 200, 250, 400, 599, 600, 900):
        frac = min(max(step - 200, 0), 400) / 400
        expected = final_scale + (1 - final_scale) * 0.5 * (1 + math.cos(math.pi * frac))
        assert _factor(schedule, 1000, step) == pytest.approx(expected, abs=1e-6), step


def test_linear_factor_and_decay_end_defaulting_to_num_steps():
    schedule = LRScheduleConfig(kind="linear", decay_start=100, final_scale=0.2)
    assert schedule.end(500) == 500
    for step, expected in ((0, 1.0), (100, 1.0), (300, 0.6), (500, 0.2), (700, 0.2)):
        assert _factor(schedule, 500, step) == pytest.approx(expected, abs=1e-6), step


def _adam_state(params):
    return train_state.TrainState.create(apply_fn=None, params=params,
                                         tx=optax.adam(1e-2, b1=0.9, b2=0.999))


def test_scaled_update_is_the_unscaled_one_times_the_factor():
    # Zero parameters: the new parameters are the updates, free of cancellation.
    params = {"w": jnp.zeros((2, 3)), "b": jnp.zeros(3)}
    grads = {"w": jnp.linspace(-1.0, 2.0, 6).reshape(2, 3), "b": jnp.array([0.5, -0.25, 3.0])}
    state = _adam_state(params)
    plain = state.apply_gradients(grads=grads)
    same = apply_scaled_gradients(state, grads, None)
    half = apply_scaled_gradients(state, grads, jnp.float32(0.5))
    for key in params:
        np.testing.assert_array_equal(same.params[key], plain.params[key])
        np.testing.assert_array_equal(half.params[key], 0.5 * plain.params[key])
    # Adam's moments and count do not depend on the factor.
    for a, b in zip(jax.tree.leaves(half.opt_state), jax.tree.leaves(plain.opt_state),
                    strict=True):
        np.testing.assert_array_equal(a, b)
    assert int(half.step) == 1


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"lr_schedule.kind": "cosine", "lr_schedule.decay_start": "2000"},
         "decay_end (1000 = num_steps) must be after decay_start (2000)"),
        ({"lr_schedule.kind": "linear", "lr_schedule.decay_start": "10",
          "lr_schedule.decay_end": "10"}, "decay_end (10) must be after decay_start (10)"),
        ({"lr_schedule.final_scale": "1.5"}, "final_scale: expected a value in [0, 1]"),
        ({"lr_schedule.decay_start": "-1"}, "decay_start: expected >= 0"),
        ({"lr_schedule.kind": "step"}, "lr_schedule.kind"),
    ],
)
def test_bad_schedules_are_refused_naming_the_field(overrides, message):
    with pytest.raises(ConfigError) as err:
        config_lib.replace(TrajectoryTrainConfig(), overrides, "--set")
    assert message in str(err.value)


def test_a_config_saved_before_schedules_loads_as_constant():
    saved = config_lib.to_dict(preset("tiny"))
    del saved["lr_schedule"]
    loaded = config_lib.from_dict(type(preset("tiny")), saved)
    assert loaded.lr_schedule == LRScheduleConfig()
    # A constant run continued with a decay: only the schedule differs.
    decayed = config_lib.replace(loaded, {"lr_schedule.kind": "cosine",
                                          "lr_schedule.decay_start": "4"})
    assert [d[0] for d in config_lib.differences(config_lib.to_dict(loaded),
                                                  config_lib.to_dict(decayed))] == [
        "lr_schedule.decay_start", "lr_schedule.kind"]


# Decays to 0 over the first step: the first update has factor 1, every later one factor 0.
ZERO_AFTER_FIRST = {"lr_schedule.kind": "linear", "lr_schedule.decay_start": "0",
                    "lr_schedule.decay_end": "1"}


def _assert_trees_equal(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _assert_trees_differ(a, b):
    assert any(not np.array_equal(np.asarray(x), np.asarray(y))
               for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))


def test_trajectory_step_scales_its_learning_rate(toy_data_dir):
    config = config_lib.replace(TrajectoryTrainConfig(), {"batch_size": 4, **ZERO_AFTER_FIRST})
    src = build.data_source("toy_trajectories/tiny", "train", toy_data_dir)
    batch = input_pipeline.train_dataset(src, config.batch_size, seed=0)[0]
    step = jax.jit(make_trajectory_train_step(config))
    state0 = create_trajectory_state(jax.random.key(0), config.model, config.optimizer)
    state1, m1 = step(state0, batch)
    state2, m2 = step(state1, batch)
    assert float(m1["learning_rate"]) == pytest.approx(config.optimizer.learning_rate)
    assert float(m2["learning_rate"]) == 0.0
    _assert_trees_differ(state1.params, state0.params)
    _assert_trees_equal(state2.params, state1.params)
    assert int(state2.step) == 2


def test_combined_step_scales_g_d_and_the_trajectory_model(synthetic_tiny_dir):
    constant = preset("tiny")
    decayed = config_lib.replace(constant, ZERO_AFTER_FIRST)
    src = build.data_source("synthetic_driving/tiny", "train", synthetic_tiny_dir)
    batch = next(input_pipeline.eval_batches(src, 4, image_size=(128, 256)))
    # The state of a constant-rate run: a schedule changes nothing in its structure.
    state0 = create_cict_state(constant)
    step = jax.jit(combined.make_cict_train_step(decayed))
    state1, m1 = step(state0, batch)
    state2, m2 = step(state1, batch)
    assert float(m1["lr_factor"]) == 1.0 and float(m2["lr_factor"]) == 0.0
    for part in (lambda s: s.gan.generator.params, lambda s: s.gan.discriminator.params,
                 lambda s: s.trajectory.params):
        _assert_trees_differ(part(state1), part(state0))
        _assert_trees_equal(part(state2), part(state1))
    # The constant config's step is the one before schedules existed: no factor reported
    # (its output structure, traced without compiling a second step).
    _, m_constant = jax.eval_shape(combined.make_cict_train_step(constant), state0, batch)
    assert "lr_factor" not in m_constant
