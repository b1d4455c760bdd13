"""Whole-file writes that are never seen half-written: the bytes go to a temporary file in the
target's directory, which is then renamed over the target (atomic on POSIX file systems); text
reads whose decoding errors name the file; and checks of output directories that say what is
wrong with one (a file in its place, a read-only file system) before anything is written."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# Read once at import: os.umask can only be read by setting it, which would race with threads
# that create files meanwhile.
_UMASK = _read_umask()


def read_text(path: str | Path, error: type[Exception] = ValueError) -> str:
    """The UTF-8 text of ``path``.

    Raises:
      ``error`` (a ValueError subclass, e.g. a parser's format error): the file is not UTF-8
        text; the message names the file and the offending byte offset.
      OSError: the file cannot be read (its message names the file).
    """
    data = Path(path).read_bytes()
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise error(
            f"{path}: not a UTF-8 text file (byte {err.start}: {data[err.start:err.start + 1]!r}"
            "); expected the documented text format"
        ) from None


def check_output_dir(path: str | Path, what: str = "output directory") -> Path:
    """Checks that ``path`` is, or can be made, a writable directory, without creating it.

    Raises:
      NotADirectoryError: ``path`` or one of its parents is a file.
      PermissionError: the directory (or the nearest existing parent, where it would be made)
        is not writable: a read-only file system or missing permission.
    """
    path = Path(path)
    name = f"{what} {path}" if what else str(path)
    existing = path
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        where = "exists and" if existing == path else f"has {existing} in its path, which"
        raise NotADirectoryError(f"{name}: {where} is not a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        read_only = os.statvfs(existing).f_flag & os.ST_RDONLY
        reason = "on a read-only file system" if read_only else "no write permission"
        where = "" if existing == path else f" (its parent {existing} is not writable)"
        raise PermissionError(f"{name}: not writable, {reason}{where}")
    return path


def check_new_dir(path: str | Path, flag: str, verb: str) -> None:
    """Raises ValueError unless ``path`` is missing or an empty directory (the message names
    ``flag`` and what to ``verb`` into instead)."""
    path = Path(path)
    if path.exists() and (not path.is_dir() or any(path.iterdir())):
        raise ValueError(f"{flag} {path}: exists and is not empty; {verb} into a new (or empty) "
                         "directory")


def write_dir_atomically(
    path: str | Path, write: Callable[[Path], None], flag: str, verb: str
) -> None:
    """Runs ``write(directory)`` on a temporary directory beside ``path``, then renames it to
    ``path`` (an empty existing ``path`` is replaced; anything else is refused as in
    :func:`check_new_dir`); on error nothing is left."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # os.mkdir (not mkdtemp, which makes it private) gives the directory the umask's mode.
    tmp = path.parent / f".{path.name}.{verb}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        write(tmp)
        check_new_dir(path, flag, verb)
        if path.exists():
            path.rmdir()
        os.rename(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Writes ``data`` to ``path`` (creating its directory) via a temporary file and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        # mkstemp makes the file private (0600); give it the mode a plain open() would.
        os.chmod(tmp, 0o666 & ~_UMASK)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_text(path: str | Path, text: str) -> Path:
    """UTF-8 ``text`` to ``path``, atomically."""
    return write_bytes(path, text.encode("utf-8"))


def write_json(path: str | Path, value: Any) -> Path:
    """``value`` as indented JSON to ``path``, atomically."""
    return write_text(path, json.dumps(value, indent=2))


def write_png(path: str | Path, rgb: np.ndarray) -> Path:
    """An (H, W, 3) uint8 RGB image (or (H, W) grey) as PNG to ``path``, atomically."""
    import cv2

    image = np.asarray(rgb)
    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise ValueError(
            f"{path}: expected an (H, W, 3) or (H, W) uint8 image, got {image.dtype} {image.shape}"
        )
    bgr = image[..., ::-1] if image.ndim == 3 else image
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(bgr))
    if not ok:
        raise ValueError(f"{path}: OpenCV could not encode the image as PNG")
    return write_bytes(path, buf.tobytes())
