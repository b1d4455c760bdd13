"""Benchmarks of the trajectory model at the paper configuration (B = 32, K = 10, 200 x 400):
``_f32`` keys with the encoder in float32, ``_bf16`` with bfloat16 matmul operands; the
unsuffixed keys repeat the figure of ``common.TRAJECTORY_DEFAULT_PRECISION``."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from cict_jax.benchmarks.common import (
    TRAJECTORY_DEFAULT_PRECISION,
    TRAJECTORY_PRECISIONS,
    block,
    median_seconds,
    peak_rss_bytes,
)
from cict_jax.config import TrajectoryConfig, TrajectoryTrainConfig
from cict_jax.models import trajectory_api as traj
from cict_jax.train.state import create_trajectory_state
from cict_jax.train.steps import make_trajectory_train_step

NUM_LABEL_TIMES = 31
PLAN_FRAMES = 11  # the reference planner encodes 11 frames per plan
PLAN_QUERIES = 33


def host_batch(batch: int, config: TrajectoryConfig, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    n = NUM_LABEL_TIMES
    shape = (batch, config.num_frames, config.map_height, config.map_width)
    return {
        "maps": rng.integers(0, 256, shape).astype(np.uint8),
        "v0": rng.uniform(0, 12, batch).astype(np.float32),
        "times": np.tile(np.linspace(0, 3, n, dtype=np.float32), (batch, 1)),
        "positions": rng.normal(size=(batch, n, 2)).astype(np.float32),
        "velocities": rng.normal(size=(batch, n, 2)).astype(np.float32),
        "accelerations": rng.normal(size=(batch, n, 2)).astype(np.float32),
        "valid": np.ones((batch, n), bool),
    }


def bench_train_step(quick: bool) -> dict:
    out = {}
    for precision, suffix in TRAJECTORY_PRECISIONS:
        base = TrajectoryTrainConfig()
        config = dataclasses.replace(
            base, model=dataclasses.replace(base.model, compute_dtype=precision)
        )
        state = create_trajectory_state(jax.random.key(0), config.model, config.optimizer)
        batch = jax.device_put(host_batch(config.batch_size, config.model))
        step = jax.jit(make_trajectory_train_step(config), donate_argnums=0)
        holder = {"state": state}

        def run(step=step, holder=holder, batch=batch):
            holder["state"], metrics = step(holder["state"], batch)
            block(metrics)

        seconds = median_seconds(run, repeats=3 if quick else 7, warmup=2)
        out[f"traj_train_step{suffix}_s"] = seconds
        out[f"traj_train_samples_per_s{suffix}"] = config.batch_size / seconds
        del state, holder
    _add_default_keys(out, ("traj_train_step{}_s", "traj_train_samples_per_s{}"))
    out["traj_train_peak_rss_bytes"] = peak_rss_bytes()
    return out


def _add_default_keys(out: dict, patterns: tuple[str, ...]) -> None:
    """The unsuffixed keys: the figures of the default precision, under their old names."""
    suffix = dict(TRAJECTORY_PRECISIONS)[TRAJECTORY_DEFAULT_PRECISION]
    for pattern in patterns:
        out[pattern.format("")] = out[pattern.format(suffix)]


def bench_plan(quick: bool) -> dict:
    """``plan_latency_ms``: encode 11 frames + 33 queries (orders 0-3);
    ``plan_latency_streaming_ms``: the CNN on one new frame, the GRU over the cached features
    and the same queries."""
    rng = np.random.default_rng(1)
    maps = jnp.asarray(rng.uniform(-1, 1, (1, PLAN_FRAMES, 200, 400)).astype(np.float32))
    v0 = jnp.asarray([5.0], jnp.float32)
    t = jnp.linspace(0.0, 3.0, PLAN_QUERIES)
    repeats = 10 if quick else 50
    out = {}
    for precision, suffix in TRAJECTORY_PRECISIONS:
        config = TrajectoryConfig(compute_dtype=precision)
        params = traj.init(jax.random.key(0), config)

        @jax.jit
        def plan(params, maps, v0, config=config):
            cond = traj.model(config).apply(
                {"params": params}, maps, v0, method=traj.TrajectoryModel.encode
            )[0]
            return traj.kinematics(params, cond, t, config, order=3)

        @jax.jit
        def plan_streaming(params, cache, frame, v0, config=config):
            new = traj.frame_features(params, frame, config)
            cache = jnp.concatenate([cache[:, 1:], new[None]], axis=1)
            cond = traj.encode_features(params, cache, v0, config)[0]
            return cache, traj.kinematics(params, cond, t, config, order=3)

        cache = jnp.zeros((1, PLAN_FRAMES, config.conv_features[-1]), jnp.float32)
        frame = maps[0, -1:]
        full = median_seconds(
            lambda plan=plan, params=params: block(plan(params, maps, v0)),
            repeats=repeats, warmup=2,
        )
        stream = median_seconds(
            lambda fn=plan_streaming, p=params, c=cache, f=frame: block(fn(p, c, f, v0)),
            repeats=repeats, warmup=2,
        )
        out[f"plan_latency{suffix}_ms"] = 1e3 * full
        out[f"plan_latency_streaming{suffix}_ms"] = 1e3 * stream
    _add_default_keys(out, ("plan_latency{}_ms", "plan_latency_streaming{}_ms"))
    return out


def bench_queries(quick: bool) -> dict:
    config = TrajectoryConfig()
    params = traj.init(jax.random.key(0), config)
    conds = jax.random.normal(jax.random.key(1), (64, config.condition_dim))
    t = jnp.broadcast_to(jnp.linspace(0.0, 3.0, 4096), (64, 4096))
    query = jax.jit(lambda p, c, s: traj.batch_kinematics(p, c, s, config, order=3))
    seconds = median_seconds(lambda: block(query(params, conds, t)), repeats=3 if quick else 10)
    return {"kinematics_queries_per_s": 64 * 4096 / seconds, "kinematics_batch_s": seconds}


BENCHMARKS = {
    "traj_train_step": bench_train_step,
    "plan_latency": bench_plan,
    "kinematics_queries": bench_queries,
}
