"""Benchmarks of the driving-intention module at the paper's size (128 x 256, width 64).

Reference figures of the original PyTorch code on the same 2-core CPU class: 63.5 ms per
generator forward at batch 1, 2.08 s per GAN step at batch 4 and 12.9 s at batch 24.
"""

from __future__ import annotations

import statistics
import time

import jax
import numpy as np

from cict_jax.benchmarks.common import block, median_seconds, peak_rss_bytes
from cict_jax.config import GANLossConfig, IntentionConfig
from cict_jax.train.gan import create_gan_state, gan_train_step, generator_model


def host_batch(batch: int, config: IntentionConfig, seed: int = 0) -> dict[str, np.ndarray]:
    """Random camera and route images and a binary intention mask, float32 in [-1, 1]."""
    rng = np.random.default_rng(seed)
    shape = (batch, config.image_height, config.image_width)
    return {
        "camera": rng.uniform(-1, 1, (*shape, 3)).astype(np.float32),
        "route": rng.uniform(-1, 1, (*shape, 3)).astype(np.float32),
        "intention": np.where(rng.uniform(size=(*shape, 1)) > 0.8, 1.0, -1.0).astype(np.float32),
    }


def bench_generator_forward(quick: bool) -> dict:
    """G(V, R) at batch 1 in eval mode (what planning runs), jitted."""
    config = IntentionConfig()
    model = generator_model(config)
    batch = jax.device_put(host_batch(1, config))
    params = jax.jit(model.init)(jax.random.key(0), batch["camera"], batch["route"])
    forward = jax.jit(lambda p, v, r: model.apply(p, v, r))
    times = []
    block(forward(params, batch["camera"], batch["route"]))
    for _ in range(20 if quick else 100):
        start = time.perf_counter()
        block(forward(params, batch["camera"], batch["route"]))
        times.append(time.perf_counter() - start)
    return {
        "generator_forward_ms": 1e3 * statistics.median(times),
        "generator_forward_min_ms": 1e3 * min(times),
    }


def _train_step_seconds(batch_size: int, loss: GANLossConfig, repeats: int) -> float:
    config = IntentionConfig(loss=loss)
    holder = {"state": create_gan_state(jax.random.key(0), config)}
    batch = jax.device_put(host_batch(batch_size, config))
    step = jax.jit(gan_train_step, donate_argnums=0)

    def run():
        holder["state"], metrics = step(holder["state"], batch)
        block(metrics)

    return median_seconds(run, repeats=repeats, warmup=2)


def bench_gan_train_step(quick: bool) -> dict:
    """One D + G update (jitted, state donated). Default loss: least squares with the paired
    and the unpaired route (G runs on 2 B inputs, D on 3 B); ``paired`` is the original's
    ``train_cGAN.py`` (G on B, D on 2 B)."""
    repeats = 3 if quick else 7
    paper = GANLossConfig()
    paired = GANLossConfig(unpaired_route=False)
    out = {
        "gan_train_step_s": _train_step_seconds(4, paper, repeats),
        "gan_train_step_paired_s": _train_step_seconds(4, paired, repeats),
    }
    if not quick:
        out["gan_train_step_b24_s"] = _train_step_seconds(24, paper, 3)
        out["gan_train_step_paired_b24_s"] = _train_step_seconds(24, paired, 3)
    out["gan_train_peak_rss_bytes"] = peak_rss_bytes()
    return out


BENCHMARKS = {
    "generator_forward": bench_generator_forward,
    "gan_train_step": bench_gan_train_step,
}

if __name__ == "__main__":  # python -m cict_jax.benchmarks.gan [--quick]
    import json
    import sys

    quick = "--quick" in sys.argv
    results = {}
    for fn in BENCHMARKS.values():
        results.update(fn(quick))
    print(json.dumps(results, indent=2))
