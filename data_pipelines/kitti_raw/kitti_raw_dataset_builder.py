"""KITTI raw drives (synced + rectified): camera, LiDAR and OXTS, with CICT's intention and
potential-map labels built as the paper's "Implementation Details" describe.

Download (KITTI, CC BY-NC-SA 3.0; cite Geiger et al., IJRR 2013) from
https://www.cvlibs.net/datasets/kitti/raw_data.php the "[synced+rectified data]" and
"[calibration]" archives of each drive and unpack them into one folder::

    MANUAL_DIR/2011_09_26/calib_cam_to_cam.txt, calib_velo_to_cam.txt, calib_imu_to_velo.txt
    MANUAL_DIR/2011_09_26/2011_09_26_drive_0001_sync/
        oxts/timestamps.txt            oxts/data/0000000000.txt ...   (30 values a record)
        image_02/timestamps.txt        image_02/data/0000000000.png ...
        velodyne_points/timestamps.txt velodyne_points/data/0000000000.bin ...

Build and load::

    cict build-dataset kitti_raw --manual-dir MANUAL_DIR --data-dir ~/tensorflow_datasets
    cict build-dataset kitti_raw --config with_lidar --manual-dir MANUAL_DIR

    from data_pipelines import build
    train = build.data_source("kitti_raw/default", "train", data_dir)

Per frame (``data_pipelines.features`` plus): ``image`` (camera 2 resized to 128 x 256),
``route`` (128 x 256 route map: the drive's own path, see below), ``intention`` (I_gt, 128 x
256 x 1: the next 30 m of path driven, vehicle half-width either side, projected with the
calibrated camera: ``cict_jax.intention``), ``world_pose`` (x east, y north, yaw at t0),
``camera`` (that calibrated camera at 128 x 256, ``data_pipelines.features.camera_feature``:
each recording day has its own calibration; the builder metadata lists every distinct one)
and, in ``with_lidar``, ``lidar`` ((N, 4) float32 points in the ego frame). The K = 10 past maps
(every frame at 10 Hz) are C = IPM(I_gt) fused with the LiDAR obstacles
(``cict_jax.potential_map.potential_map_from_sensors``); labels that drive into those obstacles are
relabelled (``cict_jax.relabel``).

Conventions converted once, here:
  * poses: OXTS -> Mercator as the KITTI devkit (scale of the drive's first latitude, earth
    radius 6378137 m), x east, y north; the ego origin is the OXTS unit projected to the
    ground (taken as the rear axle: KITTI mounts it in the rear; 0.93 m high);
  * velocities and accelerations: the OXTS (vf, vl) and (af, al), rotated into the world by
    the yaw and into the ego frame of each t0 by the labels;
  * LiDAR: Velodyne -> ego through ``calib_imu_to_velo``; the camera: ego -> Velodyne ->
    camera 0 -> rectified camera 2 (``P_rect_02``), see ``cict_jax.io.kitti.ego_camera``;
  * route map R: KITTI has no route plan, so R draws the drive's own path (the route the
    driver followed) with ``cict_jax.route_map.draw_route_map`` (2.5 m wide, heading-up crop
    25 m wide and 20 m ahead, docs/conventions.md, "Route map"), i.e. the original's route raster
    with the
    recorded GPS/INS pose.

Splits: 70 / 10 / 20 % contiguous time blocks of every drive (paper); each block is labelled
as its own drive. Cleaning, counted in the summary printed per split: a frame whose OXTS
record is missing or has the wrong field count, whose image is missing, undecodable or not
the size ``S_rect_02`` of ``calib_cam_to_cam.txt`` gives (never resized into it), or whose
point cloud is missing, truncated, empty (0 bytes: a sweep always has returns, so an
empty one is no sweep, not a sweep without obstacles) or holds a non-finite value, or whose
OXTS pose, velocity or acceleration fields are not finite, is dropped (a dropped pose or point
cloud restarts the K-map history; a warning names the file); repeated or backward timestamps
drop the frame; gaps over 0.5 s and GPS jumps over 70 m/s split the drive
(``data_pipelines.drives``). A timestamps file with fewer lines than data files is an error
naming it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import tensorflow_datasets as tfds

from cict_jax import intention, route_map
from cict_jax import labels as lb
from cict_jax import potential_map as pm
from cict_jax.io import kitti
from data_pipelines import drives, tfds_compat
from data_pipelines import features as ft
from data_pipelines.trajectory_examples import LabelSettings, drive_examples

MANUAL_DOWNLOAD_INSTRUCTIONS = """\
Download the KITTI raw "[synced+rectified data]" and "[calibration]" archives of the drives
you want from https://www.cvlibs.net/datasets/kitti/raw_data.php and unpack them into one
folder, keeping KITTI's tree:

  MANUAL_DIR/DATE/calib_cam_to_cam.txt, calib_velo_to_cam.txt, calib_imu_to_velo.txt
  MANUAL_DIR/DATE/DATE_drive_NNNN_sync/{oxts,image_02,velodyne_points}/timestamps.txt
  MANUAL_DIR/DATE/DATE_drive_NNNN_sync/{oxts,image_02,velodyne_points}/data/*

then run: cict build-dataset kitti_raw --manual-dir MANUAL_DIR --data-dir DATA_DIR
"""

IMAGE_SIZE = (128, 256)  # H x W of the generator input (docs/conventions.md, "Driving intention")


@dataclasses.dataclass(eq=False)
class KittiRawConfig(tfds.core.BuilderConfig):
    """Attributes:
    blocks: (split, fraction) contiguous time blocks of each drive.
    with_lidar: store each frame's point cloud (ego frame) as ``lidar``.
    camera: KITTI camera index of ``image`` (2: left colour).
    labels: :class:`LabelSettings`.
    """

    blocks: tuple[tuple[str, float], ...] = (("train", 0.7), ("validation", 0.1), ("test", 0.2))
    with_lidar: bool = False
    camera: int = 2
    labels: LabelSettings = dataclasses.field(default_factory=LabelSettings)


def _drive_dirs(root: Path) -> list[Path]:
    dirs = sorted(p for p in root.glob("*/*_drive_*_sync") if (p / "oxts").is_dir())
    if not dirs:
        raise FileNotFoundError(
            f"{root}: no DATE/DATE_drive_NNNN_sync folder with oxts/\n"
            + MANUAL_DOWNLOAD_INSTRUCTIONS
        )
    return dirs


class _Calibration:
    def __init__(self, day: Path, camera: int):
        self.cam_to_cam = day / "calib_cam_to_cam.txt"
        cam = kitti.read_cam_to_cam(self.cam_to_cam, camera)
        self.size_key = f"S_rect_{camera:02d}"
        self.image_size = cam.image_size  # (width, height) of the rectified images
        velo_to_cam = kitti.read_rigid(day / "calib_velo_to_cam.txt")
        self.imu_to_velo = kitti.read_rigid(day / "calib_imu_to_velo.txt")
        full = kitti.ego_camera(cam, velo_to_cam, self.imu_to_velo)
        self.camera = full.resized(*IMAGE_SIZE)


# The OXTS fields that poses and labels are made of: a record with any of them non-finite
# (NaN or inf) is dropped and counted.
USED_OXTS_FIELDS = ("lat", "lon", "yaw", "vf", "vl", "af", "al")


class _Drive:
    """OXTS poses of one drive plus the paths of its frames' files (nothing else loaded)."""

    def __init__(self, folder: Path, camera: int, summary: drives.BuildSummary):
        oxts_files = {int(p.stem): p for p in (folder / "oxts" / "data").glob("*.txt")}
        stamps = kitti.read_timestamps(folder / "oxts" / "timestamps.txt")
        if oxts_files and max(oxts_files) >= len(stamps):
            raise kitti.KittiFormatError(
                f"{folder / 'oxts' / 'timestamps.txt'} has {len(stamps)} lines but "
                f"{oxts_files[max(oxts_files)]} is frame {max(oxts_files)}: expected one "
                "timestamp per frame"
            )
        frames, records = [], []
        for frame in range(len(stamps)):
            path = oxts_files.get(frame)
            if path is None:
                summary.drop("missing OXTS record")
                continue
            try:
                record = kitti.read_oxts(path)
            except kitti.KittiFormatError as err:
                summary.drop("OXTS record with the wrong field count")
                print(f"warning: dropping frame {frame}: {err}", flush=True)
                continue
            bad = [n for n in USED_OXTS_FIELDS
                   if not np.isfinite(record[kitti.OXTS_FIELDS.index(n)])]
            if bad:
                summary.drop("OXTS record with non-finite values")
                print(f"warning: dropping frame {frame}: {path}: non-finite {', '.join(bad)}",
                      flush=True)
                continue
            records.append(record)
            frames.append(frame)
        self.frames = np.array(frames, np.int64)
        self.times = stamps[self.frames] if frames else np.zeros(0)
        records = np.array(records).reshape(-1, len(kitti.OXTS_FIELDS))
        if len(records):
            self.xy, self.yaw = kitti.oxts_to_planar(records)
            self.vel, self.acc = kitti.oxts_world_kinematics(records)
        self.image_dir = folder / f"image_{camera:02d}" / "data"
        self.lidar_dir = folder / "velodyne_points" / "data"


class Builder(tfds.core.GeneratorBasedBuilder):
    """KITTI raw drives with CICT labels."""

    VERSION = tfds.core.Version("1.0.0")
    RELEASE_NOTES = {"1.0.0": "Initial release."}
    MANUAL_DOWNLOAD_INSTRUCTIONS = MANUAL_DOWNLOAD_INSTRUCTIONS
    BUILDER_CONFIGS = [
        KittiRawConfig(name="default", description="70 / 10 / 20 % time blocks per drive"),
        KittiRawConfig(
            name="with_lidar", description="default plus the point clouds", with_lidar=True
        ),
        KittiRawConfig(
            name="all_train", description="every frame in train", blocks=(("train", 1.0),)
        ),
    ]
    DEFAULT_BUILDER_CONFIG_NAME = "default"

    def _info(self) -> tfds.core.DatasetInfo:
        config = self.builder_config
        features = ft.trajectory_features(config.labels.num_frames, config.labels.num_times)
        image = lambda c: tfds.features.Image(shape=(*IMAGE_SIZE, c), encoding_format="png")
        features.update(
            image=image(3),
            route=image(3),
            intention=image(1),
            world_pose=tfds.features.Tensor(shape=(3,), dtype=np.float64),
            source_time_us=tfds.features.Scalar(
                dtype=np.int64, doc="the dataset's own timestamp of t0, microseconds"
            ),
            camera=ft.camera_feature(),
        )
        if config.with_lidar:
            features["lidar"] = tfds.features.Tensor(shape=(None, 4), dtype=np.float32)
        return self.dataset_info_from_configs(
            features=tfds.features.FeaturesDict(features),
            homepage="https://www.cvlibs.net/datasets/kitti/raw_data.php",
            # Filled while generating: the calibration of every recording day built.
            metadata=ft.BuilderMetadata(),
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
        start, fraction = drives.block_span(config.blocks, split)
        summary = drives.BuildSummary(split)
        calibrations: dict[Path, _Calibration] = {}
        for folder in _drive_dirs(root):
            day = folder.parent
            if day not in calibrations:
                calibrations[day] = _Calibration(day, config.camera)
                ft.record_camera(self.info.metadata, calibrations[day].camera,
                                 pm.DEFAULT_SUPERSAMPLE)
            drive = _Drive(folder, config.camera, summary)
            summary.drives += 1
            n = len(drive.frames)
            lo, hi = int(round(start * n)), int(round((start + fraction) * n))
            summary.frames_read += hi - lo
            if hi - lo < 2:
                continue
            name = folder.name if (lo, hi) == (0, n) else f"{folder.name}[{lo}:{hi}]"
            yield from _block_examples(
                drive, np.arange(lo, hi), name, calibrations[day], config, summary
            )
        summary.finish()


def _block_examples(drive: _Drive, block, name, calib: _Calibration, config, summary):
    clean = drives.clean_drive(drive.times[block], drive.xy[block], yaw=drive.yaw[block])
    summary.add_clean(clean)
    for p, piece in enumerate(clean.pieces):
        idx = block[piece]
        times, xy, yaw = drive.times[idx], drive.xy[idx], np.unwrap(drive.yaw[idx])
        frame_ids = drive.frames[idx]
        # Missing frame numbers restart the K-map history: past maps must be consecutive.
        runs = np.split(np.arange(len(idx)), np.nonzero(np.diff(frame_ids) != 1)[0] + 1)
        for run in runs:
            reader = _FrameReader(drive, frame_ids[run], xy, yaw, run, calib, config, summary)
            yield from drive_examples(
                name if len(clean.pieces) == 1 else f"{name}#{p}",
                times,
                xy,
                yaw,
                frame_ids[run],
                reader.potential_map,
                config.labels,
                summary,
                velocities=drive.vel[idx],
                accelerations=drive.acc[idx],
                frame_pose_index=run,
                extras=reader.extras,
                time_origin=float(drive.times[0]),
            )


class _FrameReader:
    """Reads and labels the frames of one run lazily, in order (bounded memory)."""

    def __init__(self, drive, frame_ids, xy, yaw, pose_index, calib, config, summary):
        self.drive, self.frame_ids, self.xy, self.yaw = drive, frame_ids, xy, yaw
        self.pose_index, self.calib, self.config, self.summary = pose_index, calib, config, summary
        self.current: dict = {}

    def _lidar(self, frame: int) -> np.ndarray | None:
        path = self.drive.lidar_dir / f"{frame:010d}.bin"
        if not path.is_file():
            self.summary.drop("missing point cloud")
            return None
        try:
            points = kitti.read_velodyne(path)
        except kitti.KittiFormatError as err:
            self.summary.drop("truncated point cloud")
            print(f"warning: dropping frame {frame}: {err}", flush=True)
            return None
        if len(points) == 0:  # a sweep always has returns (the ground): this is no sweep
            self.summary.drop("empty point cloud")
            print(f"warning: dropping frame {frame}: {path}: 0 bytes, an empty sweep", flush=True)
            return None
        finite = np.all(np.isfinite(points), axis=1)
        if not np.all(finite):  # the sensor writes no NaN or inf: the file is damaged
            self.summary.drop("point cloud with non-finite values")
            print(f"warning: dropping frame {frame}: {path}: {int(np.sum(~finite))} of "
                  f"{len(points)} points are not finite (first row {int(np.argmin(finite))})",
                  flush=True)
            return None
        return kitti.velodyne_to_ego(points, self.calib.imu_to_velo)

    def potential_map(self, f: int) -> np.ndarray | None:
        frame = int(self.frame_ids[f])
        points = self._lidar(frame)
        if points is None:
            return None
        i = int(self.pose_index[f])
        path = lb.future_path(self.xy, self.yaw, i, intention.INTENTION_LENGTH)
        mask = intention.intention_mask(path, self.calib.camera)
        self.current = {"frame": frame, "mask": mask, "points": points}
        return pm.potential_map_from_sensors(mask, points, self.calib.camera)

    def extras(self, f: int) -> dict | None:
        frame = int(self.frame_ids[f])
        path = self.drive.image_dir / f"{frame:010d}.png"
        image = cv2.imread(str(path), cv2.IMREAD_COLOR) if path.is_file() else None
        if image is None:
            reason = "undecodable camera image" if path.is_file() else "missing camera image"
            self.summary.drop(reason)
            if path.is_file():
                print(f"warning: dropping frame {frame}: OpenCV cannot decode {path}", flush=True)
            return None
        width, height = self.calib.image_size
        if image.shape[:2] != (height, width):
            # The camera of the labels is the calibration's: another size is another image.
            self.summary.drop(f"camera image of another size than {self.calib.size_key}")
            print(
                f"warning: dropping frame {frame}: {path} is {image.shape[1]} x "
                f"{image.shape[0]}, but {self.calib.cam_to_cam} gives {self.calib.size_key} "
                f"{width} x {height}",
                flush=True,
            )
            return None
        image = cv2.resize(image, IMAGE_SIZE[::-1], interpolation=cv2.INTER_AREA)[..., ::-1]
        i = int(self.pose_index[f])
        pose = np.array([self.xy[i, 0], self.xy[i, 1], self.yaw[i]], np.float64)
        route = route_map.draw_route_map(self.xy, self.xy[i], self.yaw[i], output_shape=IMAGE_SIZE)
        out = {
            "image": ft.png_bytes(np.ascontiguousarray(image)),
            "route": ft.png_bytes(route),
            "intention": ft.png_bytes(self.current["mask"]),
            "world_pose": pose,
            "camera": ft.camera_example(self.calib.camera),
        }
        if self.config.with_lidar:
            out["lidar"] = self.current["points"]
        return out
