"""Parsers for the original CICT recording format (one folder per drive).

Layout of a drive folder ``N/`` (what the original's CARLA and vehicle recorders write):

  * ``state/pos.txt``: ``timestamp x y z pitch yaw roll`` a line (metres, degrees), or
    ``timestamp x y z`` when no attitude was recorded;
  * ``state/vel.txt``: ``timestamp vx vy vz`` (m/s, world frame);
  * ``state/acc.txt``: ``timestamp ax ay az`` (m/s^2, world frame);
  * ``img/T.png`` camera, ``nav/T.png`` route map, ``pm/T.png`` intention label in image
    coordinates, ``ipm/T.png`` potential map (bird's-eye), where ``T`` is the frame's
    timestamp in seconds as written in the state files.

Fields are separated by any whitespace (the recorders write tabs). Every parser raises
:class:`RecordingFormatError` naming the file and line; non-finite numbers are kept (the
builder's cleaning rules drop those frames and count them).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cict_jax.io import files

STATE_FIELDS = {
    "pos": ((3, 6), "timestamp x y z [pitch yaw roll]"),
    "vel": ((3,), "timestamp vx vy vz"),
    "acc": ((3,), "timestamp ax ay az"),
}
IMAGE_FOLDERS = ("img", "nav", "pm", "ipm")


class RecordingFormatError(ValueError):
    """A recording file does not have the documented layout (names file and line)."""


def read_state(path: str | Path, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """One of ``state/{pos,vel,acc}.txt``.

    Args:
      path: the file.
      kind: ``"pos"``, ``"vel"`` or ``"acc"`` (sets the expected number of values).
    Returns:
      times (N,) float64 seconds in file order, values (N, C) float64 (C = 3 or 6 for pos).
    Raises:
      RecordingFormatError: a line with another number of values than the file's first line
        or than the format allows, or a field that is not a number.
    """
    counts, layout = STATE_FIELDS[kind]
    path = Path(path)
    times, rows = [], []
    width = None
    text = files.read_text(path, RecordingFormatError)
    for lineno, line in enumerate(text.splitlines(), 1):
        fields = line.split()
        if not fields:
            continue
        n = len(fields) - 1
        if n not in counts or (width is not None and n != width):
            expected = width if width is not None else " or ".join(str(c) for c in counts)
            raise RecordingFormatError(
                f"{path}:{lineno}: expected {layout} ({expected} values after the timestamp), "
                f"got {n}"
            )
        width = n
        try:
            times.append(float(fields[0]))
            rows.append([float(v) for v in fields[1:]])
        except ValueError as err:
            raise RecordingFormatError(
                f"{path}:{lineno}: expected numbers ({layout}): {err}"
            ) from err
    if not rows:
        raise RecordingFormatError(f"{path}: no records (expected lines of {layout})")
    return np.array(times), np.array(rows)


def frame_files(folder: str | Path) -> dict[float, Path]:
    """``{timestamp: path}`` of the ``*.png`` files of an image folder (name = timestamp).

    Raises:
      RecordingFormatError: a PNG whose name is not a number, or two names with one time.
    """
    out: dict[float, Path] = {}
    folder = Path(folder)
    if not folder.is_dir():
        return out
    for path in sorted(folder.glob("*.png")):
        try:
            stamp = float(path.stem)
        except ValueError as err:
            raise RecordingFormatError(
                f"{path}: expected the file name to be the frame's timestamp in seconds"
            ) from err
        if stamp in out:
            raise RecordingFormatError(f"{path} and {out[stamp]} have the same timestamp")
        out[stamp] = path
    return out


def match_times(query: np.ndarray, reference: np.ndarray, tolerance: float) -> np.ndarray:
    """Index of the nearest ``reference`` time (sorted, (R,)) for each ``query`` time (Q,),
    or -1 where none lies within ``tolerance`` seconds."""
    query = np.asarray(query, np.float64)
    reference = np.asarray(reference, np.float64)
    if len(reference) == 0:
        return np.full(len(query), -1)
    right = np.clip(np.searchsorted(reference, query), 0, len(reference) - 1)
    left = np.clip(right - 1, 0, len(reference) - 1)
    nearest = np.where(
        np.abs(reference[left] - query) <= np.abs(reference[right] - query), left, right
    )
    return np.where(np.abs(reference[nearest] - query) <= tolerance, nearest, -1)


def covered_times(
    query: np.ndarray, reference: np.ndarray, max_gap: float, tolerance: float
) -> np.ndarray:
    """Which ``query`` times (Q,) the sorted ``reference`` record times (R,) cover: within
    ``tolerance`` seconds of a record, or between two consecutive records at most
    ``max_gap`` seconds apart (where interpolating between them is sound). (Q,) bool."""
    query = np.asarray(query, np.float64)
    reference = np.asarray(reference, np.float64)
    if len(reference) == 0:
        return np.zeros(len(query), bool)
    right = np.searchsorted(reference, query)
    r = np.clip(right, 1, max(len(reference) - 1, 1))
    bracketed = (right > 0) & (right < len(reference))
    if len(reference) > 1:
        bracketed &= reference[r] - reference[r - 1] <= max_gap
    return bracketed | (match_times(query, reference, tolerance) >= 0)
