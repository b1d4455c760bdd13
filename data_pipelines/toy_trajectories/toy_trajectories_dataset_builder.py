"""``toy_trajectories``: analytic driving-like trajectories with rendered potential maps.

A fast fixture for the trajectory model (no download, seconds to build):

    cict build-dataset toy_trajectories --config tiny --data-dir DIR

    from data_pipelines import build
    source = build.data_source("toy_trajectories/tiny", "train", data_dir=DIR)
    example = source[0]   # past_maps (10 x 200 x 400 x 1 uint8), v0, trajectory {...}

Each example holds the features of ``data_pipelines.features.trajectory_features`` (K = 10
past maps 0.1 s apart, labels at 31 times over 3 s) plus ``profile`` and ``curve``. Splits
use disjoint seeds.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import tensorflow_datasets as tfds

from data_pipelines import features
from data_pipelines.toy_trajectories import toy_world


@dataclasses.dataclass
class ToyConfig(tfds.core.BuilderConfig):
    num_train: int = 48
    num_validation: int = 16
    num_test: int = 16


SPLIT_SEEDS = {"train": 1_000, "validation": 2_000, "test": 3_000}


class Builder(tfds.core.GeneratorBasedBuilder):
    """Analytic arcs and clothoids with accelerating, cruising and braking speed profiles."""

    VERSION = tfds.core.Version("1.0.0")
    RELEASE_NOTES = {"1.0.0": "Initial release."}
    BUILDER_CONFIGS = [
        ToyConfig(name="tiny", description="80 samples, for tests", num_train=48),
        ToyConfig(
            name="small",
            description="4,000 samples, for the demo",
            num_train=3_200,
            num_validation=400,
            num_test=400,
        ),
    ]
    DEFAULT_BUILDER_CONFIG_NAME = "tiny"

    def _info(self) -> tfds.core.DatasetInfo:
        feats = features.trajectory_features()
        feats["profile"] = tfds.features.ClassLabel(names=list(toy_world.PROFILES))
        feats["curve"] = tfds.features.ClassLabel(names=["straight", "arc", "clothoid"])
        return self.dataset_info_from_configs(
            features=tfds.features.FeaturesDict(feats),
            description=__doc__,
            homepage="https://github.com/cict-jax/cict_jax",
        )

    def _split_generators(self, dl_manager):
        cfg = self.builder_config
        counts = {"train": cfg.num_train, "validation": cfg.num_validation, "test": cfg.num_test}
        return {split: self._generate_examples(split, n) for split, n in counts.items()}

    def _generate_examples(self, split: str, count: int):
        for index in range(count):
            rng = np.random.default_rng([SPLIT_SEEDS[split], index])
            s = toy_world.sample(rng)
            example = features.encode_trajectory_example(
                s.maps,
                s.v0,
                s.times,
                s.positions,
                s.velocities,
                s.accelerations,
                np.ones(len(s.times), bool),
                command="follow",
                drive=f"toy-{split}-{index}",
                frame=index,
                timestamp=0.0,
            )
            example["profile"] = s.profile
            example["curve"] = s.curve
            yield f"{split}-{index}", example
