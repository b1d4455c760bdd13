"""Configuration of the hierarchical model's training (`cict train`): the intention module
(G, D), the trajectory model, the training mode and the data. Defaults are the paper's values;
``preset`` gives the named configurations:

    cict train --config tiny  --workdir /tmp/cict_tiny     # seconds: tests and the notebook
    cict train --config small --workdir /tmp/cict_small    # the demo on synthetic_driving/small
    cict train --config drive --workdir /tmp/cict_drive    # closed loop: synthetic_driving/drive
    cict train --config paper --workdir /tmp/cict_paper    # full-size networks, batch 32

Modes (SPEC section 8):
  ``staged``: stop-gradient between the modules. G and D train on L_intadv + L_int; the
  trajectory model trains on L_T with the current frame's potential map taken either from G
  through the differentiable IPM with ``stop_gradient`` (``trajectory_maps = "generator"``,
  the default: the trajectory model sees the maps it will be evaluated on) or from the dataset
  (``"dataset"``: maps built from I_gt, as the original's second stage would with a perfect G).
  ``end_to_end``: as ``staged`` with generator maps, but L_T also flows into G through the
  current frame's potential map; the K - 1 past frames always come from the dataset's maps.
"""

from __future__ import annotations

import dataclasses

from cict_jax import config as config_lib
from cict_jax.config import (
    ConfigError,
    HOSLossConfig,
    IntentionConfig,
    OptimizerConfig,
    TrajectoryConfig,
    TrajectoryTrainConfig,
)

MODES = ("staged", "end_to_end")
TRAJECTORY_MAPS = ("generator", "dataset")


@dataclasses.dataclass(frozen=True)
class CICTTrainConfig:
    """Everything `cict train` needs; saved as JSON beside every checkpoint.

    Attributes:
      intention: G, D, their losses and optimizers (image size 128 x 256).
      trajectory: the trajectory model (K past maps of 200 x 400).
      loss: the HOS loss of the trajectory model.
      optimizer: the trajectory model's optimizer (G and D use ``intention.optimizer``).
      mode: ``"staged"`` or ``"end_to_end"`` (module docstring).
      trajectory_maps: ``"generator"`` or ``"dataset"``: the current frame's map for L_T in
        staged mode (end_to_end needs ``"generator"``).
      trajectory_loss_weight: weight of L_T in L = L_intadv + L_int + w L_T (paper eq. 12: 1).
      dataset: ``NAME/CONFIG`` of a dataset with camera, route, intention and trajectory
        features (``synthetic_driving``).
      batch_size: global batch (split over the data mesh's devices).
      num_steps: total training steps.
      queries_per_sample: label times sampled per example for L_T.
      log_every, checkpoint_every, sample_every, eval_every: in steps (<= 0: never; the last
        step always logs and checkpoints).
      eval_limit: validation examples per periodic evaluation.
      max_to_keep: checkpoints kept.
      seed: parameters, dropout and the data order.
    """

    intention: IntentionConfig = dataclasses.field(default_factory=IntentionConfig)
    trajectory: TrajectoryConfig = dataclasses.field(default_factory=TrajectoryConfig)
    loss: HOSLossConfig = dataclasses.field(default_factory=HOSLossConfig)
    optimizer: OptimizerConfig = dataclasses.field(default_factory=OptimizerConfig)
    mode: str = "staged"
    trajectory_maps: str = "generator"
    trajectory_loss_weight: float = 1.0
    dataset: str = "synthetic_driving/small"
    batch_size: int = 32
    num_steps: int = 20_000
    queries_per_sample: int = 16
    log_every: int = 20
    checkpoint_every: int = 500
    sample_every: int = 500
    eval_every: int = 2000
    eval_limit: int = 256
    max_to_keep: int = 3
    seed: int = 0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"CICTTrainConfig.mode: expected one of {MODES}, got {self.mode!r}")
        if self.trajectory_maps not in TRAJECTORY_MAPS:
            raise ConfigError(
                f"CICTTrainConfig.trajectory_maps: expected one of {TRAJECTORY_MAPS}, got "
                f"{self.trajectory_maps!r}"
            )
        if self.mode == "end_to_end" and self.trajectory_maps != "generator":
            raise ConfigError(
                "CICTTrainConfig: mode 'end_to_end' sends L_T into G through G's own maps; it "
                "needs trajectory_maps='generator'"
            )
        for name in ("batch_size", "num_steps"):
            if int(getattr(self, name)) <= 0:
                raise ConfigError(f"CICTTrainConfig.{name}: expected a positive integer")
        if self.trajectory_loss_weight < 0:
            raise ConfigError("CICTTrainConfig.trajectory_loss_weight: expected >= 0")

    def trajectory_train_config(self) -> TrajectoryTrainConfig:
        """The trajectory-only training config that shares this config's model, loss and
        optimizer (so the trajectory model's loss and state come from ``cict_jax.train``)."""
        return TrajectoryTrainConfig(
            model=self.trajectory,
            loss=self.loss,
            optimizer=self.optimizer,
            dataset=self.dataset,
            batch_size=self.batch_size,
            num_steps=self.num_steps,
            queries_per_sample=self.queries_per_sample,
            seed=self.seed,
        )


_TINY = {
    "intention.generator_features": 8,
    "intention.discriminator_features": 8,
    "trajectory.conv_features": [8, 16, 32, 32],
    "trajectory.gru_layers": 1,
    "trajectory.gru_hidden": 32,
    "trajectory.head_hidden": [64, 64, 64],
    "trajectory.basis_width": 32,
    "trajectory.anchor": "origin",
    "trajectory.time_init_scale": 5.0,
    "dataset": "synthetic_driving/tiny",
    "batch_size": 4,
    "num_steps": 8,
    "log_every": 2,
    "checkpoint_every": 4,
    "sample_every": 4,
    "eval_every": 0,
    "eval_limit": 12,
}

_SMALL = {
    "intention.generator_features": 16,
    "intention.discriminator_features": 16,
    "trajectory.conv_features": [32, 64, 128, 128],
    "trajectory.gru_layers": 2,
    "trajectory.gru_hidden": 128,
    "trajectory.head_hidden": [256, 256, 256],
    "trajectory.basis_width": 128,
    "trajectory.anchor": "origin",
    "trajectory.time_init_scale": 5.0,
    "dataset": "synthetic_driving/small",
    "batch_size": 8,
    "num_steps": 400,
    "log_every": 25,
    "checkpoint_every": 100,
    "sample_every": 100,
    "eval_every": 0,
    "eval_limit": 128,
}

# For closed-loop driving: the `small` networks trained longer, on synthetic_driving/drive (more
# towns than `small`, three of every four drives with action noise, so the data shows the expert
# recovering from off-centre and off-speed states; frames whose 3 s label holds noise are not
# examples). Sized by the step time of these networks at batch 16: 3.9 CPU-seconds (7.8 s wall on
# a 2-core machine shared with other jobs), so about 2.2 s on 2 free cores and 3000 steps
# (~3 epochs of the ~16,000 training examples) in about 2 hours; on a busy machine lower
# num_steps.
_DRIVE = {
    **_SMALL,
    "dataset": "synthetic_driving/drive",
    "batch_size": 16,
    "num_steps": 3000,
    "log_every": 50,
    "checkpoint_every": 250,
    "sample_every": 500,
    "eval_every": 1000,
    "eval_limit": 128,
}

PRESETS = {"tiny": _TINY, "small": _SMALL, "paper": {}, "drive": _DRIVE}


def preset(name: str) -> CICTTrainConfig:
    """The named configuration: ``tiny`` (narrow networks, synthetic_driving/tiny, 8 steps),
    ``small`` (the demo), ``drive`` (the ``small`` networks for closed-loop driving, about
    2 hours on 2 cores, on synthetic_driving/drive) or ``paper`` (the defaults: full-size
    networks, batch 32)."""
    if name not in PRESETS:
        raise ConfigError(f"unknown config {name!r}; expected one of {sorted(PRESETS)}")
    return config_lib.replace(CICTTrainConfig(), PRESETS[name])
