"""The comparison heads on the shared encoder (``TrajectoryConfig.head``): the polynomial head's
derivatives against finite differences, nested jvp and a hand-worked polynomial; the discrete
head's interpolation, finite-difference acceleration and jerk against hand-set grid outputs;
both trained through the HOS loss and evaluated by `cict eval`; bad config values and the torch
export refused with errors naming the field."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import enable_x64

from cict_jax import cli, metrics
from cict_jax import config as config_lib
from cict_jax.config import ConfigError, TrajectoryConfig, TrajectoryTrainConfig
from cict_jax.io import checkpoints, input_pipeline
from cict_jax.models import trajectory_api as traj
from cict_jax.pipeline import torch_weights
from cict_jax.train import loop, torch_checkpoints
from data_pipelines import build

# The encoder's smallest maps that keep every pooling stage non-empty are about 128 x 128; the
# head tests below only need a condition, so the encoder is kept minimal.
TINY = TrajectoryConfig(
    num_frames=1, map_height=128, map_width=128, conv_features=(4, 4, 4, 4), gru_layers=1,
    gru_hidden=8, head_hidden=(16,), basis_width=8,
)
POLY = dataclasses.replace(TINY, head="polynomial")
DISCRETE = dataclasses.replace(TINY, head="discrete", discrete_steps=6)
KIN_FIELDS = ("position", "velocity", "acceleration", "jerk")


def _condition(config: TrajectoryConfig, v0: float = 6.0) -> jax.Array:
    r = jax.random.normal(jax.random.key(3), (config.gru_hidden,))
    return jnp.concatenate([r, jnp.asarray([v0 / config.max_speed])])


def _fields(kin) -> list[np.ndarray]:
    return [np.asarray(getattr(kin, name)) for name in KIN_FIELDS]


def _with_outputs(params, bias: np.ndarray):
    """``params`` with the head's last layer outputting ``bias`` for every condition."""
    out = dict(params["head"]["out"])
    out["kernel"] = jnp.zeros_like(out["kernel"])
    out["bias"] = jnp.asarray(bias, jnp.float32)
    return {**params, "head": {**params["head"], "out": out}}


# ---------------------------------------------------------------------------------------------
# Config
# ---------------------------------------------------------------------------------------------


def test_neural_is_the_default_head_and_bad_head_values_name_the_field():
    assert TrajectoryConfig().head == "neural"
    with pytest.raises(ConfigError, match=r"TrajectoryConfig\.head: expected one of 'neural'"):
        TrajectoryConfig(head="spline")
    with pytest.raises(ConfigError, match=r"--set model.head: expected one of"):
        config_lib.replace(TrajectoryTrainConfig(), {"model.head": "spline"}, where="--set")
    with pytest.raises(ConfigError, match=r"TrajectoryConfig\.poly_degree: expected an int.* >= 1"):
        TrajectoryConfig(head="polynomial", poly_degree=0)
    with pytest.raises(ConfigError, match=r"TrajectoryConfig\.discrete_steps: expected .* >= 4"):
        TrajectoryConfig(head="discrete", discrete_steps=3)
    with pytest.raises(ConfigError, match=r"model.poly_degree: expected int"):
        config_lib.replace(TrajectoryTrainConfig(), {"model.poly_degree": "five"}, where="--set")
    parsed = config_lib.replace(TrajectoryTrainConfig(), {"model.head": "discrete",
                                                          "model.discrete_steps": "12"})
    assert parsed.model.head == "discrete" and parsed.model.discrete_steps == 12
    helps = {row[0]: row[4] for row in config_lib.describe(TrajectoryTrainConfig())}
    assert "CI+Poly" in helps["model.head"] and "degree" in helps["model.poly_degree"]
    assert "t_i" in helps["model.discrete_steps"]
    assert "Torch import and export" in helps["model.head"]  # the whole entry, not its first line


def test_architecture_keeps_the_head_and_its_own_size_only():
    arch = lambda **kw: config_lib.architecture(config_lib.to_dict(TrajectoryConfig(**kw)))
    old = config_lib.to_dict(TrajectoryConfig())
    for name in ("head", "poly_degree", "discrete_steps"):
        del old[name]  # a checkpoint saved before the fields existed: the neural head
    assert config_lib.architecture(old) == arch()
    assert arch(poly_degree=3) == arch()  # the neural head does not read it
    assert arch(head="polynomial") != arch()
    assert arch(head="polynomial", poly_degree=4) != arch(head="polynomial")
    assert arch(head="polynomial", discrete_steps=8) == arch(head="polynomial")
    assert arch(head="discrete", discrete_steps=8) != arch(head="discrete")


# ---------------------------------------------------------------------------------------------
# Polynomial head
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def poly_params():
    return traj.init(jax.random.key(0), POLY)


def test_polynomial_parameters_are_an_mlp_of_the_condition_to_2k_coefficients(poly_params):
    shapes = jax.tree.map(lambda x: x.shape, poly_params["head"])
    assert shapes == {"fc1": {"kernel": (9, 16), "bias": (16,)},
                      "out": {"kernel": (16, 10), "bias": (10,)}}


def test_polynomial_derivatives_match_central_finite_differences_in_float64(poly_params):
    cond = _condition(POLY)
    with enable_x64():
        p64 = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), poly_params)
        c64 = jnp.asarray(cond, jnp.float64)
        t = jnp.asarray(np.linspace(0.2, 2.8, 7), jnp.float64)
        kin = traj.kinematics(p64, c64, t, POLY, order=3)
        assert kin.jerk.dtype == jnp.float64
        h = 1e-3
        pos = lambda s: np.asarray(traj.position(p64, c64, s, POLY))
        fd = lambda g: (g(t + h) - g(t - h)) / (2 * h)
        d1, d2, d3 = fd(pos), (pos(t + h) - 2 * pos(t) + pos(t - h)) / h**2, None
        d3 = (pos(t + 2 * h) - 2 * pos(t + h) + 2 * pos(t - h) - pos(t - 2 * h)) / (2 * h**3)
        for got, ref in [(kin.velocity, d1), (kin.acceleration, d2), (kin.jerk, d3)]:
            scale = np.abs(ref).max()
            np.testing.assert_allclose(np.asarray(got), ref, rtol=0, atol=1e-5 * scale)


@pytest.mark.parametrize("anchor", ["none", "origin_velocity"])
def test_polynomial_analytic_derivatives_equal_nested_jvp(anchor):
    config = dataclasses.replace(POLY, anchor=anchor)
    params = traj.init(jax.random.key(1), config)
    cond, t = _condition(config), jnp.linspace(0.0, 3.0, 9)
    analytic = _fields(traj.kinematics(params, cond, t, config, method="taylor"))
    jvp = _fields(traj.kinematics(params, cond, t, config, method="jvp"))
    for name, a, b in zip(KIN_FIELDS, analytic, jvp, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5 * np.abs(b).max(), err_msg=name)


def test_polynomial_starts_at_the_origin_and_origin_velocity_pins_v0(poly_params):
    cond = _condition(POLY, v0=6.0)
    start = traj.kinematics(poly_params, cond, jnp.zeros((1,)), POLY, order=1)
    np.testing.assert_array_equal(np.asarray(start.position), 0.0)  # no constant term
    assert np.abs(np.asarray(start.velocity)).max() > 0.1  # free c_1 without the anchor
    anchored = dataclasses.replace(POLY, anchor="origin_velocity")
    params = traj.init(jax.random.key(0), anchored)
    start = traj.kinematics(params, cond, jnp.zeros((1,)), anchored, order=1)
    np.testing.assert_array_equal(np.asarray(start.position), 0.0)
    np.testing.assert_allclose(np.asarray(start.velocity), [[6.0, 0.0]], atol=1e-6)
    # also through the jvp of position, and while the MLP is free to change c_2..c_K
    jvp = traj.kinematics(params, cond, jnp.zeros((1,)), anchored, order=1, method="jvp")
    np.testing.assert_allclose(np.asarray(jvp.velocity), [[6.0, 0.0]], atol=1e-6)


def test_polynomial_with_hand_set_coefficients_is_the_hand_worked_polynomial():
    config = dataclasses.replace(POLY, poly_degree=3)
    params = traj.init(jax.random.key(0), config)
    # y_hat(tau) = c1 tau + c2 tau^2 + c3 tau^3, rows (x, y); position = 25 m * y_hat(t / 3 s)
    c = np.array([[0.4, 0.0], [0.2, 0.1], [-0.05, 0.03]])
    params = _with_outputs(params, c.reshape(-1))
    kin = traj.kinematics(params, _condition(config), jnp.asarray([1.5]), config)
    # At t = 1.5 s (tau = 0.5), by hand:
    # x = 25 (0.4 * 0.5 + 0.2 * 0.25 - 0.05 * 0.125)        = 6.09375
    # y = 25 (0.1 * 0.25 + 0.03 * 0.125)                    = 0.71875
    # vx = 25/3 (0.4 + 2 * 0.2 * 0.5 - 3 * 0.05 * 0.25)     = 4.6875
    # vy = 25/3 (2 * 0.1 * 0.5 + 3 * 0.03 * 0.25)           = 1.0208333
    # ax = 25/9 (2 * 0.2 - 6 * 0.05 * 0.5)                  = 0.6944444
    # ay = 25/9 (2 * 0.1 + 6 * 0.03 * 0.5)                  = 0.8055556
    # jx = 25/27 (-6 * 0.05) = -0.2777778;  jy = 25/27 (6 * 0.03) = 0.1666667
    expected = [[6.09375, 0.71875], [4.6875, 1.0208333], [0.6944444, 0.8055556],
                [-0.2777778, 0.1666667]]
    for name, got, want in zip(KIN_FIELDS, _fields(kin), expected, strict=True):
        np.testing.assert_allclose(got[0], want, rtol=1e-5, err_msg=name)


# ---------------------------------------------------------------------------------------------
# Discrete head
# ---------------------------------------------------------------------------------------------

A_CUBIC, B_QUAD = 0.2, 0.3  # x = a t^3, y = b t^2 on the grid


def _cubic_grid(config: TrajectoryConfig):
    """Hand-set grid outputs: positions (a t_i^3, b t_i^2) and their exact velocities at
    t_i = i * 0.5 s, i = 1..6, as the head's (normalised) output vector."""
    t = np.arange(1, config.discrete_steps + 1) * config.max_t / config.discrete_steps
    positions = np.stack([A_CUBIC * t**3, B_QUAD * t**2], -1)
    velocities = np.stack([3 * A_CUBIC * t**2, 2 * B_QUAD * t], -1)
    bias = np.concatenate([(positions / config.max_dist).reshape(-1),
                           (velocities / (config.max_dist / config.max_t)).reshape(-1)])
    return t, positions, velocities, bias


@pytest.fixture(scope="module")
def cubic():
    params = _with_outputs(traj.init(jax.random.key(0), DISCRETE), _cubic_grid(DISCRETE)[3])
    return params, _cubic_grid(DISCRETE)


def test_discrete_outputs_are_the_grid_in_physical_units(cubic):
    params, (t, positions, velocities, _) = cubic
    times, pos, vel = traj.discrete_outputs(params, _condition(DISCRETE), DISCRETE)
    assert times.shape == (7,) and pos.shape == (7, 2) and vel.shape == (7, 2)
    np.testing.assert_allclose(np.asarray(times), np.arange(7) * 0.5, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(pos[0]), 0.0)  # the origin at t_0
    np.testing.assert_allclose(np.asarray(pos[1:]), positions, rtol=1e-5)  # metres
    np.testing.assert_allclose(np.asarray(vel[1:]), velocities, rtol=1e-5)  # m/s
    # without the anchor, v(t_0) is extrapolated from v_1 and v_2
    np.testing.assert_allclose(np.asarray(vel[0]), 2 * velocities[0] - velocities[1],
                               rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="discrete head"):
        traj.discrete_outputs(params, _condition(DISCRETE), POLY)


def test_discrete_queries_are_exact_at_the_grid_and_linear_between(cubic):
    params, (t, positions, velocities, _) = cubic
    times, pos, vel = (np.asarray(a) for a in
                       traj.discrete_outputs(params, _condition(DISCRETE), DISCRETE))
    kin = traj.kinematics(params, _condition(DISCRETE), jnp.asarray(times), DISCRETE)
    np.testing.assert_array_equal(np.asarray(kin.position), pos)  # exact at every grid time
    np.testing.assert_array_equal(np.asarray(kin.velocity), vel)
    half = jnp.asarray([1.25, 2.75])  # halfway t_2..t_3 and t_5..t_6
    kin = traj.kinematics(params, _condition(DISCRETE), half, DISCRETE)
    np.testing.assert_allclose(np.asarray(kin.position), [(pos[2] + pos[3]) / 2,
                                                          (pos[5] + pos[6]) / 2], rtol=1e-5)
    np.testing.assert_allclose(np.asarray(kin.velocity), [(vel[2] + vel[3]) / 2,
                                                          (vel[5] + vel[6]) / 2], rtol=1e-5)
    # acceleration: the finite difference of the velocity outputs on the query's interval
    np.testing.assert_allclose(np.asarray(kin.acceleration), [(vel[3] - vel[2]) / 0.5,
                                                              (vel[6] - vel[5]) / 0.5],
                               rtol=1e-4)


def test_discrete_jerk_is_the_third_finite_difference_of_the_positions(cubic):
    params, _ = cubic
    cond = _condition(DISCRETE)
    times, pos, _ = (np.asarray(a) for a in traj.discrete_outputs(params, cond, DISCRETE))
    t = jnp.linspace(0.0, 3.0, 13)
    kin = traj.kinematics(params, cond, t, DISCRETE)
    # x = a t^3 on the grid: every third difference is 6 a; y = b t^2: 0
    np.testing.assert_allclose(np.asarray(kin.jerk), np.broadcast_to([6 * A_CUBIC, 0.0], (13, 2)),
                               atol=2e-3)
    # the same numbers as the metric for discrete trajectories, at the differences' centres
    fd = metrics.finite_difference_jerk(pos, times)
    centres = jnp.asarray(times[:-3] + 1.5 * 0.5)
    np.testing.assert_allclose(np.asarray(traj.kinematics(params, cond, centres, DISCRETE).jerk),
                               fd, rtol=1e-4, atol=1e-3)


def test_discrete_head_with_origin_velocity_starts_at_v0_and_ignores_the_method():
    config = dataclasses.replace(DISCRETE, anchor="origin_velocity")
    params = traj.init(jax.random.key(2), config)
    cond, t = _condition(config, v0=4.0), jnp.linspace(0.0, 3.0, 8)
    times, pos, vel = traj.discrete_outputs(params, cond, config)
    np.testing.assert_allclose(np.asarray(vel[0]), [4.0, 0.0], atol=1e-6)
    np.testing.assert_array_equal(np.asarray(pos[0]), 0.0)
    taylor = _fields(traj.kinematics(params, cond, t, config))
    jvp = _fields(traj.kinematics(params, cond, t, config, method="jvp"))
    for a, b in zip(taylor, jvp, strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="method"):
        traj.kinematics(params, cond, t, config, method="spline")


@pytest.mark.parametrize("config", [POLY, DISCRETE], ids=["polynomial", "discrete"])
def test_heads_jit_vmap_and_pass_gradients_to_their_parameters(config):
    params = traj.init(jax.random.key(0), config)
    conds = jnp.stack([_condition(config, 3.0), _condition(config, 8.0)])
    t = jnp.broadcast_to(jnp.linspace(0.1, 2.9, 5), (2, 5))

    def loss(p):
        kin = traj.batch_kinematics(p, conds, t, config, order=3, method="jvp")
        return sum(jnp.sum(getattr(kin, name) ** 2) for name in KIN_FIELDS)

    value, grads = jax.jit(jax.value_and_grad(loss))(params)
    assert np.isfinite(float(value))
    for leaf in jax.tree.leaves(grads["head"]):
        assert np.all(np.isfinite(leaf)) and np.abs(leaf).max() > 0
    single = traj.kinematics(params, conds[1], t[1], config)
    batch = traj.batch_kinematics(params, conds, t, config)
    np.testing.assert_allclose(np.asarray(batch.jerk[1]), np.asarray(single.jerk), rtol=1e-5,
                               atol=1e-5)


# ---------------------------------------------------------------------------------------------
# Training, evaluation and the torch export
# ---------------------------------------------------------------------------------------------

TRAIN_OVERRIDES = {
    "dataset": "toy_trajectories/tiny", "batch_size": 4, "num_steps": 2, "checkpoint_every": 2,
    "eval_every": 0, "log_every": 1, "model.gru_layers": 1, "model.gru_hidden": 8,
    "model.conv_features": [4, 4, 4, 4], "model.head_hidden": [16], "model.basis_width": 8,
    "model.discrete_steps": 10, "optimizer.learning_rate": 3e-3,
}


def _train_config(head: str) -> TrajectoryTrainConfig:
    return config_lib.replace(TrajectoryTrainConfig(), {**TRAIN_OVERRIDES, "model.head": head})


@pytest.fixture(scope="module")
def toy_batch(toy_data_dir):
    src = build.data_source("toy_trajectories/tiny", "train", toy_data_dir)
    return input_pipeline.train_dataset(src, 4, seed=0)[0]


@pytest.mark.parametrize("head", ["polynomial", "discrete"])
def test_hos_training_lowers_the_loss_and_eval_prints_a_table(head, toy_batch, toy_data_dir,
                                                              tmp_path, capsys):
    config = _train_config(head)
    task = loop.make_task(config, toy_data_dir)  # `cict train-trajectory`'s task and step
    state = task.create_state()
    head_before = jax.tree.map(np.array, state.params["head"])
    losses = []
    for _ in range(6):  # the same batch: the HOS loss of a working head must drop
        state, out = task.train_step(state, toy_batch)
        losses.append(float(out["loss"]))
    assert losses[-1] < 0.7 * losses[0], losses
    for term in ("loss_position", "loss_velocity", "loss_acceleration"):
        assert np.isfinite(float(out[term])) and float(out[term]) > 0, term
    moved = jax.tree.map(lambda a, b: np.abs(np.asarray(a) - b).max(), state.params["head"],
                         head_before)
    assert min(jax.tree.leaves(moved)) > 0  # the HOS gradient reached every head parameter

    loop.run(task, tmp_path, progress=False)
    assert cli.main(["eval", "--workdir", str(tmp_path), "--data-dir", str(toy_data_dir),
                     "--batch-size", "4", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "| CICT (CT) |" in printed and f"{head} head" in printed
    rows = json.loads((tmp_path / "eval_test.json").read_text())["metrics"]
    for name in ("ADE", "FDE", "E_x", "E_y", "E_v", "S"):
        assert np.isfinite(rows["CICT (CT)"][name]), name
    # a checkpoint of one head does not resume as another
    other = _train_config("neural" if head == "polynomial" else "polynomial")
    with pytest.raises(checkpoints.CheckpointError, match=r"model\.head: '" + head):
        loop.train_and_evaluate(other, tmp_path, data_dir=toy_data_dir, progress=False)
    if head == "polynomial":
        with pytest.raises(ValueError, match="neural head only; got head='polynomial'"):
            torch_checkpoints.export_torch(tmp_path, tmp_path / "exported")
        assert not (tmp_path / "exported").exists()


def test_torch_weights_and_import_refuse_the_other_heads(tmp_path):
    for config in (POLY, DISCRETE):
        with pytest.raises(ValueError, match=f"neural head only; got head='{config.head}'"):
            torch_weights.check_original_trajectory_config(config)
        params = traj.init(jax.random.key(0), config)
        with pytest.raises(ValueError, match="neural head only"):
            torch_weights.trajectory_state_dict(params, config)
        with pytest.raises(ValueError, match="neural head only"):
            torch_weights.trajectory_params_from_torch({}, config)
    with pytest.raises(ValueError, match="neural head only; got head='discrete'"):
        torch_checkpoints.import_torch(tmp_path / "imported", trajectory=tmp_path / "m.pth",
                                       overrides={"model.head": "discrete"})
    assert not (tmp_path / "imported").exists()
