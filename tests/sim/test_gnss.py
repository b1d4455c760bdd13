import math

import numpy as np
import pytest

from cict_jax.sim import gnss


def run(seed, steps=20000, dt=0.1, config=None):
    config = config or gnss.GnssConfig()
    rng = np.random.default_rng(seed)
    state = gnss.init_gnss(rng, config)
    errors, yaw_errors = [], []
    pose = np.array([10.0, -5.0, 3.1])
    for _ in range(steps):
        state, reading = gnss.measure(state, pose, dt, rng, config)
        errors.append(reading.position - pose[:2])
        yaw_errors.append(math.remainder(reading.yaw - pose[2], 2 * math.pi))
        np.testing.assert_array_equal(reading.true_pose, pose)
    return np.array(errors), np.array(yaw_errors)


def test_error_statistics_match_the_gauss_markov_model():
    cfg = gnss.GnssConfig()
    err, yaw_err = run(0)
    # Stationary std: correlated part plus white part, per axis.
    expected = math.hypot(cfg.position_sigma, cfg.position_white)
    assert err.std(0) == pytest.approx([expected, expected], rel=0.3)
    assert abs(err.mean()) < 1.0
    assert yaw_err.std() == pytest.approx(math.hypot(cfg.yaw_sigma, cfg.yaw_white), rel=0.3)
    # Correlated: the lag-1 s (10 steps) autocorrelation is exp(-1 / tau) of the GM part.
    x = err[:, 0] - err[:, 0].mean()
    rho = (x[:-10] * x[10:]).mean() / x.var()
    gm_share = cfg.position_sigma**2 / expected**2
    assert rho == pytest.approx(gm_share * math.exp(-1.0 / cfg.position_tau), abs=0.08)


def test_seeded_and_yaw_wrapped():
    a, ya = run(3, steps=50)
    b, yb = run(3, steps=50)
    np.testing.assert_array_equal(a, b)
    rng = np.random.default_rng(0)
    state = gnss.init_gnss(rng)
    reading = gnss.read_gnss(state, np.array([0.0, 0.0, math.pi - 1e-4]), rng)
    assert -math.pi <= reading.yaw < math.pi
    assert reading.pose.shape == (3,)


def test_zero_noise_reads_the_truth_and_bad_inputs():
    cfg = gnss.GnssConfig(position_sigma=0, position_white=0, yaw_sigma=0, yaw_white=0)
    rng = np.random.default_rng(0)
    state = gnss.init_gnss(rng, cfg)
    _, r = gnss.measure(state, np.array([1.0, 2.0, 0.5]), 0.1, rng, cfg)
    np.testing.assert_allclose(r.pose, [1.0, 2.0, 0.5])
    with pytest.raises(ValueError, match="position_tau"):
        gnss.GnssConfig(position_tau=0)
    with pytest.raises(ValueError, match="true_pose"):
        gnss.read_gnss(state, np.zeros(2), rng)
    with pytest.raises(ValueError, match="dt"):
        gnss.step_gnss(state, -1.0, rng)


def _errors(config, seed=5, steps=300):
    rng = np.random.default_rng(seed)
    state = gnss.init_gnss(rng, config)
    pose = np.array([3.0, 4.0, 0.5])
    out = []
    for _ in range(steps):
        state, reading = gnss.measure(state, pose, 0.1, rng, config)
        out.append([*(reading.position - pose[:2]), math.remainder(reading.yaw - pose[2],
                                                                    2 * math.pi)])
    return np.array(out)


def test_scaled_noise_scales_every_error_with_the_same_draws():
    cfg = gnss.GnssConfig()
    half = gnss.scaled(cfg, 0.5)
    assert (half.position_sigma, half.position_white, half.yaw_sigma, half.yaw_white) == (
        cfg.position_sigma / 2, cfg.position_white / 2, cfg.yaw_sigma / 2, cfg.yaw_white / 2)
    assert (half.position_tau, half.yaw_tau) == (cfg.position_tau, cfg.yaw_tau)
    # Every error is linear in the noise levels given the same normal draws.
    np.testing.assert_allclose(_errors(half), 0.5 * _errors(cfg), atol=1e-12)
    np.testing.assert_array_equal(_errors(gnss.scaled(cfg, 0.0)), 0.0)


@pytest.mark.parametrize("scale", [-0.5, float("nan"), float("inf")])
def test_scaled_refuses_a_negative_or_non_finite_scale(scale):
    with pytest.raises(ValueError, match="GNSS noise scale: expected a finite number >= 0"):
        gnss.scaled(gnss.GnssConfig(), scale)
