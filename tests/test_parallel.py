"""Data parallelism: the GAN step sharded over the 4 fake CPU devices equals the one-device step,
and (slow) two processes joined by ``jax.distributed`` train together."""

import os
import socket
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cict_jax.config import IntentionConfig
from cict_jax.parallel import (
    batch_sharding,
    jit_sharded,
    make_data_mesh,
    replicate,
    shard_batch,
)
from cict_jax.train.gan import create_gan_state, gan_train_step

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# The full architecture at width 2 on 128 x 128 images: cheap, and every layer is exercised.
TINY = IntentionConfig(
    image_height=128, image_width=128, generator_features=2, discriminator_features=2
)


def _batch(batch_size, seed=0):
    rng = np.random.default_rng(seed)
    intention = -np.ones((batch_size, 128, 128, 1), np.float32)
    intention[:, 64:, 40:88] = 1.0
    return {
        "camera": rng.uniform(-1, 1, (batch_size, 128, 128, 3)).astype(np.float32),
        "route": rng.uniform(-1, 1, (batch_size, 128, 128, 3)).astype(np.float32),
        "intention": intention,
    }


def test_mesh_and_batch_sharding():
    mesh = make_data_mesh()
    assert mesh.axis_names == ("data",) and mesh.devices.size == jax.device_count() == 4
    batch = shard_batch(_batch(8), mesh)
    assert batch["camera"].shape == (8, 128, 128, 3)
    assert batch["camera"].sharding == batch_sharding(mesh)
    shard_shapes = {s.data.shape for s in batch["camera"].addressable_shards}
    assert shard_shapes == {(2, 128, 128, 3)}
    with pytest.raises(ValueError, match=r"\['camera'\].*divisible by this process's 4"):
        shard_batch(_batch(6), mesh)


def test_sharded_step_equals_single_device_step():
    state = jax.jit(lambda key: create_gan_state(key, TINY))(jax.random.key(0))
    batches = [_batch(4, seed) for seed in range(2)]

    single = jax.jit(gan_train_step)
    single_state = state
    single_metrics = []
    for batch in batches:
        single_state, metrics = single(single_state, jax.tree.map(jnp.asarray, batch))
        single_metrics.append(metrics)

    mesh = make_data_mesh()
    step = jit_sharded(gan_train_step, mesh)
    sharded_state = replicate(state, mesh)
    for batch, expected in zip(batches, single_metrics, strict=True):
        sharded_state, metrics = step(sharded_state, shard_batch(batch, mesh))
        for name in ("d_loss", "g_loss", "g_l1", "g_grad_norm", "d_grad_norm"):
            np.testing.assert_allclose(metrics[name], expected[name], rtol=1e-4, err_msg=name)

    params = sharded_state.generator.params["down1"]["kernel"]
    assert params.sharding.is_fully_replicated
    # Adam's moments hold the (clipped) gradients: equal to float tolerance.
    for name in ("generator", "discriminator"):
        moments = (getattr(sharded_state, name).opt_state, getattr(single_state, name).opt_state)
        for a, b in zip(*map(jax.tree.leaves, moments), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-6)
    # Parameters: Adam's first steps move each parameter by about lr * sign(gradient), so a
    # gradient entry within float noise of 0 can move by up to 2 lr per step either way; every
    # parameter is within that bound and almost all agree to 1e-5.
    lr = TINY.optimizer.learning_rate
    params = [
        jax.tree.leaves((s.generator.params, s.discriminator.params))
        for s in (sharded_state, single_state)
    ]
    close = total = 0
    for a, b in zip(*params, strict=True):
        diff = np.abs(np.asarray(a) - np.asarray(b))
        assert diff.max() <= 2 * lr * len(batches) + 1e-6
        close += int(np.sum(diff <= 1e-5))
        total += diff.size
    assert close >= 0.99 * total, (close, total)


WORKER = textwrap.dedent(
    """
    import sys
    import jax
    jax.config.update("jax_num_cpu_devices", 2)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    port, process_id = sys.argv[1], int(sys.argv[2])
    jax.distributed.initialize(coordinator_address=f"127.0.0.1:{port}", num_processes=2,
                               process_id=process_id)
    import numpy as np
    from cict_jax.config import IntentionConfig
    from cict_jax.parallel import jit_sharded, make_data_mesh, replicate, shard_batch
    from cict_jax.train.gan import create_gan_state, gan_train_step

    assert jax.process_count() == 2 and jax.device_count() == 4, jax.devices()
    config = IntentionConfig(image_height=128, image_width=128, generator_features=2,
                             discriminator_features=2)
    mesh = make_data_mesh()
    state = replicate(create_gan_state(jax.random.key(0), config), mesh)
    step = jit_sharded(gan_train_step, mesh)
    rng = np.random.default_rng(100 + process_id)  # each process its own examples
    for _ in range(2):
        local = {
            "camera": rng.uniform(-1, 1, (2, 128, 128, 3)).astype(np.float32),
            "route": rng.uniform(-1, 1, (2, 128, 128, 3)).astype(np.float32),
            "intention": np.where(rng.uniform(size=(2, 128, 128, 1)) > 0.5, 1.0, -1.0)
            .astype(np.float32),
        }
        state, metrics = step(state, shard_batch(local, mesh))
    kernel = state.generator.params["down1"]["kernel"].addressable_shards[0].data
    print("RESULT", int(state.step), float(metrics["g_loss"]), float(np.sum(kernel)), flush=True)
    jax.distributed.shutdown()
    """
)


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_two_process_distributed_training(tmp_path):
    """Two processes on localhost (2 CPU devices each, gloo collectives, coordinator on
    127.0.0.1) train two sharded GAN steps on a 4-device mesh, each feeding its own examples.
    Both must finish, agree on the (replicated) loss and parameters, and have taken 2 steps.
    Run with ``CICT_RUN_SLOW=1 python -m pytest tests/test_parallel.py -m slow``."""
    script = tmp_path / "worker.py"
    script.write_text(WORKER)
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["PYTHONPATH"] = REPO_ROOT + os.pathsep + env.get("PYTHONPATH", "")
    procs = [
        subprocess.Popen(
            [sys.executable, str(script), str(port), str(i)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for i in range(2)
    ]
    outputs = []
    try:
        for proc in procs:
            out, _ = proc.communicate(timeout=600)
            outputs.append(out)
            assert proc.returncode == 0, out
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
    results = [
        [line.split()[1:] for line in out.splitlines() if line.startswith("RESULT")][-1]
        for out in outputs
    ]
    assert results[0] == results[1], results
    steps, loss, _ = results[0]
    assert int(steps) == 2 and np.isfinite(float(loss))
