import math

import numpy as np
import pytest

from cict_jax import geometry as g
from cict_jax import intention
from cict_jax import potential_map as pm

CAM = g.carla_camera()


def straight(length=40.0, y=0.0):
    x = np.linspace(0.0, length, 81)
    return np.stack([x, np.full_like(x, y)], 1)


def arc(radius=15.0, angle=math.pi / 2, n=100):
    th = np.linspace(0, angle, n)
    return np.stack([radius * np.sin(th), radius * (1 - np.cos(th))], 1)  # a left turn


def visible(uv, depth):
    return (depth > 0.5) & (uv[:, 0] >= 0) & (uv[:, 0] <= 255) & (uv[:, 1] >= 0) & (uv[:, 1] <= 127)


@pytest.mark.parametrize("path", [straight(), arc()], ids=["straight", "left_turn"])
def test_mask_covers_the_projected_path_and_nothing_beside_it(path):
    mask = intention.intention_mask(path, CAM)
    assert mask.shape == (128, 256) and mask.dtype == np.uint8
    assert set(np.unique(mask)) <= {0, 255}
    dense = intention.resample_path(intention.truncate_path(path, 30.0), 0.1)
    tangent = np.gradient(dense, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], 1)
    for offset, expected in ((0.0, 255), (0.7, 255), (-0.7, 255)):
        uv, depth = g.ground_to_image(CAM, dense + offset * normal)
        ok = visible(uv, depth)
        assert ok.sum() > 50
        px = mask[np.round(uv[ok, 1]).astype(int), np.round(uv[ok, 0]).astype(int)]
        assert np.all(px == expected), offset
    # Pixel by pixel: a pixel is set iff its centre's ground point is within the half-width
    # of the path, up to the pixel's own footprint on the ground (and away from the ends).
    centres = g.pixel_centres(128, 256)
    ground, valid = g.image_to_ground(CAM, centres)
    foot = np.zeros((128, 256))
    for du, dv in ((0.5, 0.5), (0.5, -0.5), (-0.5, 0.5), (-0.5, -0.5)):
        corner, ok = g.image_to_ground(CAM, centres + [du, dv])
        foot = np.maximum(foot, np.where(ok, np.linalg.norm(corner - ground, axis=-1), np.inf))
    fine = intention.resample_path(intention.truncate_path(path, 30.0), 0.05)
    pts = ground[valid]
    d2 = ((pts[:, None, :] - fine[None, ::4, :]) ** 2).sum(-1)
    nearest = d2.argmin(1) * 4
    dist = np.sqrt(d2.min(1))
    away_from_ends = (nearest > 30) & (nearest < len(fine) - 30)
    got = mask[valid]
    inside = away_from_ends & (dist < 1.0 - foot[valid] - 0.1)
    outside = away_from_ends & (dist > 1.0 + foot[valid] + 0.1) & (foot[valid] < 1.0)
    assert inside.sum() > 300 and outside.sum() > 300
    assert np.all(got[inside] == 255)
    assert np.all(got[outside] == 0)
    # Nothing beyond 30 m of path.
    beyond = intention.resample_path(path, 0.1)
    arc_len = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(beyond, axis=0), axis=1))])
    uv, depth = g.ground_to_image(CAM, beyond[arc_len > 30.0])
    # Points more than 1.5 px (in the image) beyond the band's end, which is 1 m wide.
    end_uv, _ = g.ground_to_image(CAM, intention.truncate_path(path, 30.0)[-1:])
    ok = visible(uv, depth) & (np.linalg.norm(uv - end_uv, axis=1) > 1.5 + 1.0 * 73.9 / 30)
    if ok.any():
        assert np.all(mask[np.round(uv[ok, 1]).astype(int), np.round(uv[ok, 0]).astype(int)] == 0)


def test_ipm_of_the_mask_is_the_path_band_on_the_map():
    path = arc(20.0, math.pi / 3)
    mask = intention.intention_mask(path, CAM)
    bev = pm.ipm_opencv(mask, CAM) > 0.5
    band = pm.draw_path(intention.truncate_path(path, 30.0)) > 0
    # Compare where the camera sees the ground and the map is more than 5 m ahead.
    uv, depth = g.ground_to_image(CAM, pm.pixel_centres_ego())
    seen = (depth > 4.0) & (uv[..., 0] >= 0) & (uv[..., 0] <= 255) & (uv[..., 1] <= 127)
    inter = (bev & band & seen).sum()
    union = ((bev | band) & seen).sum()
    assert union > 1000 and inter / union > 0.85


def test_truncate_and_resample_hand_worked():
    p = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [10.0, 30.0]])
    np.testing.assert_allclose(intention.truncate_path(p, 15.0), [[0, 0], [10, 0], [10, 5]])
    np.testing.assert_allclose(intention.truncate_path(p, 100.0), p)
    r = intention.resample_path(np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]]), 0.25)
    np.testing.assert_allclose(r[:, 0], [0, 0.25, 0.5, 0.75, 1.0])


def test_path_ahead_moves_the_world_path_into_the_ego_frame():
    pose = np.array([100.0, 20.0, math.pi / 2])
    world = np.stack([np.full(50, 100.0), 20.0 + np.linspace(0, 49, 50)], 1)
    ego = intention.path_ahead(world, pose, length=30.0)
    np.testing.assert_allclose(ego[:, 1], 0.0, atol=1e-9)
    np.testing.assert_allclose(ego[-1], [30.0, 0.0], atol=1e-9)


def test_stopped_vehicle_and_path_behind_give_empty_mask():
    assert not intention.intention_mask(np.zeros((10, 2)), CAM).any()
    assert not intention.intention_mask(straight() * [-1, 1], CAM).any()


def test_bad_paths():
    with pytest.raises(ValueError, match=r"path_xy: expected shape \(N, 2\)"):
        intention.intention_mask(np.zeros((5, 3)), CAM)
    with pytest.raises(ValueError, match="NaN"):
        intention.intention_mask(np.array([[0.0, 0.0], [np.nan, 1.0]]), CAM)
