import os
import subprocess
import sys

import pytest

from cict_jax.io import locks


def test_a_second_holder_is_refused_with_the_holders_pid(tmp_path):
    with locks.exclusive(tmp_path / "w", "training workdir") as path:
        assert path.read_text().strip() == str(os.getpid())
        with pytest.raises(locks.DirectoryLockedError, match=rf"process {os.getpid()} .*\.lock"):
            with locks.exclusive(tmp_path / "w", "training workdir"):
                pass
        # Another process is refused too (flock is per open file, across processes).
        code = ("import sys; from cict_jax.io import locks\n"
                "try:\n    with locks.exclusive(sys.argv[1]): pass\n"
                "except locks.DirectoryLockedError as e:\n    print(e); sys.exit(3)\n")
        out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "w")],
                             capture_output=True, text=True, env={**os.environ})
        assert out.returncode == 3 and f"process {os.getpid()}" in out.stdout
    # Released at the end of the block.
    with locks.exclusive(tmp_path / "w"):
        pass


def test_the_lock_of_a_killed_process_is_taken_over(tmp_path):
    code = ("import os, sys; from cict_jax.io import locks\n"
            "with locks.exclusive(sys.argv[1]):\n    print(os.getpid(), flush=True)\n"
            "    os.kill(os.getpid(), 9)\n")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True,
                         text=True)
    assert out.returncode == -9
    dead = out.stdout.strip()
    assert (tmp_path / locks.LOCK_NAME).read_text().strip() == dead  # left behind
    with locks.exclusive(tmp_path) as path:
        assert path.read_text().strip() == str(os.getpid())


def test_a_file_in_place_of_the_directory_is_a_clear_error(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(NotADirectoryError, match="is not a directory"):
        with locks.exclusive(tmp_path / "f", "training workdir"):
            pass
