"""Oxford RobotCar / Radar RobotCar traversals: odometry ground-truth paths and the centre
stereo camera, with intention-only potential maps.

Download (Oxford Robotics Institute, CC BY-NC-SA 4.0; cite Maddern et al., IJRR 2017 and
Barnes et al., ICRA 2020) from https://robotcar-dataset.robots.ox.ac.uk (or
https://oxford-robotics-institute.github.io/radar-robotcar-dataset) the traversals you want,
with their ``vo`` (or radar odometry) and ``stereo_centre`` archives::

    MANUAL_DIR/2014-05-06-12-54-54/
      vo/vo.csv                       (or radar_odometry.csv, gt/radar_odometry.csv)
      stereo.timestamps               (optional: otherwise the image names are used)
      stereo/centre/TIMESTAMP.png     (Bayer GBRG, 1280 x 960)

Build and load::

    cict build-dataset robotcar --manual-dir MANUAL_DIR --data-dir ~/tensorflow_datasets

    from data_pipelines import build
    train = build.data_source("robotcar/default", "train", data_dir)

What an example holds (``data_pipelines.features`` plus ``image``: the centre camera
demosaiced with OpenCV and resized to 128 x 256 RGB, and ``world_pose``): as in
``kitti_odometry``, the potential maps hold the intention only (the 30 m future path of each
past frame in its own ego frame); the K = 10 past maps are every second frame of the 16 Hz
camera (0.125 s apart, close to the original's 0.11 s); labels over 3 s.

Conventions converted once, here: the odometry relative poses are chained as the RobotCar
SDK does (``cict_jax.io.robotcar``) and converted from RobotCar axes (x forward, y right,
z down) to SPEC section 2 (y left); poses are interpolated linearly (positions and yaw) to
the image timestamps. Positions are those of the odometry frame (the stereo camera);
``camera_ahead_of_rear_axle`` (metres, default 0) moves them back along the heading. Not
done here: undistorting the images with the SDK's camera models (the LUTs are not read) and
LiDAR obstacles from ``velodyne_left`` (the maps have no obstacles, so nothing is
relabelled).

Splits: 70 / 10 / 20 % contiguous time blocks of each traversal (paper; ``default``) or
all in train (``all_train``). Cleaning, counted in the summary printed per split: frames
outside the odometry's time range or in an odometry gap over 1 s, with a missing or
undecodable image, or with non-finite, repeated or backward timestamps are dropped; gaps over
0.5 s and jumps over 70 m/s split the drive (``data_pipelines.drives``). A malformed
odometry row is an error naming the file and line.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import tensorflow_datasets as tfds

from cict_jax import labels as lb
from cict_jax import potential_map as pm
from cict_jax.io import robotcar as rc
from data_pipelines import drives, tfds_compat
from data_pipelines import features as ft
from data_pipelines.trajectory_examples import LabelSettings, drive_examples

MANUAL_DOWNLOAD_INSTRUCTIONS = """\
Download RobotCar (https://robotcar-dataset.robots.ox.ac.uk) or Radar RobotCar traversals
with their visual (or radar) odometry and centre stereo images, and unpack each into
MANUAL_DIR/TRAVERSAL/ keeping the dataset's tree:

  MANUAL_DIR/TRAVERSAL/vo/vo.csv  (or radar_odometry.csv, gt/radar_odometry.csv)
  MANUAL_DIR/TRAVERSAL/stereo/centre/TIMESTAMP.png   [stereo.timestamps]

then run: cict build-dataset robotcar --manual-dir MANUAL_DIR --data-dir DATA_DIR
"""

IMAGE_SIZE = (128, 256)
ODOMETRY_FILES = ("vo/vo.csv", "gt/radar_odometry.csv", "radar_odometry.csv")
MAX_ODOMETRY_GAP = 1.0  # seconds between odometry samples that a frame may fall into


@dataclasses.dataclass(eq=False)
class RobotCarConfig(tfds.core.BuilderConfig):
    """Attributes:
    blocks: (split, fraction) contiguous time blocks of each traversal.
    camera_ahead_of_rear_axle: metres from the rear axle forward to the odometry frame.
    labels: :class:`LabelSettings` (default: past maps every second 16 Hz frame).
    """

    blocks: tuple[tuple[str, float], ...] = (("train", 0.7), ("validation", 0.1), ("test", 0.2))
    camera_ahead_of_rear_axle: float = 0.0
    labels: LabelSettings = dataclasses.field(
        default_factory=lambda: LabelSettings(map_step=2, relabel=False)
    )


def _traversals(root: Path) -> list[tuple[Path, Path]]:
    out = []
    for folder in sorted(p for p in root.iterdir() if p.is_dir()):
        odometry = next((folder / f for f in ODOMETRY_FILES if (folder / f).is_file()), None)
        if odometry is not None:
            out.append((folder, odometry))
    if not out:
        raise FileNotFoundError(
            f"{root}: no traversal folder with {' or '.join(ODOMETRY_FILES)}\n"
            + MANUAL_DOWNLOAD_INSTRUCTIONS
        )
    return out


def _frame_times(folder: Path) -> np.ndarray:
    listing = folder / "stereo.timestamps"
    if listing.is_file():
        return rc.read_timestamps(listing)
    names = [p.stem for p in (folder / "stereo" / "centre").glob("*.png")]
    return np.array(sorted(int(n) for n in names if n.isdigit()), np.int64)


def interpolate_poses(
    pose_times: np.ndarray, xy: np.ndarray, yaw: np.ndarray, query: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear interpolation of planar poses (seconds; yaw unwrapped) at ``query`` times.

    Returns xy (Q, 2), yaw (Q,) and ok (Q,) bool: False outside the pose times or inside a
    gap of more than :data:`MAX_ODOMETRY_GAP` seconds between pose samples.
    """
    right = np.searchsorted(pose_times, query)
    inside = (right > 0) & (right < len(pose_times))
    exact = np.isin(query, pose_times)
    r = np.clip(right, 1, len(pose_times) - 1)
    gap = pose_times[r] - pose_times[r - 1]
    ok = (inside & (gap <= MAX_ODOMETRY_GAP)) | exact
    out_xy = np.stack([np.interp(query, pose_times, xy[:, k]) for k in range(2)], -1)
    return out_xy, np.interp(query, pose_times, yaw), ok


class Builder(tfds.core.GeneratorBasedBuilder):
    """RobotCar traversals with intention-only potential maps."""

    VERSION = tfds.core.Version("1.0.0")
    RELEASE_NOTES = {"1.0.0": "Initial release."}
    MANUAL_DOWNLOAD_INSTRUCTIONS = MANUAL_DOWNLOAD_INSTRUCTIONS
    BUILDER_CONFIGS = [
        RobotCarConfig(name="default", description="70 / 10 / 20 % time blocks per traversal"),
        RobotCarConfig(
            name="all_train", description="every frame in train", blocks=(("train", 1.0),)
        ),
    ]
    DEFAULT_CONFIG_NAME = "default"

    def _info(self) -> tfds.core.DatasetInfo:
        settings = self.builder_config.labels
        features = ft.trajectory_features(settings.num_frames, settings.num_times)
        features.update(
            image=tfds.features.Image(shape=(*IMAGE_SIZE, 3), encoding_format="png"),
            world_pose=tfds.features.Tensor(shape=(3,), dtype=np.float64),
            source_time_us=tfds.features.Scalar(
                dtype=np.int64, doc="the dataset's own timestamp of t0, microseconds"
            ),
        )
        return self.dataset_info_from_configs(
            features=tfds.features.FeaturesDict(features),
            homepage="https://robotcar-dataset.robots.ox.ac.uk",
        )

    def _split_generators(self, dl_manager: tfds.download.DownloadManager):
        # Splits over 1 GB spill to tfds' shuffle buckets, which need this without TensorFlow.
        tfds_compat.install()
        root = Path(dl_manager.manual_dir)
        config = self.builder_config
        if abs(sum(f for _, f in config.blocks) - 1.0) > 1e-9:
            raise ValueError(f"blocks: fractions must sum to 1, got {config.blocks}")
        return {split: self._generate_examples(root, split) for split, _ in config.blocks}

    def _generate_examples(self, root: Path, split: str):
        config = self.builder_config
        start = 0.0
        for name, fraction in config.blocks:
            if name == split:
                break
            start += fraction
        summary = drives.BuildSummary(split)
        for folder, odometry in _traversals(root):
            summary.drives += 1
            stamps, rel = rc.read_relative_poses(odometry)
            pose_xy, pose_yaw = rc.planar(rc.chain_relative_poses(rel))
            pose_t = stamps / 1e6
            # Poses after a non-finite relative pose are unknown: keep the finite prefix.
            finite = np.cumprod(np.all(np.isfinite(pose_xy), -1) & np.isfinite(pose_yaw)) > 0
            pose_t, pose_xy, pose_yaw = pose_t[finite], pose_xy[finite], pose_yaw[finite]
            frames_us = _frame_times(folder)
            n = len(frames_us)
            lo, hi = int(round(start * n)), int(round((start + fraction) * n))
            summary.frames_read += hi - lo
            block_us = frames_us[lo:hi]
            order_ok = np.concatenate([[True], np.diff(pose_t) > 0]) if len(pose_t) else []
            if len(pose_t) < 2 or not np.all(order_ok):
                raise rc.RobotCarFormatError(
                    f"{odometry}: expected at least two poses with increasing source timestamps"
                )
            xy, yaw, ok = interpolate_poses(pose_t, pose_xy, pose_yaw, block_us / 1e6)
            summary.drop("frame outside the odometry or in a gap over 1 s", int(np.sum(~ok)))
            keep = np.nonzero(ok)[0]
            times = block_us[keep] / 1e6
            heading = np.stack([np.cos(yaw), np.sin(yaw)], -1)
            xy = xy - config.camera_ahead_of_rear_axle * heading
            clean = drives.clean_drive(times, xy[keep], yaw=yaw[keep])
            summary.add_clean(clean)
            whole = (lo, hi) == (0, n)
            base = folder.name if whole else f"{folder.name}[{lo}:{hi}]"
            for p, piece in enumerate(clean.pieces):
                idx = keep[piece]
                name = base if len(clean.pieces) == 1 else f"{base}#{p}"
                yield from _piece_examples(
                    folder, name, block_us[idx], xy[idx], yaw[idx], lo + idx, config, summary,
                    time_origin=float(frames_us.min()) / 1e6,
                )
        summary.finish()


def _piece_examples(folder, name, stamps_us, xy, yaw, frame_ids, config, summary, time_origin):
    settings = config.labels

    def intention_map(i: int) -> np.ndarray:
        return pm.render_potential_map(lb.future_path(xy, yaw, i, settings.path_length))

    def extras(i: int) -> dict | None:
        path = folder / "stereo" / "centre" / f"{int(stamps_us[i])}.png"
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() else None
        if raw is None or raw.ndim != 2 or raw.dtype != np.uint8:
            what = "undecodable" if path.is_file() else "missing"
            summary.drop(f"{what} stereo/centre image")
            if path.is_file():
                print(f"warning: dropping the frame of {path}: not an 8-bit Bayer PNG", flush=True)
            return None
        rgb = cv2.resize(rc.demosaic(raw), IMAGE_SIZE[::-1], interpolation=cv2.INTER_AREA)
        return {
            "image": ft.png_bytes(rgb),
            "world_pose": np.array([xy[i, 0], xy[i, 1], yaw[i]], np.float64),
        }

    yield from drive_examples(
        name, stamps_us / 1e6, xy, yaw, frame_ids, intention_map, settings, summary,
        extras=extras, time_origin=time_origin,
    )
