"""Metric writers: JSON lines (always; what notebooks read) and TensorBoard events
(tensorboardX, no TensorFlow): scalars, and images such as the training loop's sample panels
(tensorboardX encodes them as PNG with Pillow)."""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from cict_jax.io import files


class MetricWriter(Protocol):
    def write_scalars(self, step: int, scalars: dict[str, float]) -> None: ...
    def write_images(self, step: int, images: dict[str, np.ndarray]) -> None: ...
    def flush(self) -> None: ...
    def close(self) -> None: ...


def _clean(scalars: dict[str, Any]) -> dict[str, float]:
    out = {}
    for k, v in scalars.items():
        v = float(v)
        out[k] = v if math.isfinite(v) else None
    return out


def check_rgb_image(image: Any, tag: str) -> np.ndarray:
    """``image`` as an (H, W, 3) uint8 array, or a ValueError naming ``tag``."""
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(
            f"image {tag!r}: expected an (H, W, 3) uint8 RGB array, got {image.shape} "
            f"{image.dtype}"
        )
    return image


class JsonlWriter:
    """Appends ``{"step": s, "split": ..., name: value, ...}`` lines to ``path``."""

    def __init__(self, path: str | Path, split: str = "train"):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.split = split
        self._file = open(self.path, "a")

    def write_scalars(self, step: int, scalars: dict[str, float]) -> None:
        record = {"step": int(step), "split": self.split, **_clean(scalars)}
        self._file.write(json.dumps(record) + "\n")

    def write_images(self, step: int, images: dict[str, np.ndarray]) -> None:
        """Images have no JSON form: the training loop writes them as PNG files beside."""

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def drop_records_after(path: str | Path, step: int) -> int:
    """Rewrites the metrics JSONL ``path`` without the records of steps after ``step`` (those
    of a run killed after its last checkpoint, which the resumed run logs again) and without
    a last line cut short by the kill (no newline); other lines are kept as they are. The new
    file replaces the old one atomically. Returns the number of lines dropped (0 when
    ``path`` does not exist)."""
    path = Path(path)
    if not path.exists():
        return 0
    lines = path.read_text().splitlines(keepends=True)
    kept = []
    for line in lines:
        if not line.endswith("\n"):
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            kept.append(line)
            continue
        if not (isinstance(record, dict) and isinstance(record.get("step"), int)
                and record["step"] > step):
            kept.append(line)
    if len(kept) != len(lines):
        files.write_text(path, "".join(kept))
    return len(lines) - len(kept)


class TensorBoardWriter:
    """Scalars as TensorBoard events under ``logdir/<split>``. With ``purge_step``, the new
    event file starts with a purge marker: TensorBoard hides the events of earlier files at
    that step and later (a resumed run's steps after its checkpoint are then shown once)."""

    def __init__(self, logdir: str | Path, split: str = "train", purge_step: int | None = None):
        from tensorboardX import SummaryWriter

        self._writer = SummaryWriter(str(Path(logdir) / split), purge_step=purge_step)

    def write_scalars(self, step: int, scalars: dict[str, float]) -> None:
        for k, v in _clean(scalars).items():
            if v is not None:
                self._writer.add_scalar(k, v, int(step))

    def write_images(self, step: int, images: dict[str, np.ndarray]) -> None:
        """``images``: tag -> (H, W, 3) uint8 RGB."""
        for tag, image in images.items():
            image = check_rgb_image(image, tag)
            self._writer.add_image(tag, image, int(step), dataformats="HWC")

    def flush(self) -> None:
        self._writer.flush()

    def close(self) -> None:
        self._writer.close()


class MultiWriter:
    def __init__(self, writers: list[MetricWriter]):
        self.writers = writers

    def write_scalars(self, step: int, scalars: dict[str, float]) -> None:
        for w in self.writers:
            w.write_scalars(step, scalars)

    def write_images(self, step: int, images: dict[str, np.ndarray]) -> None:
        for w in self.writers:
            w.write_images(step, images)

    def flush(self) -> None:
        for w in self.writers:
            w.flush()

    def close(self) -> None:
        for w in self.writers:
            w.close()


def create_writers(
    workdir: str | Path, split: str, tensorboard: bool = True, purge_step: int | None = None
) -> MultiWriter:
    """JSONL at ``workdir/metrics.jsonl`` (all splits, tagged) and TensorBoard events;
    ``purge_step``: see ``TensorBoardWriter`` (the JSONL is cut by ``drop_records_after``)."""
    writers: list[MetricWriter] = [JsonlWriter(Path(workdir) / "metrics.jsonl", split)]
    if tensorboard:
        writers.append(TensorBoardWriter(Path(workdir) / "tensorboard", split, purge_step))
    return MultiWriter(writers)


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    """The records of a metrics.jsonl file (for notebooks and tests)."""
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def read_tensorboard_events(logdir: str | Path) -> list[Any]:
    """Every ``tensorboardX.proto.event_pb2.Event`` of the event files under ``logdir`` (one
    run, e.g. ``workdir/tensorboard/validation``), file by file in name order; for notebooks
    and tests (no TensorFlow or TensorBoard needed). The files are TFRecord-framed: a uint64
    length, its masked CRC, the serialised event, its masked CRC (CRCs are not checked)."""
    from tensorboardX.proto import event_pb2

    paths = sorted(Path(logdir).glob("events.out.tfevents*"))
    if not paths:
        raise FileNotFoundError(f"{logdir}: no events.out.tfevents* file")
    events = []
    for path in paths:
        data = path.read_bytes()
        offset = 0
        while offset < len(data):
            if offset + 12 > len(data):
                raise ValueError(f"{path}: truncated record header at byte {offset}")
            (length,) = struct.unpack_from("<Q", data, offset)
            start, stop = offset + 12, offset + 12 + length
            if stop + 4 > len(data):
                raise ValueError(f"{path}: truncated record at byte {offset}")
            events.append(event_pb2.Event.FromString(data[start:stop]))
            offset = stop + 4
    return events


def read_tensorboard_images(logdir: str | Path) -> dict[str, list[tuple[int, bytes]]]:
    """tag -> [(step, PNG bytes), ...] of the image summaries under ``logdir``."""
    images: dict[str, list[tuple[int, bytes]]] = {}
    for event in read_tensorboard_events(logdir):
        for value in event.summary.value:
            if value.HasField("image"):
                images.setdefault(value.tag, []).append(
                    (int(event.step), value.image.encoded_image_string))
    return images
