"""Frozen configuration dataclasses. Defaults are the paper's values.

Every config converts to and from plain dicts (``to_dict`` / ``from_dict``) so that it can be
saved as JSON beside a checkpoint; ``from_dict`` rejects unknown keys with an error that names
the key and the allowed ones, so a typo in an experiment config never passes silently.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value or key is not what the dataclass expects."""


def _check_keys(cls: type, data: Mapping[str, Any], where: str) -> None:
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(
            f"{where}: unknown config key(s) {unknown} for {cls.__name__}; "
            f"expected some of {sorted(names)}"
        )


def from_dict(cls: type[T], data: Mapping[str, Any], where: str = "config") -> T:
    """Builds the dataclass ``cls`` from a (possibly nested) dict, rejecting unknown keys."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: expected a mapping for {cls.__name__}, got {type(data)}")
    _check_keys(cls, data, where)
    kwargs = {}
    for field in dataclasses.fields(cls):
        if field.name not in data:
            continue
        value = data[field.name]
        default = (
            field.default_factory()  # type: ignore[misc]
            if field.default_factory is not dataclasses.MISSING
            else field.default
        )
        if dataclasses.is_dataclass(default) and isinstance(value, Mapping):
            value = from_dict(type(default), value, f"{where}.{field.name}")
        elif isinstance(default, tuple) and isinstance(value, list):
            value = tuple(value)
        kwargs[field.name] = value
    return cls(**kwargs)


def to_dict(config: Any) -> dict[str, Any]:
    """The config as a JSON-serialisable dict (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(config)))


def replace(config: T, overrides: Mapping[str, Any]) -> T:
    """Returns ``config`` with dotted-key overrides applied (``{"model.hidden": 256}``)."""
    data = to_dict(config)
    for dotted, value in overrides.items():
        node = data
        parts = dotted.split(".")
        for part in parts[:-1]:
            if part not in node or not isinstance(node[part], dict):
                raise ConfigError(f"override {dotted!r}: {part!r} is not a config section")
            node = node[part]
        if parts[-1] not in node:
            raise ConfigError(
                f"override {dotted!r}: unknown key {parts[-1]!r}; expected one of {sorted(node)}"
            )
        node[parts[-1]] = value
    return from_dict(type(config), data)


ANCHORS = ("none", "origin", "origin_velocity")
COMPUTE_DTYPES = ("float32", "bfloat16")


def architecture(config_dict: Any) -> Any:
    """A (nested) config dict without ``compute_dtype`` entries: what decides the parameters'
    shapes and meaning. A checkpoint restores into any config with the same architecture, so
    a model trained in one precision resumes or runs in the other (its saved parameters are
    float32 either way), and checkpoints from before the field existed still match."""
    if isinstance(config_dict, Mapping):
        return {k: architecture(v) for k, v in config_dict.items() if k != "compute_dtype"}
    return config_dict


def check_compute_dtype(value: Any, where: str) -> None:
    """Raises ConfigError unless ``value`` is one of :data:`COMPUTE_DTYPES`."""
    if value not in COMPUTE_DTYPES:
        raise ConfigError(f"{where}: expected one of {COMPUTE_DTYPES}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class TrajectoryConfig:
    """The trajectory generation model (paper appendix, table "Architecture of the Trajectory
    Generation Model"; SPEC section 6).

    Attributes:
      num_frames: K, past potential maps per sample.
      map_height, map_width: potential map size in pixels (rows x columns).
      conv_features: output channels of the four per-frame convolutions.
      gru_layers, gru_hidden, gru_dropout: the recurrent encoder.
      head_hidden: widths of the tanh layers of the trajectory head.
      basis_width: width of the last hidden layer (the basis functions).
      activation: ``"cos"`` (paper) or ``"relu"`` (ablation "w/o cos") for the basis layer.
      use_v0: whether the current speed is part of the condition (ablation "w/o v0").
      max_t: T, seconds; query time is fed to the head as t / max_t.
      max_dist: metres; the head's output is multiplied by it.
      max_speed: m/s; v0 is fed to the head as v0 / max_speed (the original feeds v0 / 10).
      anchor: what the trajectory is pinned to at t = 0. ``"none"`` (the original: the head's
        output is the position), ``"origin"`` (y(t) = f(t) - f(0), so y(0) = 0 exactly) or
        ``"origin_velocity"`` (also y'(0) = (v0, 0): the ego frame's heading at t0 is its x
        axis, which is how every builder labels; needs ``use_v0``). Anchoring adds no
        parameters and leaves acceleration and jerk as the head's; it removes the offset and
        initial-velocity error that a briefly trained head has at small t.
      time_init_scale: multiplies the initial weights of the head's time input (PyTorch's
        and flax's default initialisations give them std ~ 1 / sqrt(fan_in), which makes the
        freshly initialised trajectory almost linear in t; anchored trajectories only learn
        through its curvature). 1 is the original.
      compute_dtype: ``"float32"`` or ``"bfloat16"``: the operand dtype of the encoder's
        matmuls (the CNN's patch matmuls and the GRU's), forward and backward, with float32
        accumulation. Parameters, optimizer state, the GRU's gates and state, the trajectory
        head and its time derivatives stay float32.
    """

    num_frames: int = 10
    map_height: int = 200
    map_width: int = 400
    conv_features: tuple[int, ...] = (64, 128, 256, 256)
    gru_layers: int = 3
    gru_hidden: int = 256
    gru_dropout: float = 0.2
    head_hidden: tuple[int, ...] = (512, 512, 512)
    basis_width: int = 256
    activation: str = "cos"
    use_v0: bool = True
    max_t: float = 3.0
    max_dist: float = 25.0
    max_speed: float = 10.0
    anchor: str = "none"
    time_init_scale: float = 1.0
    compute_dtype: str = "float32"

    def __post_init__(self) -> None:
        check_compute_dtype(self.compute_dtype, "TrajectoryConfig.compute_dtype")
        if self.anchor not in ANCHORS:
            raise ConfigError(
                f"TrajectoryConfig.anchor: expected one of {ANCHORS}, got {self.anchor!r}"
            )
        if self.anchor == "origin_velocity" and not self.use_v0:
            raise ConfigError(
                "TrajectoryConfig.anchor: 'origin_velocity' pins y'(0) to (v0, 0) and needs "
                "use_v0=True; use 'origin' or 'none' without v0"
            )
        if self.activation not in ("cos", "relu"):
            raise ConfigError(
                f"TrajectoryConfig.activation: expected 'cos' or 'relu', got {self.activation!r}"
            )
        if len(self.conv_features) != 4:
            raise ConfigError(
                "TrajectoryConfig.conv_features: expected 4 channel counts, "
                f"got {self.conv_features!r}"
            )
        for name in ("num_frames", "map_height", "map_width", "gru_layers", "gru_hidden"):
            if int(getattr(self, name)) <= 0:
                raise ConfigError(f"TrajectoryConfig.{name}: expected a positive integer")
        if self.time_init_scale <= 0:
            raise ConfigError("TrajectoryConfig.time_init_scale: expected > 0")
        if self.max_t <= 0 or self.max_dist <= 0 or self.max_speed <= 0:
            raise ConfigError("TrajectoryConfig: max_t, max_dist and max_speed must be > 0")

    @property
    def condition_dim(self) -> int:
        """D: the size of the condition vector [r, v0 / max_speed] (r alone without v0)."""
        return self.gru_hidden + int(self.use_v0)


@dataclasses.dataclass(frozen=True)
class HOSLossConfig:
    """High-order supervision loss (paper eq. 11; SPEC section 7).

    Each term is computed on normalised quantities (position / max_dist, velocity /
    (max_dist / max_t), acceleration / (max_dist / max_t^2)) so the weights are scale-free.
    ``lambda_velocity = 1.0, lambda_acceleration = 0.5`` is the paper's "w big HOS";
    ``0, 0`` is "w/o HOS".
    """

    lambda_velocity: float = 0.2
    lambda_acceleration: float = 0.05


@dataclasses.dataclass(frozen=True)
class OptimizerConfig:
    """Adam with decoupled weight decay and clipping by value (paper "Training Details" and the
    original release: lr 3e-4, weight decay 5e-4, gradient clipping by value 1)."""

    learning_rate: float = 3e-4
    weight_decay: float = 5e-4
    clip_value: float = 1.0
    b1: float = 0.9
    b2: float = 0.999


@dataclasses.dataclass(frozen=True)
class TrajectoryTrainConfig:
    """Everything `cict train-trajectory` needs; saved as JSON beside every checkpoint."""

    model: TrajectoryConfig = dataclasses.field(default_factory=TrajectoryConfig)
    loss: HOSLossConfig = dataclasses.field(default_factory=HOSLossConfig)
    optimizer: OptimizerConfig = dataclasses.field(default_factory=OptimizerConfig)
    dataset: str = "toy_trajectories/small"
    batch_size: int = 32
    num_steps: int = 1000
    queries_per_sample: int = 16
    eval_every: int = 200  # <= 0: no periodic evaluation
    checkpoint_every: int = 200
    max_to_keep: int = 3
    log_every: int = 20
    seed: int = 0


@dataclasses.dataclass(frozen=True)
class GANLossConfig:
    """The driving-intention losses (paper eqs. 2-3; SPEC section 3).

    Attributes:
      gan_form: ``"lsgan"`` (least squares, the original release's training; default) or
        ``"bce"`` (the log form the paper writes in eq. 3).
      l1_weight: weight of L_int = mean |I_gt - G(V, R)| in G's loss (100 in the original).
      unpaired_route: also judge G(V, R') for a route R' of another sample of the batch, with
        half weight beside the paired term (paper eq. 3). False gives the original's
        ``train_cGAN.py`` (paired route only).
    """

    gan_form: str = "lsgan"
    l1_weight: float = 100.0
    unpaired_route: bool = True

    def __post_init__(self) -> None:
        if self.gan_form not in ("lsgan", "bce"):
            raise ConfigError(
                f"GANLossConfig.gan_form: expected 'lsgan' or 'bce', got {self.gan_form!r}"
            )
        if self.l1_weight < 0:
            raise ConfigError(f"GANLossConfig.l1_weight: expected >= 0, got {self.l1_weight}")


@dataclasses.dataclass(frozen=True)
class GANOptimizerConfig:
    """Adam for G and for D, each with gradient clipping by value (the original release:
    lr 3e-4, betas (0.5, 0.999), ``clip_grad_value_(..., 20)``)."""

    learning_rate: float = 3e-4
    b1: float = 0.5
    b2: float = 0.999
    clip_value: float = 20.0

    def __post_init__(self) -> None:
        if self.learning_rate <= 0 or self.clip_value <= 0:
            raise ConfigError("GANOptimizerConfig: learning_rate and clip_value must be > 0")


@dataclasses.dataclass(frozen=True)
class IntentionConfig:
    """The driving-intention module: generator G (U-Net), discriminator D (PatchGAN), their
    losses and optimizers (SPEC section 3; paper appendix tables).

    Attributes:
      image_height, image_width: V, R and I size (128 x 256); multiples of 128.
      generator_features, discriminator_features: base widths (64 in the original; smaller
        widths give cheap models with the same architecture, e.g. for tests).
      dropout_rate: G's dropout (0.5 on down blocks 4-7 and up blocks 1-3).
      loss, optimizer: see GANLossConfig and GANOptimizerConfig.
      compute_dtype: ``"float32"`` or ``"bfloat16"``: the operand dtype of G's and D's matmul
        forms, forward and backward, with float32 accumulation. Parameters, optimizer state,
        InstanceNorm statistics, the outputs and the losses stay float32.
    """

    image_height: int = 128
    image_width: int = 256
    generator_features: int = 64
    discriminator_features: int = 64
    dropout_rate: float = 0.5
    loss: GANLossConfig = dataclasses.field(default_factory=GANLossConfig)
    optimizer: GANOptimizerConfig = dataclasses.field(default_factory=GANOptimizerConfig)
    compute_dtype: str = "float32"

    def __post_init__(self) -> None:
        check_compute_dtype(self.compute_dtype, "IntentionConfig.compute_dtype")
        for name in ("image_height", "image_width"):
            value = getattr(self, name)
            if value <= 0 or value % 128:
                raise ConfigError(
                    f"IntentionConfig.{name}: expected a positive multiple of 128 (the U-Net "
                    f"downsamples 7 times), got {value}"
                )
        for name in ("generator_features", "discriminator_features"):
            if int(getattr(self, name)) <= 0:
                raise ConfigError(f"IntentionConfig.{name}: expected a positive integer")
        if not 0.0 <= self.dropout_rate < 1.0:
            raise ConfigError(
                f"IntentionConfig.dropout_rate: expected in [0, 1), got {self.dropout_rate}"
            )
