"""Timing helpers shared by the benchmarks (impure: clocks and process state)."""

from __future__ import annotations

import os
import platform
import resource
import statistics
import time
from collections.abc import Callable
from typing import Any

import jax

# The precisions the unsuffixed keys of `cict bench` report: G and D with bfloat16 matmul
# operands and float32 accumulation (what planning runs by default), the trajectory encoder in
# float32 (bfloat16 was not faster for it). Each unsuffixed key has a float32 twin with the
# suffix ``_f32`` measured in the same process; the trajectory benchmarks add ``_bf16``.
DEFAULT_PRECISION = "bfloat16"
TRAJECTORY_DEFAULT_PRECISION = "float32"
PRECISIONS = ((DEFAULT_PRECISION, ""), ("float32", "_f32"))
TRAJECTORY_PRECISIONS = (("float32", "_f32"), ("bfloat16", "_bf16"))


def block(tree: Any) -> Any:
    """Waits until every array of ``tree`` is computed."""
    return jax.block_until_ready(tree)


def median_seconds(fn: Callable[[], Any], *, repeats: int, warmup: int = 1) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls after ``warmup`` calls (which
    include compilation). ``fn`` must block on its result (see :func:`block`)."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def wall_and_cpu_seconds(
    fn: Callable[[], Any], *, repeats: int, warmup: int = 1
) -> tuple[list[float], list[float]]:
    """Wall and process-CPU seconds of each of ``repeats`` blocked calls of ``fn()`` after
    ``warmup`` calls (which include compilation). CPU time counts the work of every thread: on a
    CPU shared with other jobs it varies far less than wall time, and CPU / cores is the wall
    time the machine would give when idle."""
    for _ in range(warmup):
        block(fn())
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        block(fn())
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return wall, cpu


def train_step_seconds(
    step: Callable, state: Any, batch: Any, *, repeats: int
) -> tuple[float, float]:
    """Median wall and process-CPU seconds of ``state, metrics = step(state, batch)`` (a jitted
    step that donates its state), after compilation and one more warm-up step."""
    holder = [state]

    def run():
        holder[0], metrics = step(holder[0], batch)
        return metrics

    wall, cpu = wall_and_cpu_seconds(run, repeats=repeats, warmup=2)
    return statistics.median(wall), statistics.median(cpu)


def peak_rss_bytes() -> int:
    """Peak resident set size of this process so far, bytes (Linux reports KiB)."""
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def machine() -> dict[str, Any]:
    """What the numbers were measured on."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
    }
