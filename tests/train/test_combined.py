"""The combined G + D + trajectory step on synthetic_driving/tiny: a few steps lower L_int and
L_T; in end_to_end mode L_T reaches G (and only G), in staged mode G and D take exactly the GAN
module's own step; bad batches and examples give errors that name the field."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cict_jax import config as config_lib
from cict_jax import potential_map as pm
from cict_jax.config import CICTTrainConfig, ConfigError, preset
from cict_jax.io import input_pipeline
from cict_jax.io.input_pipeline import ExampleError
from cict_jax.pipeline import predict
from cict_jax.train import combined
from cict_jax.train.gan import gan_train_step
from cict_jax.train.tasks import create_cict_state
from data_pipelines import build

NAME = "synthetic_driving/tiny"
# A larger learning rate than the paper's so that a few steps show the trend of the losses.
FAST = {"intention.optimizer.learning_rate": 2e-3, "optimizer.learning_rate": 2e-3}


@pytest.fixture(scope="module")
def data_dir(synthetic_tiny_dir):
    return synthetic_tiny_dir


@pytest.fixture(scope="module")
def host_batch(data_dir):
    src = build.data_source(NAME, "train", data_dir)
    return next(input_pipeline.eval_batches(src, 4, image_size=(128, 256)))


@pytest.fixture(scope="module")
def configs():
    staged = config_lib.replace(preset("tiny"), FAST)
    return staged, config_lib.replace(staged, {"mode": "end_to_end"})


@pytest.fixture(scope="module")
def grid(configs):
    return predict.camera_ipm_grid(configs[0])


@pytest.fixture(scope="module")
def fresh_state(configs):
    return create_cict_state(configs[0])


@pytest.fixture(scope="module")
def staged_step(configs, grid):
    return jax.jit(combined.make_cict_train_step(configs[0], grid))


@pytest.fixture(scope="module")
def end_to_end_step(configs, grid):
    return jax.jit(combined.make_cict_train_step(configs[1], grid))


def _copy(tree):
    return jax.tree.map(lambda x: x.copy() if hasattr(x, "copy") else x, tree)


def _kernels(tree):
    """The kernels only: D's biases before an InstanceNorm have an exactly zero gradient in
    exact arithmetic, so Adam's normalised first step turns float noise into their update."""
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return [v for path, v in leaves if "bias" not in jax.tree_util.keystr(path)]


def _assert_updates_agree(a, b, atol=2e-5):
    """Adam's first step moves each parameter by ~lr * sign(gradient) (lr = 2e-3), so a
    gradient within float noise of zero can flip its update: all but a handful of the values
    must agree within 1% of the step."""
    x = np.concatenate([np.ravel(v) for v in _kernels(a)])
    y = np.concatenate([np.ravel(v) for v in _kernels(b)])
    assert x.shape == y.shape
    assert np.mean(np.abs(x - y) > atol) < 1e-4


def test_a_few_steps_lower_intention_and_trajectory_losses(fresh_state, staged_step, host_batch):
    state = fresh_state
    history = []
    for _ in range(6):
        state, metrics = staged_step(state, host_batch)
        history.append({k: float(v) for k, v in metrics.items()})
    assert all(np.isfinite(list(h.values())).all() for h in history)
    assert history[-1]["g_l1"] < 0.8 * history[0]["g_l1"]
    assert history[-1]["traj_loss"] < history[0]["traj_loss"]
    assert int(state.step) == 6 and int(state.gan.step) == 6


def test_staged_updates_g_and_d_exactly_like_the_gan_step(fresh_state, staged_step, host_batch):
    new, metrics = staged_step(fresh_state, host_batch)
    camera, route, intention = predict.images_from_host(host_batch)
    gan, gan_metrics = jax.jit(gan_train_step)(
        fresh_state.gan, {"camera": camera, "route": route, "intention": intention}
    )
    _assert_updates_agree(new.gan.generator.params, gan.generator.params)
    _assert_updates_agree(new.gan.discriminator.params, gan.discriminator.params)
    np.testing.assert_allclose(float(metrics["g_l1"]), float(gan_metrics["g_l1"]), rtol=1e-5)
    assert float(metrics["intention_cotangent_norm"]) == 0.0


def test_end_to_end_sends_the_trajectory_loss_into_g_only(
    fresh_state, staged_step, end_to_end_step, host_batch
):
    staged, m_staged = staged_step(fresh_state, host_batch)
    joint, m_joint = end_to_end_step(fresh_state, host_batch)
    assert float(m_joint["intention_cotangent_norm"]) > 0.0
    assert float(m_staged["intention_cotangent_norm"]) == 0.0
    # Same forward pass: identical losses, D and trajectory updates ...
    for key in ("traj_loss", "g_l1", "d_loss"):
        np.testing.assert_allclose(float(m_joint[key]), float(m_staged[key]), rtol=1e-6)
    _assert_updates_agree(joint.trajectory.params, staged.trajectory.params)
    _assert_updates_agree(joint.gan.discriminator.params, staged.gan.discriminator.params)
    # ... but G's differs: L_T reached it. Adam's first step is ~lr * sign(gradient), so L_T
    # shows where it flips the sign of G's (much larger) GAN gradient: moves of ~2 lr, far
    # beyond the float noise of the test above.
    g_joint = np.concatenate([np.ravel(v) for v in jax.tree.leaves(joint.gan.generator.params)])
    g_staged = np.concatenate([np.ravel(v) for v in jax.tree.leaves(staged.gan.generator.params)])
    assert np.sum(np.abs(g_joint - g_staged) > 1e-3) > 100


def test_the_jnp_map_of_i_gt_matches_the_dataset_map(configs, grid, host_batch):
    """The current map the trajectory model sees, built from I_gt through the jnp IPM with the
    sample's obstacle raster, equals the dataset's map (same IPM sampling, same fusion)."""
    intention = jnp.asarray(host_batch["intention"], jnp.float32) / 127.5 - 1.0
    obstacles = predict.obstacles_from_maps(jnp.asarray(host_batch["maps"]))
    maps = np.asarray(pm.potential_map_jnp(intention, obstacles, grid))
    dataset = host_batch["maps"][:, -1].astype(np.float32) / 127.5 - 1.0
    diff = np.abs(maps - dataset)
    assert np.median(diff) < 1e-2
    assert np.mean(diff > 0.1) < 0.01  # a few interpolation differences at the mask's edge


def test_bad_examples_name_the_field(data_dir):
    src = build.data_source(NAME, "train", data_dir)
    example = dict(src[0])
    del example["route_map"]
    with pytest.raises(ExampleError, match="route_map"):
        input_pipeline.decode_cict_example(example)
    example = dict(src[0])
    example["image"] = example["image"][..., :1]
    with pytest.raises(ExampleError, match=r"'image'.*\(128, 256, 3\)"):
        input_pipeline.decode_cict_example(example)


def test_config_rejects_unknown_keys_and_inconsistent_modes():
    with pytest.raises(ConfigError, match="unknown"):
        config_lib.replace(CICTTrainConfig(), {"intention.widht": 3})
    with pytest.raises(ConfigError, match="end_to_end"):
        CICTTrainConfig(mode="end_to_end", trajectory_maps="dataset")
    with pytest.raises(ConfigError, match="mode"):
        CICTTrainConfig(mode="joint")
    with pytest.raises(ConfigError, match="unknown config"):
        preset("huge")
    assert preset("paper") == CICTTrainConfig()


def test_the_model_anchored_at_a0_trains_and_predicts_from_the_causal_a0(configs, grid, data_dir):
    from cict_jax.models.inputs import accel0_from_motion

    config = config_lib.replace(configs[1], {"trajectory.anchor": "origin_acceleration",
                                             "trajectory.accel0_source": "history"})
    src = build.data_source(NAME, "train", data_dir)
    host = next(input_pipeline.eval_batches(src, 4, image_size=(128, 256),
                                            model=config.trajectory))
    state = create_cict_state(config)
    step = jax.jit(combined.make_cict_train_step(config, grid))
    losses = []
    for _ in range(4):
        state, metrics = step(state, host)
        losses.append(float(metrics["traj_loss"]))
    assert np.isfinite(losses).all() and losses[-1] < losses[0]
    # Inference (cict eval's path): the trajectory starts with the a0 measured from the
    # motion history: (v_K - v_{K-1}) / 0.1 s forward, v_K x yaw rate_K to the left.
    out = jax.jit(predict.make_cict_predict(config, grid))(
        state.gan.generator.params, state.trajectory.params, host, jnp.asarray(host["times"]))
    motion = np.asarray(host["motion_history"], np.float64)
    a0 = np.stack([(motion[:, -1, 2] - motion[:, -2, 2]) / 0.1,
                   motion[:, -1, 2] * motion[:, -1, 3]], -1)
    np.testing.assert_allclose(np.asarray(accel0_from_motion(motion, 0.1)), a0, rtol=1e-5,
                               atol=1e-5)
    assert np.abs(a0).max() > 0.05  # the batch holds accelerating or turning cars
    for kin in (out["kinematics"], out["kinematics_gt_maps"]):
        np.testing.assert_allclose(np.asarray(kin.acceleration)[:, 0], a0, atol=2e-3)
        np.testing.assert_allclose(np.asarray(kin.position)[:, 0], 0.0, atol=1e-5)
    # The labels' a0 is the command after t0 instead: close to the causal one, not equal.
    labels_a0 = np.asarray(host["accelerations"])[:, 0]
    assert 0 < np.abs(labels_a0 - a0).max() < 1.0
    with pytest.raises(ConfigError, match="accel0_source=history"):
        config_lib.replace(configs[1], {"trajectory.anchor": "origin_acceleration"})
