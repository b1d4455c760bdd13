"""Benchmarks of the driving-intention module at the paper's size (128 x 256, width 64).

Reference figures of the original PyTorch code on the same 2-core CPU class: 63.5 ms per
generator forward at batch 1, 2.08 s per GAN step at batch 4 and 12.9 s at batch 24.
Unsuffixed keys: G and D in ``common.DEFAULT_PRECISION``; ``_f32`` keys: float32.
"""

from __future__ import annotations

import dataclasses
import statistics

import jax
import numpy as np

from cict_jax.benchmarks.common import (
    PRECISIONS,
    peak_rss_bytes,
    train_step_seconds,
    wall_and_cpu_seconds,
)
from cict_jax.config import GANLossConfig, IntentionConfig
from cict_jax.pipeline import generator_model, inference_params
from cict_jax.train.gan import create_gan_state, gan_train_step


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
    """G(V, R) at batch 1 in eval mode (what planning runs), jitted: the default precision
    (bfloat16 operands on parameters cast once, as the planner runs it) and float32."""
    config = IntentionConfig()
    batch = jax.device_put(host_batch(1, config))
    model = generator_model(config)
    params = jax.jit(model.init)(jax.random.key(0), batch["camera"], batch["route"])
    repeats = 20 if quick else 100
    out = {}
    variants = []
    for precision, suffix in PRECISIONS:
        variant = generator_model(dataclasses.replace(config, compute_dtype=precision))
        cast = params if precision == "float32" else inference_params(params)
        variants.append((suffix, variant, cast))
    for suffix, variant, variant_params in variants:
        forward = jax.jit(lambda p, v, r, m=variant: m.apply(p, v, r))
        wall, cpu = wall_and_cpu_seconds(
            lambda f=forward, p=variant_params: f(p, batch["camera"], batch["route"]),
            repeats=repeats,
        )
        out[f"generator_forward{suffix}_ms"] = 1e3 * statistics.median(wall)
        out[f"generator_forward{suffix}_min_ms"] = 1e3 * min(wall)
        out[f"generator_forward{suffix}_cpu_ms"] = 1e3 * statistics.median(cpu)
    return out


def _gan_step_seconds(
    batch_size: int, loss: GANLossConfig, repeats: int, precision: str
) -> tuple[float, float]:
    """Median wall and process-CPU seconds of one jitted GAN step (state donated)."""
    config = IntentionConfig(loss=loss, compute_dtype=precision)
    state = create_gan_state(jax.random.key(0), config)
    batch = jax.device_put(host_batch(batch_size, config))
    step = jax.jit(gan_train_step, donate_argnums=0)
    return train_step_seconds(step, state, batch, repeats=repeats)


def bench_gan_train_step(quick: bool) -> dict:
    """One D + G update (jitted, state donated). Default loss: least squares with the paired
    and the unpaired route (G runs on 2 B inputs, D on 3 B); ``paired`` is the original's
    ``train_cGAN.py`` (G on B, D on 2 B)."""
    repeats = 3 if quick else 7
    (default, _), (reference, f32) = PRECISIONS
    cases = [
        ("", 4, GANLossConfig(), default),
        (f32, 4, GANLossConfig(), reference),
        ("_paired", 4, GANLossConfig(unpaired_route=False), default),
    ]
    if not quick:
        cases += [
            ("_b24", 24, GANLossConfig(), default),
            ("_paired_b24", 24, GANLossConfig(unpaired_route=False), default),
        ]
    out = {}
    for suffix, batch_size, loss, precision in cases:
        wall, cpu = _gan_step_seconds(
            batch_size, loss, repeats if batch_size < 24 else 3, precision
        )
        out[f"gan_train_step{suffix}_s"] = wall
        out[f"gan_train_step{suffix}_cpu_s"] = cpu
    out["gan_train_peak_rss_bytes"] = peak_rss_bytes()
    return out


BENCHMARKS = {
    "generator_forward": bench_generator_forward,
    "gan_train_step": bench_gan_train_step,
}
