"""Throughput of the real-data dataset builders (end to end: parsing, labels, potential maps,
PNG encoding and tfds array_record writing), in frames read per second.

* ``kitti_odometry_frames_per_s``: builds ``kitti_odometry/seq04`` (271 frames) from the
  KITTI odometry files at ``$CICT_KITTI_ODOMETRY_DIR`` or ``../shared/data/kitti_odometry``
  next to the repository; the key is left out when the files are absent.
* ``kitti_raw_fixture_frames_per_s``: builds ``kitti_raw/all_train`` from a synthetic fixture
  drive (``data_pipelines.kitti_raw.fixture``: 1242 x 375 images, ~3,000-point scans, LiDAR
  obstacles, IPM); writing the fixture is not timed.

Each build goes to a fresh temporary directory (module imports are done before timing); the
median of the repeats (1 with ``--quick``, else 3) is reported.
"""

from __future__ import annotations

import contextlib
import io
import os
import statistics
import tempfile
import time
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]


def _odometry_dir() -> Path | None:
    env = os.environ.get("CICT_KITTI_ODOMETRY_DIR")
    path = Path(env) if env else REPO_ROOT.parent / "shared" / "data" / "kitti_odometry"
    return path if (path / "poses" / "04.txt").is_file() else None


def _timed_builds(dataset: str, manual: Path, repeats: int) -> tuple[float, int]:
    """Median seconds of ``repeats`` fresh builds, and the number of examples."""
    import tensorflow_datasets as tfds

    from data_pipelines import build

    tfds.disable_progress_bar()
    build.builder_class(dataset.partition("/")[0])  # imports (JAX, OpenCV, ...) not timed
    seconds, examples = [], 0
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as data_dir:
            start = time.perf_counter()
            # The builders print their summaries; keep stdout for the JSON of `cict bench`.
            with contextlib.redirect_stdout(io.StringIO()):
                builder = build.build(dataset, data_dir, manual)
            seconds.append(time.perf_counter() - start)
            examples = sum(s.num_examples for s in builder.info.splits.values())
    return statistics.median(seconds), examples


def kitti_odometry_frames_per_s(quick: bool) -> dict:
    manual = _odometry_dir()
    if manual is None:
        return {}
    seconds, examples = _timed_builds("kitti_odometry/seq04", manual, 1 if quick else 3)
    return {
        "kitti_odometry_frames_per_s": 271 / seconds,
        "kitti_odometry_seq04_build_s": seconds,
        "kitti_odometry_seq04_examples": examples,
    }


def kitti_raw_fixture_frames_per_s(quick: bool) -> dict:
    from data_pipelines.kitti_raw import fixture

    frames = 40 if quick else 100
    with tempfile.TemporaryDirectory() as manual:
        fixture.write_drive(Path(manual), frames=frames)
        seconds, examples = _timed_builds("kitti_raw/all_train", Path(manual), 1 if quick else 3)
    return {
        "kitti_raw_fixture_frames_per_s": frames / seconds,
        "kitti_raw_fixture_build_s": seconds,
        "kitti_raw_fixture_frames": frames,
        "kitti_raw_fixture_examples": examples,
    }


BENCHMARKS = {
    "kitti_odometry_frames_per_s": kitti_odometry_frames_per_s,
    "kitti_raw_fixture_frames_per_s": kitti_raw_fixture_frames_per_s,
}
