"""Metric writers: JSON lines (always; what notebooks read), TensorBoard events
(tensorboardX, no TensorFlow) and a one-line console summary."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Protocol


class MetricWriter(Protocol):
    def write_scalars(self, step: int, scalars: dict[str, float]) -> None: ...
    def flush(self) -> None: ...
    def close(self) -> None: ...


def _clean(scalars: dict[str, Any]) -> dict[str, float]:
    out = {}
    for k, v in scalars.items():
        v = float(v)
        out[k] = v if math.isfinite(v) else None
    return out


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

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()


class TensorBoardWriter:
    """Scalars as TensorBoard events under ``logdir/<split>``."""

    def __init__(self, logdir: str | Path, split: str = "train"):
        from tensorboardX import SummaryWriter

        self._writer = SummaryWriter(str(Path(logdir) / split))

    def write_scalars(self, step: int, scalars: dict[str, float]) -> None:
        for k, v in _clean(scalars).items():
            if v is not None:
                self._writer.add_scalar(k, v, int(step))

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

    def flush(self) -> None:
        for w in self.writers:
            w.flush()

    def close(self) -> None:
        for w in self.writers:
            w.close()


def create_writers(workdir: str | Path, split: str, tensorboard: bool = True) -> MultiWriter:
    """JSONL at ``workdir/metrics.jsonl`` (all splits, tagged) and TensorBoard events."""
    writers: list[MetricWriter] = [JsonlWriter(Path(workdir) / "metrics.jsonl", split)]
    if tensorboard:
        writers.append(TensorBoardWriter(Path(workdir) / "tensorboard", split))
    return MultiWriter(writers)


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    """The records of a metrics.jsonl file (for notebooks and tests)."""
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]
