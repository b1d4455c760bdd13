import errno
import shutil
import subprocess

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cict_jax.io import checkpoints


def state(value):
    return {"w": jnp.full((3, 2), value), "step": jnp.asarray(int(value))}


def test_save_restore_and_max_to_keep(tmp_path):
    with checkpoints.create_manager(tmp_path, max_to_keep=2) as m:
        for step in (1, 2, 3):
            checkpoints.save(m, step, state(step), {"lr": 0.1}, {"model": "x"})
    assert checkpoints.latest_step(tmp_path) == 3
    assert sorted(
        p.name for p in checkpoints.checkpoint_dir(tmp_path).iterdir() if p.name.isdigit()
    ) == ["2", "3"]
    step, restored = checkpoints.restore(tmp_path, state(0))
    assert step == 3
    np.testing.assert_array_equal(restored["w"], np.full((3, 2), 3.0))
    assert checkpoints.read_json_items(tmp_path)[1:] == ({"lr": 0.1}, {"model": "x"})


def test_missing_and_corrupt_checkpoints_raise_clear_errors(tmp_path):
    with pytest.raises(checkpoints.CheckpointError, match="no checkpoints"):
        checkpoints.restore(tmp_path / "nothing", state(0))
    with checkpoints.create_manager(tmp_path) as m:
        checkpoints.save(m, 5, state(5.0), {}, {"model": "x"})
    with pytest.raises(checkpoints.CheckpointError, match="step 7 not found"):
        checkpoints.restore(tmp_path, state(0), step=7)
    with pytest.raises(checkpoints.CheckpointError, match="another model"):
        checkpoints.restore(tmp_path, {"w": jnp.zeros((4, 4)), "step": jnp.asarray(0)})
    shutil.rmtree(checkpoints.checkpoint_dir(tmp_path) / "5" / "state" / "d")
    with pytest.raises(checkpoints.CheckpointError, match="corrupt"):
        checkpoints.restore(tmp_path, state(0))
    (checkpoints.checkpoint_dir(tmp_path) / "5" / "config" / "metadata").write_text("{not json")
    with pytest.raises(checkpoints.CheckpointError, match="corrupt"):
        checkpoints.read_json_items(tmp_path)
    # Bytes that are not UTF-8 (a flipped bit) name the checkpoint too.
    (checkpoints.checkpoint_dir(tmp_path) / "5" / "config" / "metadata").write_bytes(b"{\xff}")
    with pytest.raises(checkpoints.CheckpointError, match=r"checkpoints/5: cannot read"):
        checkpoints.read_json_items(tmp_path)


def test_a_failed_save_leaves_the_previous_checkpoint_intact(tmp_path):
    with checkpoints.create_manager(tmp_path) as m:
        checkpoints.save(m, 1, state(1.0), {}, {"model": "x"})
        with pytest.raises(ValueError):
            checkpoints.save(m, 2, {"w": object()}, {}, {"model": "x"})
    assert checkpoints.latest_step(tmp_path) == 1
    step, restored = checkpoints.restore(tmp_path, state(0))
    assert step == 1 and float(restored["w"][0, 0]) == 1.0


def test_a_full_disk_is_one_clear_error_and_no_traceback(tmp_path, capfd):
    disk = tmp_path / "disk"
    disk.mkdir()
    mount = ["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(disk)]
    if subprocess.run(mount, capture_output=True).returncode:
        pytest.skip("cannot mount a small tmpfs here (needs root)")
    try:
        with checkpoints.create_manager(disk) as m:
            checkpoints.save(m, 1, state(1.0), {}, {"model": "x"})
            capfd.readouterr()
            noise = np.random.default_rng(0).random((512, 1024), np.float32)
            big = {"w": jnp.asarray(noise), "step": jnp.asarray(2)}  # 2 MB, incompressible
            with pytest.raises(OSError, match="checkpoint 2 in .*: no space left") as err:
                checkpoints.save(m, 2, big, {}, {"model": "x"})
            assert err.value.errno == errno.ENOSPC
        out = capfd.readouterr()
        # orbax's writer threads and tensorstore's callbacks print nothing of their own.
        assert "Traceback" not in out.err + out.out and "ERROR" not in out.err
        assert checkpoints.latest_step(disk) == 1
    finally:
        subprocess.run(["umount", str(disk)], check=True)


def test_restore_subtree_reads_only_the_named_part(tmp_path):
    """Inference loads the weights alone, from host (NumPy) or device state, and a subtree of
    another shape is a CheckpointError."""
    weights = {"w": np.arange(6.0, dtype=np.float32).reshape(2, 3)}
    state = {"model": {"params": weights, "opt": np.ones(3, np.float32)},
             "other": {"params": np.zeros(2, np.float32)}}
    for step, saved in ((1, state), (2, jax.device_put(state))):
        manager = checkpoints.create_manager(tmp_path)
        checkpoints.save(manager, step, saved, {}, {})
        manager.close()
        abstract = {"model": {"params": {"w": jax.ShapeDtypeStruct((2, 3), np.float32)}}}
        got_step, restored = checkpoints.restore_subtree(tmp_path, abstract, step)
        assert got_step == step and set(restored) == {"model"}
        assert set(restored["model"]) == {"params"}
        np.testing.assert_array_equal(np.asarray(restored["model"]["params"]["w"]), weights["w"])
    wrong = {"model": {"params": {"w": jax.ShapeDtypeStruct((3, 3), np.float32)}}}
    with pytest.raises(checkpoints.CheckpointError, match="cannot restore"):
        checkpoints.restore_subtree(tmp_path, wrong, 1)
