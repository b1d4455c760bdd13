"""KITTI odometry ground truth as real human driving trajectories (no images, no LiDAR).

Download (KITTI Vision Benchmark Suite, CC BY-NC-SA 3.0; cite Geiger et al., CVPR 2012):
from https://www.cvlibs.net/datasets/kitti/eval_odometry.php get "odometry ground truth poses"
(``data_odometry_poses.zip``: ``poses/00.txt`` .. ``poses/10.txt``) and "calibration files"
(``data_odometry_calib.zip``, which holds ``sequences/NN/times.txt``). Unpack both into one
folder::

    MANUAL_DIR/
      poses/00.txt ... poses/10.txt          one 3x4 row-major camera-0 -> world pose a line
      sequences/00/times.txt ...             one time (s) a line, ~10 Hz

Build and load::

    cict build-dataset kitti_odometry --manual-dir MANUAL_DIR --data-dir ~/tensorflow_datasets
    cict build-dataset kitti_odometry --config time_blocks --manual-dir MANUAL_DIR

    from data_pipelines import build
    train = build.data_source("kitti_odometry/default", "train", data_dir)

What an example holds (``data_pipelines.features.trajectory_features`` plus ``world_pose``
and, from version 1.1.0, ``motion_history``: the positions, speeds and yaw rates of the K
past frames from the poses, ``data_pipelines.features.motion_history``):
the potential maps hold the driving intention only -- the 30 m future path of each of the
K = 10 past frames (every frame at 10 Hz), in that frame's own ego frame, drawn with
``potential_map.render_potential_map`` (as the paper prepares KITTI before LiDAR fusion) --
with 3 s trajectory labels (``cict_jax.labels``: positions from a spline through the poses,
velocities and accelerations from a 1 s local cubic fit), v0, and the turn command from the
heading change over the next 30 m. There are no obstacles, so nothing is relabelled.

Frames: the camera-0 pose is converted once to the ego convention (docs/conventions.md, "Frames and
units"; x
forward = camera z, y left = -camera x) and moved 1.08 m back along the heading to the OXTS
origin, taken as the rear axle (``cict_jax.io.kitti.CAMERA0_AHEAD_OF_REAR_AXLE``).

Configs (splits never interleave frames):
  * ``default``: sequences 00-02 train, 03 validation, 04 test;
  * ``time_blocks``: each of 00-04 cut into contiguous 70 / 10 / 20 % time blocks
    (train / validation / test; the paper's split), each block labelled as its own drive so
    no label or past map crosses a block boundary;
  * ``seq04``: sequence 04 only (271 frames, straight road) as ``test``, for quick checks;
  * ``tiny``: sequence 04 in 70 / 10 / 20 % blocks, for tests of the block split.

Cleaning (``data_pipelines.drives``): non-finite poses and repeated or backward times drop
the frame, gaps over 0.5 s and jumps over 70 m/s split the drive; a poses file whose line
count differs from its times file, or a malformed line, is an error naming the file and line.
A summary of each split (examples, frames, drives, dropped and why) is printed at its end.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import tensorflow_datasets as tfds

from cict_jax import labels as lb
from cict_jax import potential_map as pm
from cict_jax.io import kitti
from data_pipelines import drives, tfds_compat
from data_pipelines import features as ft
from data_pipelines.trajectory_examples import LabelSettings, drive_examples

MANUAL_DOWNLOAD_INSTRUCTIONS = """\
Download the KITTI odometry ground-truth poses (data_odometry_poses.zip) and calibration
files (data_odometry_calib.zip, which contain sequences/NN/times.txt) from
https://www.cvlibs.net/datasets/kitti/eval_odometry.php and unpack both into one folder:

  MANUAL_DIR/poses/NN.txt
  MANUAL_DIR/sequences/NN/times.txt

then run: cict build-dataset kitti_odometry --manual-dir MANUAL_DIR --data-dir DATA_DIR
"""

ALL_SEQUENCES = ("00", "01", "02", "03", "04")
PAPER_BLOCKS = (("train", 0.7), ("validation", 0.1), ("test", 0.2))


@dataclasses.dataclass(eq=False)
class KittiOdometryConfig(tfds.core.BuilderConfig):
    """Which sequences go where.

    Attributes:
      split_sequences: (split, sequences) pairs: whole sequences per split.
      block_sequences: sequences cut into contiguous time blocks ``blocks``.
      blocks: (split, fraction) in time order; fractions sum to 1.
      labels: :class:`LabelSettings` (K, horizon, label grid, ...).
    """

    split_sequences: tuple[tuple[str, tuple[str, ...]], ...] = ()
    block_sequences: tuple[str, ...] = ()
    blocks: tuple[tuple[str, float], ...] = PAPER_BLOCKS
    labels: LabelSettings = dataclasses.field(default_factory=lambda: LabelSettings(relabel=False))


def _sequence_blocks(config: KittiOdometryConfig) -> dict[str, list[tuple[str, float, float]]]:
    """split -> [(sequence, start fraction, end fraction)]."""
    out: dict[str, list[tuple[str, float, float]]] = {}
    for split, sequences in config.split_sequences:
        out.setdefault(split, []).extend((seq, 0.0, 1.0) for seq in sequences)
    if config.block_sequences:
        if abs(sum(f for _, f in config.blocks) - 1.0) > 1e-9:
            raise ValueError(f"blocks: fractions must sum to 1, got {config.blocks}")
        for seq in config.block_sequences:
            start = 0.0
            for split, fraction in config.blocks:
                out.setdefault(split, []).append((seq, start, start + fraction))
                start += fraction
    return out


def read_sequence(root: Path, sequence: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """times (T,) s, rear-axle xy (T, 2) m and yaw (T,) rad of one odometry sequence."""
    poses_path = root / "poses" / f"{sequence}.txt"
    times_path = root / "sequences" / sequence / "times.txt"
    for path in (poses_path, times_path):
        if not path.is_file():
            raise FileNotFoundError(
                f"{path} not found: expected the KITTI odometry layout\n"
                + MANUAL_DOWNLOAD_INSTRUCTIONS
            )
    poses = kitti.read_odometry_poses(poses_path)
    times = kitti.read_times(times_path)
    if len(poses) != len(times):
        raise kitti.KittiFormatError(
            f"{poses_path} has {len(poses)} poses but {times_path} has {len(times)} times: "
            "expected one pose per time"
        )
    xy, yaw = kitti.odometry_to_planar(poses)
    return times, xy, yaw


class Builder(tfds.core.GeneratorBasedBuilder):
    """KITTI odometry trajectories with intention-only potential maps."""

    VERSION = tfds.core.Version("1.1.0")
    # Builds of 1.0.0 stay readable (``data_pipelines.build.get_builder``), without
    # motion_history.
    SUPPORTED_VERSIONS = [tfds.core.Version("1.0.0")]
    RELEASE_NOTES = {
        "1.0.0": "Initial release.",
        "1.1.0": "motion_history: the ego's positions (ego frame of t0), speeds and yaw rates "
                 "at the K past frames, from the poses.",
    }
    MANUAL_DOWNLOAD_INSTRUCTIONS = MANUAL_DOWNLOAD_INSTRUCTIONS
    BUILDER_CONFIGS = [
        KittiOdometryConfig(
            name="default",
            description="sequences 00-02 train, 03 validation, 04 test",
            split_sequences=(
                ("train", ("00", "01", "02")),
                ("validation", ("03",)),
                ("test", ("04",)),
            ),
        ),
        KittiOdometryConfig(
            name="time_blocks",
            description="each of 00-04 in contiguous 70/10/20 % time blocks (paper split)",
            block_sequences=ALL_SEQUENCES,
        ),
        KittiOdometryConfig(
            name="seq04",
            description="sequence 04 only (straight road), as the test split",
            split_sequences=(("test", ("04",)),),
        ),
        KittiOdometryConfig(
            name="tiny",
            description="sequence 04 in 70/10/20 % time blocks",
            block_sequences=("04",),
        ),
    ]
    DEFAULT_BUILDER_CONFIG_NAME = "default"

    def _info(self) -> tfds.core.DatasetInfo:
        settings = self.builder_config.labels
        features = ft.trajectory_features(settings.num_frames, settings.num_times)
        features["world_pose"] = tfds.features.Tensor(
            shape=(3,), dtype=np.float64, doc="x, y (m), yaw (rad) of t0 in the sequence frame"
        )
        features["source_time_us"] = tfds.features.Scalar(
            dtype=np.int64, doc="times.txt time of t0, microseconds"
        )
        if _has_motion_history(self.version):
            features[ft.MOTION_HISTORY] = ft.motion_history_feature(settings.num_frames)
        return self.dataset_info_from_configs(
            features=tfds.features.FeaturesDict(features),
            homepage="https://www.cvlibs.net/datasets/kitti/eval_odometry.php",
            citation=(
                "@inproceedings{Geiger2012CVPR, author={Andreas Geiger and Philip Lenz and "
                "Raquel Urtasun}, title={Are we ready for Autonomous Driving? The KITTI Vision "
                "Benchmark Suite}, booktitle={CVPR}, year={2012}}"
            ),
        )

    def _split_generators(self, dl_manager: tfds.download.DownloadManager):
        # Splits over 1 GB spill to tfds' shuffle buckets, which need this without TensorFlow.
        tfds_compat.install()
        root = Path(dl_manager.manual_dir)
        return {
            split: self._generate_examples(root, split, blocks)
            for split, blocks in _sequence_blocks(self.builder_config).items()
        }

    def _generate_examples(self, root: Path, split: str, blocks):
        settings = self.builder_config.labels
        summary = drives.BuildSummary(split)
        for sequence, start, end in blocks:
            times, xy, yaw = read_sequence(root, sequence)
            lo, hi = int(round(start * len(times))), int(round(end * len(times)))
            whole = (lo, hi) == (0, len(times))
            frames = np.arange(lo, hi)
            summary.drives += 1
            summary.frames_read += len(frames)
            clean = drives.clean_drive(times[frames], xy[frames], yaw=yaw[frames])
            summary.add_clean(clean)
            for p, piece in enumerate(clean.pieces):
                idx = frames[piece]
                name = sequence if whole else f"{sequence}[{lo}:{hi}]"
                if len(clean.pieces) > 1:
                    name += f"#{p}"
                yield from _piece_examples(name, times[idx], xy[idx], yaw[idx], idx, settings,
                                           summary, _has_motion_history(self.version))
        summary.finish()


def _has_motion_history(version: tfds.core.Version | str) -> bool:
    """Whether builds of ``version`` hold the ``motion_history`` feature (1.1.0 on)."""
    return tfds.core.Version(str(version)) >= tfds.core.Version("1.1.0")


def _piece_examples(name, times, xy, yaw, frame_ids, settings, summary, motion_history):
    def intention_map(i: int) -> np.ndarray:
        return pm.render_potential_map(lb.future_path(xy, yaw, i, settings.path_length))

    def extras(i: int) -> dict:
        return {"world_pose": np.array([xy[i, 0], xy[i, 1], yaw[i]], np.float64)}

    yield from drive_examples(
        name, times, xy, yaw, frame_ids, intention_map, settings, summary, extras=extras,
        motion_history=motion_history,
    )
