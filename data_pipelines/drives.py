"""Cleaning rules for recorded drives, shared by the real-data builders, and the build summary.

Real recordings have glitches. :func:`clean_drive` applies these rules, in this order, and
reports what each removed, so that every build can print what it dropped and why:

1. a frame whose time or pose is not finite is dropped (``non-finite pose``);
2. a frame whose time is not later than the last kept frame is dropped: equal time
   ``duplicate timestamp``, earlier time ``timestamp out of order`` (the recorder's clock is
   trusted over the file order: frames are never reordered);
3. a gap longer than ``max_gap`` seconds between kept frames splits the drive (``gap``);
4. a jump between kept frames faster than ``max_speed`` m/s (a GPS jump, or a pose reset)
   splits the drive (``position jump``);
5. a piece shorter than ``min_frames`` frames is dropped (``piece shorter than N frames``).

Each remaining piece is labelled as a drive of its own: labels and past maps never cross a
gap or a jump.
"""

from __future__ import annotations

import collections
import dataclasses

import numpy as np

DEFAULT_MAX_GAP = 0.5  # seconds: five missing frames at 10 Hz
DEFAULT_MAX_SPEED = 70.0  # m/s, 250 km/h: faster between two frames is not driving


@dataclasses.dataclass
class CleanDrive:
    """Result of :func:`clean_drive`.

    Attributes:
      pieces: index arrays into the input frames, one per continuous piece, in time order.
      dropped: reason -> number of frames dropped.
      splits: reason -> number of places the drive was split.
    """

    pieces: list[np.ndarray]
    dropped: collections.Counter
    splits: collections.Counter


def clean_drive(
    times: np.ndarray,
    xy: np.ndarray,
    *,
    yaw: np.ndarray | None = None,
    max_gap: float = DEFAULT_MAX_GAP,
    max_speed: float = DEFAULT_MAX_SPEED,
    min_frames: int = 2,
) -> CleanDrive:
    """Applies the module's rules to one drive.

    Args:
      times: (T,) seconds, in file order.
      xy: (T, 2) metres.
      yaw: optional (T,) radians (non-finite values drop the frame too).
      max_gap: seconds; longer gaps split the drive.
      max_speed: m/s; faster jumps between consecutive kept frames split the drive.
      min_frames: shortest piece kept.
    Returns:
      :class:`CleanDrive`.
    """
    times = np.asarray(times, dtype=np.float64)
    xy = np.asarray(xy, dtype=np.float64)
    if times.ndim != 1 or xy.shape != (len(times), 2):
        raise ValueError(f"expected times (T,) and xy (T, 2), got {times.shape}, {xy.shape}")
    finite = np.isfinite(times) & np.all(np.isfinite(xy), axis=-1)
    if yaw is not None:
        finite &= np.isfinite(np.asarray(yaw, dtype=np.float64))
    dropped: collections.Counter = collections.Counter()
    splits: collections.Counter = collections.Counter()
    dropped["non-finite pose"] += int(np.sum(~finite))

    pieces: list[list[int]] = []
    current: list[int] = []
    last_time = -np.inf
    for i in np.nonzero(finite)[0]:
        t = times[i]
        if t <= last_time:
            dropped["duplicate timestamp" if t == last_time else "timestamp out of order"] += 1
            continue
        if current:
            j = current[-1]
            dt = t - times[j]
            reason = None
            if dt > max_gap:
                reason = "gap"
            elif np.linalg.norm(xy[i] - xy[j]) / dt > max_speed:
                reason = "position jump"
            if reason:
                splits[reason] += 1
                pieces.append(current)
                current = []
        current.append(int(i))
        last_time = t
    if current:
        pieces.append(current)
    kept = []
    for piece in pieces:
        if len(piece) < min_frames:
            dropped[f"piece shorter than {min_frames} frames"] += len(piece)
        else:
            kept.append(np.asarray(piece, dtype=np.int64))
    return CleanDrive(pieces=kept, dropped=+dropped, splits=+splits)


@dataclasses.dataclass
class BuildSummary:
    """Counts of one split's build, printed at its end."""

    split: str
    drives: int = 0
    pieces: int = 0
    frames_read: int = 0
    examples: int = 0
    relabelled: int = 0
    dropped: collections.Counter = dataclasses.field(default_factory=collections.Counter)
    splits: collections.Counter = dataclasses.field(default_factory=collections.Counter)

    def add_clean(self, clean: CleanDrive, prefix: str = "") -> None:
        self.pieces += len(clean.pieces)
        self.dropped.update({prefix + k: v for k, v in clean.dropped.items()})
        self.splits.update({prefix + k: v for k, v in clean.splits.items()})

    def drop(self, reason: str, count: int = 1) -> None:
        self.dropped[reason] += count

    def finish(self) -> None:
        """Prints the report; raises if the split got no example (tfds cannot write an empty
        split, and its own message does not say why)."""
        print(self.report(), flush=True)
        if self.examples == 0:
            raise ValueError(
                f"split {self.split!r} has no examples: {self.report()}. Each example needs "
                "K past frames and the minimum future of one continuous drive piece; use "
                "longer drives or a config with fewer splits (e.g. all_train)."
            )

    def report(self) -> str:
        """One human-readable paragraph: frames, drives, dropped (why), splits (why)."""
        dropped = sum(self.dropped.values())
        text = (
            f"[{self.split}] {self.examples} examples from {self.frames_read} frames of "
            f"{self.drives} drives ({self.pieces} continuous pieces); {self.relabelled} "
            f"relabelled (causal stop); dropped {dropped} frames"
        )
        if dropped:
            text += " (" + ", ".join(f"{k}: {v}" for k, v in sorted(self.dropped.items())) + ")"
        if self.splits:
            text += "; split at " + ", ".join(f"{k}: {v}" for k, v in sorted(self.splits.items()))
        return text


def check_blocks(blocks: tuple[tuple[str, float], ...]) -> None:
    """Raises ValueError unless the (split, fraction) time blocks of a drive sum to 1."""
    if abs(sum(f for _, f in blocks) - 1.0) > 1e-9:
        raise ValueError(f"blocks: fractions must sum to 1, got {blocks}")


def block_span(blocks: tuple[tuple[str, float], ...], split: str) -> tuple[float, float]:
    """(start, fraction) of a drive's duration that the time block of ``split`` covers."""
    start = 0.0
    for name, fraction in blocks:
        if name == split:
            return start, fraction
        start += fraction
    raise ValueError(f"split {split!r} is not one of the blocks {[n for n, _ in blocks]}")
