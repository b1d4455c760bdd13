"""Writes default_trajectory_fixture_<machine>.npz: parameters (SHA-256 per leaf) and outputs
of the trajectory model at fixed seeds, for the test that the model's default configuration
stays bit-identical as options are added (tests/models/test_trajectory_variants.py).

XLA:CPU compiles for the host's vector instructions, so float32 results differ in their last
bits between CPU families (AVX-512 and AVX2 round reductions differently); one file per
family, named by :func:`machine_tag`, holds that family's bits.

Run from the root of a checkout of the code to record:
``python /path/to/make_default_trajectory_fixture.py [OUT_DIR]``. The committed files were
written by the code of commit 146b556, before the input, encoder and branch options existed
(``x86_64-avx512f`` on an Intel Xeon, Sapphire Rapids; ``x86_64-avx2`` on an AMD EPYC
without AVX-512).
"""

from __future__ import annotations

import hashlib
import os
import sys

# The XLA flags the committed files were recorded under: the number of host devices changes
# how XLA:CPU splits some reductions, and the backend optimisation level (the default here; the
# suite turns it off) changes the rounding, so the test recomputes the bits under these.
RECORDED_XLA_FLAGS = "--xla_force_host_platform_device_count=4"
os.environ.setdefault("XLA_FLAGS", RECORDED_XLA_FLAGS)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.getcwd())

from cict_jax.config import TrajectoryConfig  # noqa: E402
from cict_jax.models import trajectory_api as traj  # noqa: E402

SIZES = dict(num_frames=2, map_height=128, map_width=128, conv_features=(4, 8, 16, 16),
             gru_layers=1, gru_hidden=16, head_hidden=(16, 16), basis_width=8,
             discrete_steps=6)
CASES = {"neural": {}, "discrete": {"head": "discrete"}}


def machine_tag() -> str:
    """The CPU family whose float32 bits a fixture holds: the architecture, plus ``avx512f``
    or ``avx2`` on x86_64 (from /proc/cpuinfo)."""
    import platform

    arch = platform.machine()
    if arch != "x86_64":
        return arch
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line.split(":", 1)[1].split() for line in f
                          if line.startswith("flags")), [])
    except OSError:
        return arch
    for isa in ("avx512f", "avx2"):
        if isa in flags:
            return f"{arch}-{isa}"
    return arch


def fixture_path(tag: str, directory: str | None = None) -> str:
    directory = directory or os.path.dirname(os.path.abspath(__file__))
    return os.path.join(directory, f"default_trajectory_fixture_{tag}.npz")


def leaf_hashes(params) -> dict[str, str]:
    flat = jax.tree_util.tree_flatten_with_path(params)[0]
    return {jax.tree_util.keystr(path): hashlib.sha256(np.asarray(x).tobytes()).hexdigest()
            for path, x in flat}


def case_outputs(name: str, overrides: dict) -> dict[str, np.ndarray]:
    config = TrajectoryConfig(**SIZES, **overrides)
    params = jax.jit(traj.init, static_argnums=1)(jax.random.key(7), config)
    rng = np.random.default_rng(3)
    maps = jnp.asarray(rng.uniform(-1, 1, (2, 2, 128, 128)), jnp.float32)
    v0 = jnp.asarray([1.5, 7.0], jnp.float32)
    t = jnp.broadcast_to(jnp.linspace(0.0, 3.0, 7), (2, 7))

    @jax.jit
    def run(params, maps, v0, t):
        cond = traj.encode(params, maps, v0, config)
        return cond, traj.batch_kinematics(params, cond, t, config, order=3)

    cond, kin = run(params, maps, v0, t)
    hashes = leaf_hashes(params)
    out = {f"{name}/condition": np.asarray(cond)}
    for field in ("position", "velocity", "acceleration", "jerk"):
        out[f"{name}/{field}"] = np.asarray(getattr(kin, field))
    out[f"{name}/param_paths"] = np.asarray(sorted(hashes))
    out[f"{name}/param_sha256"] = np.asarray([hashes[k] for k in sorted(hashes)])
    return out


def train_step_outputs() -> dict[str, np.ndarray]:
    """Loss and gradient of the HOS loss (the training step's) on a fixed batch."""
    from cict_jax.config import HOSLossConfig
    from cict_jax.pipeline.predict import batch_from_host
    from cict_jax.train.steps import make_trajectory_loss

    config = TrajectoryConfig(**SIZES)
    params = jax.jit(traj.init, static_argnums=1)(jax.random.key(7), config)
    rng = np.random.default_rng(5)
    times = np.broadcast_to(np.linspace(0.1, 3.0, 8, dtype=np.float32), (2, 8))
    host = {
        "maps": rng.integers(0, 256, (2, 2, 128, 128), dtype=np.uint8),
        "v0": np.asarray([2.0, 5.0], np.float32),
        "times": np.ascontiguousarray(times),
        "positions": rng.normal(size=(2, 8, 2)).astype(np.float32),
        "velocities": rng.normal(size=(2, 8, 2)).astype(np.float32),
        "accelerations": rng.normal(size=(2, 8, 2)).astype(np.float32),
        "valid": np.ones((2, 8), bool),
    }
    loss_fn = make_trajectory_loss(config, HOSLossConfig(), 4)
    grad_fn = jax.jit(lambda p, h: jax.value_and_grad(loss_fn, has_aux=True)(
        p, batch_from_host(h), jax.random.key(11), True))
    (loss, _), grads = grad_fn(params, host)
    hashes = leaf_hashes(grads)
    return {"train/loss": np.asarray(loss),
            "train/grad_paths": np.asarray(sorted(hashes)),
            "train/grad_sha256": np.asarray([hashes[k] for k in sorted(hashes)])}


def main() -> None:
    out = train_step_outputs()
    for name, overrides in CASES.items():
        out.update(case_outputs(name, overrides))
    out["machine"] = np.asarray(machine_tag())
    path = fixture_path(machine_tag(), sys.argv[1] if len(sys.argv) > 1 else None)
    tmp = path + ".tmp.npz"
    np.savez_compressed(tmp, **out)
    os.replace(tmp, path)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
