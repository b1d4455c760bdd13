"""The VTGNet-style variant (TrajectoryConfig.encoder="lstm", motion_input="history"): the LSTM
against PyTorch's equations written out in NumPy, the motion history reaching the condition,
the shapes, that the command's branch is the one trained, and the errors."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cict_jax import config as config_lib
from cict_jax.config import ConfigError, TrajectoryConfig
from cict_jax.models import trajectory_api as traj
from cict_jax.models.inputs import motion_to_network_input
from cict_jax.models.trajectory import TorchLSTMLayer
from experiments import table1

SIZES = dict(num_frames=3, conv_features=(8, 16, 32, 32), gru_layers=1, gru_hidden=32,
             head_hidden=(32, 32), basis_width=16, discrete_steps=6, image_height=128,
             image_width=128)
VTGNET = dict(inputs="camera", motion_input="history", encoder="lstm", branches="command",
              head="discrete")


def _config(**overrides) -> TrajectoryConfig:
    return TrajectoryConfig(**{**SIZES, **VTGNET, **overrides})


def _inputs(config, batch=2, seed=0):
    rng = np.random.default_rng(seed)
    frames = rng.uniform(0.0, 1.0, (batch, config.num_frames, *config.frame_shape))
    history = np.concatenate([rng.normal(0, 3, (batch, config.num_frames, 2)),
                              rng.uniform(0, 8, (batch, config.num_frames, 1)),
                              rng.normal(0, 0.3, (batch, config.num_frames, 1))], -1)
    return jnp.asarray(frames, jnp.float32), jnp.asarray(history, jnp.float32)


def test_table1_row_is_the_vtgnet_variant():
    model = config_lib.replace(config_lib.TrajectoryTrainConfig(), table1.MODELS["VTGNet"]).model
    assert {k: getattr(model, k) for k in VTGNET} == VTGNET


def test_lstm_layer_is_pytorchs_lstm():
    hidden, rng = 5, np.random.default_rng(3)
    x = rng.normal(size=(2, 4, 3)).astype(np.float32)
    layer = TorchLSTMLayer(hidden)
    params = layer.init(jax.random.key(1), jnp.asarray(x))["params"]
    bound = 1.0 / np.sqrt(hidden)
    for leaf in jax.tree.leaves(params):  # PyTorch's initialisation: U(-1/sqrt(H), 1/sqrt(H))
        assert np.abs(np.asarray(leaf)).max() <= bound + 1e-7
    got = np.asarray(layer.apply({"params": params}, jnp.asarray(x)))
    p = {k: np.asarray(v, np.float64) for k, v in params.items()}
    sig = lambda z: 1.0 / (1.0 + np.exp(-z))
    h, c = np.zeros((2, hidden)), np.zeros((2, hidden))
    for step in range(4):
        gates = x[:, step] @ p["w_ih"] + p["b_ih"] + h @ p["w_hh"] + p["b_hh"]
        i, f, g, o = (gates[:, j * hidden:(j + 1) * hidden] for j in range(4))
        c = sig(f) * c + sig(i) * np.tanh(g)
        h = sig(o) * np.tanh(c)
        np.testing.assert_allclose(got[:, step], h, rtol=1e-5, atol=1e-6)


def test_shapes_parameters_and_the_history_reaching_the_condition():
    config = _config()
    params = traj.init(jax.random.key(0), config)
    lstm = params["encoder"]["lstm_0"]
    # The LSTM reads the CNN's features and the 4 motion values of each frame.
    assert lstm["w_ih"].shape == (32 + 4, 4 * 32) and lstm["w_hh"].shape == (32, 4 * 32)
    assert "gru_0" not in params["encoder"]
    assert params["head"]["fc1"]["kernel"].shape[0] == config.num_branches == 4
    frames, history = _inputs(config)
    v0 = history[:, -1, 2]
    cond = traj.encode(params, frames, v0, config, history=history)
    assert cond.shape == (2, config.condition_dim)
    other = traj.encode(params, frames, v0, config, history=history.at[:, 0, 3].add(0.5))
    assert float(jnp.abs(other - cond).max()) > 1e-6  # the oldest frame's yaw rate counts
    kin = traj.batch_kinematics(params, cond, jnp.broadcast_to(jnp.linspace(0, 3, 7), (2, 7)),
                                config, order=3, command=jnp.asarray([0, 2]))
    assert kin.position.shape == (2, 7, 2) and kin.jerk.shape == (2, 7, 2)
    times, positions, velocities = traj.discrete_outputs(params, cond[0], config,
                                                         command=jnp.asarray(1))
    # The fixed times 0, max_t / N, ..., max_t (t = 0 is the origin).
    assert positions.shape == velocities.shape == (config.discrete_steps + 1, 2)
    np.testing.assert_allclose(np.asarray(times)[[0, -1]], [0.0, config.max_t], atol=1e-6)
    # The scale the network reads: metres / max_dist, m/s / max_speed, rad/s as they are.
    scaled = motion_to_network_input(jnp.asarray([[25.0, -12.5, 5.0, 0.3]]), config)
    np.testing.assert_allclose(np.asarray(scaled), [[1.0, -0.5, 0.5, 0.3]], rtol=1e-6)


def test_the_lstm_encoder_without_history_reads_maps_too():
    config = TrajectoryConfig(**{**SIZES, "map_height": 128, "map_width": 128,
                                 "encoder": "lstm", "head": "discrete"})
    params = traj.init(jax.random.key(0), config)
    maps = jnp.zeros((2, 3, 128, 128))
    assert traj.encode(params, maps, jnp.ones(2), config).shape == (2, 33)
    assert params["encoder"]["lstm_0"]["w_ih"].shape == (32, 128)


def test_the_gradient_reaches_the_commands_branch_and_the_history_weights(random_labels):
    from cict_jax.config import HOSLossConfig
    from cict_jax.datatypes import TrajectoryBatch
    from cict_jax.train.steps import make_trajectory_loss

    config = _config()
    params = traj.init(jax.random.key(0), config)
    labels = random_labels(8)
    frames, history = _inputs(config)
    loss_fn = make_trajectory_loss(config, HOSLossConfig(), 0)
    grad_fn = jax.jit(jax.grad(lambda p, b: loss_fn(p, b, jax.random.key(0), False)[0]))
    for command in ([3, 3], [0, 2]):
        batch = TrajectoryBatch(maps=jnp.zeros((2, 3, 1, 1)), v0=history[:, -1, 2],
                                labels=labels, images=frames, command=jnp.asarray(command),
                                motion=history)
        grads = grad_fn(params, batch)
        for branch in range(4):
            norm = max(float(np.abs(np.asarray(g[branch])).max())
                       for g in jax.tree.leaves(grads["head"]))
            assert (norm > 0) == (branch in command), (command, branch, norm)
        w_ih = np.asarray(grads["encoder"]["lstm_0"]["w_ih"])
        assert np.abs(w_ih[-4:]).max() > 0  # the motion inputs' weights are trained
    # Without the motion history in the batch the loss says what is missing.
    plain = TrajectoryBatch(maps=jnp.zeros((2, 3, 1, 1)), v0=history[:, -1, 2], labels=labels,
                            images=frames, command=jnp.asarray([0, 1]))
    with pytest.raises(ValueError, match="motion_history"):
        loss_fn(params, plain, jax.random.key(0), False)


def test_history_errors_name_the_expected_form():
    config = _config()
    params = traj.init(jax.random.key(0), config)
    frames, history = _inputs(config)
    with pytest.raises(ValueError, match=r"history: the model reads the ego's motion history"):
        traj.encode(params, frames, jnp.ones(2), config)
    with pytest.raises(ValueError, match=r"expected \(2, 3, 4\) float32"):
        traj.encode(params, frames, jnp.ones(2), config, history=history[..., :3])
    plain = dataclasses.replace(config, motion_input="v0")
    with pytest.raises(ValueError, match="reads no motion history"):
        traj.encode(traj.init(jax.random.key(0), plain), frames, jnp.ones(2), plain,
                    history=history)
    with pytest.raises(ValueError, match="encode_features: streaming"):
        traj.encode_features(params, jnp.zeros((2, 3, 32)), jnp.ones(2), config)


def test_config_refusals_and_old_saved_configs():
    with pytest.raises(ConfigError, match="motion_input: 'history' .* needs encoder="):
        _config(encoder="stacked")
    with pytest.raises(ConfigError, match=r"motion_input.*expected one of 'v0', 'history'"):
        config_lib.replace(config_lib.TrajectoryTrainConfig(), {"model.motion_input": "imu"})
    with pytest.raises(ConfigError, match="motion_input='history'"):
        config_lib.replace(config_lib.CICTTrainConfig(),
                           {"trajectory.motion_input": "history"})
    with pytest.raises(ConfigError, match="encoder='lstm'"):
        config_lib.replace(config_lib.CICTTrainConfig(), {"trajectory.encoder": "lstm"})
    saved = config_lib.to_dict(TrajectoryConfig())
    del saved["motion_input"]  # a config saved before the field existed
    assert config_lib.architecture(saved) == config_lib.architecture(
        config_lib.to_dict(TrajectoryConfig()))
