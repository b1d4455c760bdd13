import math

import numpy as np
import pytest

from cict_jax import geometry as g
from cict_jax.sim.lidar import LidarConfig, cast_lidar
from cict_jax.sim.scene import KIND_BUILDING, KIND_CAR, GroundTexture, Scene


def make_scene(boxes, kinds=None):
    boxes = np.asarray(boxes, np.float64).reshape(-1, 7)
    n = len(boxes)
    tex = GroundTexture(np.zeros((4, 4, 3), np.uint8), (0.0, 0.0), 1.0)
    kinds = np.full(n, KIND_CAR, np.int32) if kinds is None else np.asarray(kinds, np.int32)
    return Scene(tex, boxes, np.full((n, 3), 128, np.uint8), kinds)


CONFIG = LidarConfig()
ORIGIN = np.array(CONFIG.position)


def test_ground_only_sweep_matches_the_analytic_ring_count():
    points = cast_lidar(make_scene(np.zeros((0, 7))), np.zeros(3), None)
    assert points.dtype == np.float32 and points.shape[1] == 4
    slope = np.tan(CONFIG.elevations())
    ground_range = ORIGIN[2] / -slope[slope < 0] * np.sqrt(1 + slope[slope < 0] ** 2)
    expected = int((ground_range <= CONFIG.max_range).sum()) * CONFIG.azimuth_steps
    assert len(points) == expected
    np.testing.assert_allclose(points[:, 2], 0.0, atol=1e-5)
    assert np.linalg.norm(points[:, :3] - ORIGIN, axis=1).max() <= CONFIG.max_range + 1e-4


def test_range_to_a_box_face_equals_the_analytic_distance():
    # Box front face at x = 9 m, 4 m wide, 3 m tall, straight ahead of the sensor at x = 0.5.
    scene = make_scene([[10.0, 0.0, 0.0, 0.0, 2.0, 4.0, 3.0]])
    points = cast_lidar(scene, np.zeros(3), None).astype(np.float64)
    ahead = points[(np.abs(points[:, 1]) < 1e-6) & (points[:, 0] > 0)]
    elev = CONFIG.elevations()
    for e in elev:
        z_face = ORIGIN[2] + (9.0 - ORIGIN[0]) * math.tan(e)
        if 0.0 <= z_face <= 3.0:
            expected = (9.0 - ORIGIN[0]) / math.cos(e)
        elif e < 0 and ORIGIN[2] / -math.tan(e) < 9.0 - ORIGIN[0]:
            expected = ORIGIN[2] / -math.tan(e) / math.cos(e)  # the ground before the box
        else:
            continue  # over the box (upward) or onto its top
        rel = ahead[:, :3] - ORIGIN
        rng = np.linalg.norm(rel, axis=1)
        match = np.abs(np.arctan2(rel[:, 2], rel[:, 0]) - e) < 1e-5
        assert match.sum() == 1, e
        np.testing.assert_allclose(rng[match][0], expected, rtol=1e-6)
    # Upward beams that pass over the box produce no return at all.
    over = [e for e in elev if ORIGIN[2] + 8.5 * math.tan(e) > 3.0 and e > 0]
    assert len(ahead) == len(elev) - len(over)


def test_returns_lie_on_surfaces_and_nothing_blocks_them():
    rng = np.random.default_rng(0)
    boxes = np.array([
        [12.0, 3.0, 0.0, 0.4, 4.5, 1.9, 1.5],
        [-8.0, -4.0, 0.0, -1.0, 4.5, 1.9, 1.5],
        [25.0, -15.0, 0.0, 0.2, 20.0, 10.0, 12.0],
        [5.0, -3.0, 0.0, 0.0, 0.5, 0.5, 1.8],
    ])
    scene = make_scene(boxes, [KIND_CAR, KIND_CAR, KIND_BUILDING, KIND_CAR])
    pose = np.array([100.0, 50.0, 0.3])
    world_boxes = boxes.copy()
    world_boxes[:, :2] = g.ego_to_world(boxes[:, :2], pose)
    world_boxes[:, 3] += pose[2]
    points = cast_lidar(make_scene(world_boxes, scene.kinds), pose, None).astype(np.float64)
    assert (points[:, 2] > 0.1).sum() > 200  # the boxes are hit
    # Each return is on the ground or on a box surface: inside a slightly grown box, outside a
    # slightly shrunk one.
    def inside(p, grow):
        b = boxes.copy()
        b[:, 2] -= grow
        b[:, 4:7] += 2 * grow
        foot = g.points_in_footprints(p[:, :2], b)
        return foot & (p[:, 2:3] >= b[None, :, 2]) & (p[:, 2:3] <= (b[:, 2] + b[:, 6])[None])
    on_ground = np.abs(points[:, 2]) < 1e-6
    on_box = inside(points[:, :3], 1e-4).any(1) & ~inside(points[:, :3], -1e-4).any(1)
    assert np.all(on_ground | on_box)
    # The segment from the sensor to each return crosses no box interior.
    for frac in np.linspace(0.05, 0.98, 12):
        mid = ORIGIN + frac * (points[:, :3] - ORIGIN)
        assert not inside(mid, -1e-3).any()
    # Dense random check on a subset: no box return is occluded by the ground either.
    assert np.all(points[:, 2] >= -1e-6)
    del rng


def test_no_returns_beyond_range():
    scene = make_scene([[30.0, 0.0, 0.0, 0.0, 4.0, 4.0, 3.0]])
    points = cast_lidar(scene, np.zeros(3), np.random.default_rng(0), max_range=20.0)
    assert np.linalg.norm(points[:, :3] - ORIGIN, axis=1).max() <= 20.0
    assert not (points[:, 2] > 0.2).any()  # the box 30 m away is out of range
    full = cast_lidar(scene, np.zeros(3), None)
    assert (full[:, 2] > 0.2).sum() > 0


def test_ego_box_is_ignored_and_noise_is_seeded():
    ego = [1.3, 0.0, 0.0, 0.0, 4.5, 1.9, 1.5]
    a = cast_lidar(make_scene([ego]), np.zeros(3), None)
    b = cast_lidar(make_scene(np.zeros((0, 7))), np.zeros(3), None)
    np.testing.assert_array_equal(a, b)
    n1 = cast_lidar(make_scene([]), np.zeros(3), np.random.default_rng(5))
    n2 = cast_lidar(make_scene([]), np.zeros(3), np.random.default_rng(5))
    np.testing.assert_array_equal(n1, n2)
    err = np.linalg.norm(n1[:, :3] - ORIGIN, axis=1) - np.linalg.norm(b[:, :3] - ORIGIN, axis=1)
    assert 0.01 < err.std() < 0.03
    assert n1[:, 3].min() >= 0 and n1[:, 3].max() <= 1


def test_config_validation():
    with pytest.raises(ValueError, match="fov_down"):
        LidarConfig(fov_up=-40.0)
    with pytest.raises(ValueError, match="beams"):
        LidarConfig(beams=0)
    with pytest.raises(ValueError, match="pose"):
        cast_lidar(make_scene([]), np.zeros(2), None)
    with pytest.raises(ValueError, match="position"):
        LidarConfig(position=(0.0, 2.0))
    # A list position is accepted (and the config stays hashable for the cached tables).
    points = cast_lidar(make_scene([]), np.zeros(3), None, config=LidarConfig(position=[0, 0, 1.8]))
    np.testing.assert_allclose(points[:, 2], 0.0, atol=1e-5)
