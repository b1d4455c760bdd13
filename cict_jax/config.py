"""Frozen configuration dataclasses of every model and trainer, and their presets. Defaults are
the paper's values.

    config = preset("tiny")                                     # `cict train` (hierarchical)
    config = trajectory_preset("tiny")                          # `cict train-trajectory`
    config = replace(config, {"model.use_v0": "false", "batch_size": 8})
    print(describe(config))                                     # `cict config show tiny`

Every config converts to and from plain dicts (``to_dict`` / ``from_dict``) so that it can be
saved as JSON beside a checkpoint. ``from_dict`` and ``replace`` reject unknown keys with an
error that names the key and the allowed ones, and check every value against its field's type
(bool, int, float, str, tuple, ``Literal`` choices): text (a command-line ``--set key=value``)
is parsed for that type (``false``, ``8``, ``3e-4``, ``[8, 16]`` or ``8,16``), anything else
must already have it, so ``--set model.use_v0=False`` is False and ``--set batch_size=eight``
is an error.

Training modes of the hierarchical model (``CICTTrainConfig.mode``):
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
import functools
import json
import math
import re
import typing
from collections.abc import Mapping
from typing import Any, Literal, TypeVar

import numpy as np

from cict_jax import geometry

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value or key is not what the dataclass expects."""


# --------------------------------------------------------------------------------------------
# Typed fields: checking and parsing values against the dataclass annotations
# --------------------------------------------------------------------------------------------


@functools.cache
def field_types(cls: type) -> dict[str, Any]:
    """The resolved annotation of every field of the dataclass ``cls``."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def type_name(hint: Any) -> str:
    """A short human name of a field type: ``bool``, ``int``, ``tuple[int, ...]``,
    ``one of 'cos', 'relu'``."""
    origin = typing.get_origin(hint)
    if origin is Literal:
        return "one of " + ", ".join(repr(c) for c in typing.get_args(hint))
    if origin is tuple:
        args = typing.get_args(hint)
        return f"tuple[{type_name(args[0])}, ...]"
    if dataclasses.is_dataclass(hint):
        return hint.__name__
    return getattr(hint, "__name__", str(hint))


_TRUE = ("true", "yes", "on", "1")
_FALSE = ("false", "no", "off", "0")


def _parse_text(text: str, hint: Any) -> Any:
    """``text`` parsed for ``hint`` (bool, int, float, tuple); raises ValueError."""
    origin = typing.get_origin(hint)
    if hint is bool:
        if text.strip().lower() in _TRUE:
            return True
        if text.strip().lower() in _FALSE:
            return False
        raise ValueError(text)
    if hint is int:
        if not re.fullmatch(r"\s*[-+]?\d+\s*", text):
            raise ValueError(text)
        return int(text)
    if hint is float:
        return float(text)
    if origin is tuple:
        stripped = text.strip()
        if stripped.startswith("["):
            items = json.loads(stripped)
        else:
            items = [item for item in stripped.split(",") if item.strip()]
        return tuple(items)
    raise ValueError(text)


def coerce(value: Any, hint: Any, where: str, *, parse_text: bool = True) -> Any:
    """``value`` checked against the field type ``hint`` (with ``parse_text``, text is parsed
    for it first); raises ConfigError naming ``where`` and the expected type."""
    origin = typing.get_origin(hint)
    expected = type_name(hint)
    if parse_text and isinstance(value, str) and hint is not str and origin is not Literal:
        try:
            value = _parse_text(value, hint)
        except (ValueError, json.JSONDecodeError):
            raise ConfigError(f"{where}: expected {expected}, got {value!r}") from None
    if origin is Literal:
        if value not in typing.get_args(hint):
            raise ConfigError(f"{where}: expected {expected}, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, tuple | list):
            raise ConfigError(f"{where}: expected {expected}, got {value!r}")
        (item_hint, *_) = typing.get_args(hint)
        return tuple(coerce(v, item_hint, f"{where}[{i}]", parse_text=parse_text)
                     for i, v in enumerate(value))
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected bool (true or false), got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected int, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(
            value
        ):
            raise ConfigError(f"{where}: expected a finite float, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected str, got {value!r}")
        return value
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, hint):
            raise ConfigError(f"{where}: expected a {hint.__name__}, got {type(value).__name__}")
        return value
    raise ConfigError(f"{where}: field type {hint!r} is not supported by the config module")


def check_field_types(config: Any) -> None:
    """Raises ConfigError for the first field of the dataclass instance ``config`` whose value
    does not have its annotated type (call from ``__post_init__``)."""
    cls = type(config)
    for name, hint in field_types(cls).items():
        value = getattr(config, name)
        checked = coerce(value, hint, f"{cls.__name__}.{name}", parse_text=False)
        if type(checked) is not type(value):
            object.__setattr__(config, name, checked)  # int -> float, list -> tuple


def field_help(cls: type) -> dict[str, str]:
    """Each field's description from the ``Attributes:`` section of ``cls``'s docstring
    (entries ``name: text`` or ``name_a, name_b: text``)."""
    doc = cls.__doc__ or ""
    out: dict[str, str] = {}
    if "Attributes:" not in doc:
        return out
    section = doc.split("Attributes:", 1)[1].splitlines()
    names: list[str] = []
    for line in section:
        entry = re.match(r"^ {6}([a-z_0-9, ]+):\s*(.*)$", line)
        if entry:
            names = [n.strip() for n in entry.group(1).split(",")]
            for n in names:
                out[n] = entry.group(2).strip()
        elif line.startswith(" " * 8) and names:
            for n in names:
                out[n] = (out[n] + " " + line.strip()).strip()
        elif line.strip():
            names = []
    return out


# --------------------------------------------------------------------------------------------
# Dicts, overrides and descriptions
# --------------------------------------------------------------------------------------------


def _check_keys(cls: type, data: Mapping[str, Any], where: str) -> None:
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(
            f"{where}: unknown config key(s) {unknown} for {cls.__name__}; "
            f"expected some of {sorted(names)}"
        )


def _join(where: str, name: str) -> str:
    """The name of field ``name`` under ``where``: ``"config.model"``, or after a command-line
    flag ``"--set model"`` and then ``"--set model.use_v0"``."""
    return f"{where} {name}" if where.startswith("--") and " " not in where else f"{where}.{name}"


def from_dict(cls: type[T], data: Mapping[str, Any], where: str = "config") -> T:
    """Builds the dataclass ``cls`` from a (possibly nested) dict, rejecting unknown keys and
    values of the wrong type (text is parsed for the field's type, see :func:`coerce`)."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: expected a mapping for {cls.__name__}, got {type(data)}")
    _check_keys(cls, data, where)
    kwargs = {}
    for name, hint in field_types(cls).items():
        if name not in data:
            continue
        value = data[name]
        if dataclasses.is_dataclass(hint) and isinstance(value, Mapping):
            value = from_dict(hint, value, _join(where, name))
        else:
            value = coerce(value, hint, _join(where, name))
        kwargs[name] = value
    return cls(**kwargs)


def to_dict(config: Any) -> dict[str, Any]:
    """The config as a JSON-serialisable dict (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(config)))


def replace(config: T, overrides: Mapping[str, Any], where: str = "override") -> T:
    """Returns ``config`` with dotted-key overrides applied (``{"model.use_v0": "false"}``);
    values are checked against the field types as in :func:`from_dict`. Errors name the key
    after ``where`` (``"--set"`` from the command line: ``--set model.use_v0: expected bool``)."""
    data = to_dict(config)
    for dotted, value in overrides.items():
        node = data
        parts = dotted.split(".")
        for part in parts[:-1]:
            if part not in node or not isinstance(node[part], dict):
                raise ConfigError(f"{where} {dotted!r}: {part!r} is not a config section")
            node = node[part]
        if parts[-1] not in node:
            raise ConfigError(
                f"{where} {dotted!r}: unknown key {parts[-1]!r}; expected one of {sorted(node)}"
            )
        if isinstance(node[parts[-1]], dict):
            raise ConfigError(f"{where} {dotted!r}: is a config section; set its keys instead")
        node[parts[-1]] = value
    return from_dict(type(config), data, where)


def parse_overrides(pairs: list[str] | None) -> dict[str, str]:
    """``["model.activation=relu", "batch_size=8"]`` -> ``{"model.activation": "relu", ...}``
    (the text is parsed for each field's type by :func:`replace`)."""
    out = {}
    for pair in pairs or []:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set {pair!r}: expected key=value, e.g. batch_size=8")
        out[key.strip()] = value
    return out


def describe(config: Any) -> list[tuple[str, str, Any, Any, str]]:
    """Every leaf key of ``config`` (dotted), with its type, value, default and help:
    ``(key, type, value, default, help)`` rows in field order."""
    rows = []

    def walk(node: Any, default: Any, prefix: str) -> None:
        cls = type(node)
        helps = field_help(cls)
        for name, hint in field_types(cls).items():
            value, default_value = getattr(node, name), getattr(default, name)
            if dataclasses.is_dataclass(hint):
                walk(value, default_value, f"{prefix}{name}.")
            else:
                rows.append((f"{prefix}{name}", type_name(hint), value, default_value,
                             helps.get(name, "")))

    walk(config, type(config)(), "")
    return rows


Anchor = Literal["none", "origin", "origin_velocity", "origin_acceleration"]
# The anchors that pin y'(0) to (v0, 0), and the one that also pins y''(0) to the measured
# acceleration at t0 (carried in the condition after v0).
VELOCITY_ANCHORS = ("origin_velocity", "origin_acceleration")
ANCHORS = typing.get_args(Anchor)
ComputeDtype = Literal["float32", "bfloat16"]
COMPUTE_DTYPES = typing.get_args(ComputeDtype)
TrajectoryHeadKind = Literal["neural", "polynomial", "discrete"]
TRAJECTORY_HEADS = typing.get_args(TrajectoryHeadKind)
TrajectoryInputs = Literal["potential_maps", "camera"]
TRAJECTORY_INPUTS = typing.get_args(TrajectoryInputs)
TrajectoryEncoderKind = Literal["recurrent", "stacked", "lstm"]
TRAJECTORY_ENCODERS = typing.get_args(TrajectoryEncoderKind)
TrajectoryBranches = Literal["none", "command"]
TRAJECTORY_BRANCHES = typing.get_args(TrajectoryBranches)
TrajectoryMotionInput = Literal["v0", "history"]
Accel0Source = Literal["labels", "history"]
TRAJECTORY_MOTION_INPUTS = typing.get_args(TrajectoryMotionInput)
# The ego-motion values per past frame that ``motion_input="history"`` feeds the recurrent
# encoder: x, y (ego frame of t0), speed, yaw rate (``data_pipelines.features.motion_history``).
MOTION_HISTORY_CHANNELS = 4
# The route commands in the order of their integer label (the datasets' ``command``
# ClassLabel, data_pipelines.features.COMMANDS): branch i of a command-branched head is
# command i's.
ROUTE_COMMANDS = ("left", "straight", "right", "follow")
# What a saved TrajectoryConfig from before a field existed had: its value then.
_TRAJECTORY_FIELD_HISTORY = {"head": "neural", "inputs": "potential_maps",
                             "encoder": "recurrent", "branches": "none",
                             "intention_layer": True, "motion_input": "v0",
                             "accel0_source": "labels", "past_frame_interval": 0.1,
                             "coord_channels": False}
# Of those, the ones the hierarchical model (``cict train``) may set: they change what a0 is,
# not the model's variant.
_ACCEL0_FIELDS = ("accel0_source", "past_frame_interval")
# Also free in the hierarchical model: an input encoding of the same potential maps.
_HIERARCHICAL_FREE_FIELDS = (*_ACCEL0_FIELDS, "coord_channels")
# The TrajectoryConfig fields that only one head reads: the other heads' parameters do not
# depend on them.
_HEAD_ONLY_FIELDS = {"poly_degree": "polynomial", "discrete_steps": "discrete"}


def architecture(config_dict: Any) -> Any:
    """A (nested) config dict reduced to what decides the parameters' shapes and meaning.

    ``compute_dtype`` entries are left out: a checkpoint restores into any config with the
    same architecture, so a model trained in one precision resumes or runs in the other (its
    saved parameters are float32 either way), and checkpoints from before the field existed
    still match. Of a trajectory model's head fields, ``head`` and the size of the head it
    names (``poly_degree`` of the polynomial head, ``discrete_steps`` of the discrete one) are
    kept, the other head's size is left out; a saved trajectory config without ``head``,
    ``inputs``, ``encoder``, ``branches``, ``intention_layer`` or ``motion_input`` (from
    before the field existed) has the value those fields had then (``"neural"``,
    ``"potential_maps"``, ``"recurrent"``, ``"none"``, True, ``"v0"``);
    ``image_height`` and ``image_width`` are kept for camera inputs only."""
    if not isinstance(config_dict, Mapping):
        return config_dict
    out = {k: architecture(v) for k, v in config_dict.items() if k != "compute_dtype"}
    if "gru_hidden" in out:  # a TrajectoryConfig
        for name, value in _TRAJECTORY_FIELD_HISTORY.items():
            out.setdefault(name, value)
        for name, head in _HEAD_ONLY_FIELDS.items():
            if out["head"] != head:
                out.pop(name, None)
        if out["inputs"] != "camera":  # the camera frame size matters to camera inputs only
            out.pop("image_height", None)
            out.pop("image_width", None)
    return out


def differences(a: Any, b: Any, prefix: str = "") -> list[tuple[str, Any, Any]]:
    """(dotted key, value in a, value in b) for every leaf where the nested dicts ``a`` and
    ``b`` differ (a key missing on one side has the value None there)."""
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        out = []
        for key in sorted(set(a) | set(b), key=str):
            out += differences(a.get(key), b.get(key), f"{prefix}{key}.")
        return out
    return [] if a == b else [(prefix.rstrip(".") or "(config)", a, b)]


@dataclasses.dataclass(frozen=True)
class TrajectoryConfig:
    """The trajectory generation model (paper appendix, table "Architecture of the Trajectory
    Generation Model"; docs/conventions.md, "Trajectory model").

    Attributes:
      num_frames: K, past potential maps per sample.
      map_height, map_width: potential map size in pixels (rows x columns).
      conv_features: output channels of the four per-frame convolutions.
      gru_layers, gru_hidden, gru_dropout: the recurrent encoder (layers, width and dropout
        between layers of the GRU, or of the LSTM with ``encoder="lstm"``).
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
        axis, which is how every builder labels; needs ``use_v0``) or ``"origin_acceleration"``
        (also y''(0) = a0, the acceleration measured at t0 in the ego frame: its tangential
        part and the centripetal v0 x yaw rate, the state the kinematic baselines extrapolate;
        so the trajectory starts as constant acceleration and turn rate and the network
        learns what follows. a0 is read from the trajectory labels at t = 0, where the
        kinematic baselines read it, and carried in the condition after v0; the neural and
        polynomial heads; in closed loop the planner reads it from the world's IMU
        accelerometer, ``observe(...)["imu_accel"]``, and the head's first layer reads it,
        2 x its width more parameters). ``"origin"`` and ``"origin_velocity"`` add no
        parameters and leave acceleration and jerk as the head's. It removes the
        offset and initial-velocity error that a briefly trained head has at small t.
      time_init_scale: multiplies the initial weights of the head's time input (PyTorch's
        and flax's default initialisations give them std ~ 1 / sqrt(fan_in), which makes the
        freshly initialised trajectory almost linear in t; anchored trajectories only learn
        through its curvature). 1 is the original.
      compute_dtype: ``"float32"`` or ``"bfloat16"``: the operand dtype of the encoder's
        matmuls (the CNN's patch matmuls and the GRU's), forward and backward, with float32
        accumulation. Parameters, optimizer state, the GRU's gates and state, the trajectory
        head and its time derivatives stay float32.
      head: the trajectory head on the shared encoder. ``"neural"`` (CI+CT, the paper's
        model, an MLP of time as above), ``"polynomial"`` (CI+Poly: an MLP of the condition
        (``head_hidden`` widths, tanh) gives the coefficients of a polynomial in t / max_t of
        degree ``poly_degree`` without constant term; its derivatives are analytic) or
        ``"discrete"`` (CI+DT: an MLP of the condition gives positions and velocities at
        ``discrete_steps`` fixed times; queries interpolate them, acceleration and jerk are
        finite differences). ``anchor`` applies to all three; the discrete and polynomial
        positions start at the origin whatever the anchor. ``basis_width``, ``activation``
        and ``time_init_scale`` belong to the neural head only. Torch import and export have
        the neural head only.
      poly_degree: K, the polynomial head's degree (2 K coefficients: c_1..c_K per axis);
        >= 1, 5 in the paper.
      discrete_steps: N, the discrete head's output times t_i = i max_t / N, i = 1..N; >= 4
        (a third finite difference needs four positions).
      inputs: what the encoder reads. ``"potential_maps"`` (the paper's CI: K past potential
        maps, (B, K, map_height, map_width) in [-1, 1], one channel) or ``"camera"`` (the "no
        intention" and discrete-intention baselines NI / DI: the K past camera frames, (B, K,
        image_height, image_width, 3) RGB scaled to [0, 1] as uint8 / 255, not standardised;
        the first convolution then takes 3 channels).
      encoder: ``"recurrent"`` (the paper's: the CNN on every frame, then the GRU over the K
        features; r is the last GRU output) or ``"stacked"`` (the "w/o RNN" baselines: the K
        frames concatenated along channels, oldest first, into one CNN whose first
        convolution takes K x channels; no GRU, r is the CNN's output, so
        ``conv_features[-1]`` must equal ``gru_hidden``, the width of r) or ``"lstm"`` (as
        ``"recurrent"`` with LSTM layers, PyTorch's parameterisation, in place of the GRU:
        the VTGNet-style baseline; ``gru_layers``, ``gru_hidden`` and ``gru_dropout`` size
        it).
      branches: ``"none"`` (one head) or ``"command"`` (conditional imitation learning, the
        DI baselines: one head per route command of ``ROUTE_COMMANDS``, left, straight,
        right, follow; the example's command selects the branch whose trajectory is output
        and trained). Any ``head`` can be branched.
      image_height, image_width: the camera frame size in pixels, with ``inputs="camera"``
        (128 x 256 in synthetic_driving).
      intention_layer: False is the ablation "w/o intention" of the paper's Table III: the
        encoder reads the potential maps with their intention layer removed (every value
        above free space, 127, becomes 127), so only free space and obstacles remain. Applied
        inside the model, to potential-map inputs only.
      motion_input: the ego motion the model reads. ``"v0"`` (the paper's: the speed at t0,
        in the head's condition when ``use_v0``) or ``"history"`` (the VTGNet-style baseline:
        also the ego's motion at each of the K past frames, the dataset's ``motion_history``
        feature: x, y in the ego frame of t0 / max_dist, speed / max_speed and yaw rate in
        rad/s, concatenated to that frame's CNN features before the recurrent layers; needs
        ``encoder="recurrent"`` or ``"lstm"`` and a dataset that records the feature:
        synthetic_driving and kitti_odometry from version 1.1.0).
      accel0_source: where ``anchor="origin_acceleration"`` takes a0 in training and
        evaluation. ``"labels"``: the labels' acceleration at t = 0, where the kinematic
        baselines read it; it holds the command applied just after t0 (in synthetic_driving
        the expert's next command, in kitti_odometry a fit that sees 0.5 s ahead), which a
        car cannot measure at t0. ``"history"``: causal, from the dataset's
        ``motion_history`` (as a car measures it): a0_x = (v(t0) - v(t0 - dt)) / dt and
        a0_y = v(t0) x the yaw rate over (t0 - dt, t0], dt = ``past_frame_interval``. `cict
        train` (whose planner reads the car's accelerometer in closed loop) needs
        ``"history"``: a model that learned to read the next command from a0 does not start
        from rest when its own a0 is 0.
      past_frame_interval: seconds between the dataset's past frames, for
        ``accel0_source="history"``: 0.1 in synthetic_driving, kitti_odometry and kitti_raw,
        0.125 in robotcar (every second frame of its 16 Hz camera).
      coord_channels: True appends two constant channels to every frame the CNN reads, the
        row and the column coordinate of each pixel scaled to [-1, 1] (CoordConv, Liu et al.
        2018), so the first convolution's kernel takes 2 more input channels. The original
        has none (False). The strided convolutions and max-pools of the CNN make its features
        nearly invariant to shifts of a few pixels, while where the intention lies sideways,
        to a few pixels of 0.125 m, is what keeps a car in its lane; a coordinate channel
        turns that position into a value the max-pools keep (the largest coordinate the
        intention covers in each window). Measured on drive_relabel's expert and relabelled
        drives it did not lower the lateral error of the `drive` trajectory model, whose
        plans already follow a sideways shift of the maps (README, "Closed-loop driving").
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
    activation: Literal["cos", "relu"] = "cos"
    use_v0: bool = True
    max_t: float = 3.0
    max_dist: float = 25.0
    max_speed: float = 10.0
    anchor: Anchor = "none"
    time_init_scale: float = 1.0
    compute_dtype: ComputeDtype = "float32"
    head: TrajectoryHeadKind = "neural"
    poly_degree: int = 5
    discrete_steps: int = 30
    inputs: TrajectoryInputs = "potential_maps"
    encoder: TrajectoryEncoderKind = "recurrent"
    branches: TrajectoryBranches = "none"
    image_height: int = 128
    image_width: int = 256
    intention_layer: bool = True
    motion_input: TrajectoryMotionInput = "v0"
    accel0_source: Accel0Source = "labels"
    past_frame_interval: float = 0.1
    coord_channels: bool = False

    def __post_init__(self) -> None:
        check_field_types(self)
        check_trajectory_variant(self)
        if self.poly_degree < 1:
            raise ConfigError(
                "TrajectoryConfig.poly_degree: expected an integer >= 1 (the polynomial head's "
                f"degree K; 5 in the paper), got {self.poly_degree}"
            )
        if self.discrete_steps < 4:
            raise ConfigError(
                "TrajectoryConfig.discrete_steps: expected an integer >= 4 (the discrete head's "
                f"output times; its jerk is a third finite difference), got {self.discrete_steps}"
            )
        if self.anchor in VELOCITY_ANCHORS and not self.use_v0:
            raise ConfigError(
                f"TrajectoryConfig.anchor: {self.anchor!r} pins y'(0) to (v0, 0) and needs "
                "use_v0=True; use 'origin' or 'none' without v0"
            )
        if self.reads_accel0 and self.head == "discrete":
            raise ConfigError(
                "TrajectoryConfig.anchor: 'origin_acceleration' pins y''(0), which the discrete "
                "head's piecewise-linear trajectory does not have; use head='neural' or "
                "'polynomial', or anchor='origin_velocity'"
            )
        if self.reads_accel0 and self.head == "polynomial" and (
                self.poly_degree < 2):
            raise ConfigError(
                "TrajectoryConfig.poly_degree: anchor 'origin_acceleration' sets the tau^2 "
                f"coefficient and needs a degree >= 2, got {self.poly_degree}"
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
    def reads_accel0(self) -> bool:
        """Whether the model reads the measured acceleration at t0 (``anchor=
        "origin_acceleration"``): its inputs, condition and plans then carry a0."""
        return self.anchor == "origin_acceleration"

    @property
    def condition_dim(self) -> int:
        """D: the size of the condition vector [r, v0 / max_speed] (r alone without v0;
        [r, v0 / max_speed, a0_x, a0_y] in m/s^2 with ``anchor="origin_acceleration"``)."""
        return self.gru_hidden + int(self.use_v0) + 2 * int(self.reads_accel0)

    @property
    def frame_shape(self) -> tuple[int, ...]:
        """The shape of one input frame: (map_height, map_width) for potential maps,
        (image_height, image_width, 3) for camera frames."""
        if self.inputs == "camera":
            return (self.image_height, self.image_width, 3)
        return (self.map_height, self.map_width)

    @property
    def num_branches(self) -> int:
        """How many heads the model has: 1, or one per route command."""
        return len(ROUTE_COMMANDS) if self.branches == "command" else 1


def cnn_output_size(height: int, width: int) -> tuple[int, int]:
    """The spatial size that the trajectory model's CNN leaves of a (height, width) frame
    before its global pooling (four strided convolutions, three 2 x 2 max-pools); a zero
    means the frame is too small."""
    for kernel, stride, padding, pool in ((5, 3, 2, True), (5, 4, 2, True), (3, 2, 1, True),
                                          (3, 2, 1, False)):
        height = max((height + 2 * padding - kernel) // stride + 1, 0)
        width = max((width + 2 * padding - kernel) // stride + 1, 0)
        if pool:
            height, width = height // 2, width // 2
    return height, width


def check_trajectory_variant(config: TrajectoryConfig) -> None:
    """Raises ConfigError for an ``inputs`` / ``encoder`` combination that cannot be built:
    a camera frame too small for the CNN, or a stacked encoder whose CNN width differs from
    the condition's."""
    if config.inputs == "camera":
        for name in ("image_height", "image_width"):
            if getattr(config, name) <= 0:
                raise ConfigError(f"TrajectoryConfig.{name}: expected a positive integer")
        if 0 in cnn_output_size(config.image_height, config.image_width):
            raise ConfigError(
                f"TrajectoryConfig.image_height, image_width: {config.image_height} x "
                f"{config.image_width} camera frames are too small for the CNN (four strided "
                "convolutions and three 2 x 2 pools leave nothing); use at least 128 x 128"
            )
    if not config.intention_layer and config.inputs != "potential_maps":
        raise ConfigError(
            "TrajectoryConfig.intention_layer: False removes the potential maps' intention "
            f"layer; it needs inputs='potential_maps', got inputs={config.inputs!r}"
        )
    if config.accel0_source != "labels" and not config.reads_accel0:
        raise ConfigError(
            "TrajectoryConfig.accel0_source: a0 is read by anchor='origin_acceleration' only; "
            f"got anchor={config.anchor!r}"
        )
    if not config.past_frame_interval > 0:
        raise ConfigError(
            "TrajectoryConfig.past_frame_interval: expected > 0 seconds between past frames, "
            f"got {config.past_frame_interval}"
        )
    if config.motion_input == "history" and config.encoder == "stacked":
        raise ConfigError(
            "TrajectoryConfig.motion_input: 'history' feeds the motion of each past frame to "
            "the recurrent layers beside that frame's CNN features; it needs encoder="
            "'recurrent' or 'lstm', got encoder='stacked'"
        )
    if config.encoder == "stacked" and config.conv_features[-1:] != (config.gru_hidden,):
        raise ConfigError(
            "TrajectoryConfig.encoder: 'stacked' makes r the CNN's output, so "
            f"conv_features[-1] must equal gru_hidden (the width of r); got conv_features="
            f"{config.conv_features!r}, gru_hidden={config.gru_hidden}"
        )


@dataclasses.dataclass(frozen=True)
class HOSLossConfig:
    """High-order supervision loss (paper eq. 11; ``docs/conventions.md``).

    Each term is computed on normalised quantities (position / max_dist, velocity /
    (max_dist / max_t), acceleration / (max_dist / max_t^2)) so the weights are scale-free.
    ``lambda_velocity = 1.0, lambda_acceleration = 0.5`` is the paper's "w big HOS";
    ``0, 0`` is "w/o HOS".

    Attributes:
      lambda_velocity: weight of the velocity term.
      lambda_acceleration: weight of the acceleration term.
      lateral_weight: weight of the lateral (ego-frame y) component of every term's squared
        error, the longitudinal (x) one keeping 1 (the paper's loss: 1). Longitudinal errors
        (speed) dominate the unweighted loss; > 1 makes the lateral shape of the trajectory,
        which keeps a car in its lane, count more.
    """

    lambda_velocity: float = 0.2
    lambda_acceleration: float = 0.05
    lateral_weight: float = 1.0

    def __post_init__(self) -> None:
        check_field_types(self)
        if not self.lateral_weight > 0:
            raise ConfigError(
                f"HOSLossConfig.lateral_weight: expected > 0, got {self.lateral_weight}"
            )


@dataclasses.dataclass(frozen=True)
class OptimizerConfig:
    """Adam with coupled (L2) weight decay and clipping by value, as the original release's
    ``torch.optim.Adam(lr, weight_decay=...)`` after ``clip_grad_value_`` (paper "Training
    Details": lr 3e-4, weight decay 5e-4, gradient clipping by value 1). Coupled: the term
    weight_decay * params is added to the clipped gradient before Adam's moments, not
    subtracted from the parameters after the step (AdamW).

    Attributes:
      learning_rate: Adam's step size.
      weight_decay: L2 coefficient added to the gradient (<= 0: none).
      clip_value: gradients are clipped to [-clip_value, clip_value] (<= 0: no clipping).
      b1, b2: Adam's moment decay rates.
    """

    learning_rate: float = 3e-4
    weight_decay: float = 5e-4
    clip_value: float = 1.0
    b1: float = 0.9
    b2: float = 0.999

    def __post_init__(self) -> None:
        check_field_types(self)


LRScheduleKind = Literal["constant", "cosine", "linear"]
LR_SCHEDULES = typing.get_args(LRScheduleKind)


@dataclasses.dataclass(frozen=True)
class LRScheduleConfig:
    """A factor on the learning rate of every optimizer of a run (G's, D's and the trajectory
    model's), as a function of the training step: 1 until ``decay_start``, then down to
    ``final_scale`` at ``decay_end`` along a half cosine (``"cosine"``) or a straight line
    (``"linear"``), ``final_scale`` after. The update from step s to s + 1 uses the factor at
    s. The factor multiplies Adam's update, which is what scaling its step size does, so the
    optimizer state is the same for every schedule: a run trained at a constant rate resumes
    with a decay (``cict train ... --set lr_schedule.kind=cosine --set
    lr_schedule.decay_start=2000``), and its checkpoints load in either.

    Attributes:
      kind: ``"constant"`` (the original's: factor 1 throughout), ``"cosine"`` or ``"linear"``.
      decay_start: the step where the decay begins.
      decay_end: the step where the factor reaches ``final_scale`` (<= 0: the run's
        ``num_steps``).
      final_scale: the factor at and after ``decay_end``, in [0, 1].
    """

    kind: LRScheduleKind = "constant"
    decay_start: int = 0
    decay_end: int = 0
    final_scale: float = 0.0

    def __post_init__(self) -> None:
        check_field_types(self)
        if self.decay_start < 0:
            raise ConfigError(
                f"LRScheduleConfig.decay_start: expected >= 0, got {self.decay_start}")
        if not 0.0 <= self.final_scale <= 1.0:
            raise ConfigError(
                f"LRScheduleConfig.final_scale: expected a value in [0, 1], got "
                f"{self.final_scale}")

    def end(self, num_steps: int) -> int:
        """``decay_end``, or ``num_steps`` where it is <= 0."""
        return self.decay_end if self.decay_end > 0 else num_steps

    def check_within(self, num_steps: int, where: str) -> None:
        """Refuses a decay that ends at or before it starts (ConfigError naming ``where``)."""
        if self.kind != "constant" and self.end(num_steps) <= self.decay_start:
            raise ConfigError(
                f"{where}.lr_schedule: decay_end ({self.end(num_steps)}"
                f"{'' if self.decay_end > 0 else ' = num_steps'}) must be after decay_start "
                f"({self.decay_start})")


@dataclasses.dataclass(frozen=True)
class StoppedCarConfig:
    """The stopped-car augmentation of `cict train-trajectory`'s training examples
    (``data_pipelines.stopped_cars``): a car standing on the path ahead drawn into the past
    maps, the label re-timed to the expert's braking for it.

    Attributes:
      probability: fraction of examples augmented (0: off).
      gap: (min, max) metres from the ego's front bumper to the car's rear, drawn uniformly;
        the minimum is raised to what the emergency brake can still stop in from v0.
      lateral: metres the car's centre is moved off the path, drawn uniformly in +- this.
      length, width, height: (min, max) metres of the car's box, drawn uniformly.
    """

    probability: float = 0.0
    gap: tuple[float, float] = (1.0, 22.0)
    lateral: float = 0.3
    length: tuple[float, float] = (4.0, 4.8)
    width: tuple[float, float] = (1.7, 1.95)
    height: tuple[float, float] = (1.4, 1.8)

    def __post_init__(self) -> None:
        check_field_types(self)
        if not 0.0 <= self.probability <= 1.0:
            raise ConfigError(f"StoppedCarConfig.probability: expected a fraction in [0, 1], "
                             f"got {self.probability}")
        for name in ("gap", "length", "width", "height"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ConfigError(f"StoppedCarConfig.{name}: expected (min, max) metres with "
                                 f"0 < min <= max, got {(lo, hi)}")
        if not self.lateral >= 0:
            raise ConfigError(f"StoppedCarConfig.lateral: expected metres >= 0, got "
                             f"{self.lateral}")


@dataclasses.dataclass(frozen=True)
class TrajectoryTrainConfig:
    """Everything `cict train-trajectory` needs; saved as JSON beside every checkpoint.

    Attributes:
      model: the trajectory model.
      loss: the HOS loss.
      optimizer: Adam with coupled weight decay.
      lr_schedule: the learning-rate decay (constant by default).
      dataset: ``NAME/CONFIG`` of a dataset with the trajectory features.
      batch_size: examples per step.
      num_steps: total training steps.
      queries_per_sample: label times sampled per example for the loss.
      eval_every: validation every this many steps and at the end (<= 0: never).
      eval_limit: validation examples per evaluation.
      checkpoint_every: checkpoint every this many steps (and at the end).
      max_to_keep: checkpoints kept (>= 1: the newest is always kept).
      log_every: log every this many steps (and at the end).
      seed: parameters, dropout and the data order.
      stopped_cars: the stopped-car augmentation of the training examples (off by default).
    """

    model: TrajectoryConfig = dataclasses.field(default_factory=TrajectoryConfig)
    loss: HOSLossConfig = dataclasses.field(default_factory=HOSLossConfig)
    optimizer: OptimizerConfig = dataclasses.field(default_factory=OptimizerConfig)
    lr_schedule: LRScheduleConfig = dataclasses.field(default_factory=LRScheduleConfig)
    dataset: str = "toy_trajectories/small"
    batch_size: int = 32
    num_steps: int = 1000
    queries_per_sample: int = 16
    eval_every: int = 200  # <= 0: no periodic evaluation
    eval_limit: int = 512  # validation examples per evaluation
    checkpoint_every: int = 200
    max_to_keep: int = 3
    log_every: int = 20
    seed: int = 0
    stopped_cars: StoppedCarConfig = dataclasses.field(default_factory=StoppedCarConfig)

    def __post_init__(self) -> None:
        check_field_types(self)
        for name in ("batch_size", "num_steps", "max_to_keep"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"TrajectoryTrainConfig.{name}: expected a positive integer")
        self.lr_schedule.check_within(self.num_steps, "TrajectoryTrainConfig")


@dataclasses.dataclass(frozen=True)
class GANLossConfig:
    """The driving-intention losses (paper eqs. 2-3; docs/conventions.md, "Driving intention").

    Attributes:
      gan_form: ``"lsgan"`` (least squares, the original release's training; default) or
        ``"bce"`` (the log form the paper writes in eq. 3).
      l1_weight: weight of L_int = mean |I_gt - G(V, R)| in G's loss (100 in the original).
      unpaired_route: also judge G(V, R') for a route R' of another sample of the batch, with
        half weight beside the paired term (paper eq. 3). False gives the original's
        ``train_cGAN.py`` (paired route only).
    """

    gan_form: Literal["lsgan", "bce"] = "lsgan"
    l1_weight: float = 100.0
    unpaired_route: bool = True

    def __post_init__(self) -> None:
        check_field_types(self)
        if self.l1_weight < 0:
            raise ConfigError(f"GANLossConfig.l1_weight: expected >= 0, got {self.l1_weight}")


@dataclasses.dataclass(frozen=True)
class GANOptimizerConfig:
    """Adam for G and for D, each with gradient clipping by value (the original release:
    lr 3e-4, betas (0.5, 0.999), ``clip_grad_value_(..., 20)``).

    Attributes:
      learning_rate: Adam's step size.
      b1, b2: Adam's moment decay rates.
      clip_value: gradients are clipped to [-clip_value, clip_value].
    """

    learning_rate: float = 3e-4
    b1: float = 0.5
    b2: float = 0.999
    clip_value: float = 20.0

    def __post_init__(self) -> None:
        check_field_types(self)
        if self.learning_rate <= 0 or self.clip_value <= 0:
            raise ConfigError("GANOptimizerConfig: learning_rate and clip_value must be > 0")


@dataclasses.dataclass(frozen=True)
class IntentionConfig:
    """The driving-intention module: generator G (U-Net), discriminator D (PatchGAN), their
    losses and optimizers (docs/conventions.md, "Driving intention"; paper appendix tables).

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
    compute_dtype: ComputeDtype = "float32"

    def __post_init__(self) -> None:
        check_field_types(self)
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


def _carla(part: str) -> tuple:
    camera = geometry.carla_camera()
    return tuple(float(v) for v in np.ravel(getattr(camera, part)))


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    """The camera of a dataset's images and how its potential maps were sampled: recorded by
    the dataset builder, saved beside every checkpoint, and checked by the planner
    (docs/conventions.md, "Camera and images"). The default is the synthetic dataset's CARLA
    rig (128 x 256, horizontal field of view 120 deg, 2.5 m high, 0.5 m ahead of the rear axle).

    Attributes:
      intrinsics: K, row-major (fx, 0, cx, 0, fy, cy, 0, 0, 1), pixels.
      rotation: R ego -> camera, row-major (9 values).
      translation: t, metres (p_cam = R @ p_ego + t).
      height, width: the image size that K refers to, pixels.
      ipm_supersample: IPM sub-samples per potential-map pixel side of the dataset's maps.
    """

    intrinsics: tuple[float, ...] = dataclasses.field(default_factory=lambda: _carla("K"))
    rotation: tuple[float, ...] = dataclasses.field(default_factory=lambda: _carla("R"))
    translation: tuple[float, ...] = dataclasses.field(default_factory=lambda: _carla("t"))
    height: int = 128
    width: int = 256
    ipm_supersample: int = 2

    def __post_init__(self) -> None:
        check_field_types(self)
        for name, size in (("intrinsics", 9), ("rotation", 9), ("translation", 3)):
            if len(getattr(self, name)) != size:
                raise ConfigError(f"CameraConfig.{name}: expected {size} numbers, got "
                                  f"{len(getattr(self, name))}")
        if self.ipm_supersample < 1:
            raise ConfigError("CameraConfig.ipm_supersample: expected an integer >= 1")
        fields = {"K": "intrinsics", "R": "rotation", "t": "translation"}
        try:
            self.to_camera()
        except ValueError as err:  # geometry.Camera names its own attribute: name the field
            attribute = str(err).partition(":")[0].removeprefix("Camera.")
            name = fields.get(attribute, "height, width")
            raise ConfigError(f"CameraConfig.{name}: {err}") from None

    @classmethod
    def from_camera(cls, camera: geometry.Camera, ipm_supersample: int) -> CameraConfig:
        """The config of a ``geometry.Camera``."""
        flat = lambda a: tuple(float(v) for v in np.ravel(a))
        return cls(flat(camera.K), flat(camera.R), flat(camera.t), int(camera.height),
                   int(camera.width), int(ipm_supersample))

    def to_camera(self, height: int | None = None, width: int | None = None) -> geometry.Camera:
        """The ``geometry.Camera``, resampled to ``height`` x ``width`` when given."""
        camera = geometry.Camera(
            np.reshape(self.intrinsics, (3, 3)), np.reshape(self.rotation, (3, 3)),
            np.asarray(self.translation), self.height, self.width,
        )
        if height is None or (height, width) == (self.height, self.width):
            return camera
        return camera.resized(height, width)


Mode = Literal["staged", "end_to_end"]
TrajectoryMaps = Literal["generator", "dataset"]


@dataclasses.dataclass(frozen=True)
class CICTTrainConfig:
    """Everything `cict train` needs; saved as JSON beside every checkpoint.

    Attributes:
      intention: G, D, their losses and optimizers (image size 128 x 256).
      trajectory: the trajectory model (K past maps of 200 x 400).
      loss: the HOS loss of the trajectory model.
      optimizer: the trajectory model's optimizer (G and D use ``intention.optimizer``).
      lr_schedule: the learning-rate decay of all three optimizers (constant by default).
      camera: the camera of the dataset's images and its IPM sampling (the training loop takes
        it from the dataset when the dataset records one).
      mode: ``"staged"`` or ``"end_to_end"`` (``cict_jax.config`` module docstring).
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
      max_to_keep: checkpoints kept (>= 1: the newest is always kept).
      seed: parameters, dropout and the data order.
    """

    intention: IntentionConfig = dataclasses.field(default_factory=IntentionConfig)
    trajectory: TrajectoryConfig = dataclasses.field(default_factory=TrajectoryConfig)
    loss: HOSLossConfig = dataclasses.field(default_factory=HOSLossConfig)
    optimizer: OptimizerConfig = dataclasses.field(default_factory=OptimizerConfig)
    lr_schedule: LRScheduleConfig = dataclasses.field(default_factory=LRScheduleConfig)
    camera: CameraConfig = dataclasses.field(default_factory=CameraConfig)
    mode: Mode = "staged"
    trajectory_maps: TrajectoryMaps = "generator"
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
        check_field_types(self)
        if self.mode == "end_to_end" and self.trajectory_maps != "generator":
            raise ConfigError(
                "CICTTrainConfig: mode 'end_to_end' sends L_T into G through G's own maps; it "
                "needs trajectory_maps='generator'"
            )
        for name in ("batch_size", "num_steps", "max_to_keep"):
            if int(getattr(self, name)) <= 0:
                raise ConfigError(f"CICTTrainConfig.{name}: expected a positive integer")
        self.lr_schedule.check_within(self.num_steps, "CICTTrainConfig")
        if self.trajectory_loss_weight < 0:
            raise ConfigError("CICTTrainConfig.trajectory_loss_weight: expected >= 0")
        variant = [f"{name}={getattr(self.trajectory, name)!r}"
                   for name, value in _TRAJECTORY_FIELD_HISTORY.items()
                   if name != "head" and name not in _HIERARCHICAL_FREE_FIELDS
                   and getattr(self.trajectory, name) != value]
        if variant:
            raise ConfigError(
                f"CICTTrainConfig.trajectory: {', '.join(variant)} is a baseline of `cict "
                "train-trajectory`; the hierarchical model's trajectory model reads G's "
                "potential maps (inputs='potential_maps', with their intention layer) with the "
                "recurrent encoder and one head"
            )
        if self.trajectory.reads_accel0 and self.trajectory.accel0_source != "history":
            raise ConfigError(
                "CICTTrainConfig.trajectory.accel0_source: the hierarchical model's planner "
                "measures a0 from the past (the accelerometer in closed loop), so training must "
                "read it from the motion history too: set trajectory.accel0_source=history "
                "(the labels' a0 holds the command after t0)"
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

# Closed-loop driving: the small networks on the noise-injected recordings, sized for about
# 2 hours on 2 idle cores. The plan leaves along the car's heading (anchor origin_velocity:
# y'(0) = (v0, 0)): on one build of drive_relabel the same trajectory model behind the same G
# won 80 / 80 / 40 % of NoCrash empty / regular / dense (training towns, one seed) with it
# and 60 / 50 / 0 % with the position anchor alone (origin), though its open-loop ADE was a
# little higher.
_DRIVE = {
    **_SMALL,
    "trajectory.anchor": "origin_velocity",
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

TRAJECTORY_PRESETS = {
    "tiny": {
        "model.conv_features": [8, 16, 32, 32],
        "model.gru_layers": 1,
        "model.gru_hidden": 32,
        "model.head_hidden": [64, 64, 64],
        "model.basis_width": 32,
        "dataset": "toy_trajectories/tiny",
        "batch_size": 4,
        "num_steps": 8,
        "log_every": 2,
        "checkpoint_every": 4,
        "eval_every": 0,
        "eval_limit": 12,
    },
    "small": {},  # the defaults: the paper's networks on toy_trajectories/small, 1000 steps
    # The trajectory model of `cict train --preset drive` alone, on the I_gt maps of the
    # relabelled drives, for `cict compose` behind a trained G: 1,500 steps at about 1.8
    # steps/s on 2 cores. The rate decays to 0: at a constant rate the plans' lateral offset
    # wanders by tenths of a metre between checkpoints. A quarter of the examples get a car
    # standing ahead (StoppedCarConfig): without them the plans drive through such cars.
    "drive": {
        **{f"model.{key.split('.', 1)[1]}": value for key, value in _DRIVE.items()
           if key.startswith("trajectory.")},
        "stopped_cars.probability": 0.25,
        "dataset": "synthetic_driving/drive_relabel",
        "batch_size": 16,
        "num_steps": 1500,
        "lr_schedule.kind": "cosine",
        "log_every": 50,
        "checkpoint_every": 500,
        "eval_every": 500,
        "eval_limit": 256,
    },
}


def preset(name: str) -> CICTTrainConfig:
    """The named configuration of `cict train`: ``tiny`` (narrow networks,
    synthetic_driving/tiny, 8 steps), ``small`` (the demo), ``drive`` (the ``small`` networks
    for closed-loop driving on synthetic_driving/drive, about 2 hours on 2 cores) or ``paper``
    (the defaults: full-size networks, batch 32)."""
    if name not in PRESETS:
        raise ConfigError(f"unknown config {name!r}; expected one of {sorted(PRESETS)}")
    return replace(CICTTrainConfig(), PRESETS[name])


def trajectory_preset(name: str) -> TrajectoryTrainConfig:
    """The named configuration of `cict train-trajectory`: ``tiny`` (narrow networks,
    toy_trajectories/tiny, 8 steps: tests and notebooks), ``small`` (the defaults) or
    ``drive`` (the trajectory model of ``preset("drive")`` on synthetic_driving/drive_relabel,
    1,500 steps with the rate decaying by a cosine, a quarter of the examples with a car
    standing ahead, for ``cict compose``)."""
    if name not in TRAJECTORY_PRESETS:
        raise ConfigError(
            f"unknown trajectory config {name!r}; expected one of {sorted(TRAJECTORY_PRESETS)}"
        )
    return replace(TrajectoryTrainConfig(), TRAJECTORY_PRESETS[name])
