"""`cict bench`: each module here defines ``BENCHMARKS``, a dict from a benchmark name to a
function ``fn(quick: bool) -> dict`` returning the JSON keys it measures. The bench command
merges them into one JSON object with the machine description.
"""

BENCHMARK_MODULES = (
    "cict_jax.benchmarks.trajectory",
    "cict_jax.benchmarks.sensors",
    "cict_jax.benchmarks.builders",
    "cict_jax.benchmarks.synthetic",
    "cict_jax.benchmarks.gan",
    "cict_jax.benchmarks.pipeline",
    "cict_jax.benchmarks.closed_loop",
    "cict_jax.benchmarks.dwa",
)
