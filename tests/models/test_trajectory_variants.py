"""The trajectory model's variants (TrajectoryConfig.inputs / encoder / branches): camera inputs,
the stacked encoder, command branches, and that the defaults stay bit-identical."""

import dataclasses
import importlib.util
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cict_jax import config as config_lib
from cict_jax.config import ConfigError, TrajectoryConfig
from cict_jax.models import branches, encoders
from cict_jax.models import trajectory_api as traj
from cict_jax.models.inputs import camera_to_network_input
from cict_jax.models.trajectory import FrameCNN

HERE = os.path.dirname(os.path.abspath(__file__))
REPO_ROOT = os.path.dirname(os.path.dirname(HERE))
# 128 x 128 is about the smallest frame the CNN's strides and pools leave a pixel of.
SIZES = dict(num_frames=3, map_height=128, map_width=128, conv_features=(8, 16, 32, 32),
             gru_layers=1, gru_hidden=32, head_hidden=(32, 32), basis_width=16,
             discrete_steps=6, image_height=128, image_width=128)


def _config(**overrides) -> TrajectoryConfig:
    return TrajectoryConfig(**SIZES, **overrides)


def _inputs(config: TrajectoryConfig, batch: int = 2, seed: int = 0) -> jax.Array:
    rng = np.random.default_rng(seed)
    low = 0.0 if config.inputs == "camera" else -1.0
    shape = (batch, config.num_frames, *config.frame_shape)
    return jnp.asarray(rng.uniform(low, 1.0, shape), jnp.float32)


# ------------------------------------------------------------------------------------------
# Defaults: bit-identical to the model before the variants existed
# ------------------------------------------------------------------------------------------


def _fixture_module():
    path = os.path.join(HERE, "data", "make_default_trajectory_fixture.py")
    spec = importlib.util.spec_from_file_location("make_default_trajectory_fixture", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _saved_fixture(module) -> tuple[dict, bool]:
    """The fixture of this CPU family and True; or, on a family without one, the AVX-512
    fixture and False (its float bits cannot be expected here, only its values)."""
    path = module.fixture_path(module.machine_tag())
    exact = os.path.exists(path)
    if not exact:
        path = module.fixture_path("x86_64-avx512f")
    return dict(np.load(path)), exact


def _assert_matches_fixture(now: dict, saved: dict, exact: bool) -> None:
    for key, value in now.items():
        expected = saved[key]
        if exact:
            np.testing.assert_array_equal(value, expected, err_msg=key)
        elif key.endswith("grad_sha256"):
            continue  # hashes of float32 gradients: bits of another CPU family
        elif np.issubdtype(expected.dtype, np.floating):
            scale = max(1.0, float(np.abs(expected).max()))
            np.testing.assert_allclose(value, expected, rtol=1e-4, atol=1e-5 * scale,
                                       err_msg=key)
        else:  # parameter paths and hashes: threefry's bits are the same on every CPU
            np.testing.assert_array_equal(value, expected, err_msg=key)


@pytest.fixture(scope="module")
def default_outputs(tmp_path_factory) -> dict:
    """Every output the fixture holds, computed now under the XLA flags it was recorded with:
    in this process when the suite runs with them, else by the fixture's script in a
    subprocess that has them."""
    module = _fixture_module()
    if os.environ.get("XLA_FLAGS") == module.RECORDED_XLA_FLAGS:
        out = module.train_step_outputs()
        for name, overrides in module.CASES.items():
            out.update(module.case_outputs(name, overrides))
        return out
    out_dir = tmp_path_factory.mktemp("default_trajectory_fixture")
    script = os.path.join(HERE, "data", "make_default_trajectory_fixture.py")
    subprocess.run([sys.executable, script, str(out_dir)], cwd=REPO_ROOT, check=True,
                   env=dict(os.environ, XLA_FLAGS=module.RECORDED_XLA_FLAGS), capture_output=True)
    return dict(np.load(module.fixture_path(module.machine_tag(), str(out_dir))))


def _with_prefix(outputs: dict, prefix: str) -> dict:
    return {k: v for k, v in outputs.items() if k.startswith(prefix)}


@pytest.mark.parametrize("case", ["neural", "discrete"])
def test_default_variant_outputs_and_parameters_are_bit_identical_to_the_fixture(
        case, default_outputs):
    """The fixture holds parameters (SHA-256 per leaf) and outputs computed by the code before
    the switches existed; the same seeds must give the same bits on the same CPU family."""
    saved, exact = _saved_fixture(_fixture_module())
    _assert_matches_fixture(_with_prefix(default_outputs, f"{case}/"), saved, exact)


def test_default_hos_loss_and_gradient_are_bit_identical_to_the_fixture(default_outputs):
    saved, exact = _saved_fixture(_fixture_module())
    _assert_matches_fixture(_with_prefix(default_outputs, "train/"), saved, exact)


def test_the_fixtures_of_the_cpu_families_agree_in_value():
    """The families' files differ only in rounding: the same parameters, and outputs within
    float32 reassociation error of each other."""
    module = _fixture_module()
    avx512 = dict(np.load(module.fixture_path("x86_64-avx512f")))
    avx2 = dict(np.load(module.fixture_path("x86_64-avx2")))
    assert (str(avx512.pop("machine")), str(avx2.pop("machine"))) == (
        "x86_64-avx512f", "x86_64-avx2")
    assert avx512.keys() == avx2.keys()
    _assert_matches_fixture(avx2, avx512, exact=False)


def test_defaults_are_the_paper_model_and_old_saved_configs_keep_their_architecture():
    config = TrajectoryConfig()
    assert (config.inputs, config.encoder, config.branches) == (
        "potential_maps", "recurrent", "none")
    assert config.num_branches == 1
    assert config.frame_shape == (200, 400)
    saved = config_lib.to_dict(config)
    for name in ("inputs", "encoder", "branches", "image_height", "image_width",
                 "intention_layer", "coord_channels"):
        del saved[name]  # a config saved before the fields existed
    assert config_lib.architecture(saved) == config_lib.architecture(config_lib.to_dict(config))
    camera = config_lib.to_dict(_config(inputs="camera"))
    assert config_lib.architecture(camera)["image_height"] == 128
    assert config_lib.architecture(camera) != config_lib.architecture(
        config_lib.to_dict(_config()))


# ------------------------------------------------------------------------------------------
# Config values
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("field,value", [("inputs", "lidar"), ("encoder", "transformer"),
                                         ("branches", "route")])
def test_bad_variant_values_name_the_field_and_the_choices(field, value):
    with pytest.raises(ConfigError, match=rf"TrajectoryConfig\.{field}: expected one of"):
        TrajectoryConfig(**{field: value})
    with pytest.raises(ConfigError, match=rf"--set model\.{field}"):
        config_lib.replace(config_lib.trajectory_preset("tiny"), {f"model.{field}": value},
                           "--set")


def test_variants_parse_from_set_overrides():
    config = config_lib.replace(config_lib.trajectory_preset("tiny"), {
        "model.inputs": "camera", "model.encoder": "stacked", "model.branches": "command"},
        "--set")
    assert (config.model.inputs, config.model.encoder, config.model.branches) == (
        "camera", "stacked", "command")
    assert config.model.frame_shape == (128, 256, 3)
    assert config.model.num_branches == 4


def test_stacked_encoder_needs_the_cnn_width_to_be_the_condition_width():
    with pytest.raises(ConfigError, match=r"encoder: 'stacked'.*conv_features\[-1\] must "
                                          r"equal gru_hidden"):
        TrajectoryConfig(encoder="stacked", conv_features=(8, 16, 32, 64), gru_hidden=32)


def test_camera_frames_too_small_for_the_cnn_are_refused():
    with pytest.raises(ConfigError, match=r"image_height, image_width: 96 x 256 .* too small"):
        TrajectoryConfig(inputs="camera", image_height=96)
    with pytest.raises(ConfigError, match="image_width: expected a positive integer"):
        TrajectoryConfig(inputs="camera", image_width=0)


def test_hierarchical_config_refuses_the_trajectory_baselines():
    base = config_lib.preset("tiny")
    for field, value in (("inputs", "camera"), ("encoder", "stacked"), ("branches", "command"),
                         ("intention_layer", False)):
        with pytest.raises(ConfigError, match=rf"CICTTrainConfig\.trajectory: {field}="):
            dataclasses.replace(base, trajectory=dataclasses.replace(base.trajectory,
                                                                     **{field: value}))


def test_without_intention_layer_the_model_sees_obstacles_and_free_space_only():
    from cict_jax import potential_map as pm

    config = _config()
    ablated = _config(intention_layer=False)
    params = traj.init(jax.random.key(0), config)
    rng = np.random.default_rng(0)
    maps = rng.choice(np.array([0, 127, 128, 200, 255], np.uint8), (2, 3, 128, 128))
    v0 = jnp.array([2.0, 5.0])
    # The same parameters on the maps clipped to free space by hand (NumPy, uint8 scale).
    clipped = np.minimum(maps, pm.FREE)
    got = traj.encode(params, pm.to_network_input(maps), v0, ablated)
    want = traj.encode(params, pm.to_network_input(clipped), v0, config)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    assert not np.allclose(got, traj.encode(params, pm.to_network_input(maps), v0, config))
    frames = pm.to_network_input(maps[0])
    np.testing.assert_array_equal(
        np.asarray(traj.frame_features(params, frames, ablated)),
        np.asarray(traj.frame_features(params, pm.to_network_input(clipped[0]), config)))
    assert config_lib.architecture(config_lib.to_dict(ablated)) != config_lib.architecture(
        config_lib.to_dict(config))


def test_without_intention_layer_needs_potential_map_inputs():
    with pytest.raises(ConfigError, match="intention_layer: False .* needs "
                                          "inputs='potential_maps', got inputs='camera'"):
        _config(inputs="camera", intention_layer=False)


# ------------------------------------------------------------------------------------------
# Shapes
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("inputs,encoder,channels,head,branch_mode", [
    ("potential_maps", "recurrent", 1, "neural", "none"),
    ("camera", "recurrent", 3, "neural", "command"),          # DI+CT
    ("potential_maps", "stacked", 3, "discrete", "none"),     # CI+DT: K = 3 maps, 1 channel
    ("camera", "stacked", 9, "discrete", "none"),             # NI+DT: K = 3 RGB frames
    ("camera", "recurrent", 3, "discrete", "command"),        # DI+DT
])
def test_output_shapes_and_the_first_convolutions_input_channels(inputs, encoder, channels,
                                                                 head, branch_mode):
    config = _config(inputs=inputs, encoder=encoder, head=head, branches=branch_mode)
    params = traj.init(jax.random.key(0), config)
    assert params["encoder"]["cnn"]["conv1"]["kernel"].shape == (5, 5, channels, 8)
    assert ("gru_0" in params["encoder"]) == (encoder == "recurrent")
    head_kernel = params["head"]["fc1"]["kernel"]
    expected = (config.condition_dim + (head == "neural"), 32)  # the neural head reads tau
    assert head_kernel.shape == ((4, *expected) if branch_mode == "command" else expected)
    conditions = traj.encode(params, _inputs(config, batch=3), jnp.asarray([1.0, 2.0, 3.0]),
                             config)
    assert conditions.shape == (3, config.condition_dim)
    command = jnp.asarray([0, 3, 1]) if branch_mode == "command" else None
    t = jnp.broadcast_to(jnp.linspace(0.0, 3.0, 5), (3, 5))
    kin = traj.batch_kinematics(params, conditions, t, config, command=command)
    for field in (kin.position, kin.velocity, kin.acceleration, kin.jerk):
        assert field.shape == (3, 5, 2)
        assert np.all(np.isfinite(np.asarray(field)))


# ------------------------------------------------------------------------------------------
# The stacked encoder
# ------------------------------------------------------------------------------------------


def test_stack_frames_puts_frame_k_channel_c_at_channel_k_times_c():
    frames = np.random.default_rng(2).normal(size=(2, 3, 4, 5, 3)).astype(np.float32)
    stacked = np.asarray(encoders.stack_frames(jnp.asarray(frames)))
    expected = np.concatenate([frames[:, k] for k in range(3)], axis=-1)  # oldest first
    np.testing.assert_array_equal(stacked, expected)
    maps = frames[..., 0]
    np.testing.assert_array_equal(np.asarray(encoders.stack_frames(jnp.asarray(maps))),
                                  np.stack([maps[:, k] for k in range(3)], axis=-1))


@pytest.mark.parametrize("inputs", ["potential_maps", "camera"])
def test_stacked_encoder_is_one_cnn_over_the_channel_concatenated_frames(inputs):
    config = _config(inputs=inputs, encoder="stacked")
    params = traj.init(jax.random.key(1), config)
    x = _inputs(config, batch=2, seed=4)
    v0 = jnp.asarray([2.0, 8.0])
    conditions = traj.encode(params, x, v0, config)
    frames = np.asarray(x)
    if frames.ndim == 4:
        frames = frames[..., None]
    by_hand = np.concatenate([frames[:, k] for k in range(config.num_frames)], axis=-1)
    r = FrameCNN(config).apply({"params": params["encoder"]["cnn"]}, jnp.asarray(by_hand))
    np.testing.assert_allclose(np.asarray(conditions[:, :32]), np.asarray(r), rtol=1e-6,
                               atol=1e-6)
    np.testing.assert_allclose(np.asarray(conditions[:, 32]), np.asarray(v0) / 10.0)
    # The frame order matters: reversing it changes r.
    reversed_r = traj.encode(params, x[:, ::-1], v0, config)[:, :32]
    assert float(jnp.abs(reversed_r - conditions[:, :32]).max()) > 1e-4


def test_streaming_features_are_refused_for_the_stacked_encoder():
    config = _config(encoder="stacked")
    params = traj.init(jax.random.key(0), config)
    with pytest.raises(ValueError, match="frame_features: per-frame features exist for the "
                                         "recurrent encoder only"):
        traj.frame_features(params, jnp.zeros((1, 128, 128)), config)
    with pytest.raises(ValueError, match="encode_features: per-frame features"):
        traj.encode_features(params, jnp.zeros((1, 3, 32)), jnp.zeros((1,)), config)


# ------------------------------------------------------------------------------------------
# Camera inputs
# ------------------------------------------------------------------------------------------


def test_camera_frames_are_rgb_over_255_and_out_of_range_frames_are_refused():
    pixels = np.arange(256, dtype=np.uint8).reshape(1, 1, 16, 16)
    scaled = np.asarray(camera_to_network_input(jnp.asarray(pixels)))
    assert scaled.dtype == np.float32
    # value / 255 (XLA may divide as a multiplication by 1 / 255: within one float32 ulp)
    np.testing.assert_allclose(scaled, pixels.astype(np.float64) / 255.0, rtol=1.2e-7, atol=0)
    assert scaled.min() == 0.0 and scaled.max() == 1.0
    with pytest.raises(ValueError, match="camera frames: expected uint8"):
        camera_to_network_input(jnp.zeros((2, 2), jnp.float32))
    config = _config(inputs="camera")
    params = traj.init(jax.random.key(0), config)
    maps_scale = _inputs(config) * 2.0 - 1.0  # [-1, 1]: potential map scaling, not camera
    with pytest.raises(ValueError, match=r"frames: expected finite values in \[0, 1\]"):
        traj.encode(params, maps_scale, jnp.zeros((2,)), config)
    with pytest.raises(ValueError, match=r"frames: expected shape \(B, K, 128, 128, 3\)"):
        traj.encode(params, jnp.zeros((2, 3, 128, 128)), jnp.zeros((2,)), config)
    with pytest.raises(ValueError, match="camera_to_network_input"):
        traj.encode(params, jnp.zeros((2, 3, 128, 128, 3), jnp.uint8), jnp.zeros((2,)), config)


def test_camera_recurrent_encoder_runs_the_cnn_on_each_rgb_frame():
    """Streaming works for camera frames too: the per-frame features through the GRU equal
    encode."""
    config = _config(inputs="camera")
    params = traj.init(jax.random.key(3), config)
    x = _inputs(config, batch=2, seed=6)
    v0 = jnp.asarray([1.0, 4.0])
    features = traj.frame_features(params, x.reshape((6, 128, 128, 3)), config)
    streamed = traj.encode_features(params, features.reshape(2, 3, -1), v0, config)
    np.testing.assert_allclose(np.asarray(streamed), np.asarray(traj.encode(params, x, v0,
                                                                            config)),
                               rtol=1e-6, atol=1e-6)


# ------------------------------------------------------------------------------------------
# Command branches
# ------------------------------------------------------------------------------------------


def _branched_params(config: TrajectoryConfig):
    """Branched params built by hand from four independently initialised single-head models
    (different seeds, so the branches differ): (branched params, [single-head params])."""
    single = branches.branch_config(config)
    singles = [traj.init(jax.random.key(10 + i), single) for i in range(4)]
    heads = jax.tree.map(lambda *leaves: jnp.stack(leaves), *[p["head"] for p in singles])
    shared = {**singles[0], "head": heads}
    return shared, [{**singles[0], "head": p["head"]} for p in singles]


@pytest.mark.parametrize("head,anchor", [("neural", "none"), ("neural", "origin_velocity"),
                                         ("discrete", "none")])
def test_the_command_selects_its_branchs_output(head, anchor):
    config = _config(head=head, anchor=anchor, branches="command", time_init_scale=3.0)
    params, singles = _branched_params(config)
    single = branches.branch_config(config)
    assert jax.tree.structure(params) == jax.tree.structure(traj.init(jax.random.key(0),
                                                                      config))
    x, v0 = _inputs(config, batch=4), jnp.asarray([1.0, 3.0, 5.0, 7.0])
    conditions = traj.encode(params, x, v0, config)
    command = jnp.asarray([2, 0, 3, 2])
    t = jnp.broadcast_to(jnp.linspace(0.1, 3.0, 6), (4, 6))
    got = traj.batch_kinematics(params, conditions, t, config, command=command)
    outputs = []
    for i, c in enumerate(np.asarray(command)):
        want = traj.kinematics(singles[c], conditions[i], t[i], single)
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
            np.testing.assert_allclose(np.asarray(a[i]), np.asarray(b), rtol=1e-6, atol=1e-6)
        outputs.append(np.asarray(want.position))
    # The branches differ: another command gives another trajectory.
    other = traj.kinematics(singles[1], conditions[0], t[0], single).position
    assert float(np.abs(outputs[0] - np.asarray(other)).max()) > 1e-3
    # The flax module's path (every branch computed, the command's returned) agrees.
    module = traj.model(config).apply({"params": params}, x, v0, t, command)
    np.testing.assert_allclose(np.asarray(module), np.asarray(got.position), rtol=1e-5,
                               atol=1e-5)
    jvp = traj.batch_kinematics(params, conditions, t, config, order=1, method="jvp",
                                command=command)
    np.testing.assert_allclose(np.asarray(jvp.velocity), np.asarray(got.velocity), rtol=1e-4,
                               atol=1e-4)
    if head == "discrete":
        times, positions, _ = traj.discrete_outputs(params, conditions[1], config,
                                                    command=jnp.asarray(0))
        _, want_positions, _ = traj.discrete_outputs(singles[0], conditions[1], single)
        np.testing.assert_allclose(np.asarray(positions), np.asarray(want_positions),
                                   rtol=1e-6)


@pytest.mark.parametrize("head", ["neural", "discrete"])
def test_the_gradient_of_the_loss_reaches_only_the_selected_branches(head, random_labels):
    from cict_jax.config import HOSLossConfig
    from cict_jax.datatypes import TrajectoryBatch
    from cict_jax.train.steps import make_trajectory_loss

    config = _config(head=head, branches="command")
    params, singles = _branched_params(config)
    labels = random_labels(8)
    x, v0 = _inputs(config), jnp.asarray([2.0, 6.0])
    loss_fn = make_trajectory_loss(config, HOSLossConfig(), 0)
    single_loss = make_trajectory_loss(branches.branch_config(config), HOSLossConfig(), 0)
    grad_fn = jax.jit(jax.grad(lambda p, b: loss_fn(p, b, jax.random.key(0), False)[0]))
    for command in ([1, 1], [0, 2]):
        batch = TrajectoryBatch(maps=x, v0=v0, labels=labels, command=jnp.asarray(command))
        grads = grad_fn(params, batch)
        norms = np.stack([np.asarray([np.abs(np.asarray(g[i])).max()
                                      for g in jax.tree.leaves(grads["head"])])
                          for i in range(4)])  # (branch, leaf)
        for branch in range(4):
            if branch in command:
                assert norms[branch].max() > 0
            else:
                assert norms[branch].max() == 0.0, (command, branch)
        if command == [1, 1]:
            # The selected branch's gradient is that of a single-head model with its
            # parameters (the HOS loss averages over the batch either way).
            plain = TrajectoryBatch(maps=x, v0=v0, labels=labels)
            want = jax.jit(jax.grad(
                lambda p: single_loss(p, plain, jax.random.key(0), False)[0]))(singles[1])
            for a, b in zip(jax.tree.leaves(grads["head"]), jax.tree.leaves(want["head"]),
                            strict=True):
                np.testing.assert_allclose(np.asarray(a[1]), np.asarray(b), rtol=1e-4,
                                           atol=1e-6)
            for a, b in zip(jax.tree.leaves(grads["encoder"]),
                            jax.tree.leaves(want["encoder"]), strict=True):
                np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-6)


def test_branches_are_initialised_independently():
    config = _config(branches="command")
    kernel = np.asarray(traj.init(jax.random.key(0), config)["head"]["fc1"]["kernel"])
    assert kernel.shape[0] == 4
    for i in range(1, 4):
        assert np.abs(kernel[i] - kernel[0]).max() > 1e-3


def test_bad_commands_are_refused_with_the_expected_form():
    config = _config(branches="command")
    params = traj.init(jax.random.key(0), config)
    conditions = traj.encode(params, _inputs(config), jnp.zeros((2,)), config)
    t = jnp.ones((2, 3))
    with pytest.raises(ValueError, match=r"command: the model has command branches.*got None"):
        traj.batch_kinematics(params, conditions, t, config)
    with pytest.raises(ValueError, match=r"command: expected an int array of shape \(2,\), "
                                         r"route command indices 0..3 \(0 left, 1 straight, "
                                         r"2 right, 3 follow\), got int32 \(3,\)"):
        traj.batch_kinematics(params, conditions, t, config, command=jnp.asarray([0, 1, 2]))
    with pytest.raises(ValueError, match=r"got float32 \(2,\)"):
        traj.batch_kinematics(params, conditions, t, config, command=jnp.asarray([0.0, 1.0]))
    with pytest.raises(ValueError, match=r"got values \[1, 4\]"):
        traj.batch_kinematics(params, conditions, t, config, command=np.asarray([4, 1]))
    with pytest.raises(ValueError, match=r"shape \(\)"):
        traj.kinematics(params, conditions[0], t[0], config, command=jnp.asarray([1]))
    plain = _config()
    plain_params = traj.init(jax.random.key(0), plain)
    with pytest.raises(ValueError, match="command: the model has one head"):
        traj.kinematics(plain_params, conditions[0], t[0], plain, command=1)
    with pytest.raises(ValueError, match="branches='command'"):
        traj.discrete_outputs(params, conditions[0], _config(head="discrete",
                                                             branches="command"))


def test_torch_export_refuses_the_variants():
    from cict_jax.pipeline.torch_weights import check_original_trajectory_config

    check_original_trajectory_config(TrajectoryConfig())
    for field, value in (("inputs", "camera"), ("encoder", "stacked"), ("branches", "command")):
        with pytest.raises(ValueError, match=rf"no counterpart of {field}='{value}' \(the "
                                             r"original has"):
            check_original_trajectory_config(TrajectoryConfig(**{field: value}))
    with pytest.raises(ValueError, match=r"no counterpart of intention_layer=False \(the "
                                         r"original has True only\)"):
        check_original_trajectory_config(TrajectoryConfig(intention_layer=False))
    with pytest.raises(ValueError, match=r"no counterpart of coord_channels=True \(the "
                                         r"original has False only\)"):
        check_original_trajectory_config(TrajectoryConfig(coord_channels=True))


# ------------------------------------------------------------------------------------------
# Coordinate channels (CoordConv)
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("inputs", ["potential_maps", "camera"])
def test_coordinate_channels_are_two_more_input_channels_of_the_first_convolution(inputs):
    """The CNN with ``coord_channels`` is the plain CNN on the frames with the row and column
    coordinates in [-1, 1] appended as two channels, built here with NumPy."""
    with_coords = _config(inputs=inputs, coord_channels=True)
    frames = _inputs(with_coords, batch=2)[:, 0]  # (2, H, W) maps or (2, H, W, 3) frames
    cnn = FrameCNN(with_coords)
    params = cnn.init(jax.random.key(0), frames)
    channels = 1 if inputs == "potential_maps" else 3
    assert params["params"]["conv1"]["kernel"].shape == (5, 5, channels + 2, 8)

    h, w = frames.shape[1:3]
    rows, cols = np.meshgrid(np.linspace(-1, 1, h), np.linspace(-1, 1, w), indexing="ij")
    explicit = np.concatenate(
        [np.asarray(frames).reshape(2, h, w, channels),
         np.broadcast_to(np.stack([rows, cols], -1), (2, h, w, 2))], axis=-1)
    plain = FrameCNN(_config(inputs=inputs))
    np.testing.assert_allclose(
        np.asarray(cnn.apply(params, frames)),
        np.asarray(plain.apply(params, jnp.asarray(explicit, jnp.float32))),
        rtol=1e-5, atol=1e-6)

