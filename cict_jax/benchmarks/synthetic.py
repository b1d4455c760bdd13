"""Benchmarks of the synthetic driving data: examples generated per second in one process
(simulate + render camera and LiDAR + intention and potential maps + labels + PNG/JPEG encode +
tfds feature encoding; one 'regular' density drive, best of 3 runs) and, unless quick, the
wall time of building ``synthetic_driving/small`` (2 worker processes) and its size on disk.
"""

from __future__ import annotations

import dataclasses
import shutil
import tempfile
import time
from pathlib import Path

from cict_jax.benchmarks.common import peak_rss_bytes


def bench_frames_per_s(quick: bool) -> dict:
    from data_pipelines import build
    from data_pipelines.synthetic_driving import synthetic_driving_dataset_builder as sd

    tmp = tempfile.mkdtemp(prefix="cict_bench_synthetic_")
    try:
        builder = build.get_builder("synthetic_driving/small", tmp)
        features = builder.info.features
        base = builder.builder_config
        cfg = dataclasses.replace(
            base, examples_per_drive=40 if quick else 200, densities=(("regular", 1.0),)
        )
        town_seed = sd.split_town_seeds("train", 1)[0]
        task = sd.DriveTask("train", town_seed, 0, cfg)
        start = time.perf_counter()
        sd._town(town_seed, cfg.town)
        town_s = time.perf_counter() - start
        rates, cpu_rates = [], []
        for _ in range(1 if quick else 3):
            start, cpu_start = time.perf_counter(), time.process_time()
            n = 0
            for _, example in sd.drive_examples(task):
                features.encode_example(example)
                n += 1
            rates.append(n / (time.perf_counter() - start))
            cpu_rates.append(n / (time.process_time() - cpu_start))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {
        "synthetic_frames_per_s": max(rates),
        # Per CPU-second of this process: less sensitive to other load on a shared machine.
        "synthetic_frames_per_cpu_s": max(cpu_rates),
        "synthetic_frames_measured": n,
        "synthetic_town_generation_s": town_s,
        "synthetic_peak_rss_bytes": peak_rss_bytes(),
    }


def bench_small_build(quick: bool) -> dict:
    if quick:
        return {}
    from data_pipelines import build

    tmp = tempfile.mkdtemp(prefix="cict_bench_synthetic_small_")
    try:
        start = time.perf_counter()
        builder = build.build("synthetic_driving/small", tmp)
        seconds = time.perf_counter() - start
        examples = sum(info.num_examples for info in builder.info.splits.values())
        size = sum(f.stat().st_size for f in Path(tmp).rglob("*") if f.is_file())
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {
        "synthetic_small_build_s": seconds,
        "synthetic_small_examples": examples,
        "synthetic_small_bytes_on_disk": size,
    }


BENCHMARKS = {
    "synthetic_frames_per_s": bench_frames_per_s,
    "synthetic_small_build_s": bench_small_build,
}
