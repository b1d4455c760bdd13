"""Benchmarks of the CI+DWA planner (``cict_jax.baselines.dwa``) at the default config
(11 speeds x 21 yaw rates, 61 points per arc) on 200 x 400 potential maps with a road, a lane
of intention and a few obstacles: ``dwa_plan_ms``, one map (the distance transform, the arc
lookups and the choice); ``dwa_plan_batch32_ms``, 32 maps in one vmapped call."""

from __future__ import annotations

import numpy as np

from cict_jax import potential_map as pm
from cict_jax.baselines import dwa
from cict_jax.benchmarks.common import block, median_seconds


def example_maps(batch: int, seed: int = 0) -> np.ndarray:
    """(batch, 200, 400) uint8 maps: a curving intention lane, road edges and parked cars."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 30.0, 121)
    maps = []
    for _ in range(batch):
        curvature = rng.uniform(-0.04, 0.04)
        path = np.stack([t, 0.5 * curvature * t**2], -1)
        boxes = [[12.5, side * 6.0, 0.0, 25.0, 0.5] for side in (-1, 1)]
        boxes += [[rng.uniform(5, 24), rng.uniform(-5, 5), 0.0, 4.5, 1.9] for _ in range(3)]
        maps.append(pm.render_potential_map(path, np.array(boxes)))
    return np.stack(maps)


def bench_dwa_plan(quick: bool) -> dict:
    config = dwa.DWAConfig()
    maps = example_maps(32)
    v0 = np.random.default_rng(1).uniform(2.0, 9.0, 32).astype(np.float32)
    repeats = 10 if quick else 50
    one = median_seconds(lambda: block(dwa.plan(maps[0], v0[0], config)), repeats=repeats,
                         warmup=2)
    many = median_seconds(lambda: block(dwa.plan_batch(maps, v0, config)),
                          repeats=max(3, repeats // 5), warmup=2)
    return {"dwa_plan_ms": 1e3 * one, "dwa_plan_batch32_ms": 1e3 * many}


BENCHMARKS = {"dwa_plan": bench_dwa_plan}
