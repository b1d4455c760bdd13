"""Benchmarks of the sensor renderers and the potential-map geometry on a fixed street scene
(a straight two-lane road at 0.15 m/px, 40 buildings, 30 cars, 10 pedestrians)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from cict_jax import geometry, intention, route_map
from cict_jax import potential_map as pm
from cict_jax.benchmarks.common import block, median_seconds
from cict_jax.sim.camera import render_camera
from cict_jax.sim.lidar import cast_lidar
from cict_jax.sim.scene import (
    KIND_BUILDING,
    KIND_CAR,
    KIND_PEDESTRIAN,
    GroundTexture,
    Scene,
)

EGO_POSE = np.array([0.0, -1.75, 0.0])


def street_scene(seed: int = 0) -> Scene:
    """A deterministic 400 m street (x in [-100, 300) m) with buildings, cars, pedestrians."""
    rng = np.random.default_rng(seed)
    res = 0.15
    xs = -100 + np.arange(int(400 / res)) * res
    ys = -40 + np.arange(int(80 / res)) * res
    img = np.empty((len(ys), len(xs), 3), np.uint8)
    img[:] = (86, 125, 62)
    ay = np.abs(ys)
    img[ay < 9.0] = (170, 168, 160)
    img[ay < 3.7] = (205, 205, 200)
    img[ay < 3.5] = (72, 72, 76)
    dash = (xs % 6.0) < 3.0
    img[np.ix_(ay < 0.08, dash)] = (235, 235, 230)
    img[np.abs(ay - 3.3) < 0.08] = (235, 235, 230)
    boxes, colors, kinds = [], [], []
    for side in (-1, 1):
        x = -90.0
        while x < 290 and len(boxes) < 40:
            length = rng.uniform(10, 30)
            depth = rng.uniform(8, 15)
            boxes.append([x + length / 2, side * (12 + depth / 2), 0, 0, length, depth,
                          rng.uniform(6, 25)])
            colors.append(rng.integers(90, 200, 3))
            kinds.append(KIND_BUILDING)
            x += length + rng.uniform(1, 8)
    for _ in range(30):
        lane = rng.choice([-1.75, 1.75])
        boxes.append([rng.uniform(8, 250), lane, 0, 0.0 if lane < 0 else np.pi, 4.5, 1.9, 1.5])
        colors.append(rng.integers(20, 230, 3))
        kinds.append(KIND_CAR)
    for _ in range(10):
        boxes.append([rng.uniform(5, 150), rng.choice([-1, 1]) * rng.uniform(4.5, 8.5), 0,
                      rng.uniform(-np.pi, np.pi), 0.5, 0.5, 1.75])
        colors.append(rng.integers(20, 230, 3))
        kinds.append(KIND_PEDESTRIAN)
    return Scene(GroundTexture(img, (-100.0, -40.0), res), np.asarray(boxes, np.float64),
                 np.asarray(colors, np.uint8), np.asarray(kinds, np.int32))


def _repeats(quick: bool) -> int:
    return 5 if quick else 50


def bench_camera(quick: bool) -> dict:
    scene = street_scene()
    camera = geometry.carla_camera()
    rng = np.random.default_rng(0)
    seconds = median_seconds(lambda: render_camera(scene, EGO_POSE, camera, rng),
                             repeats=_repeats(quick), warmup=2)
    return {"camera_render_ms": seconds * 1e3, "camera_boxes": int(len(scene.boxes))}


def bench_lidar(quick: bool) -> dict:
    scene = street_scene()
    rng = np.random.default_rng(0)
    points = cast_lidar(scene, EGO_POSE, rng)
    seconds = median_seconds(lambda: cast_lidar(scene, EGO_POSE, rng),
                             repeats=_repeats(quick), warmup=1)
    return {"lidar_cast_ms": seconds * 1e3, "lidar_points": int(len(points))}


def bench_ipm_jnp(quick: bool) -> dict:
    camera = geometry.carla_camera()
    grid = pm.make_ipm_grid(camera)
    mask = jnp.asarray(np.random.default_rng(0).random((128, 256)), jnp.float32)
    fn = jax.jit(pm.ipm_jnp)
    batched = jax.jit(jax.vmap(pm.ipm_jnp, in_axes=(0, None)))
    masks = jnp.stack([mask] * 4)
    one = median_seconds(lambda: block(fn(mask, grid)), repeats=_repeats(quick) * 2, warmup=2)
    four = median_seconds(lambda: block(batched(masks, grid)), repeats=_repeats(quick), warmup=2)
    obstacles = jnp.zeros((200, 400), bool)
    grad = jax.jit(jax.grad(lambda m: jnp.sum(pm.potential_map_jnp(m, obstacles, grid))))
    grad_s = median_seconds(lambda: block(grad(mask)), repeats=_repeats(quick), warmup=2)
    return {
        "ipm_jnp_ms": one * 1e3,
        "ipm_jnp_batch4_ms": four * 1e3,
        "potential_map_jnp_grad_ms": grad_s * 1e3,
        "ipm_grid_taps": int(grid.src.shape[0]),
    }


def bench_sensor_frame(quick: bool) -> dict:
    """Camera + LiDAR + I_gt + potential map + route map of one frame (one process)."""
    scene = street_scene()
    camera = geometry.carla_camera()
    rng = np.random.default_rng(0)
    path = np.stack([np.linspace(0, 40, 81), np.zeros(81)], 1)
    route = np.stack([np.linspace(-50, 300, 351), np.full(351, -1.75)], 1)

    def frame():
        render_camera(scene, EGO_POSE, camera, rng)
        points = cast_lidar(scene, EGO_POSE, rng)
        mask = intention.intention_mask(path, camera)
        pm.potential_map_from_sensors(mask, points, camera)
        route_map.draw_route_map(route, EGO_POSE[:2] + rng.normal(0, 2, 2), EGO_POSE[2])

    seconds = median_seconds(frame, repeats=_repeats(quick), warmup=2)
    return {"sensor_frame_ms": seconds * 1e3, "sensor_frames_per_s": 1.0 / seconds}


BENCHMARKS = {
    "camera_render": bench_camera,
    "lidar_cast": bench_lidar,
    "ipm_jnp": bench_ipm_jnp,
    "sensor_frame": bench_sensor_frame,
}
