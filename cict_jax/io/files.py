"""Whole-file writes that are never seen half-written: the bytes go to a temporary file in the
target's directory, which is then renamed over the target (atomic on POSIX file systems)."""

from __future__ import annotations

import json
import os
import tempfile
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
