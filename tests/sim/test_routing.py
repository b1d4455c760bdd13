import numpy as np
import pytest

from cict_jax.sim import routing


def _spiral():
    # A polyline that crosses itself, so the search window decides the answer.
    u = np.linspace(0.0, 4 * np.pi, 400)
    points = np.stack([np.cos(u) * (10 + u), np.sin(u) * (10 + u) * 0.3], 1)
    seg = np.hypot(*np.diff(points, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    heading = np.arctan2(np.gradient(points[:, 1]), np.gradient(points[:, 0]))
    return points, heading, s


def test_project_finds_the_foot_on_a_straight_line():
    points = np.stack([np.linspace(0, 10, 11), np.zeros(11)], 1)
    s = np.linspace(0, 10, 11)
    s_proj, lateral, hd, i = routing.project(points, np.zeros(11), s, np.array([3.25, -0.5]))
    assert (s_proj, lateral, hd, i) == pytest.approx((3.25, -0.5, 0.0, 3))


def test_project_and_reproject_equals_two_projections():
    points, heading, s = _spiral()
    rng = np.random.default_rng(0)
    for _ in range(200):
        xy = rng.uniform(-30, 30, 2)
        hint = float(rng.uniform(-5, s[-1] + 5))
        window = float(rng.choice([2.0, 10.0, 30.0]))
        first, second = routing.project_and_reproject(points, heading, s, xy, hint, window)
        ref_first = routing.project(points, heading, s, xy, s_hint=hint, window=window)
        ref_second = routing.project(points, heading, s, xy, s_hint=ref_first[0], window=window)
        assert first == ref_first
        assert second == ref_second
