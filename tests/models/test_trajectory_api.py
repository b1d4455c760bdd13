import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import enable_x64

from cict_jax.config import ConfigError, TrajectoryConfig
from cict_jax.models import trajectory_api as traj
from cict_jax.models.trajectory import head_taylor

CONFIG = TrajectoryConfig()
# Compiled once per config; tests that are not about eager execution use these (op-by-op
# dispatch of the third-order derivatives costs far more than one compilation).
_encode = jax.jit(traj.encode, static_argnames=("config",))
_batch_kinematics = jax.jit(traj.batch_kinematics, static_argnames=("config", "order", "method"))


@pytest.fixture(scope="module")
def params():
    return traj.init(jax.random.key(0), CONFIG)


@pytest.fixture(scope="module")
def inputs():
    rng = np.random.default_rng(0)
    maps = rng.uniform(-1, 1, (2, CONFIG.num_frames, 200, 400)).astype(np.float32)
    return jnp.asarray(maps), jnp.asarray([3.0, 9.5], jnp.float32)


def test_parameter_count_matches_the_original(params):
    assert traj.num_params(params) == 3_065_858


def test_ablation_variants_build():
    relu = TrajectoryConfig(activation="relu")
    no_v0 = TrajectoryConfig(use_v0=False)
    p = traj.init(jax.random.key(1), no_v0)
    assert p["head"]["fc1"]["kernel"].shape == (257, 512)
    assert no_v0.condition_dim == 256
    cond = jnp.zeros((relu.condition_dim,))
    pr = traj.init(jax.random.key(1), relu)
    out = traj.kinematics(pr, cond, jnp.linspace(0, 3, 5), relu, order=2)
    assert out.acceleration.shape == (5, 2)
    with pytest.raises(ConfigError, match="activation"):
        TrajectoryConfig(activation="sine")


def test_derivatives_match_central_finite_differences_in_float64(params, inputs):
    maps, v0 = inputs
    cond = traj.encode(params, maps, v0, CONFIG)[1]
    with enable_x64():
        p64 = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), params)
        c64 = jnp.asarray(cond, jnp.float64)
        t = jnp.asarray(np.linspace(0.2, 2.8, 7), jnp.float64)
        kin = traj.kinematics(p64, c64, t, CONFIG, order=3)
        assert kin.position.dtype == jnp.float64
        h = 1e-3
        f = lambda s: np.asarray(traj.position(p64, c64, s, CONFIG))
        fd = lambda g: (g(t + h) - g(t - h)) / (2 * h)
        vel = lambda s: np.asarray(traj.kinematics(p64, c64, s, CONFIG, 1).velocity)
        acc = lambda s: np.asarray(traj.kinematics(p64, c64, s, CONFIG, 2).acceleration)
        scale = lambda a: np.abs(a).max()
        for got, ref in [(kin.velocity, fd(f)), (kin.acceleration, fd(vel)), (kin.jerk, fd(acc))]:
            np.testing.assert_allclose(np.asarray(got), ref, rtol=0, atol=1e-6 * scale(ref) + 1e-9)


@pytest.mark.parametrize("activation", ["cos", "relu"])
def test_taylor_mode_equals_nested_jvp_and_jet(activation, inputs):
    config = TrajectoryConfig(activation=activation)
    p = traj.init(jax.random.key(3), config)
    maps, v0 = inputs
    cond = traj.encode(p, maps, v0, config)[0]
    t = jnp.linspace(0.05, 3.0, 9).reshape(3, 3)
    ref = traj.kinematics(p, cond, t, config, order=3, method="jvp")
    methods = ["taylor", "jet"] if activation == "cos" else ["taylor"]
    for method in methods:
        got = traj.kinematics(p, cond, t, config, order=3, method=method)
        for field in ("position", "velocity", "acceleration", "jerk"):
            a, b = np.asarray(getattr(got, field)), np.asarray(getattr(ref, field))
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4 * np.abs(b).max() + 1e-6)


def test_chain_rule_through_the_normalisation(params, inputs):
    """d/dt (max_dist * head(c, t / max_t)) = max_dist / max_t^k * d^k head / d tau^k."""
    maps, v0 = inputs
    cond = traj.encode(params, maps, v0, CONFIG)[0]
    model = traj.model(CONFIG)
    head = lambda tau: model.apply(
        {"params": params}, cond, tau, method=lambda m, c, s: m.head(c, s)
    )
    tau = jnp.asarray(0.4)
    d1 = jax.jacfwd(head)(tau)
    d2 = jax.jacfwd(jax.jacfwd(head))(tau)
    kin = traj.kinematics(params, cond, tau * CONFIG.max_t, CONFIG, order=2)
    np.testing.assert_allclose(kin.position, CONFIG.max_dist * head(tau), rtol=1e-5)
    np.testing.assert_allclose(
        kin.velocity, CONFIG.max_dist / CONFIG.max_t * d1, rtol=1e-4, atol=1e-6
    )
    np.testing.assert_allclose(
        kin.acceleration, CONFIG.max_dist / CONFIG.max_t**2 * d2, rtol=1e-4, atol=1e-6
    )


def test_eager_jit_vmap_agree(params, inputs):
    maps, v0 = inputs
    eager = traj.encode(params, maps, v0, CONFIG)
    jitted = jax.jit(lambda p, m, v: traj.encode(p, m, v, CONFIG))(params, maps, v0)
    np.testing.assert_allclose(eager, jitted, rtol=1e-5, atol=1e-5)
    assert eager.shape == (2, CONFIG.condition_dim)
    t = jnp.linspace(0.0, 3.0, 8)
    one = [traj.kinematics(params, c, t, CONFIG) for c in eager]
    batched = traj.batch_kinematics(params, eager, jnp.broadcast_to(t, (2, 8)), CONFIG)
    jit_one = jax.jit(lambda c: traj.kinematics(params, c, t, CONFIG))(eager[1])
    for field in ("position", "velocity", "acceleration", "jerk"):
        stacked = np.stack([getattr(k, field) for k in one])
        np.testing.assert_allclose(getattr(batched, field), stacked, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(getattr(jit_one, field), stacked[1], rtol=1e-5, atol=1e-5)


def test_encode_once_equals_per_query_recompute(params, inputs):
    maps, v0 = inputs
    t = jnp.linspace(0.0, 3.0, 5)
    cond = traj.encode(params, maps, v0, CONFIG)
    once = traj.batch_kinematics(params, cond, jnp.broadcast_to(t, (2, 5)), CONFIG, order=0)
    model = traj.model(CONFIG)
    for k in range(5):
        recomputed = model.apply({"params": params}, maps, v0, jnp.full((2, 1), t[k]))
        np.testing.assert_allclose(once.position[:, k], recomputed[:, 0], rtol=1e-5, atol=1e-5)


def test_queries_do_not_run_the_encoder(params):
    cond = jnp.zeros((CONFIG.condition_dim,))
    jaxpr = str(jax.make_jaxpr(lambda c: traj.kinematics(params, c, jnp.zeros(33), CONFIG))(cond))
    assert "conv_general_dilated" not in jaxpr and "dot_general" in jaxpr


def test_streaming_features_equal_full_encode(params, inputs):
    maps, v0 = inputs
    b, k = maps.shape[:2]
    feats = traj.frame_features(params, maps.reshape(b * k, 200, 400), CONFIG)
    streamed = traj.encode_features(params, feats.reshape(b, k, -1), v0, CONFIG)
    np.testing.assert_allclose(
        streamed, traj.encode(params, maps, v0, CONFIG), rtol=1e-5, atol=1e-5
    )


def test_fast_layers_equal_reference_ops():
    import flax.linen as nn
    from jax import lax

    from cict_jax.models.trajectory import PatchConv, max_pool_2x2

    for shape, k, s, p in [
        ((2, 37, 53, 1), 5, 3, 2),
        ((2, 33, 67, 3), 5, 4, 2),
        ((2, 4, 8, 5), 3, 2, 1),
        ((2, 1, 2, 4), 3, 2, 1),
    ]:
        x = jax.random.normal(jax.random.key(0), shape)
        fast = PatchConv(8, kernel=k, stride=s, padding=p)
        params = fast.init(jax.random.key(1), x)
        ref = lambda v: nn.Conv(8, (k, k), strides=s, padding=p).apply(params, v)
        np.testing.assert_allclose(fast.apply(params, x), ref(x), rtol=1e-5, atol=1e-5)
        g_fast = jax.grad(lambda v: (fast.apply(params, v) ** 2).sum())(x)
        g_ref = jax.grad(lambda v: (ref(v) ** 2).sum())(x)
        np.testing.assert_allclose(g_fast, g_ref, rtol=1e-4, atol=1e-4)
    y = jax.random.normal(jax.random.key(2), (2, 9, 7, 3))
    pooled = lax.reduce_window(y, -jnp.inf, lax.max, (1, 2, 2, 1), (1, 2, 2, 1), "VALID")
    np.testing.assert_array_equal(max_pool_2x2(y), pooled)


@pytest.mark.parametrize(
    "maps, match",
    [
        (np.zeros((1, 10, 100, 400), np.float32), "shape"),
        (np.zeros((1, 10, 200, 400), np.uint8), "dtype"),
        (np.full((1, 10, 200, 400), 127.0, np.float32), r"\[-1, 1\]"),
        (np.full((1, 10, 200, 400), np.nan, np.float32), r"\[-1, 1\]"),
    ],
)
def test_bad_maps_are_rejected(params, maps, match):
    with pytest.raises(ValueError, match=match):
        traj.encode(params, maps, np.zeros(1, np.float32), CONFIG)


def test_bad_queries_are_rejected(params):
    cond = jnp.zeros((CONFIG.condition_dim,))
    with pytest.raises(ValueError, match=">= 0"):
        traj.kinematics(params, cond, jnp.asarray([-0.1, 1.0]), CONFIG)
    with pytest.raises(ValueError, match="finite"):
        traj.kinematics(params, cond, jnp.asarray([np.inf]), CONFIG)
    with pytest.raises(ValueError, match="condition"):
        traj.kinematics(params, jnp.zeros((2, CONFIG.condition_dim)), jnp.zeros(3), CONFIG)
    with pytest.raises(ValueError, match="v0"):
        traj.encode(
            params, np.zeros((2, 10, 200, 400), np.float32), np.zeros(3, np.float32), CONFIG
        )


SMALL = dict(
    conv_features=(8, 16, 32, 32), gru_layers=1, gru_hidden=32, head_hidden=(64, 64, 64),
    basis_width=32, num_frames=2,
)


@pytest.mark.parametrize("anchor", ["origin", "origin_velocity"])
def test_anchored_trajectory_starts_at_the_origin_with_the_head_s_higher_derivatives(anchor):
    """y(t) = f(t) - f(0) (- t (f'(0) - (v0, 0))): acceleration and jerk are the raw head's,
    y(0) = 0, and with ``origin_velocity`` y'(0) = (v0, 0); all three backends agree."""
    config = TrajectoryConfig(anchor=anchor, **SMALL)
    raw = TrajectoryConfig(**SMALL)
    p = traj.init(jax.random.key(4), config)
    maps = jnp.asarray(np.random.default_rng(1).uniform(-1, 1, (3, 2, 200, 400)), jnp.float32)
    v0 = jnp.asarray([0.5, 4.0, 11.0])
    cond = _encode(p, maps, v0, config)
    t = jnp.broadcast_to(jnp.asarray([0.0, 0.3, 1.4, 3.0]), (3, 4))
    got = _batch_kinematics(p, cond, t, config)
    head = _batch_kinematics(p, cond, t, raw)
    np.testing.assert_allclose(got.position[:, 0], 0.0, atol=1e-5)
    if anchor == "origin_velocity":
        expected_v = np.stack([np.asarray(v0), np.zeros(3)], -1)
    else:
        expected_v = np.asarray(head.velocity[:, 0])
    np.testing.assert_allclose(got.velocity[:, 0], expected_v, rtol=1e-5, atol=1e-5)
    # Anchoring subtracts a line in t: the position difference is affine, the rest unchanged.
    shift = np.asarray(head.position - got.position)
    slope = (shift[:, -1] - shift[:, 0]) / 3.0
    np.testing.assert_allclose(shift, shift[:, :1] + np.asarray(t)[..., None] * slope[:, None],
                               rtol=1e-4, atol=1e-4)
    for field in ("acceleration", "jerk"):
        np.testing.assert_allclose(getattr(got, field), getattr(head, field), rtol=1e-5,
                                   atol=1e-6)
    _assert_backends_agree(p, cond, t, config, got, atol_floor=1e-6)
    # One query against the batch: the same sums in another order. Anchoring subtracts the
    # head's value at t = 0, so near t = 0 the result is a difference of two larger numbers
    # and carries their float32 rounding (seen: 1.3e-5 m on AVX2).
    np.testing.assert_allclose(traj.position(p, cond[1], t[1], config), got.position[1],
                               rtol=1e-5, atol=3e-5)


def _assert_backends_agree(p, cond, t, config, got, atol_floor):
    """The ``jvp`` and ``jet`` backends give ``got`` (the default backend's kinematics)."""
    for method in ("jvp", "jet"):
        other = _batch_kinematics(p, cond, t, config, method=method)
        for field in ("position", "velocity", "acceleration", "jerk"):
            b = np.asarray(getattr(got, field))
            np.testing.assert_allclose(getattr(other, field), b, rtol=1e-4,
                                       atol=1e-4 * np.abs(b).max() + atol_floor)


def test_anchor_and_time_init_scale_are_validated_and_scale_only_the_time_row():
    with pytest.raises(ConfigError, match="anchor"):
        TrajectoryConfig(anchor="start")
    with pytest.raises(ConfigError, match="use_v0"):
        TrajectoryConfig(anchor="origin_velocity", use_v0=False)
    with pytest.raises(ConfigError, match="time_init_scale"):
        TrajectoryConfig(time_init_scale=0.0)
    base = traj.init(jax.random.key(5), TrajectoryConfig(**SMALL))
    scaled = traj.init(jax.random.key(5), TrajectoryConfig(time_init_scale=7.0, **SMALL))
    k0, k1 = base["head"]["fc1"]["kernel"], scaled["head"]["fc1"]["kernel"]
    time_row = SMALL["gru_hidden"]
    np.testing.assert_allclose(k1[time_row], 7.0 * k0[time_row], rtol=1e-6)
    np.testing.assert_array_equal(np.delete(k1, time_row, 0), np.delete(k0, time_row, 0))


ACCEL = TrajectoryConfig(anchor="origin_acceleration", **SMALL)


def _accel_inputs():
    maps = jnp.asarray(np.random.default_rng(2).uniform(-1, 1, (3, 2, 200, 400)), jnp.float32)
    v0 = jnp.asarray([0.5, 4.0, 11.0])
    accel0 = jnp.asarray([[1.2, 0.0], [-2.5, 0.8], [0.3, -1.6]], jnp.float32)
    return maps, v0, accel0


def test_origin_acceleration_pins_position_velocity_and_acceleration_at_t0():
    """y(t) = f(t) - f(0) - t (f'(0) - (v0, 0)) - t^2 / 2 (f''(0) - a0): at t = 0 the position
    is 0, the velocity (v0, 0) and the acceleration a0; the jerk is the raw head's, so the
    difference to the raw head is a quadratic in t; every backend agrees (``jvp``
    differentiates the anchored position function itself, independently of the Taylor terms)."""
    p = traj.init(jax.random.key(6), ACCEL)
    maps, v0, accel0 = _accel_inputs()
    cond = _encode(p, maps, v0, ACCEL, accel0=accel0)
    assert cond.shape == (3, ACCEL.condition_dim) == (3, SMALL["gru_hidden"] + 3)
    np.testing.assert_array_equal(cond[:, -2:], accel0)
    t = jnp.broadcast_to(jnp.asarray([0.0, 0.4, 1.1, 2.0, 3.0]), (3, 5))
    got = _batch_kinematics(p, cond, t, ACCEL)
    np.testing.assert_allclose(got.position[:, 0], 0.0, atol=3e-5)
    np.testing.assert_allclose(got.velocity[:, 0], np.stack([v0, np.zeros(3)], -1), atol=2e-5)
    np.testing.assert_allclose(got.acceleration[:, 0], accel0, atol=2e-5)
    # The raw head f on the same [r, v0, a0], in metres and seconds.
    raw = jax.vmap(lambda c, tt: head_taylor(p["head"], c, tt / ACCEL.max_t, ACCEL, 3))(cond, t)
    np.testing.assert_allclose(got.jerk, raw[3] * ACCEL.max_dist / ACCEL.max_t**3, rtol=1e-5,
                               atol=1e-6)
    shift = np.asarray(raw[0] * ACCEL.max_dist - got.position, np.float64)
    ts = np.asarray(t[0], np.float64)
    for i in range(3):
        for axis in range(2):
            coef = np.polyfit(ts, shift[i, :, axis], 2)
            np.testing.assert_allclose(np.polyval(coef, ts), shift[i, :, axis], atol=2e-4)
    _assert_backends_agree(p, cond, t, ACCEL, got, atol_floor=1e-5)


def test_origin_acceleration_with_a_silent_head_is_constant_acceleration_and_turn():
    """With the head's layers zeroed f = 0, so the trajectory is the anchor's alone: by hand,
    x = v0 t + a_x t^2 / 2 and y = a_y t^2 / 2, velocity and acceleration their derivatives."""
    p = traj.init(jax.random.key(7), ACCEL)
    p = {**p, "head": jax.tree.map(jnp.zeros_like, p["head"])}
    maps, v0, accel0 = _accel_inputs()
    cond = _encode(p, maps, v0, ACCEL, accel0=accel0)
    t = np.array([0.0, 0.5, 1.5, 3.0], np.float32)
    kin = _batch_kinematics(p, cond, jnp.broadcast_to(t, (3, 4)), ACCEL)
    v, a = np.asarray(v0)[:, None], np.asarray(accel0)
    x = v * t + 0.5 * a[:, :1] * t**2
    y = 0.5 * a[:, 1:] * t**2
    np.testing.assert_allclose(kin.position, np.stack([x, y], -1), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(kin.velocity, np.stack([v + a[:, :1] * t, a[:, 1:] * t], -1),
                               rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(kin.acceleration, np.broadcast_to(a[:, None], (3, 4, 2)),
                               rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(kin.jerk, 0.0, atol=1e-6)


def test_the_neural_head_reads_a0_after_v0_in_its_first_layer():
    """The head sees the measured a0 (its first layer has two rows more, after v0), so its
    jerk, which the anchor leaves alone, changes with a0; with those rows zeroed it does not."""
    p = traj.init(jax.random.key(9), ACCEL)
    kernel = p["head"]["fc1"]["kernel"]
    hidden = SMALL["gru_hidden"]
    assert kernel.shape[0] == hidden + 4  # [r, tau, v0, a0_x, a0_y]
    maps, v0, accel0 = _accel_inputs()
    t = jnp.broadcast_to(jnp.asarray([0.5, 2.0]), (3, 2))

    def jerk(params, a):
        return np.asarray(_batch_kinematics(
            params, _encode(params, maps, v0, ACCEL, accel0=a), t, ACCEL).jerk)

    assert np.abs(jerk(p, accel0) - jerk(p, -accel0)).max() > 1e-4
    silent = {**p, "head": {**p["head"], "fc1": {
        **p["head"]["fc1"], "kernel": kernel.at[hidden + 2:].set(0.0)}}}
    np.testing.assert_allclose(jerk(silent, accel0), jerk(silent, -accel0), rtol=1e-6,
                               atol=1e-7)


def test_the_polynomial_head_anchored_at_the_acceleration_has_c2_from_a0():
    config = TrajectoryConfig(anchor="origin_acceleration", head="polynomial", **SMALL)
    p = traj.init(jax.random.key(8), config)
    maps, v0, accel0 = _accel_inputs()
    cond = _encode(p, maps, v0, config, accel0=accel0)
    kin = _batch_kinematics(p, cond, jnp.zeros((3, 1)), config)
    np.testing.assert_array_equal(np.asarray(kin.position), 0.0)
    np.testing.assert_allclose(kin.velocity[:, 0], np.stack([v0, np.zeros(3)], -1), atol=1e-5)
    np.testing.assert_allclose(kin.acceleration[:, 0], accel0, atol=1e-5)


def test_encode_batch_reads_the_acceleration_at_t0_from_the_labels(random_labels):
    from cict_jax.datatypes import TrajectoryBatch

    p = traj.init(jax.random.key(6), ACCEL)
    maps, v0, _ = _accel_inputs()
    labels = random_labels(3, batch=3)
    batch = TrajectoryBatch(maps=maps, v0=v0, labels=labels)
    cond = traj.encode_batch(p, batch, ACCEL)
    np.testing.assert_array_equal(cond[:, -2:], labels.accelerations[:, 0])
    np.testing.assert_allclose(
        cond, _encode(p, maps, v0, ACCEL, accel0=labels.accelerations[:, 0]), rtol=1e-6)


def test_origin_acceleration_inputs_and_combinations_are_validated():
    from cict_jax.config import CICTTrainConfig, replace

    p = traj.init(jax.random.key(6), ACCEL)
    maps, v0, accel0 = _accel_inputs()
    with pytest.raises(ValueError, match=r"accel0: the model is anchored.*got None"):
        traj.encode(p, maps, v0, ACCEL)
    with pytest.raises(ValueError, match=r"accel0: .*expected \(3, 2\) float32 m/s\^2"):
        traj.encode(p, maps, v0, ACCEL, accel0=accel0[:, :1])
    with pytest.raises(ValueError, match="accel0: expected finite values"):
        traj.encode(p, maps, v0, ACCEL, accel0=accel0.at[0, 0].set(jnp.nan))
    plain = TrajectoryConfig(anchor="origin_velocity", **SMALL)
    with pytest.raises(ValueError, match="accel0: only a model with anchor='origin_acceleration'"):
        traj.encode(traj.init(jax.random.key(6), plain), maps, v0, plain, accel0=accel0)
    with pytest.raises(ConfigError, match="use_v0"):
        TrajectoryConfig(anchor="origin_acceleration", use_v0=False)
    with pytest.raises(ConfigError, match="discrete"):
        TrajectoryConfig(anchor="origin_acceleration", head="discrete")
    with pytest.raises(ConfigError, match="poly_degree.*degree >= 2"):
        TrajectoryConfig(anchor="origin_acceleration", head="polynomial", poly_degree=1)
    # The hierarchical model takes it with the causal a0 (its planner reads the
    # accelerometer, which measures the past), not the labels' (the command after t0).
    causal = {"trajectory.anchor": "origin_acceleration", "trajectory.accel0_source": "history"}
    assert replace(CICTTrainConfig(), causal).trajectory.condition_dim == (
        CICTTrainConfig().trajectory.condition_dim + 2)
    with pytest.raises(ConfigError, match="accel0_source=history"):
        replace(CICTTrainConfig(), {"trajectory.anchor": "origin_acceleration"})
    with pytest.raises(ConfigError, match="accel0_source: a0 is read by anchor"):
        TrajectoryConfig(accel0_source="history")
    with pytest.raises(ConfigError, match="past_frame_interval"):
        TrajectoryConfig(anchor="origin_acceleration", accel0_source="history",
                         past_frame_interval=0.0)


def test_the_causal_a0_reads_the_last_interval_of_the_motion_history():
    from cict_jax.datatypes import TrajectoryBatch, TrajectoryLabels
    from cict_jax.models.inputs import batch_accel0

    config = TrajectoryConfig(anchor="origin_acceleration", accel0_source="history",
                              past_frame_interval=0.125, **SMALL)
    # Two cars, K = 3 frames (x, y, speed, yaw rate): speeding up 5 -> 5.25 m/s over the last
    # 0.125 s while turning left at 0.2 rad/s; braking 4 -> 3.5 m/s, turning right.
    motion = np.array([[[-1.2, 0, 4.9, 0.1], [-0.6, 0, 5.0, 0.1], [0, 0, 5.25, 0.2]],
                       [[-1.0, 0, 4.2, 0.0], [-0.5, 0, 4.0, 0.0], [0, 0, 3.5, -0.1]]],
                      np.float32)
    labels = TrajectoryLabels(times=np.zeros((2, 4), np.float32),
                              positions=np.zeros((2, 4, 2), np.float32),
                              velocities=np.zeros((2, 4, 2), np.float32),
                              accelerations=np.full((2, 4, 2), 9.0, np.float32),
                              valid=np.ones((2, 4), bool))
    batch = TrajectoryBatch(maps=np.zeros((2, 3, 8, 8), np.float32),
                            v0=np.array([5.25, 3.5], np.float32), labels=labels, motion=motion)
    np.testing.assert_allclose(np.asarray(batch_accel0(batch, config)),
                               [[2.0, 1.05], [-4.0, -0.35]], rtol=1e-5)
    # The labels' a0 (the command after t0) only with accel0_source="labels".
    plain = TrajectoryConfig(anchor="origin_acceleration", **SMALL)
    np.testing.assert_allclose(np.asarray(batch_accel0(batch, plain)), 9.0)
    with pytest.raises(ValueError, match="accel0_source='history'.*motion_history"):
        batch_accel0(TrajectoryBatch(maps=batch.maps, v0=batch.v0, labels=labels), config)
