"""Exclusive locks on output directories, so that two processes never write one workdir.

    with locks.exclusive(workdir, "training workdir"):
        ...  # train, write checkpoints and logs

The lock is an advisory ``fcntl.flock`` on ``DIR/.lock``, which holds the owner's PID. The
kernel releases it when the owning process exits or is killed, so a lock file left behind by a
killed run is taken over by the next one without any clean-up (its stale PID is overwritten).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

LOCK_NAME = ".lock"


class DirectoryLockedError(ValueError):
    """Another live process holds the directory's lock."""


def _holder(path: Path) -> str:
    try:
        text = path.read_text().strip()
    except OSError:
        return "unknown"
    return text if text.isdigit() else "unknown"


@contextlib.contextmanager
def exclusive(directory: str | Path, what: str = "directory") -> Iterator[Path]:
    """Holds the exclusive lock of ``directory`` (created if missing) for the ``with`` block.

    Raises:
      DirectoryLockedError: another process holds it; the message names the holder's PID and
        the lock file.
    """
    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise NotADirectoryError(f"{what} {directory}: exists and is not a directory")
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / LOCK_NAME
    handle = open(path, "a+")  # noqa: SIM115 (held open for the block: the lock lives with it)
    try:
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise DirectoryLockedError(
                f"{what} {directory} is in use by process {_holder(path)} (lock {path}); wait "
                "for it to finish or use another directory"
            ) from None
        handle.seek(0)
        handle.truncate()
        handle.write(f"{os.getpid()}\n")
        handle.flush()
        yield path
    finally:
        handle.close()  # releases the lock
