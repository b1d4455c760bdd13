"""Benchmarks of the hierarchical model at the paper's size (G width 64 at 128 x 256, the
trajectory model of the paper's table, K = 10 maps of 200 x 400).

``pipeline_plan_ms``: camera + route + LiDAR obstacle raster -> trajectory: G, the IPM and
fusion into C(t0), the CNN on the one new frame, the GRU over the K cached frame features, and
33 exact queries (position to jerk). The paper reports 485 ms on a desktop CPU; target here
<= 60 ms. The obstacle raster (NumPy, ``planner.obstacles_from_lidar``) is timed separately.
``combined_train_step_{staged,end_to_end}_s``: one G + D + trajectory update at batch 4, state
donated; ``combined_train_peak_rss_bytes``: the process's peak memory after them (target
<= 8 GiB). Unsuffixed keys: G and D in ``common.DEFAULT_PRECISION``, the trajectory model in
float32 (``planner.with_precision``); ``_f32`` keys: everything float32.
"""

from __future__ import annotations

import statistics

import jax
import numpy as np

from cict_jax import config as config_lib
from cict_jax import potential_map as pm
from cict_jax.benchmarks.common import (
    PRECISIONS,
    peak_rss_bytes,
    train_step_seconds,
    wall_and_cpu_seconds,
)
from cict_jax.config import CICTTrainConfig
from cict_jax.pipeline import CICTParams, inference_params, planner
from cict_jax.train import combined
from cict_jax.train.tasks import create_cict_state


def sensor_inputs(config: CICTTrainConfig, seed: int = 0) -> dict:
    """Random camera and route images, a LiDAR sweep with a few obstacles, past maps."""
    rng = np.random.default_rng(seed)
    h, w = config.intention.image_height, config.intention.image_width
    ground = np.c_[rng.uniform(0, 40, 3000), rng.uniform(-20, 20, 3000), np.zeros(3000)]
    walls = np.c_[rng.uniform(5, 25, 500), rng.choice([-6.0, 6.0], 500), rng.uniform(0.5, 3, 500)]
    lidar = np.c_[np.r_[ground, walls], np.ones(3500)].astype(np.float32)
    m = config.trajectory
    return {
        "camera": rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
        "route": rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
        "lidar": lidar,
        "past_maps": np.full((m.num_frames - 1, m.map_height, m.map_width), pm.FREE, np.uint8),
        "v0": np.float32(5.0),
    }


def host_batch(config: CICTTrainConfig, batch: int, seed: int = 0) -> dict:
    """A training batch of the layout ``make_cict_train_step`` expects (uint8 images)."""
    rng = np.random.default_rng(seed)
    h, w = config.intention.image_height, config.intention.image_width
    m = config.trajectory
    n = 31
    t = np.broadcast_to(np.linspace(0, 3, n, dtype=np.float32), (batch, n))
    v0 = rng.uniform(2, 8, batch).astype(np.float32)
    positions = np.stack([v0[:, None] * t, np.zeros_like(t)], -1)
    maps = np.full((batch, m.num_frames, m.map_height, m.map_width), pm.FREE, np.uint8)
    maps[:, :, :40, :60] = 0
    intention = np.zeros((batch, h, w, 1), np.uint8)
    intention[:, h // 2:, w // 3: 2 * w // 3] = 255
    return {
        "camera": rng.integers(0, 256, (batch, h, w, 3), dtype=np.uint8),
        "route": rng.integers(0, 256, (batch, h, w, 3), dtype=np.uint8),
        "intention": intention,
        "maps": maps,
        "v0": v0,
        "times": np.ascontiguousarray(t),
        "positions": positions.astype(np.float32),
        "velocities": np.stack([np.broadcast_to(v0[:, None], t.shape), np.zeros_like(t)], -1),
        "accelerations": np.zeros((batch, n, 2), np.float32),
        "valid": np.ones((batch, n), bool),
    }


def bench_pipeline_plan(quick: bool) -> dict:
    """One plan at the paper's size in the default precision and in float32."""
    config = CICTTrainConfig()
    state = create_cict_state(config)
    params = CICTParams(state.gan.generator.params, state.trajectory.params)
    inputs = sensor_inputs(config)
    obstacles = planner.obstacles_from_lidar(inputs["lidar"])
    past = planner.past_frame_features(params, inputs["past_maps"], config)
    times = planner.DEFAULT_QUERY_TIMES
    repeats = 10 if quick else 50
    out = {}
    for precision, suffix in PRECISIONS:
        variant_config = planner.with_precision(config, precision)
        variant_params = params
        if precision != "float32":
            variant_params = CICTParams(inference_params(params.generator), params.trajectory)
        fn = jax.jit(planner.make_plan_fn(variant_config))
        args = (variant_params, inputs["camera"], inputs["route"], obstacles, past,
                inputs["v0"], times)
        wall, cpu = wall_and_cpu_seconds(lambda fn=fn, args=args: fn(*args), repeats=repeats)
        out[f"pipeline_plan{suffix}_ms"] = 1e3 * statistics.median(wall)
        out[f"pipeline_plan{suffix}_min_ms"] = 1e3 * min(wall)
        out[f"pipeline_plan{suffix}_cpu_ms"] = 1e3 * statistics.median(cpu)
    wall, _ = wall_and_cpu_seconds(
        lambda: planner.obstacles_from_lidar(inputs["lidar"]), repeats=repeats
    )
    out["pipeline_obstacle_raster_ms"] = 1e3 * statistics.median(wall)
    return out


def bench_combined_train_step(quick: bool) -> dict:
    """One combined step at batch 4 in both modes (jitted, state donated); staged also in
    float32."""
    repeats = 3 if quick else 5
    out = {}
    (default, _), (reference, f32) = PRECISIONS
    for mode, precision, suffix in (
        ("staged", default, ""), ("staged", reference, f32), ("end_to_end", default, "")
    ):
        config = config_lib.replace(CICTTrainConfig(), {"mode": mode, "batch_size": 4})
        config = planner.with_precision(config, precision)
        state = create_cict_state(config)
        batch = jax.device_put(host_batch(config, 4))
        step = jax.jit(combined.make_cict_train_step(config), donate_argnums=0)
        wall, cpu = train_step_seconds(step, state, batch, repeats=repeats)
        out[f"combined_train_step_{mode}{suffix}_s"] = wall
        out[f"combined_train_step_{mode}{suffix}_cpu_s"] = cpu
        del state, step
    out["combined_train_peak_rss_bytes"] = peak_rss_bytes()
    return out


BENCHMARKS = {
    "pipeline_plan": bench_pipeline_plan,
    "combined_train_step": bench_combined_train_step,
}
