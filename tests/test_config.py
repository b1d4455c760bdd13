import json

import numpy as np
import pytest

from cict_jax import config as c


def test_round_trip_and_defaults_are_the_papers():
    cfg = c.TrajectoryTrainConfig()
    assert cfg.loss.lambda_velocity == 0.2 and cfg.loss.lambda_acceleration == 0.05
    assert cfg.optimizer.learning_rate == 3e-4 and cfg.optimizer.weight_decay == 5e-4
    assert cfg.optimizer.clip_value == 1.0 and cfg.batch_size == 32
    data = json.loads(json.dumps(c.to_dict(cfg)))
    assert c.from_dict(c.TrajectoryTrainConfig, data) == cfg


def test_unknown_keys_are_errors():
    with pytest.raises(c.ConfigError, match="unknown config key.*'bach_size'"):
        c.from_dict(c.TrajectoryTrainConfig, {"bach_size": 3})
    with pytest.raises(c.ConfigError, match="model.*'hiden'"):
        c.from_dict(c.TrajectoryTrainConfig, {"model": {"hiden": 3}})
    with pytest.raises(c.ConfigError, match="unknown key 'nope'"):
        c.replace(c.TrajectoryTrainConfig(), {"model.nope": 1})


def test_dotted_overrides():
    cfg = c.replace(c.TrajectoryTrainConfig(), {"model.activation": "relu", "batch_size": 8})
    assert cfg.model.activation == "relu" and cfg.batch_size == 8
    assert cfg.model.conv_features == (64, 128, 256, 256)


def test_overrides_are_checked_and_parsed_against_the_field_types():
    base = c.TrajectoryTrainConfig()
    # Text (a command line's --set) is parsed for the field's type.
    cfg = c.replace(base, c.parse_overrides([
        "model.use_v0=False", "batch_size=8", "optimizer.learning_rate=1e-3",
        "model.conv_features=8,16,32,32", "model.head_hidden=[32, 32, 32]",
        "model.activation=relu", "dataset=toy_trajectories/tiny",
    ]))
    assert cfg.model.use_v0 is False and cfg.batch_size == 8
    assert cfg.optimizer.learning_rate == 1e-3
    assert cfg.model.conv_features == (8, 16, 32, 32) and cfg.model.head_hidden == (32, 32, 32)
    assert cfg.model.activation == "relu" and cfg.dataset == "toy_trajectories/tiny"
    assert c.replace(base, {"model.use_v0": "true"}).model.use_v0 is True
    for key, value, message in (
        ("batch_size", "eight", r"batch_size: expected int, got 'eight'"),
        ("batch_size", "2.5", r"batch_size: expected int"),
        ("batch_size", True, r"batch_size: expected int"),
        ("model.use_v0", "maybe", r"use_v0: expected bool"),
        ("model.use_v0", 1, r"use_v0: expected bool"),
        ("model.activation", "tanh", r"activation: expected one of 'cos', 'relu'"),
        ("optimizer.learning_rate", "fast", r"learning_rate: expected float, got .fast."),
        ("model.conv_features", "8,x,32,32", r"conv_features\[1\]: expected int"),
        ("dataset", 3, r"dataset: expected str"),
        ("model", 3, r"'model'.*section"),
    ):
        with pytest.raises(c.ConfigError, match=message):
            c.replace(base, {key: value})
    with pytest.raises(c.ConfigError, match="expected key=value"):
        c.parse_overrides(["batch_size"])
    # Constructors check types too (no text parsing there).
    with pytest.raises(c.ConfigError, match=r"TrajectoryConfig.use_v0: expected bool"):
        c.TrajectoryConfig(use_v0="False")
    assert c.HOSLossConfig(lambda_velocity=1).lambda_velocity == 1.0


def test_both_trainers_have_presets_and_every_key_is_described():
    assert c.preset("paper") == c.CICTTrainConfig()
    assert c.trajectory_preset("small") == c.TrajectoryTrainConfig()
    tiny = c.trajectory_preset("tiny")
    assert tiny.dataset == "toy_trajectories/tiny" and tiny.model.gru_hidden == 32
    with pytest.raises(c.ConfigError, match="unknown trajectory config 'huge'"):
        c.trajectory_preset("huge")
    for config in (c.preset("tiny"), c.trajectory_preset("tiny")):
        rows = c.describe(config)
        keys = [row[0] for row in rows]
        assert len(keys) == len(set(keys)) and all(row[4] for row in rows), [
            row[0] for row in rows if not row[4]]
        flat = {}

        def flatten(node, prefix=""):
            for k, v in node.items():
                if isinstance(v, dict):
                    flatten(v, f"{prefix}{k}.")
                else:
                    flat[prefix + k] = v

        flatten(c.to_dict(config))
        assert keys == list(flat)  # every leaf, in order
        by_key = {row[0]: row for row in rows}
        assert by_key["batch_size"][1:4] == ("int", config.batch_size, 32)
    assert c.describe(c.preset("tiny"))[0][0] == "intention.image_height"
    assert dict((r[0], r[1]) for r in c.describe(c.preset("tiny")))["mode"] == (
        "one of 'staged', 'end_to_end'")


def test_weight_decay_is_coupled_as_the_docstring_says():
    """With a zero gradient, coupled L2 decay feeds weight_decay * p into Adam, whose first
    step is then -lr * sign(p) (m_hat / sqrt(v_hat) = g / |g|); decoupled decay would move p
    by only -lr * weight_decay * p."""
    import jax.numpy as jnp

    from cict_jax.train.optim import trajectory_optimizer

    opt = c.OptimizerConfig(learning_rate=0.1, weight_decay=0.5)
    assert "coupled" in c.OptimizerConfig.__doc__ and "decoupled weight decay" not in (
        c.OptimizerConfig.__doc__)
    tx = trajectory_optimizer(opt)
    params = {"w": jnp.asarray([2.0, -4.0])}
    updates, _ = tx.update({"w": jnp.zeros(2)}, tx.init(params), params)
    np.testing.assert_allclose(np.asarray(updates["w"]), [-0.1, 0.1], rtol=1e-5)
