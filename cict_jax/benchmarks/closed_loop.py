"""Benchmarks of closed-loop driving (``cict drive``).

``closed_loop_steps_per_s``: world steps per second without perception (world at 20 Hz, the
expert driving, the runner's bookkeeping: collision, lane and route checks), NoCrash regular
traffic in a training town: the median of three timed runs of one episode (one run with
``quick``). Target >= 2000.
``drive_plan_batch_ms_n{1,8,32}``: one planning tick of the CICT policy for N cars (sensor
checks, LiDAR obstacle rasters, one batched call of G + potential map + trajectory model,
feature caches) at the ``small`` preset's size with G in bfloat16; the world's rendering is
not included. ``drive_observe_ms``: rendering one car's camera, LiDAR and route map.
``drive_real_time_factor_n{1,8}``: simulated seconds per wall second of whole episodes with
perception in the loop (render, plan at 10 Hz, track at 20 Hz, world at 20 Hz) for N cars
driven together; >= 1 is real time for one car, the target for 8 is >= 4 (aggregate). The
parameters are freshly initialised (the timing does not depend on their values; such a
policy soon leaves its route, so episodes are short and several are run).
"""

from __future__ import annotations

import statistics
import time

import jax

from cict_jax.closed_loop import episodes, policies
from cict_jax.sim import suites
from cict_jax.sim import town as town_lib
from cict_jax.sim import world as world_lib

_TRAIN_TOWNS = (100_000, 100_001)


def _small_policy(batch: int):
    from cict_jax.config import preset
    from cict_jax.models import trajectory_api as traj
    from cict_jax.pipeline import models

    config = preset("small")
    k1, k2 = jax.random.split(jax.random.key(0))
    params = models.CICTParams(
        generator=jax.jit(models.init_generator_params, static_argnums=1)(k1, config.intention),
        trajectory=jax.jit(traj.init, static_argnums=1)(k2, config.trajectory),
    )
    return policies.CICTPolicy(config, params, batch, precision="bfloat16")


def bench_closed_loop_steps(quick: bool) -> dict:
    specs = suites.episode_specs("nocrash", "train", 1, _TRAIN_TOWNS, tasks=("regular",),
                                 route_length=120.0 if quick else 350.0)
    town_config = town_lib.TownConfig()
    episodes.run_episodes(specs, policies.ExpertPolicy(), town_config=town_config, batch_size=1)
    rates = []
    for _ in range(1 if quick else 3):
        start = time.perf_counter()
        recs = episodes.run_episodes(specs, policies.ExpertPolicy(), town_config=town_config,
                                     batch_size=1)
        wall = time.perf_counter() - start
        rates.append(sum(round(r["time_s"] * 20.0) for r in recs) / wall)
    return {"closed_loop_steps_per_s": statistics.median(rates)}


def bench_plan_batch(quick: bool) -> dict:
    specs = suites.episode_specs("nocrash", "train", 1, _TRAIN_TOWNS, tasks=("regular",))
    state = suites.make_world(specs[0], town_lib.TownConfig())
    obs = world_lib.observe(state)
    start = time.perf_counter()
    for _ in range(3 if quick else 10):
        world_lib.observe(state)
    out = {"drive_observe_ms": 1000 * (time.perf_counter() - start) / (3 if quick else 10)}
    for n in (1, 8, 32):
        policy = _small_policy(n)
        observations = [obs] * n
        policy.plan(observations)  # compiles the first-plan variant
        policy.plan(observations)  # compiles the streaming variant
        times = []
        for _ in range(3 if quick else 10):
            begin = time.perf_counter()
            policy.plan(observations)
            times.append(time.perf_counter() - begin)
        out[f"drive_plan_batch_ms_n{n}"] = 1000 * statistics.median(times)
    return out


def bench_real_time_factor(quick: bool) -> dict:
    out = {}
    for n in (1, 8):
        specs = suites.episode_specs("nocrash", "train", max(n, 2), _TRAIN_TOWNS,
                                     tasks=("regular",))
        policy = _small_policy(n)
        episodes.run_episodes(specs[:n], policy, town_config=town_lib.TownConfig(),
                              batch_size=n)  # compiles
        start = time.perf_counter()
        recs = episodes.run_episodes(specs, policy, town_config=town_lib.TownConfig(),
                                     batch_size=n)
        wall = time.perf_counter() - start
        out[f"drive_real_time_factor_n{n}"] = sum(r["time_s"] for r in recs) / wall
        jax.clear_caches()
    return out


BENCHMARKS = {
    "closed_loop_steps": bench_closed_loop_steps,
    "drive_plan_batch": bench_plan_batch,
    "drive_real_time": bench_real_time_factor,
}
