"""Recordings in the original CICT format (CARLA or a real vehicle), so users of the original
can bring their data.

Expected tree (``cict_jax.io.cict_recording`` describes each file)::

    MANUAL_DIR/
      1/state/pos.txt  1/state/vel.txt  1/state/acc.txt
      1/img/T.png  1/nav/T.png  1/pm/T.png  1/ipm/T.png      (T = timestamp, seconds)
      2/...

Build and load::

    cict build-dataset cict_recording --manual-dir MANUAL_DIR --data-dir ~/tensorflow_datasets
    cict build-dataset cict_recording --config all_train --manual-dir MANUAL_DIR

    from data_pipelines import build
    train = build.data_source("cict_recording/default", "train", data_dir)

An example holds the shared trajectory features (``data_pipelines.features``) plus ``image``
(camera, 128 x 256 RGB), ``route`` (the route map, 128 x 256 RGB), ``intention`` (the
recorded intention label, 128 x 256 x 1) at t0 and ``world_pose`` (x, y, yaw at t0). The
camera of the images, which the format does not store, is the config's ``camera`` (default
the original's CARLA rig), recorded as the builder metadata ``camera``.
The past maps are the recorded ``ipm`` images (K = 10, every frame), resized to 200 x 400.

Conventions converted once, here:
  * the world is CARLA's left-handed frame by default (config ``world_left_handed``): y and
    yaw (recorded in degrees, clockwise positive) are negated into the right-handed frame of
    the ego convention (docs/conventions.md), and so are the y components of velocities and
    accelerations;
  * the original draws the bird's-eye maps with the vehicle's right at larger columns
    (``v = 200 + 8 y`` with y to the right); this project's grid has y to the left there, so
    every ``ipm`` image is mirrored left-right;
  * obstacles in the original's maps are dark but not exactly 0 (they are blended and
    blurred); for relabelling, pixels below ``obstacle_threshold`` (89, the original's -0.3 in
    [-1, 1]) count as obstacles. The stored maps are the recorded ones (mirrored);
  * positions are taken as recorded: CARLA reports the vehicle's centre, not its rear axle.
    ``origin_ahead_of_rear_axle`` (metres, default 0) moves them back along the heading.

Labels: positions from the recorded poses, velocities and accelerations from ``vel.txt`` /
``acc.txt`` (interpolated linearly to the pose times; when a drive lacks either file, from a
1 s local cubic fit of the positions); a pos.txt without attitude takes the yaw from the
direction of motion. Splits: 70 / 10 / 20 % contiguous time blocks of every drive
(``default``, the paper's split; each block is labelled as a drive of its own) or everything
in ``train`` (``all_train``).

Cleaning (``data_pipelines.drives``, counted in the summary printed per split): state records
with non-finite values or repeated / backward timestamps are dropped, and so are those that
``vel.txt`` and ``acc.txt`` do not cover (earlier than their first record, later than their
last or inside a gap over 0.5 s between their records: a shorter file would otherwise hold
its last value; a warning names the file and both line counts; files of other lengths that
cover every pose are fine); gaps over 0.5 s and jumps over 70 m/s split the drive; a frame
with no state record within 1 ms, a missing or undecodable image is dropped (and restarts
the K-map history). A state line with the wrong number of fields is an error naming the file
and line.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import tensorflow_datasets as tfds

from cict_jax import config as config_lib
from cict_jax import labels as lb
from cict_jax import potential_map as pm
from cict_jax.io import cict_recording as rec
from data_pipelines import drives, tfds_compat
from data_pipelines import features as ft
from data_pipelines.trajectory_examples import LabelSettings, drive_examples

MANUAL_DOWNLOAD_INSTRUCTIONS = """\
Put one folder per drive (as the original CICT recorders write them) into MANUAL_DIR:

  MANUAL_DIR/N/state/pos.txt   timestamp x y z pitch yaw roll   (m, degrees; world frame)
  MANUAL_DIR/N/state/vel.txt   timestamp vx vy vz               (m/s)
  MANUAL_DIR/N/state/acc.txt   timestamp ax ay az               (m/s^2)
  MANUAL_DIR/N/{img,nav,pm,ipm}/TIMESTAMP.png

then run: cict build-dataset cict_recording --manual-dir MANUAL_DIR --data-dir DATA_DIR
"""

IMAGE_SIZE = (128, 256)  # H x W of the generator input (docs/conventions.md, "Driving intention")
TIME_TOLERANCE = 1e-3  # seconds between a frame's file name and its state record


@dataclasses.dataclass(eq=False)
class CictRecordingConfig(tfds.core.BuilderConfig):
    """Attributes:
    blocks: (split, fraction) contiguous time blocks of each drive, in time order.
    world_left_handed: the recorded world is left-handed (CARLA): negate y and yaw.
    origin_ahead_of_rear_axle: metres from the rear axle forward to the recorded position.
    obstacle_threshold: map values below this are obstacles (for relabelling).
    labels: :class:`LabelSettings`.
    camera: the camera of the recorded ``img`` images at 128 x 256 (the format does not
      record it): the default is the CARLA rig of the original's collection (horizontal field
      of view 120 deg, 2.5 m high, 0.5 m ahead of the rear axle, level). Recordings of another
      camera, a real vehicle's, must give theirs: it is the builder metadata's ``camera``,
      which a hierarchical model trained on the dataset projects its intention with.
    """

    blocks: tuple[tuple[str, float], ...] = (("train", 0.7), ("validation", 0.1), ("test", 0.2))
    world_left_handed: bool = True
    origin_ahead_of_rear_axle: float = 0.0
    obstacle_threshold: int = 89
    labels: LabelSettings = dataclasses.field(default_factory=LabelSettings)
    camera: config_lib.CameraConfig = dataclasses.field(default_factory=config_lib.CameraConfig)


def _drive_dirs(root: Path) -> list[Path]:
    dirs = sorted(p for p in root.iterdir() if (p / "state" / "pos.txt").is_file())
    if not dirs:
        raise FileNotFoundError(
            f"{root}: no drive folder with state/pos.txt\n" + MANUAL_DOWNLOAD_INSTRUCTIONS
        )
    return dirs


def _increasing(times: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows with finite values whose time exceeds every earlier kept time."""
    keep = np.zeros(len(times), bool)
    last = -np.inf
    for i, (t, ok) in enumerate(zip(times, np.all(np.isfinite(values), -1), strict=True)):
        if ok and np.isfinite(t) and t > last:
            keep[i], last = True, t
    return times[keep], values[keep]


def _yaw_from_motion(times: np.ndarray, xy: np.ndarray) -> np.ndarray:
    vel, _ = lb.smooth_derivatives(times, xy)
    moving = np.linalg.norm(vel, axis=-1) > 0.5
    yaw = np.arctan2(vel[:, 1], vel[:, 0])
    if moving.any():  # hold the last heading while standing (and the first one before it)
        idx = np.maximum.accumulate(np.where(moving, np.arange(len(yaw)), -1))
        idx[idx < 0] = int(np.argmax(moving))
        yaw = yaw[idx]
    return np.unwrap(yaw)


class _Drive:
    """One drive folder, read into planar arrays in the project's conventions."""

    def __init__(self, folder: Path, config: CictRecordingConfig):
        self.folder = folder
        state = folder / "state"
        self.times, pos = rec.read_state(state / "pos.txt", "pos")
        finite = self.times[np.isfinite(self.times)]
        self.time_origin = float(finite.min()) if len(finite) else 0.0
        sign = -1.0 if config.world_left_handed else 1.0
        self.xy = np.stack([pos[:, 0], sign * pos[:, 1]], -1)
        self.yaw = sign * np.deg2rad(pos[:, 4]) if pos.shape[1] == 6 else None
        self.measured = {}
        # Interpolation holds the first / last value outside the records and bridges any
        # hole: state records that vel.txt and acc.txt do not cover get no measured labels.
        self.covered = np.ones(len(self.times), bool)
        records = {}
        for kind in ("vel", "acc"):
            path = state / f"{kind}.txt"
            if path.is_file():
                t, v = rec.read_state(path, kind)
                records[kind] = len(t)
                self.measured[kind] = _increasing(t, np.stack([v[:, 0], sign * v[:, 1]], -1))
        if len(self.measured) == 2:
            for kind, (t, _) in self.measured.items():
                covered = rec.covered_times(self.times, t, drives.DEFAULT_MAX_GAP, TIME_TOLERANCE)
                if not covered.all():
                    print(
                        f"warning: {state / f'{kind}.txt'} has {records[kind]} lines and "
                        f"{state / 'pos.txt'} {len(self.times)}: dropping the "
                        f"{int(np.sum(~covered))} state records it does not cover (before its "
                        f"first, after its last or in a gap over {drives.DEFAULT_MAX_GAP:g} s)",
                        flush=True,
                    )
                self.covered &= covered
        self.images = {name: rec.frame_files(folder / name) for name in rec.IMAGE_FOLDERS}
        self.frame_times = np.array(sorted(self.images["ipm"]), np.float64)


class Builder(tfds.core.GeneratorBasedBuilder):
    """Recordings in the original CICT format."""

    VERSION = tfds.core.Version("1.0.0")
    RELEASE_NOTES = {"1.0.0": "Initial release."}
    MANUAL_DOWNLOAD_INSTRUCTIONS = MANUAL_DOWNLOAD_INSTRUCTIONS
    BUILDER_CONFIGS = [
        CictRecordingConfig(
            name="default", description="70 / 10 / 20 % contiguous time blocks of every drive"
        ),
        CictRecordingConfig(
            name="all_train", description="every frame in train", blocks=(("train", 1.0),)
        ),
    ]
    DEFAULT_BUILDER_CONFIG_NAME = "default"

    def _info(self) -> tfds.core.DatasetInfo:
        settings = self.builder_config.labels
        features = ft.trajectory_features(settings.num_frames, settings.num_times)
        image = lambda c: tfds.features.Image(shape=(*IMAGE_SIZE, c), encoding_format="png")
        features.update(
            image=image(3),
            route=image(3),
            intention=image(1),
            world_pose=tfds.features.Tensor(shape=(3,), dtype=np.float64),
            source_time_us=tfds.features.Scalar(
                dtype=np.int64, doc="the dataset's own timestamp of t0, microseconds"
            ),
        )
        return self.dataset_info_from_configs(
            features=tfds.features.FeaturesDict(features),
            homepage="https://github.com/ZJU-Robotics-Lab/CICT",
            metadata=ft.BuilderMetadata(camera=config_lib.to_dict(self.builder_config.camera)),
        )

    def _split_generators(self, dl_manager: tfds.download.DownloadManager):
        # Splits over 1 GB spill to tfds' shuffle buckets, which need this without TensorFlow.
        tfds_compat.install()
        root = Path(dl_manager.manual_dir)
        config = self.builder_config
        drives.check_blocks(config.blocks)
        return {split: self._generate_examples(root, split) for split, _ in config.blocks}

    def _generate_examples(self, root: Path, split: str):
        config = self.builder_config
        summary = drives.BuildSummary(split)
        start, fraction = drives.block_span(config.blocks, split)
        for folder in _drive_dirs(root):
            drive = _Drive(folder, config)
            summary.drives += 1
            n = len(drive.frame_times)
            lo, hi = int(round(start * n)), int(round((start + fraction) * n))
            summary.frames_read += hi - lo
            whole = (lo, hi) == (0, n)
            yield from _block_examples(
                drive, lo, hi, folder.name if whole else f"{folder.name}[{lo}:{hi}]", config,
                summary,
            )
        summary.finish()


def _block_examples(drive: _Drive, lo: int, hi: int, name: str, config, summary):
    if hi <= lo:
        return
    frames_t = drive.frame_times[lo:hi]
    in_block = (drive.times >= frames_t[0] - TIME_TOLERANCE) & (
        drive.times <= frames_t[-1] + TIME_TOLERANCE
    )
    uncovered = int(np.sum(in_block & ~drive.covered))
    if uncovered:
        summary.drop("state record: not covered by vel.txt and acc.txt", uncovered)
    block = np.nonzero(in_block & drive.covered)[0]
    yaw_all = drive.yaw
    clean = drives.clean_drive(
        drive.times[block], drive.xy[block], yaw=None if yaw_all is None else yaw_all[block]
    )
    summary.add_clean(clean, prefix="state record: ")
    matched = np.zeros(len(frames_t), bool)
    for p, piece in enumerate(clean.pieces):
        idx = block[piece]
        times, xy = drive.times[idx], drive.xy[idx]
        yaw = _yaw_from_motion(times, xy) if yaw_all is None else np.unwrap(yaw_all[idx])
        heading = np.stack([np.cos(yaw), np.sin(yaw)], -1)
        xy = xy - config.origin_ahead_of_rear_axle * heading
        vel = acc = None
        if "vel" in drive.measured and "acc" in drive.measured:
            vel, acc = (
                np.stack([np.interp(times, t, v[:, k]) for k in range(2)], -1)
                for t, v in (drive.measured["vel"], drive.measured["acc"])
            )
        pose_of_frame = rec.match_times(frames_t, times, TIME_TOLERANCE)
        mine = np.nonzero(pose_of_frame >= 0)[0]
        matched[mine] = True
        if len(mine) == 0:
            continue
        # Past maps must be consecutive frames: a frame without state restarts the history.
        for run in np.split(mine, np.nonzero(np.diff(mine) != 1)[0] + 1):
            frame_paths = {
                key: [drive.images[key].get(float(t)) for t in frames_t[run]]
                for key in rec.IMAGE_FOLDERS
            }
            yield from drive_examples(
                name if len(clean.pieces) == 1 else f"{name}#{p}",
                times,
                xy,
                yaw,
                lo + run,
                _map_reader(frame_paths["ipm"], summary),
                config.labels,
                summary,
                velocities=vel,
                accelerations=acc,
                frame_pose_index=pose_of_frame[run],
                obstacle_map=lambda m: np.where(m < config.obstacle_threshold, 0, m).astype(
                    np.uint8
                ),
                extras=_extras_reader(frame_paths, xy, yaw, pose_of_frame[run], summary),
                time_origin=drive.time_origin,
            )
    summary.drop("frame without a state record within 1 ms", int(np.sum(~matched)))


def _read_image(path: Path | None, folder: str, summary, flags: int) -> np.ndarray | None:
    if path is None:
        summary.drop(f"missing {folder}/ image")
        return None
    image = cv2.imread(str(path), flags)
    if image is None:
        summary.drop(f"undecodable {folder}/ image")
        print(f"warning: dropping the frame of {path}: OpenCV cannot decode it", flush=True)
    return image


def _map_reader(paths: list, summary):
    def read(f: int) -> np.ndarray | None:
        image = _read_image(paths[f], "ipm", summary, cv2.IMREAD_GRAYSCALE)
        if image is None:
            return None
        if image.shape != (pm.MAP_HEIGHT, pm.MAP_WIDTH):
            image = cv2.resize(image, (pm.MAP_WIDTH, pm.MAP_HEIGHT), interpolation=cv2.INTER_AREA)
        return np.ascontiguousarray(image[:, ::-1])  # the original's columns grow to the right

    return read


def _extras_reader(paths: dict, xy, yaw, pose_index, summary):
    def read(f: int) -> dict | None:
        out = {}
        for key, folder, flags in (
            ("image", "img", cv2.IMREAD_COLOR),
            ("route", "nav", cv2.IMREAD_COLOR),
            ("intention", "pm", cv2.IMREAD_GRAYSCALE),
        ):
            image = _read_image(paths[folder][f], folder, summary, flags)
            if image is None:
                return None
            image = cv2.resize(image, IMAGE_SIZE[::-1], interpolation=cv2.INTER_AREA)
            out[key] = ft.png_bytes(image[..., ::-1] if image.ndim == 3 else image)
        i = pose_index[f]
        out["world_pose"] = np.array([xy[i, 0], xy[i, 1], yaw[i]], np.float64)
        return out

    return read
