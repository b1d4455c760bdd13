"""Oxford RobotCar / Radar RobotCar traversals: odometry ground-truth paths and the centre
stereo camera (undistorted with the SDK camera models when given), with potential maps of
the intention fused with ``velodyne_left`` LiDAR obstacles where the traversal has them.

Download (Oxford Robotics Institute, CC BY-NC-SA 4.0; cite Maddern et al., IJRR 2017 and
Barnes et al., ICRA 2020) from https://robotcar-dataset.robots.ox.ac.uk (or
https://oxford-robotics-institute.github.io/radar-robotcar-dataset) the traversals you want,
with their ``vo`` (or radar odometry) and ``stereo_centre`` archives::

    MANUAL_DIR/2014-05-06-12-54-54/
      vo/vo.csv                       (or radar_odometry.csv, gt/radar_odometry.csv)
      stereo.timestamps               (optional: otherwise the image names are used)
      stereo/centre/TIMESTAMP.png     (Bayer GBRG, 1280 x 960)
      velodyne_left.timestamps        (optional, Radar RobotCar: otherwise the file names)
      velodyne_left/TIMESTAMP.bin     (optional, Radar RobotCar: float32 4 x N x, y, z, i)
    MANUAL_DIR/models/                (optional: the SDK's camera models of the centre camera)
      stereo_narrow_left.txt          (fx fy cx cy, then the 4 x 4 G_camera_image)
      stereo_narrow_left_distortion_lut.bin
    MANUAL_DIR/extrinsics/velodyne_left.txt   (optional: SDK extrinsics, x y z roll pitch yaw)

Build and load::

    cict build-dataset robotcar --manual-dir MANUAL_DIR --data-dir ~/tensorflow_datasets
    cict build-dataset robotcar --config with_lidar --manual-dir MANUAL_DIR
    cict build-dataset robotcar --config with_intention --manual-dir MANUAL_DIR  (needs models/)

    from data_pipelines import build
    train = build.data_source("robotcar/default", "train", data_dir)

What an example holds (``data_pipelines.features`` plus ``image``: the centre camera
demosaiced with OpenCV, undistorted and resized to 128 x 256 RGB, ``world_pose`` and, in
``with_lidar``, ``lidar``: the (N, 4) float32 scan of the frame in the ego frame, empty for
traversals without ``velodyne_left``, and, in ``with_intention``, ``intention``: I_gt, 128 x
256 x 1, the next 30 m of path, vehicle half-width either side, projected with the camera
of the SDK model, which that config requires: ``cict_jax.intention``; with it ``camera``,
that undistorted camera at 128 x 256, also the builder metadata's ``camera``): the potential
maps
hold the intention drawn directly on the ground grid (the 30 m future path of each past
frame in its own ego frame, as ``kitti_odometry``; no camera projection is needed for it)
fused with the LiDAR obstacles of the frame's nearest ``velodyne_left`` scan
(``cict_jax.potential_map.obstacle_mask_from_lidar``: returns over 0.2 m, grown by the
vehicle half-width); labels that drive into those obstacles are relabelled
(``cict_jax.relabel``). The K = 10 past maps are every second frame of the 16 Hz camera
(0.125 s apart, close to the original's 0.11 s); labels over 3 s.

Undistortion: when ``MANUAL_DIR/models`` holds the centre camera's model
(``stereo_narrow_left``, as the SDK's ``CameraModel`` picks for ``stereo/centre``), every
demosaiced image is remapped through its distortion LUT (bilinear, ``cv2.remap``) before the
resize; a LUT whose size is not the image's is an error naming it. Without models the images
are kept as recorded, and the summary says how many.

Conventions converted once, here: the odometry relative poses are chained as the RobotCar
SDK does (``cict_jax.io.robotcar``) and converted from RobotCar axes (x forward, y right,
z down) to the ego convention (docs/conventions.md, "Frames and units": y left); poses are
interpolated linearly (positions and yaw) to
the image timestamps. Positions are those of the odometry frame (the stereo camera);
``camera_ahead_of_rear_axle`` (metres, default 0) moves them back along the heading. LiDAR:
sensor -> stereo frame by ``MANUAL_DIR/extrinsics/velodyne_left.txt`` when present, else the
SDK's published values (``cict_jax.io.robotcar.DEFAULT_VELODYNE_LEFT_EXTRINSICS``), then to
the ego frame with the stereo camera ``stereo_height`` metres above the ground (default
1.5 m, an estimate of the roof mount: set it for your vehicle) and
``camera_ahead_of_rear_axle`` ahead of the origin.

Splits: 70 / 10 / 20 % contiguous time blocks of each traversal (paper; ``default``) or
all in train (``all_train``). Cleaning, counted in the summary printed per split: frames
outside the odometry's time range or in an odometry gap over 1 s, with a missing or
undecodable image, an image of another size than the traversal's first decodable one (one
camera per traversal: never resized into the others; a warning names the file), with
non-finite, repeated or backward timestamps, or (traversals with ``velodyne_left``) with no
scan within ``lidar_tolerance`` (0.05 s), a listed scan whose file is missing, a truncated
scan, a scan with values the sensor cannot give (returns beyond 150 m, intensities that are
not integers in 0..255: what a scan cut short by whole points reads as, see
``cict_jax.io.robotcar.velodyne_problems``) or an empty scan (no returns: a sweep always has
some, so an empty one is no sweep, not a sweep without obstacles) are dropped, a warning
naming the file; non-finite returns of a scan are removed (a warning names the file); gaps
over 0.5 s and jumps over 70 m/s split the drive (``data_pipelines.drives``). A malformed
odometry row, intrinsics file, extrinsics file or a LUT of the wrong size is an error naming
the file (and line); a camera model with only one of its two files is an error.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import tensorflow_datasets as tfds

from cict_jax import intention as it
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
  MANUAL_DIR/TRAVERSAL/velodyne_left/TIMESTAMP.bin   [velodyne_left.timestamps]  (optional)

Optionally, to undistort the images and place the LiDAR, copy from the RobotCar SDK
(https://github.com/ori-mrg/robotcar-dataset-sdk):

  MANUAL_DIR/models/stereo_narrow_left.txt, stereo_narrow_left_distortion_lut.bin
  MANUAL_DIR/extrinsics/velodyne_left.txt

then run: cict build-dataset robotcar --manual-dir MANUAL_DIR --data-dir DATA_DIR
"""

IMAGE_SIZE = (128, 256)
ODOMETRY_FILES = ("vo/vo.csv", "gt/radar_odometry.csv", "radar_odometry.csv")
MAX_ODOMETRY_GAP = 1.0  # seconds between odometry samples that a frame may fall into
CAMERA_MODEL = "stereo_narrow_left"  # the SDK's model of stereo/centre


@dataclasses.dataclass(eq=False)
class RobotCarConfig(tfds.core.BuilderConfig):
    """Attributes:
    blocks: (split, fraction) contiguous time blocks of each traversal.
    camera_ahead_of_rear_axle: metres from the rear axle forward to the odometry frame.
    stereo_height: metres from the ground up to the stereo camera (LiDAR to ego frame).
    lidar_tolerance: seconds between a frame and the nearest ``velodyne_left`` scan kept.
    with_lidar: store each frame's scan (ego frame) as ``lidar``.
    with_intention: store I_gt projected with the SDK camera model as ``intention`` (needs
      ``MANUAL_DIR/models``).
    labels: :class:`LabelSettings` (default: past maps every second 16 Hz frame).
    """

    blocks: tuple[tuple[str, float], ...] = (("train", 0.7), ("validation", 0.1), ("test", 0.2))
    camera_ahead_of_rear_axle: float = 0.0
    stereo_height: float = 1.5
    lidar_tolerance: float = 0.05
    with_lidar: bool = False
    with_intention: bool = False
    labels: LabelSettings = dataclasses.field(
        default_factory=lambda: LabelSettings(map_step=2)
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


def _image_shape(folder: Path, frames_us: np.ndarray) -> tuple[int, int] | None:
    """(H, W) of the traversal's first decodable stereo/centre image, the size all of its
    images must have (None when none decodes: each frame is then dropped as undecodable)."""
    for stamp in frames_us:
        path = folder / "stereo" / "centre" / f"{int(stamp)}.png"
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() else None
        if raw is not None and raw.ndim == 2 and raw.dtype == np.uint8:
            return raw.shape
    return None


class _CameraModel:
    """The centre camera's SDK model: intrinsics checked once, the LUT read for the first
    image size seen (a traversal whose images have another size is an error naming the LUT;
    odd images within a traversal are dropped before they get here)."""

    def __init__(self, models: Path):
        self.intrinsics_path = models / f"{CAMERA_MODEL}.txt"
        self.lut_path = models / f"{CAMERA_MODEL}_distortion_lut.bin"
        present = [p.is_file() for p in (self.intrinsics_path, self.lut_path)]
        self.available = all(present)
        if any(present) and not self.available:
            missing = self.lut_path if present[0] else self.intrinsics_path
            raise FileNotFoundError(
                f"{missing}: missing; a camera model needs both {self.intrinsics_path.name} "
                f"and {self.lut_path.name} (or neither, to keep the images distorted)"
            )
        self.intrinsics = rc.read_intrinsics(self.intrinsics_path) if self.available else None
        self.maps: tuple[np.ndarray, np.ndarray] | None = None
        self.undistorted = self.kept = 0
        self.ego_cameras: dict[tuple, object] = {}  # every camera an example was labelled with

    def ego_camera(self, image_shape, config) -> object:
        """The undistorted camera on the ego frame, resized to the stored image."""
        full = rc.ego_camera(
            self.intrinsics, image_shape, config.stereo_height, config.camera_ahead_of_rear_axle
        )
        camera = full.resized(*IMAGE_SIZE)
        self.ego_cameras.setdefault((tuple(image_shape), config.stereo_height,
                                     config.camera_ahead_of_rear_axle), camera)
        return camera

    def apply(self, rgb: np.ndarray) -> np.ndarray:
        if not self.available:
            self.kept += 1
            return rgb
        if self.maps is None or self.maps[0].shape != rgb.shape[:2]:
            self.maps = rc.read_distortion_lut(self.lut_path, rgb.shape[:2])
        self.undistorted += 1
        return rc.undistort(rgb, *self.maps)


class _Scans:
    """The ``velodyne_left`` scans of one traversal: timestamps and paths (read lazily)."""

    def __init__(self, folder: Path):
        self.folder = folder / "velodyne_left"
        self.present = self.folder.is_dir()
        listing = folder / "velodyne_left.timestamps"
        if not self.present:
            self.stamps = np.zeros(0, np.int64)
        elif listing.is_file():
            self.stamps = np.sort(rc.read_timestamps(listing))
        else:
            names = [p.stem for p in self.folder.glob("*.bin")]
            self.stamps = np.array(sorted(int(n) for n in names if n.isdigit()), np.int64)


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
    """RobotCar traversals with potential maps of the intention and LiDAR obstacles."""

    VERSION = tfds.core.Version("1.1.0")
    RELEASE_NOTES = {
        "1.0.0": "Initial release.",
        "1.1.0": "Undistortion with the SDK camera models; velodyne_left obstacles in the "
        "maps and relabelling; with_lidar config.",
    }
    MANUAL_DOWNLOAD_INSTRUCTIONS = MANUAL_DOWNLOAD_INSTRUCTIONS
    BUILDER_CONFIGS = [
        RobotCarConfig(name="default", description="70 / 10 / 20 % time blocks per traversal"),
        RobotCarConfig(
            name="with_lidar", description="default plus the point clouds", with_lidar=True
        ),
        RobotCarConfig(
            name="with_intention",
            description="default plus I_gt projected with the SDK camera model",
            with_intention=True,
        ),
        RobotCarConfig(
            name="all_train", description="every frame in train", blocks=(("train", 1.0),)
        ),
    ]
    DEFAULT_BUILDER_CONFIG_NAME = "default"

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
        if self.builder_config.with_lidar:
            features["lidar"] = tfds.features.Tensor(shape=(None, 4), dtype=np.float32)
        if self.builder_config.with_intention:
            features["intention"] = tfds.features.Image(
                shape=(*IMAGE_SIZE, 1), encoding_format="png"
            )
            features["camera"] = ft.camera_feature()
        return self.dataset_info_from_configs(
            features=tfds.features.FeaturesDict(features),
            homepage="https://robotcar-dataset.robots.ox.ac.uk",
            # with_intention: the undistorted camera of the images, filled while generating.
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
        camera = _CameraModel(root / "models")
        if config.with_intention and not camera.available:
            raise FileNotFoundError(
                f"{camera.intrinsics_path}, {camera.lut_path}: missing; the with_intention "
                "config projects I_gt with the centre camera's SDK model\n"
                + MANUAL_DOWNLOAD_INSTRUCTIONS
            )
        extrinsics_path = root / "extrinsics" / "velodyne_left.txt"
        extrinsics = (
            rc.read_extrinsics(extrinsics_path)
            if extrinsics_path.is_file()
            else rc.DEFAULT_VELODYNE_LEFT_EXTRINSICS
        )
        without_lidar = 0
        for folder, odometry in _traversals(root):
            summary.drives += 1
            scans = _Scans(folder)
            without_lidar += not scans.present
            stamps, rel = rc.read_relative_poses(odometry)
            pose_xy, pose_yaw = rc.planar(rc.chain_relative_poses(rel))
            pose_t = stamps / 1e6
            # Poses after a non-finite relative pose are unknown: keep the finite prefix.
            finite = np.cumprod(np.all(np.isfinite(pose_xy), -1) & np.isfinite(pose_yaw)) > 0
            pose_t, pose_xy, pose_yaw = pose_t[finite], pose_xy[finite], pose_yaw[finite]
            frames_us = _frame_times(folder)
            image_shape = _image_shape(folder, frames_us)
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
                reader = _FrameReader(
                    folder, block_us[idx], xy[idx], yaw[idx], config, summary, camera, scans,
                    extrinsics, image_shape,
                )
                yield from drive_examples(
                    name, block_us[idx] / 1e6, xy[idx], yaw[idx], lo + idx,
                    reader.potential_map, config.labels, summary, extras=reader.extras,
                    time_origin=float(frames_us.min()) / 1e6,
                )
        models = (
            f"undistorted with {camera.lut_path}: {camera.undistorted}"
            if camera.available
            else f"not undistorted (no camera model in {root / 'models'}): {camera.kept}"
        )
        print(
            f"[{split}] images {models}; traversals without velodyne_left "
            f"(maps without obstacles): {without_lidar}",
            flush=True,
        )
        for ego_camera in camera.ego_cameras.values():
            ft.record_camera(self.info.metadata, ego_camera, pm.DEFAULT_SUPERSAMPLE)
        summary.finish()


class _FrameReader:
    """Maps and extras of one continuous piece, read lazily in order (bounded memory)."""

    def __init__(self, folder, stamps_us, xy, yaw, config, summary, camera, scans, extrinsics,
                 image_shape):
        self.folder, self.stamps_us, self.xy, self.yaw = folder, stamps_us, xy, yaw
        self.image_shape = image_shape
        self.config, self.summary, self.camera, self.scans = config, summary, camera, scans
        self.extrinsics = extrinsics
        tolerance = int(round(config.lidar_tolerance * 1e6))
        self.scan_index = rc.nearest_within(stamps_us, scans.stamps, tolerance)
        self.points: dict[int, np.ndarray] = {}

    def _lidar(self, i: int) -> np.ndarray | None:
        if not self.scans.present:
            return np.zeros((0, 4), np.float32)
        k = int(self.scan_index[i])
        if k < 0:
            self.summary.drop(f"no velodyne_left scan within {self.config.lidar_tolerance:g} s")
            return None
        path = self.scans.folder / f"{int(self.scans.stamps[k])}.bin"
        if not path.is_file():
            self.summary.drop("missing velodyne_left scan")
            return None
        frame = int(self.stamps_us[i])
        try:
            points = rc.read_velodyne(path)
        except rc.RobotCarFormatError as err:
            self.summary.drop("truncated velodyne_left scan")
            print(f"warning: dropping frame {frame}: {err}", flush=True)
            return None
        problems = rc.velodyne_problems(points)
        if problems:
            self.summary.drop("velodyne_left scan out of the sensor's range")
            print(f"warning: dropping frame {frame}: {path}: {', '.join(problems)} (a scan cut "
                  "short by whole points reads so)", flush=True)
            return None
        finite = np.all(np.isfinite(points[:, :3]), axis=1)
        if not np.all(finite):
            print(f"warning: {path}: removing {int(np.sum(~finite))} non-finite returns",
                  flush=True)
            points = points[finite]
        if len(points) == 0:  # a sweep always has returns (the ground): this is no sweep
            self.summary.drop("empty velodyne_left scan")
            print(f"warning: dropping frame {frame}: {path}: no returns, an empty sweep",
                  flush=True)
            return None
        return rc.velodyne_to_ego(
            points, self.extrinsics, self.config.stereo_height,
            self.config.camera_ahead_of_rear_axle,
        )

    def potential_map(self, i: int) -> np.ndarray | None:
        points = self._lidar(i)
        if points is None:
            return None
        if self.config.with_lidar:
            self.points = {i: points}
        path = lb.future_path(self.xy, self.yaw, i, self.config.labels.path_length)
        goal = pm.draw_path(path)
        obstacles = pm.obstacle_mask_from_lidar(points)
        return pm.fuse(goal, obstacles)

    def extras(self, i: int) -> dict | None:
        path = self.folder / "stereo" / "centre" / f"{int(self.stamps_us[i])}.png"
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() else None
        if raw is None or raw.ndim != 2 or raw.dtype != np.uint8:
            what = "undecodable" if path.is_file() else "missing"
            self.summary.drop(f"{what} stereo/centre image")
            if path.is_file():
                print(f"warning: dropping the frame of {path}: not an 8-bit Bayer PNG", flush=True)
            return None
        if raw.shape != self.image_shape:
            # One camera per traversal: another size is another (or a broken) image.
            self.summary.drop("stereo/centre image of another size")
            (h, w), (rh, rw) = raw.shape, self.image_shape
            print(f"warning: dropping the frame of {path}: {path.name} is {w} x {h}, the "
                  f"traversal's images {rw} x {rh}", flush=True)
            return None
        rgb = self.camera.apply(rc.demosaic(raw))
        rgb = cv2.resize(rgb, IMAGE_SIZE[::-1], interpolation=cv2.INTER_AREA)
        out = {
            "image": ft.png_bytes(rgb),
            "world_pose": np.array([self.xy[i, 0], self.xy[i, 1], self.yaw[i]], np.float64),
        }
        if self.config.with_lidar:
            out["lidar"] = self.points[i]
        if self.config.with_intention:
            path = lb.future_path(self.xy, self.yaw, i, it.INTENTION_LENGTH)
            camera = self.camera.ego_camera(raw.shape[:2], self.config)
            out["intention"] = ft.png_bytes(it.intention_mask(path, camera)[..., None])
            out["camera"] = ft.camera_example(camera)
        return out
