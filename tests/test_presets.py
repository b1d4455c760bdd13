"""The `drive` preset of `cict train`: the `small` networks on synthetic_driving/drive,
trained longer, the plans anchored at the car's velocity; the other presets keep their
values."""

import dataclasses

import pytest

from cict_jax import config as config_lib
from cict_jax.config import preset
from data_pipelines import build


def test_drive_preset_trains_the_small_networks_longer_on_the_drive_dataset():
    drive, small = preset("drive"), preset("small")
    assert drive.dataset == "synthetic_driving/drive"
    assert drive.intention == small.intention
    # the small trajectory model, its plans leaving along the car's heading
    assert drive.trajectory == dataclasses.replace(small.trajectory, anchor="origin_velocity")
    assert drive.loss == small.loss and drive.optimizer == small.optimizer
    assert drive.mode == small.mode and drive.trajectory_maps == small.trajectory_maps
    assert drive.num_steps * drive.batch_size > 10 * small.num_steps * small.batch_size
    assert drive.checkpoint_every <= drive.num_steps // 4  # a kill loses little
    # The dataset it names exists (a config of the synthetic_driving builder).
    assert build.get_builder(drive.dataset).builder_config.name == "drive"


def test_small_preset_is_unchanged():
    small = preset("small")
    assert small.dataset == "synthetic_driving/small"
    assert (small.batch_size, small.num_steps) == (8, 400)
    assert list(small.trajectory.conv_features) == [32, 64, 128, 128]
    assert sorted(config_lib.PRESETS) == ["drive", "paper", "small", "tiny"]


def test_unknown_preset_names_the_choices():
    with pytest.raises(config_lib.ConfigError, match="drive"):
        preset("huge")
