"""The original PyTorch release's weights as this project's parameters, and back (NumPy only:
reading and writing ``.pth`` files is ``cict_jax.io.torch_files``).

    state_dict = unwrap_state_dict(loaded, "g_100.pth")          # bare, wrapped, DataParallel
    g_params = generator_params_from_torch(state_dict, config.intention)
    t_params = trajectory_params_from_torch(state_dict, config.trajectory)
    state_dict = trajectory_state_dict(t_params, config.trajectory)   # the export direction

Every tensor is mapped by name (the original's module names, table below) and its layout is
converted; a missing, unexpected or wrong-shape tensor is a :class:`StateDictError` that lists
all of them with the expected and found shapes.

=================================  ==============================  ==========================
original (PyTorch)                 here (flax parameters)          layout
=================================  ==============================  ==========================
G ``downN.model.0.weight``         ``downN/kernel``                Conv2d 4x4/2 -> Conv4x4S2
G ``upN.model.0.weight``           ``upN/kernel``                  ConvTranspose2d 4x4/2
G ``final.2.weight`` / ``.bias``   ``final/kernel`` / ``bias``     (O, C, 4, 4) -> (O, 4, 4, C)
D ``model.{0,2,5,8}.weight/bias``  ``block1..4/kernel`` / ``bias`` Conv2d 4x4/2 -> Conv4x4S2
D ``model.12.weight``              ``head/kernel``                 (O, C, 4, 4) -> (O, 4, 4, C)
``cnn.convN.weight`` / ``.bias``   ``encoder/cnn/convN/...``       (O, C, k, k) -> (k, k, C, O)
``gru.weight_ih_lK`` (``hh``)      ``encoder/gru_K/w_ih`` (w_hh)   (3 H, F) -> (F, 3 H)
``gru.bias_ih_lK`` (``hh``)        ``encoder/gru_K/b_ih`` (b_hh)   (3 H,)
``mlp.linearN.weight`` / ``.bias`` ``head/fcN/kernel`` / ``bias``  (out, in) -> (in, out)
=================================  ==============================  ==========================

The GRU keeps PyTorch's gate order (r, z, n) in both layouts, so its weights are transposed,
never reordered. The original's ``cnn.bn1..3`` entries belong to batch norms that its forward
pass never calls: they are dropped on import (and written with identity values on export, so
that the original's ``load_state_dict`` accepts the file).

Conventions of the trajectory model. The original feeds the head ``[r, t / 3 s, v0]`` with v0
in raw m/s and reads position / 25 m; this project feeds ``[r, t / max_t, v0 / max_speed]``
and multiplies by ``max_dist``. The import folds the difference into the weights, so the
imported model computes the original's trajectory under any config's ``max_t``, ``max_dist``
and ``max_speed`` (the defaults 3 s, 25 m and 10 m/s leave only the v0 weight scaled by 10):
the first layer's time row is scaled by max_t / 3, its v0 row by max_speed, and the last
layer by 25 / max_dist. The export undoes exactly that. The original's head is not anchored
and has the cos basis and the v0 input: an ``anchor``, the ``relu`` basis or ``use_v0=False``
has no counterpart, nor have the polynomial and discrete heads
(:func:`check_original_trajectory_config`).
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import jax
import numpy as np

from cict_jax.config import IntentionConfig, TrajectoryConfig
from cict_jax.models import trajectory_api as traj
from cict_jax.models.layers import (
    conv_kernel_from_torch,
    conv_kernel_to_torch,
    conv_transpose_kernel_from_torch,
    conv_transpose_kernel_to_torch,
)
from cict_jax.models.patchgan import BLOCKS as DISCRIMINATOR_BLOCKS
from cict_jax.models.unet import DOWN_BLOCKS, UP_BLOCKS
from cict_jax.pipeline.models import init_discriminator_params, init_generator_params

# The original's trajectory units: query time enters as t / 3 s, v0 as raw m/s (a scale of
# 1 m/s), the output is position / 25 m.
ORIGINAL_MAX_T = 3.0
ORIGINAL_MAX_DIST = 25.0
ORIGINAL_V0_SCALE = 1.0

# Wrappers that training scripts commonly save around a state dict, and the name prefixes of
# wrapped modules (``nn.DataParallel`` / ``DistributedDataParallel``, ``torch.compile``).
WRAPPER_KEYS = ("state_dict", "model_state_dict")
WRAPPER_PREFIXES = ("module.", "_orig_mod.")
# The original's unused batch norms of the trajectory CNN.
UNUSED_TRAJECTORY_ENTRY = re.compile(r"cnn\.bn\d+\.")
_BATCH_NORM_FIELDS = ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")


class StateDictError(ValueError):
    """A state dict does not hold the tensors a model needs (names, shapes or dtypes)."""


@dataclasses.dataclass(frozen=True)
class Layout:
    """How one kind of tensor is stored by PyTorch and here.

    Attributes:
      name: what it is, for messages.
      from_torch: PyTorch array -> this project's array.
      to_torch: the inverse.
      torch_shape: this project's shape -> PyTorch's.
    """

    name: str
    from_torch: Callable[[np.ndarray], np.ndarray]
    to_torch: Callable[[np.ndarray], np.ndarray]
    torch_shape: Callable[[tuple[int, ...]], tuple[int, ...]]


CONV_4X4_S2 = Layout(
    "Conv2d(k=4, s=2) weight (O, C, 4, 4) -> Conv4x4S2 kernel (O, 2, 2, 4 C)",
    conv_kernel_from_torch, conv_kernel_to_torch, lambda s: (s[0], s[3] // 4, 4, 4),
)
CONV_TRANSPOSE_4X4_S2 = Layout(
    "ConvTranspose2d(k=4, s=2) weight (C, O, 4, 4) -> ConvTranspose4x4S2 kernel (4 O, 2, 2, C)",
    conv_transpose_kernel_from_torch, conv_transpose_kernel_to_torch,
    lambda s: (s[3], s[0] // 4, 4, 4),
)
CONV_OHWI = Layout(
    "Conv2d weight (O, C, kh, kw) -> kernel (O, kh, kw, C)",
    lambda w: w.transpose(0, 2, 3, 1), lambda k: k.transpose(0, 3, 1, 2),
    lambda s: (s[0], s[3], s[1], s[2]),
)
CONV_HWIO = Layout(
    "Conv2d weight (O, C, kh, kw) -> kernel (kh, kw, C, O)",
    lambda w: w.transpose(2, 3, 1, 0), lambda k: k.transpose(3, 2, 0, 1),
    lambda s: (s[3], s[2], s[0], s[1]),
)
MATRIX_TRANSPOSED = Layout(
    "Linear / GRU weight (out, in) -> kernel (in, out)",
    lambda w: w.T, lambda k: k.T, lambda s: tuple(reversed(s)),
)
VECTOR = Layout("bias (n,)", lambda b: b, lambda b: b, lambda s: s)


@dataclasses.dataclass(frozen=True)
class TensorRule:
    """One tensor: its name in the original's state dict, its path in this project's
    parameters and the layout conversion between them."""

    torch_name: str
    path: tuple[str, ...]
    layout: Layout


def generator_rules() -> list[TensorRule]:
    """G (``GeneratorUNet``): ``down1..7``, ``up1..6`` (no biases), ``final`` (with bias)."""
    rules = [TensorRule(f"down{i}.model.0.weight", (f"down{i}", "kernel"), CONV_4X4_S2)
             for i in range(1, len(DOWN_BLOCKS) + 1)]
    rules += [TensorRule(f"up{i}.model.0.weight", (f"up{i}", "kernel"), CONV_TRANSPOSE_4X4_S2)
              for i in range(1, len(UP_BLOCKS) + 1)]
    rules += [TensorRule("final.2.weight", ("final", "kernel"), CONV_OHWI),
              TensorRule("final.2.bias", ("final", "bias"), VECTOR)]
    return rules


# Index of each convolution in the original discriminator's ``model`` Sequential (the layers
# between them: LeakyReLU, InstanceNorm + LeakyReLU, ZeroPad2d).
_DISCRIMINATOR_INDICES = (0, 2, 5, 8)
_DISCRIMINATOR_HEAD_INDEX = 12


def discriminator_rules() -> list[TensorRule]:
    """D (``Discriminator``): ``model.{0,2,5,8}`` (with biases) and ``model.12`` (none)."""
    rules = []
    for block, index in enumerate(_DISCRIMINATOR_INDICES[: len(DISCRIMINATOR_BLOCKS)], start=1):
        rules += [TensorRule(f"model.{index}.weight", (f"block{block}", "kernel"), CONV_4X4_S2),
                  TensorRule(f"model.{index}.bias", (f"block{block}", "bias"), VECTOR)]
    rules.append(TensorRule(f"model.{_DISCRIMINATOR_HEAD_INDEX}.weight", ("head", "kernel"),
                            CONV_OHWI))
    return rules


def trajectory_rules(config: TrajectoryConfig) -> list[TensorRule]:
    """The trajectory model (``ModelGRU``): ``cnn.conv1..4``, ``gru`` (``config.gru_layers``
    layers), ``mlp.linear1..``. The head has len(head_hidden) + 2 linear layers."""
    rules = []
    for i in range(1, 5):
        rules += [TensorRule(f"cnn.conv{i}.weight", ("encoder", "cnn", f"conv{i}", "kernel"),
                             CONV_HWIO),
                  TensorRule(f"cnn.conv{i}.bias", ("encoder", "cnn", f"conv{i}", "bias"), VECTOR)]
    for k in range(config.gru_layers):
        layer = ("encoder", f"gru_{k}")
        rules += [TensorRule(f"gru.weight_ih_l{k}", (*layer, "w_ih"), MATRIX_TRANSPOSED),
                  TensorRule(f"gru.weight_hh_l{k}", (*layer, "w_hh"), MATRIX_TRANSPOSED),
                  TensorRule(f"gru.bias_ih_l{k}", (*layer, "b_ih"), VECTOR),
                  TensorRule(f"gru.bias_hh_l{k}", (*layer, "b_hh"), VECTOR)]
    for i in range(1, len(config.head_hidden) + 3):
        rules += [TensorRule(f"mlp.linear{i}.weight", ("head", f"fc{i}", "kernel"),
                             MATRIX_TRANSPOSED),
                  TensorRule(f"mlp.linear{i}.bias", ("head", f"fc{i}", "bias"), VECTOR)]
    return rules


# ---------------------------------------------------------------------------------------------
# State dicts as loaded: wrappers and prefixes
# ---------------------------------------------------------------------------------------------


def unwrap_state_dict(loaded: Any, source: str) -> dict[str, np.ndarray]:
    """The flat ``{name: array}`` state dict inside what ``torch.load`` returned (tensors
    already converted to NumPy by the caller): a bare state dict, one under a
    ``"state_dict"`` / ``"model_state_dict"`` key (other entries of such a checkpoint, e.g.
    an epoch or optimizer state, are ignored), and names prefixed by ``module.``
    (DataParallel) or ``_orig_mod.`` (``torch.compile``) on every entry.

    Raises:
      StateDictError naming ``source`` when it is not a mapping of names to arrays.
    """
    if not isinstance(loaded, Mapping):
        raise StateDictError(
            f"{source}: expected a state dict (a mapping of tensor names to tensors), got "
            f"{type(loaded).__name__}"
        )
    for key in WRAPPER_KEYS:
        if isinstance(loaded.get(key), Mapping):
            loaded = loaded[key]
            break
    not_arrays = sorted(str(k) for k, v in loaded.items()
                        if not isinstance(k, str) or not isinstance(v, np.ndarray | np.generic))
    if not_arrays:
        shown = ", ".join(not_arrays[:8]) + (" ..." if len(not_arrays) > 8 else "")
        raise StateDictError(
            f"{source}: expected a state dict of named tensors (bare, or under one of the keys "
            f"{list(WRAPPER_KEYS)}); these entries are not tensors: {shown}"
        )
    state = {k: np.asarray(v) for k, v in loaded.items()}
    stripped = True
    while stripped and state:
        stripped = False
        for prefix in WRAPPER_PREFIXES:
            if all(k.startswith(prefix) for k in state):
                state = {k[len(prefix):]: v for k, v in state.items()}
                stripped = True
    return state


# ---------------------------------------------------------------------------------------------
# Mapping by rules
# ---------------------------------------------------------------------------------------------


def _leaf(tree: Any, path: Sequence[str]) -> Any:
    for key in path:
        tree = tree[key]
    return tree


def _set_leaf(tree: dict, path: Sequence[str], value: Any) -> None:
    for key in path[:-1]:
        tree = tree.setdefault(key, {})
    tree[path[-1]] = value


def _shape_text(shape: Iterable[int]) -> str:
    return "(" + ", ".join(str(int(s)) for s in shape) + (",)" if len(tuple(shape)) == 1 else ")")


def _guess_model(names: Iterable[str]) -> str | None:
    """Which of the original's files a state dict's names look like (for error hints)."""
    names = set(names)
    candidates = {
        "the original's generator (g_*.pth)": {r.torch_name for r in generator_rules()},
        "the original's discriminator (d_*.pth)": {r.torch_name for r in discriminator_rules()},
        "the original's trajectory model (model_*.pth)": {
            r.torch_name for r in trajectory_rules(TrajectoryConfig(gru_layers=1))},
    }
    best, overlap = None, 0
    for label, known in candidates.items():
        hits = len(names & known)
        if hits > overlap:
            best, overlap = label, hits
    return best


def params_from_state_dict(
    state_dict: Mapping[str, np.ndarray],
    rules: Sequence[TensorRule],
    abstract_params: Any,
    what: str,
    *,
    unused: re.Pattern | None = None,
) -> tuple[dict, list[str]]:
    """This project's parameters from ``state_dict`` by ``rules``.

    Args:
      state_dict: flat ``{name: array}`` (:func:`unwrap_state_dict`).
      rules: one per tensor the model needs.
      abstract_params: the parameters' structure (shapes) for the target config.
      what: names the model and its file in errors.
      unused: names matching it are known to be unused by the original and dropped.
    Returns:
      (params: nested dict of float32 NumPy arrays with ``abstract_params``'s structure,
      dropped: the sorted names that matched ``unused``).
    Raises:
      StateDictError listing every missing, unexpected, wrong-shape and non-floating tensor
      by name with the expected and found shapes.
    """
    known = {r.torch_name for r in rules}
    dropped = sorted(k for k in state_dict if unused is not None and unused.match(k))
    unexpected = sorted(set(state_dict) - known - set(dropped))
    problems = []
    params: dict = {}
    for rule in rules:
        expected = tuple(rule.layout.torch_shape(tuple(_leaf(abstract_params, rule.path).shape)))
        if rule.torch_name not in state_dict:
            problems.append(f"missing: {rule.torch_name}, expected {_shape_text(expected)}")
            continue
        found = state_dict[rule.torch_name]
        if tuple(found.shape) != expected:
            problems.append(f"wrong shape: {rule.torch_name}, expected {_shape_text(expected)}, "
                            f"found {_shape_text(found.shape)}")
            continue
        if not np.issubdtype(found.dtype, np.floating):
            problems.append(f"wrong dtype: {rule.torch_name}, expected floating point, found "
                            f"{found.dtype}")
            continue
        converted = rule.layout.from_torch(found.astype(np.float32))
        _set_leaf(params, rule.path, np.ascontiguousarray(converted, np.float32))
    problems += [f"unexpected: {name}, found {_shape_text(state_dict[name].shape)}"
                 for name in unexpected]
    if problems:
        hint = ""
        guess = _guess_model(state_dict)
        if guess is not None and guess != _guess_model(known):
            hint = f"\n  (its names are those of {guess})"
        raise StateDictError(
            f"{what}: the state dict does not match ({len(problems)} problem"
            f"{'s' if len(problems) > 1 else ''}):\n  " + "\n  ".join(problems) + hint
        )
    return params, dropped


def state_dict_from_params(params: Any, rules: Sequence[TensorRule]) -> dict[str, np.ndarray]:
    """The inverse of :func:`params_from_state_dict`: ``{torch name: float32 array}`` in
    PyTorch's layouts, in the order of ``rules``."""
    out = {}
    for rule in rules:
        value = np.asarray(jax.device_get(_leaf(params, rule.path)), np.float32)
        out[rule.torch_name] = np.array(rule.layout.to_torch(value), np.float32, order="C")
    return out


# ---------------------------------------------------------------------------------------------
# The three models
# ---------------------------------------------------------------------------------------------


def _abstract(init: Callable[[jax.Array], Any]) -> Any:
    return jax.eval_shape(lambda: init(jax.random.key(0)))


def generator_params_from_torch(
    state_dict: Mapping[str, np.ndarray], config: IntentionConfig, source: str = "generator"
) -> dict:
    """G's parameters for ``config`` (width, image size) from the original's ``g_*.pth``
    state dict. Raises :class:`StateDictError` (see :func:`params_from_state_dict`)."""
    abstract = _abstract(lambda k: init_generator_params(k, config))
    what = f"{source} (generator G, base width {config.generator_features})"
    return params_from_state_dict(state_dict, generator_rules(), abstract, what)[0]


def discriminator_params_from_torch(
    state_dict: Mapping[str, np.ndarray], config: IntentionConfig, source: str = "discriminator"
) -> dict:
    """D's parameters for ``config`` from the original's ``d_*.pth`` state dict."""
    abstract = _abstract(lambda k: init_discriminator_params(k, config))
    what = f"{source} (discriminator D, base width {config.discriminator_features})"
    return params_from_state_dict(state_dict, discriminator_rules(), abstract, what)[0]


def check_original_trajectory_config(config: TrajectoryConfig) -> None:
    """Raises ValueError unless ``config`` can compute the original's trajectory: the neural
    head, no anchor, the cos basis and the v0 input, on potential maps with the recurrent
    encoder and one head (its sizes come from the state dict's shapes). The polynomial and
    discrete heads' parameters have no counterpart at all."""
    if config.head != "neural":
        raise ValueError(
            "trajectory config: the original's model has the neural head only; got "
            f"head={config.head!r} (its parameters have no PyTorch counterpart)"
        )
    wrong = [f"{name}={getattr(config, name)!r} (the original has {value!r} only)"
             for name, value in (("inputs", "potential_maps"), ("encoder", "recurrent"),
                                 ("branches", "none"), ("intention_layer", True),
                                 ("motion_input", "v0"), ("coord_channels", False))
             if getattr(config, name) != value]
    if config.anchor != "none":
        wrong.append(f"anchor={config.anchor!r} (the original's head is not anchored: 'none')")
    if config.activation != "cos":
        wrong.append(f"activation={config.activation!r} (the original's basis is 'cos')")
    if not config.use_v0:
        wrong.append("use_v0=False (the original's head reads v0)")
    if wrong:
        raise ValueError("trajectory config: the original's model has no counterpart of "
                         + "; ".join(wrong))


def _convention_scales(config: TrajectoryConfig) -> tuple[float, float, float]:
    """(time row, v0 row, output) factors from the original's weights to ``config``'s."""
    return (config.max_t / ORIGINAL_MAX_T, config.max_speed / ORIGINAL_V0_SCALE,
            ORIGINAL_MAX_DIST / config.max_dist)


def trajectory_params_from_torch(
    state_dict: Mapping[str, np.ndarray],
    config: TrajectoryConfig,
    source: str = "trajectory model",
) -> tuple[dict, list[str]]:
    """The trajectory model's parameters for ``config`` from the original's ``model_*.pth``
    state dict, with its units folded into the weights (module docstring), so that
    ``trajectory_api.kinematics`` in seconds and metres gives the original's trajectory.

    Returns:
      (params, dropped): dropped lists the original's unused ``cnn.bn*`` entries.
    Raises:
      ValueError for a config without a counterpart (:func:`check_original_trajectory_config`),
      :class:`StateDictError` for tensors that do not match.
    """
    check_original_trajectory_config(config)
    abstract = _abstract(lambda k: traj.init(k, config))
    what = (f"{source} (trajectory model, GRU {config.gru_layers} x {config.gru_hidden}, "
            f"convolutions {list(config.conv_features)})")
    params, dropped = params_from_state_dict(
        state_dict, trajectory_rules(config), abstract, what, unused=UNUSED_TRAJECTORY_ENTRY)
    time_scale, v0_scale, out_scale = _convention_scales(config)
    head, hidden = params["head"], config.gru_hidden
    first, last = head["fc1"], head[f"fc{len(config.head_hidden) + 2}"]
    first["kernel"][hidden] *= time_scale
    first["kernel"][hidden + 1] *= v0_scale
    last["kernel"] *= out_scale
    last["bias"] *= out_scale
    return params, dropped


def generator_state_dict(params: Any) -> dict[str, np.ndarray]:
    """G's parameters as the original's ``g_*.pth`` state dict (PyTorch layouts)."""
    return state_dict_from_params(params, generator_rules())


def discriminator_state_dict(params: Any) -> dict[str, np.ndarray]:
    """D's parameters as the original's ``d_*.pth`` state dict."""
    return state_dict_from_params(params, discriminator_rules())


def trajectory_state_dict(params: Any, config: TrajectoryConfig) -> dict[str, np.ndarray]:
    """The trajectory model's parameters as the original's ``model_*.pth`` state dict: the
    units of ``config`` unfolded into the original's (t / 3 s, raw v0, position / 25 m), and
    the unused ``cnn.bn1..3`` entries at PyTorch's initial values (weight 1, bias 0, running
    mean 0, variance 1, no batches) so that the original's ``load_state_dict`` accepts it.
    Raises ValueError for a config without a counterpart in the original."""
    check_original_trajectory_config(config)
    out = state_dict_from_params(params, trajectory_rules(config))
    time_scale, v0_scale, out_scale = _convention_scales(config)
    hidden = config.gru_hidden
    first = out["mlp.linear1.weight"]  # (out, in): the input columns are [r, t, v0]
    first[:, hidden] /= time_scale
    first[:, hidden + 1] /= v0_scale
    last = len(config.head_hidden) + 2
    out[f"mlp.linear{last}.weight"] /= out_scale
    out[f"mlp.linear{last}.bias"] /= out_scale
    for i, width in enumerate(config.conv_features[:3], start=1):
        values = (np.ones(width, np.float32), np.zeros(width, np.float32),
                  np.zeros(width, np.float32), np.ones(width, np.float32),
                  np.zeros((), np.int64))
        out.update({f"cnn.bn{i}.{field}": value
                    for field, value in zip(_BATCH_NORM_FIELDS, values, strict=True)})
    return out
