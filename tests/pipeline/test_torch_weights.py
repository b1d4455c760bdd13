"""The original's state dicts <-> parameters, with NumPy state dicts (no PyTorch needed): the
wrappers, the listed errors, the layouts against hand-worked entries, the original's shapes,
and the units folded into the head against a NumPy forward pass of the original's head."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cict_jax import config as config_lib
from cict_jax.models import trajectory_api as traj
from cict_jax.pipeline import init_discriminator_params, init_generator_params
from cict_jax.pipeline import torch_weights as tw

TINY_INTENTION = config_lib.IntentionConfig(generator_features=8, discriminator_features=8)
TINY_TRAJECTORY = config_lib.TrajectoryConfig(
    num_frames=2, conv_features=(8, 16, 32, 32), gru_layers=2, gru_hidden=32,
    head_hidden=(64, 64, 64), basis_width=32)


def zeros_of(init):
    """Parameters of the structure ``init(key)`` returns, without running the (slow, eager)
    initialisation: the mapping only needs names and shapes."""
    abstract = jax.eval_shape(lambda: init(jax.random.key(0)))
    return jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), abstract)


def random_params(init, seed=0):
    rng = np.random.default_rng(seed)
    return jax.tree.map(lambda z: rng.normal(size=z.shape).astype(np.float32), zeros_of(init))


def trajectory_state(config=TINY_TRAJECTORY, seed=0):
    """A state dict of the original's trajectory model with random weights (export layout)."""
    config = dataclasses.replace(config, max_speed=1.0)
    params = random_params(lambda k: traj.init(k, config), seed)
    return tw.trajectory_state_dict(params, config)


# ---------------------------------------------------------------------------------------------
# What torch.load returned
# ---------------------------------------------------------------------------------------------


def test_bare_wrapped_and_prefixed_state_dicts_unwrap_to_the_same_names():
    bare = {"cnn.conv1.weight": np.zeros((2, 1, 5, 5), np.float32),
            "gru.bias_ih_l0": np.ones(3, np.float32)}
    forms = [
        bare,
        {"state_dict": bare, "epoch": 7, "optimizer": {"lr": 3e-4}},
        {"model_state_dict": {f"module.{k}": v for k, v in bare.items()}},
        {f"module._orig_mod.{k}": v for k, v in bare.items()},
    ]
    for loaded in forms:
        unwrapped = tw.unwrap_state_dict(loaded, "f.pth")
        assert sorted(unwrapped) == sorted(bare)
        np.testing.assert_array_equal(unwrapped["gru.bias_ih_l0"], 1.0)
    # A prefix on some names only is not a wrapper: the names stay (and fail to match later).
    mixed = {"module.a": np.zeros(1), "b": np.zeros(1)}
    assert sorted(tw.unwrap_state_dict(mixed, "f.pth")) == ["b", "module.a"]


@pytest.mark.parametrize("loaded, message", [
    ([np.zeros(1)], "f.pth: expected a state dict .* got list"),
    ({"epoch": 3, "conv.weight": np.zeros(1)}, "f.pth: .*not tensors: epoch"),
])
def test_what_is_not_a_state_dict_is_a_clear_error(loaded, message):
    with pytest.raises(tw.StateDictError, match=message):
        tw.unwrap_state_dict(loaded, "f.pth")


# ---------------------------------------------------------------------------------------------
# Layouts
# ---------------------------------------------------------------------------------------------


def test_layouts_move_each_entry_where_the_hand_worked_index_says():
    rng = np.random.default_rng(0)
    w = rng.normal(size=(5, 3, 4, 2))  # a Conv2d weight (O, C, kh, kw)
    hwio = tw.CONV_HWIO.from_torch(w)
    ohwi = tw.CONV_OHWI.from_torch(w)
    for o, c, u, v in [(0, 0, 0, 0), (4, 2, 3, 1), (1, 2, 0, 1)]:
        assert hwio[u, v, c, o] == w[o, c, u, v]
        assert ohwi[o, u, v, c] == w[o, c, u, v]
    linear = rng.normal(size=(6, 4))  # Linear / GRU weight (out, in)
    assert tw.MATRIX_TRANSPOSED.from_torch(linear)[3, 5] == linear[5, 3]


@pytest.mark.parametrize("layout, torch_shape", [
    (tw.CONV_4X4_S2, (8, 6, 4, 4)),
    (tw.CONV_TRANSPOSE_4X4_S2, (16, 8, 4, 4)),
    (tw.CONV_OHWI, (1, 16, 4, 4)),
    (tw.CONV_HWIO, (8, 3, 5, 5)),
    (tw.MATRIX_TRANSPOSED, (96, 32)),
    (tw.VECTOR, (96,)),
])
def test_each_layout_round_trips_and_predicts_the_torch_shape(layout, torch_shape):
    weight = np.random.default_rng(1).normal(size=torch_shape).astype(np.float32)
    ours = layout.from_torch(weight)
    assert layout.torch_shape(ours.shape) == torch_shape
    np.testing.assert_array_equal(layout.to_torch(ours), weight)


# ---------------------------------------------------------------------------------------------
# The original's shapes at the paper's sizes
# ---------------------------------------------------------------------------------------------


def expected_torch_shapes(rules, abstract):
    return {r.torch_name: r.layout.torch_shape(tw._leaf(abstract, r.path).shape) for r in rules}


def test_paper_sizes_expect_the_originals_state_dicts():
    """The entries of the original's g_*.pth, d_*.pth and model_*.pth (its release's tables)."""
    intention = config_lib.IntentionConfig()
    key = jax.random.key(0)
    g = expected_torch_shapes(tw.generator_rules(),
                              jax.eval_shape(lambda: init_generator_params(key, intention)))
    assert len(g) == 15 and sum(np.prod(s) for s in g.values()) == 41_820_161
    assert g["up2.model.0.weight"] == (1024, 512, 4, 4)
    assert g["final.2.weight"] == (1, 128, 4, 4) and g["final.2.bias"] == (1,)
    d = expected_torch_shapes(tw.discriminator_rules(),
                              jax.eval_shape(lambda: init_discriminator_params(key, intention)))
    assert len(d) == 9 and sum(np.prod(s) for s in d.values()) == 2_768_832
    assert d["model.0.weight"] == (64, 7, 4, 4) and d["model.12.weight"] == (1, 512, 4, 4)
    model = config_lib.TrajectoryConfig()
    exported = tw.trajectory_state_dict(zeros_of(lambda k: traj.init(k, model)), model)
    assert len(exported) == 45 and sum(v.size for v in exported.values()) == 3_067_653
    assert exported["gru.weight_ih_l2"].shape == (768, 256)
    assert exported["mlp.linear1.weight"].shape == (512, 258)
    assert exported["cnn.conv2.weight"].shape == (128, 64, 5, 5)
    assert exported["cnn.bn3.num_batches_tracked"].dtype == np.int64


# ---------------------------------------------------------------------------------------------
# Import and export
# ---------------------------------------------------------------------------------------------


def test_generator_and_discriminator_import_inverts_export():
    for init, to_torch, from_torch in (
        (init_generator_params, tw.generator_state_dict, tw.generator_params_from_torch),
        (init_discriminator_params, tw.discriminator_state_dict,
         tw.discriminator_params_from_torch),
    ):
        params = random_params(lambda k, init=init: init(k, TINY_INTENTION))
        back = from_torch(to_torch(params), TINY_INTENTION)
        jax.tree.map(np.testing.assert_array_equal, back, params)


def test_trajectory_import_drops_the_unused_batch_norms_and_inverts_export():
    state = trajectory_state()
    params, dropped = tw.trajectory_params_from_torch(state, TINY_TRAJECTORY)
    assert dropped == sorted(k for k in state if k.startswith("cnn.bn"))
    assert len(dropped) == 15
    again = tw.trajectory_state_dict(params, TINY_TRAJECTORY)
    assert sorted(again) == sorted(state)
    for name, value in state.items():
        if not name.startswith("cnn.bn"):
            np.testing.assert_allclose(again[name], value, rtol=1e-6, err_msg=name)
    np.testing.assert_array_equal(again["cnn.bn2.running_var"], 1.0)


def test_every_mismatch_is_listed_with_expected_and_found_shapes():
    state = trajectory_state()
    state["gru.weight_hh_l1"] = np.zeros((96, 31), np.float32)
    del state["mlp.linear5.bias"]
    del state["cnn.conv3.weight"]
    state["mlp.linear6.weight"] = np.zeros((2, 2), np.float32)
    state["cnn.conv1.bias"] = state["cnn.conv1.bias"].astype(np.int32)
    with pytest.raises(tw.StateDictError) as err:
        tw.trajectory_params_from_torch(state, TINY_TRAJECTORY, "model_9.pth")
    text = str(err.value)
    assert text.startswith("model_9.pth (trajectory model, GRU 2 x 32")
    assert "5 problems" in text
    for line in ("missing: cnn.conv3.weight, expected (32, 16, 3, 3)",
                 "missing: mlp.linear5.bias, expected (2,)",
                 "wrong shape: gru.weight_hh_l1, expected (96, 32), found (96, 31)",
                 "wrong dtype: cnn.conv1.bias, expected floating point, found int32",
                 "unexpected: mlp.linear6.weight, found (2, 2)"):
        assert line in text
    assert "cnn.bn" not in text  # the unused batch norms are no mismatch


def test_a_file_of_another_model_is_named_in_the_error():
    generator = tw.generator_state_dict(
        zeros_of(lambda k: init_generator_params(k, TINY_INTENTION)))
    with pytest.raises(tw.StateDictError, match=r"names are those of the original's generator"):
        tw.trajectory_params_from_torch(generator, TINY_TRAJECTORY, "g_1.pth")


@pytest.mark.parametrize("change", [{"anchor": "origin"}, {"activation": "relu"},
                                    {"use_v0": False}])
def test_heads_without_a_counterpart_in_the_original_are_refused(change):
    config = dataclasses.replace(TINY_TRAJECTORY, **change)
    with pytest.raises(ValueError, match="no counterpart"):
        tw.trajectory_params_from_torch(trajectory_state(), config)
    with pytest.raises(ValueError, match="no counterpart"):
        tw.trajectory_state_dict(zeros_of(lambda k: traj.init(k, config)), config)


def original_head(state, r, t, v0, layers=5):
    """The original's head in float64 NumPy: cat(r, t / 3, v0) -> tanh x 3, cos, linear; x 25 m."""
    x = np.concatenate([r, [t / 3.0], [v0]])
    for i in range(1, layers + 1):
        x = state[f"mlp.linear{i}.weight"].astype(np.float64) @ x + state[f"mlp.linear{i}.bias"]
        if i < layers - 1:
            x = np.tanh(x)
        elif i == layers - 1:
            x = np.cos(x)
    return 25.0 * x


@pytest.mark.parametrize("units", [{}, {"max_speed": 1.0}, {"max_t": 5.0, "max_dist": 12.5}])
def test_the_imported_head_computes_the_originals_trajectory_in_any_units(units):
    """Position and velocity (central differences of the original's head) in seconds and
    metres, whatever this config's max_t, max_dist and max_speed."""
    config = dataclasses.replace(TINY_TRAJECTORY, **units)
    state = trajectory_state(seed=4)
    for name in state:  # keep the head's pre-activations in a realistic range
        if name.startswith("mlp."):
            state[name] = state[name] / np.sqrt(state[name].shape[-1])
    params, _ = tw.trajectory_params_from_torch(state, config)
    rng = np.random.default_rng(5)
    r, v0 = rng.normal(size=config.gru_hidden), 7.5
    condition = jnp.asarray(np.concatenate([r, [v0 / config.max_speed]]), jnp.float32)
    times = np.array([0.2, 1.1, 2.6])
    kin = traj.kinematics(params, condition, jnp.asarray(times, jnp.float32), config, order=1)
    h = 1e-4
    for i, t in enumerate(times):
        expected = original_head(state, r, t, v0)
        speed = (original_head(state, r, t + h, v0) - original_head(state, r, t - h, v0)) / (2 * h)
        np.testing.assert_allclose(kin.position[i], expected, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(kin.velocity[i], speed, rtol=1e-3, atol=1e-3)
