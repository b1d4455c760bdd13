import json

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
