"""synthetic_driving: expert drives in generated towns, with every input and label CICT uses.

No download: everything is generated (``cict_jax.sim``). Build and load::

    cict build-dataset synthetic_driving --config tiny  --data-dir ~/tensorflow_datasets
    cict build-dataset synthetic_driving --config small --data-dir ~/tensorflow_datasets
    cict build-dataset synthetic_driving --config drive --data-dir ~/tensorflow_datasets

    from data_pipelines import build
    train = build.data_source("synthetic_driving/small", "train", data_dir)
    example = train[0]   # dict of NumPy arrays, images decoded

How it is made: each split has its own towns (seeds ``SPLIT_TOWN_SEEDS[split] + i``; train,
validation and test never share a town, as the paper tests in a town it did not train in).
In each town several drives are recorded at 10 Hz with the expert driver
(``cict_jax.sim.expert``; a fresh route, driver style, lighting and traffic density per
drive; recording starts after ``warmup_frames`` of driving, by default ``WARMUP_FRAMES``
(10 s), once the ego is under way and the traffic has left its random initial placement; the
``drive`` configs start at rest, as closed-loop episodes do). Every frame is rendered (camera,
LiDAR), its intention mask I_gt (next 30 m driven) and potential map C (IPM of I_gt plus
LiDAR obstacles) are built, and its 3 s trajectory label is cut (``cict_jax.labels``) and
relabelled where the recorded future drives into an obstacle of C (``cict_jax.relabel``;
``relabelled`` says so). The first K - 1 frames of a recording only serve as history and the
last 3 s only as future, so every example has K real past frames and a complete label.

Recovery data (``drive``; ``drive_clean`` records the same drives without noise): a config
with ``noise`` records a ``perturbed_fraction`` of each town's drives with action noise
(``cict_jax.sim.drive.ActionNoise``: short seeded episodes of steering and throttle/brake
offsets added to the command the expert executes, while the expert keeps driving and
recovers). The label of a frame is the future actually driven, so a frame whose label window
(frames t0 .. t0 + 3 s) holds a perturbed command would teach the noise: it is not an example
(it may still serve as history). Frames right after an episode are examples: they show the
expert bringing the car back to the lane centre and its speed. ``drive_recovery`` adds
lane-centre offsets (the expert steers for a centre moved 1-2.5 m aside, released at once);
``drive_drift`` makes most episodes drifts (the steering held off the expert's command, which
it does not counter), so its recordings also start recoveries with the car heading away from
its lane, up to 2 m off.
The builder prints how many frames were dropped (``dropped_perturbed``) per split.

Features: ``data_pipelines.features.trajectory_features`` (``past_maps``: the K = 10 potential
maps of frames t0-9 .. t0, each in its own ego frame; ``v0``; ``trajectory``; ``relabelled``;
``command`` from the route; ``drive``; ``frame``; ``timestamp``) plus:

  * ``image``: camera RGB at t0, 128 x 256 x 3 PNG (CARLA rig: HFOV 120 deg, 2.5 m high,
    0.5 m ahead of the rear axle, level);
  * ``past_images``: the K camera images of frames t0-9 .. t0 (oldest first, the last equals
    ``image``), JPEG quality 90, for the "no intention" baselines. They are stored inside
    every example (not as references to other records) so that any record can be read alone
    after tfds' shuffling; JPEG keeps them ~5 kB each;
  * ``route_map``: route map R at t0, 128 x 256 x 3 PNG, cropped with the noisy GPS / yaw;
  * ``intention``: I_gt at t0, 128 x 256 x 1 PNG (255 on the path band);
  * ``lidar``: (N, 4) float32 ego-frame (x, y, z, intensity), 32 beams, 360 deg,
    ``LIDAR_AZIMUTH_STEPS`` rays per beam, range 50 m;
  * ``gps``: (2,) float64 noisy world position, m; ``imu_yaw``: noisy yaw, rad;
  * ``pose``: (3,) float64 true rear-axle (x, y, yaw) in the town frame;
  * ``motion_history`` (version 1.1.0 on): the ego's motion at frames t0-9 .. t0
    (``data_pipelines.features.motion_history``): positions in the ego frame of t0, speeds
    and yaw rates (the yaw change since the previous recorded frame over 0.1 s), from the
    true poses and speeds of the log, for the VTGNet-style baseline;
  * ``accel``, ``steer``: the expert's longitudinal acceleration (m/s^2) and steering angle
    (rad) over the next 0.1 s; ``town``: the town seed; ``density``: traffic density;
  * configs with ``noise`` only: ``perturbed_drive``, True when the example's drive was
    recorded with action noise; ``recovering``, seconds from the end of the drive's last
    perturbation episode to t0 (-1 when none came before t0).

Size on disk: about 260 kB per example (LiDAR ~150 kB, the ten past maps ~55 kB, the ten
past images ~50 kB, camera ~15 kB, route map ~6 kB); ``small`` (12,000 examples) takes 3.0 GB,
``tiny`` (36 examples) 8 MB, ``full`` (100,000 examples) about 26 GB.
``drive`` (96 drives, 72 of them perturbed, which lose about 28 % of their candidate frames
to the label rule: 18,293 examples, train 15,222 / validation 1,486 / test 1,585) about
4.7 GB; it builds in 194 s with 2 workers on 2 idle cores. ``drive_clean`` (the same 96
drives without noise, 24,000 examples, the baseline for measuring what the recovery data
does) about 6 GB.

Float64 features (``pose``, ``gps``, ``imu_yaw``, ``timestamp``) are stored by tfds as 32-bit
floats (its example format has no 64-bit float list): town coordinates keep ~0.1 mm.

``small`` and ``full`` generate in worker processes (spawned): a script that builds them must
do so under ``if __name__ == "__main__":``; ``cict build-dataset`` does. Building streams: at
most 2 x ``workers`` drives are in flight and tfds' shuffler spills to disk beyond
``SHUFFLE_BUFFER_BYTES`` (``data_pipelines.tfds_compat`` makes that work without TensorFlow),
so a build stays under ~1.5 GB of memory (all processes together) for every config.
"""

from __future__ import annotations

import collections
import dataclasses
import multiprocessing
import os
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import tensorflow_datasets as tfds
from tensorflow_datasets.core import shuffle as tfds_shuffle

from cict_jax import config as config_lib
from cict_jax import route_map as route_map_lib
from cict_jax.sim import camera as camera_lib
from cict_jax.sim import drive as drive_lib
from cict_jax.sim import lidar as lidar_lib
from cict_jax.sim import routing, traffic
from cict_jax.sim import town as town_lib
from cict_jax.sim import world as world_lib
from data_pipelines import features as ft
from data_pipelines import tfds_compat

SPLIT_TOWN_SEEDS = {"train": 100_000, "validation": 200_000, "test": 300_000}
LIDAR_AZIMUTH_STEPS = 360
JPEG_QUALITY = 90
HORIZON_FRAMES = 30  # 3 s at 10 Hz after the last example of a drive
WARMUP_FRAMES = 100  # 10 s driven before a recording starts
IMAGE_SHAPE = (128, 256)
SHUFFLE_BUFFER_BYTES = 256 << 20
MAX_WORKERS = 8


@dataclasses.dataclass(eq=False)
class SyntheticDrivingConfig(tfds.core.BuilderConfig):
    """What a config generates.

    Attributes:
      town: the town generator parameters.
      towns: (split, number of towns) pairs.
      drives_per_town: expert drives recorded per town.
      examples_per_drive: examples per drive (frames recorded: this plus K - 1 + 30).
      densities: (traffic density, weight) pairs drawn per drive.
      num_frames: K, past frames per example.
      workers: generator processes: 0 generates in the building process, -1 one per CPU core
        (at most ``MAX_WORKERS``). The examples do not depend on it.
      noise: the action noise of perturbed drives (None: every drive is clean).
      perturbed_fraction: fraction of each town's drives recorded with ``noise`` (the last
        ``round(perturbed_fraction * drives_per_town)`` drive indices of every town); their
        frames whose label window holds a perturbed command are dropped, so they give fewer
        than ``examples_per_drive`` examples.
      warmup_frames: frames driven before the recording starts (0: it starts at rest, as a
        closed-loop episode does).
      takeover_logs: the train split also holds the examples of the closed-loop takeover
        recordings in the manual directory (``cict collect-takeovers``: a trained policy
        drives, the expert takes over; ``cict_jax.closed_loop.takeover``), DAgger's aggregate
        of the expert data and the on-policy data.
      relabelled_logs: those logs are relabelled ones (``cict collect-takeovers --relabel``:
        the policy drives throughout and every frame is labelled by an expert rollout), not
        takeover logs; a log of the other kind is refused.
    """

    town: town_lib.TownConfig = dataclasses.field(default_factory=town_lib.TownConfig)
    towns: tuple[tuple[str, int], ...] = (("train", 8), ("validation", 2), ("test", 2))
    drives_per_town: int = 4
    examples_per_drive: int = 250
    densities: tuple[tuple[str, float], ...] = (("empty", 0.2), ("regular", 0.5), ("dense", 0.3))
    num_frames: int = ft.DEFAULT_NUM_FRAMES
    workers: int = -1
    noise: drive_lib.ActionNoise | None = None
    perturbed_fraction: float = 0.0
    warmup_frames: int = WARMUP_FRAMES
    takeover_logs: bool = False
    relabelled_logs: bool = False

    def __post_init__(self) -> None:
        if self.warmup_frames < 0:
            raise ValueError(
                f"SyntheticDrivingConfig.warmup_frames: expected >= 0, got {self.warmup_frames}"
            )
        if not 0.0 <= self.perturbed_fraction <= 1.0:
            raise ValueError(
                "SyntheticDrivingConfig.perturbed_fraction: expected a fraction in [0, 1], got "
                f"{self.perturbed_fraction}"
            )
        if self.takeover_logs and self.noise is None:
            raise ValueError(
                "SyntheticDrivingConfig: takeover_logs needs noise (an ActionNoise): its "
                "examples carry perturbed_drive and recovering"
            )
        if self.relabelled_logs and not self.takeover_logs:
            raise ValueError(
                "SyntheticDrivingConfig: relabelled_logs needs takeover_logs (the logs are read "
                "from the manual directory)"
            )
        if self.perturbed_fraction > 0 and self.noise is None:
            raise ValueError(
                "SyntheticDrivingConfig: perturbed_fraction > 0 needs noise (an ActionNoise)"
            )
        for split, n in self.towns:
            if split not in SPLIT_TOWN_SEEDS:
                raise ValueError(
                    f"SyntheticDrivingConfig.towns: unknown split {split!r}; expected one of "
                    f"{sorted(SPLIT_TOWN_SEEDS)}"
                )
            if n < 1:
                raise ValueError(f"SyntheticDrivingConfig.towns: {split} needs >= 1 town, got {n}")
        for density, _ in self.densities:
            traffic.check_density(density)
        if self.drives_per_town < 1 or self.examples_per_drive < 1 or self.num_frames < 1:
            raise ValueError(
                "SyntheticDrivingConfig: drives_per_town, examples_per_drive and num_frames "
                "must be >= 1"
            )


TINY_TOWN = town_lib.TownConfig(num_blocks_x=2, num_blocks_y=2, link_removal=0.0)
# `drive` and `drive_clean` record the same drives, with and without action noise. They start
# at rest, as every closed-loop episode does: after a warm-up, slow frames are almost all
# turns, and a model learns that low speed means turning.
_DRIVE_SIZE = dict(
    towns=(("train", 20), ("validation", 2), ("test", 2)), drives_per_town=4,
    examples_per_drive=250, warmup_frames=0,
)

RECOVERY_NOISE = drive_lib.ActionNoise(gap=(4.0, 10.0), duration=(1.5, 3.0), lateral=(1.0, 2.5))
# Three of four episodes hold the steering 0.015-0.035 rad off: at 6 m/s (the median speed of
# the releases) over 1.5-3 s the car turns 4-16 degrees away from its lane and is released up
# to 2 m aside, still heading out.
DRIFT_NOISE = dataclasses.replace(
    RECOVERY_NOISE, drift=(0.015, 0.035), drift_probability=0.75, drift_release_offset=2.0
)

_TINY_CONFIG = SyntheticDrivingConfig(
    name="tiny",
    description="for tests: one small town per split, a few dozen examples",
    town=TINY_TOWN,
    towns=(("train", 1), ("validation", 1), ("test", 1)),
    drives_per_town=1,
    examples_per_drive=12,
    densities=(("regular", 1.0),),
    workers=0,
)


class Builder(tfds.core.GeneratorBasedBuilder):
    """Synthetic driving: camera, LiDAR, GPS/IMU, route maps, intention and potential maps,
    and 3 s trajectory labels of an expert driver in generated towns."""

    VERSION = tfds.core.Version("1.1.0")
    # Builds of older versions stay readable (``data_pipelines.build.get_builder`` opens the
    # newest version built in a data directory), with the features that version had.
    SUPPORTED_VERSIONS = [tfds.core.Version("1.0.0")]
    RELEASE_NOTES = {
        "1.0.0": "Initial release.",
        "1.1.0": "motion_history: the ego's positions (ego frame of t0), speeds and yaw rates "
                 "at the K past frames, for the VTGNet-style baseline.",
    }
    BUILDER_CONFIGS = [
        _TINY_CONFIG,
        SyntheticDrivingConfig(
            name="small",
            description="the demo: 48 drives in 12 towns (8 / 2 / 2), 12,000 examples",
            towns=(("train", 8), ("validation", 2), ("test", 2)),
            drives_per_town=4,
            examples_per_drive=250,
        ),
        SyntheticDrivingConfig(
            name="full",
            description="40 / 5 / 5 towns, 5 drives each, 400 examples a drive: 100,000 examples",
            towns=(("train", 40), ("validation", 5), ("test", 5)),
            drives_per_town=5,
            examples_per_drive=400,
        ),
        SyntheticDrivingConfig(
            name="drive",
            description=(
                "closed-loop training: 96 drives in 24 towns (20 / 2 / 2), 3 of 4 drives a "
                "town with action noise (recovery data); about 19,000 examples"
            ),
            **_DRIVE_SIZE,
            noise=drive_lib.ActionNoise(),
            perturbed_fraction=0.75,
        ),
        SyntheticDrivingConfig(
            name="drive_recovery",
            description=(
                "the drives of `drive` with lateral perturbations too: 3 of 4 drives a town "
                "also steer for a lane centre moved 1-2.5 m aside, released at once, so the "
                "recordings show recoveries from up to about 1.5 m off the lane centre"
            ),
            **_DRIVE_SIZE,
            noise=RECOVERY_NOISE,
            perturbed_fraction=0.75,
        ),
        SyntheticDrivingConfig(
            name="drive_drift",
            description=(
                "the drives of `drive_recovery` where 3 of 4 perturbation episodes hold the "
                "steering 0.015-0.035 rad off the expert's instead, so the recordings also "
                "recover from heading several degrees away from the lane centre, metres off"
            ),
            **_DRIVE_SIZE,
            noise=DRIFT_NOISE,
            perturbed_fraction=0.75,
        ),
        SyntheticDrivingConfig(
            name="drive_takeover",
            description=(
                "the drives of `drive_recovery` plus, in the train split, the frames of "
                "closed-loop takeover recordings (`cict collect-takeovers`, read from "
                "--manual-dir) that the expert drove: states a trained policy reached, "
                "labelled by the expert (DAgger)"
            ),
            **_DRIVE_SIZE,
            noise=RECOVERY_NOISE,
            perturbed_fraction=0.75,
            takeover_logs=True,
        ),
        SyntheticDrivingConfig(
            name="drive_relabel",
            description=(
                "the drives of `drive_recovery` plus, in the train split, every frame of "
                "closed-loop drives of a trained policy (`cict collect-takeovers --relabel`, "
                "read from --manual-dir), each labelled by the expert taking over from that "
                "state: DAgger's relabelled on-policy data"
            ),
            **_DRIVE_SIZE,
            noise=RECOVERY_NOISE,
            perturbed_fraction=0.75,
            takeover_logs=True,
            relabelled_logs=True,
        ),
        dataclasses.replace(
            _TINY_CONFIG,
            name="tiny_relabel",
            description=(
                "for tests and smoke runs of `cict dagger`: `tiny` (its towns and its drives, "
                "without noise) plus the relabelled logs of --manual-dir"
            ),
            noise=RECOVERY_NOISE,  # takeover logs need it; perturbed_fraction stays 0
            takeover_logs=True,
            relabelled_logs=True,
        ),
        SyntheticDrivingConfig(
            name="drive_clean",
            description=(
                "the drives of `drive` (same towns, routes, drivers, traffic) without action "
                "noise: the baseline that measures what the recovery data does; 24,000 examples"
            ),
            **_DRIVE_SIZE,
        ),
    ]
    DEFAULT_BUILDER_CONFIG_NAME = "small"

    @property
    def MANUAL_DOWNLOAD_INSTRUCTIONS(self) -> str | None:  # noqa: N802 (the tfds name)
        """Only configs with ``takeover_logs`` read a manual directory."""
        if not self.builder_config.takeover_logs:
            return None
        return TAKEOVER_INSTRUCTIONS

    def _info(self) -> tfds.core.DatasetInfo:
        k = self.builder_config.num_frames
        h, w = IMAGE_SHAPE
        features = ft.trajectory_features(k, ft.DEFAULT_NUM_TIMES)
        features.update(
            image=tfds.features.Image(
                shape=(h, w, 3), encoding_format="png", doc="camera RGB at t0"
            ),
            past_images=tfds.features.Sequence(
                tfds.features.Image(shape=(h, w, 3), encoding_format="jpeg"),
                length=k,
                doc="camera RGB of frames t0-K+1 .. t0 (JPEG), oldest first",
            ),
            route_map=tfds.features.Image(
                shape=(h, w, 3), encoding_format="png", doc="route map R at t0 (noisy GPS/yaw crop)"
            ),
            intention=tfds.features.Image(
                shape=(h, w, 1), encoding_format="png", doc="ground-truth intention mask I_gt at t0"
            ),
            # Raw bytes rather than a float list: 50x faster to serialise, same size.
            lidar=tfds.features.Tensor(
                shape=(None, 4),
                dtype=np.float32,
                encoding=tfds.features.Encoding.BYTES,
                doc="ego-frame x, y, z (m), intensity",
            ),
            gps=tfds.features.Tensor(shape=(2,), dtype=np.float64, doc="noisy x, y (m)"),
            imu_yaw=tfds.features.Scalar(dtype=np.float64, doc="noisy yaw (rad)"),
            pose=tfds.features.Tensor(
                shape=(3,), dtype=np.float64, doc="true rear-axle x, y (m), yaw (rad), town frame"
            ),
            accel=tfds.features.Scalar(dtype=np.float32, doc="expert acceleration, m/s^2"),
            steer=tfds.features.Scalar(dtype=np.float32, doc="expert steering angle, rad"),
            town=tfds.features.Scalar(dtype=np.int64, doc="town seed"),
            density=tfds.features.Text(doc="traffic density"),
        )
        if has_motion_history(self.version):
            features[ft.MOTION_HISTORY] = ft.motion_history_feature(k)
        if self.builder_config.noise is not None:
            features.update(
                perturbed_drive=tfds.features.Scalar(
                    dtype=np.bool_, doc="the drive was recorded with action noise"
                ),
                recovering=tfds.features.Scalar(
                    dtype=np.float32,
                    doc="seconds since the drive's last perturbation ended (-1: none before t0)",
                ),
            )
        rig = drive_lib.SensorRig()
        camera = config_lib.CameraConfig.from_camera(rig.camera, rig.ipm_supersample)
        return self.dataset_info_from_configs(
            features=tfds.features.FeaturesDict(features),
            # The camera of ``image`` and the IPM sampling of the maps, for the models.
            metadata=ft.BuilderMetadata(camera=config_lib.to_dict(camera)),
            homepage="https://arxiv.org/abs/2010.10393",
            citation=(
                "@article{wang2021cict, title={Imitation Learning of Hierarchical Driving "
                "Model: from Continuous Intention to Continuous Trajectory}, author={Wang, "
                "Yunkai and Zhang, Dongkun and Wang, Jingke and Chen, Zexi and Li, Yuehua and "
                "Wang, Yue and Xiong, Rong}, journal={IEEE Robotics and Automation Letters}, "
                "year={2021}}"
            ),
        )

    def _split_generators(self, dl_manager: tfds.download.DownloadManager):
        logs = []
        if self.builder_config.takeover_logs:
            logs = takeover_log_files(dl_manager.manual_dir)
        return {
            split: self._generate_examples(split, logs if split == "train" else [])
            for split, _ in self.builder_config.towns
        }

    def _generate_examples(
        self, split: str, takeover_logs: list[tuple[str, str]] = ()
    ) -> Iterator[tuple[str, dict]]:
        cfg = self.builder_config
        tasks = [
            DriveTask(split, town_seed, d, cfg)
            for town_seed in split_town_seeds(split, dict(cfg.towns)[split])
            for d in range(cfg.drives_per_town)
        ] + [TakeoverTask(split, path, cfg, name) for path, name in takeover_logs]
        # tfds' shuffler keeps up to 1 GB of examples in memory before it spills to disk
        # (which without TensorFlow needs data_pipelines.tfds_compat); with the worker
        # processes that would pass the 2 GiB budget of a build, so it spills earlier.
        tfds_compat.install()
        saved = tfds_shuffle.MAX_MEM_BUFFER_SIZE
        tfds_shuffle.MAX_MEM_BUFFER_SIZE = min(saved, SHUFFLE_BUFFER_BYTES)
        stats = DriveStats()
        motion = has_motion_history(self.version)
        try:
            for key, example in run_tasks(tasks, resolve_workers(cfg.workers), stats):
                if not motion:  # an older version's features (tests of reading old builds)
                    example.pop(ft.MOTION_HISTORY)
                yield key, example
        finally:
            tfds_shuffle.MAX_MEM_BUFFER_SIZE = saved
        print(f"synthetic_driving {split}: {stats.report()}", flush=True)


def has_motion_history(version: tfds.core.Version | str) -> bool:
    """Whether builds of ``version`` hold the ``motion_history`` feature (1.1.0 on)."""
    return tfds.core.Version(str(version)) >= tfds.core.Version("1.1.0")


TAKEOVER_INSTRUCTIONS = """
The manual directory holds the takeover logs (`*.npz`) that `cict collect-takeovers --workdir W
--out DIR` writes into DIR/logs: give that folder as --manual-dir. Their episodes must have been
driven in this config's training towns (the command takes them from the dataset). Logs in
subfolders are read too, so that several collections (DAgger's iterations) build one dataset:
put each collection's logs folder under one directory and give that.
"""


def takeover_log_files(manual_dir) -> list[tuple[str, str]]:
    """The takeover logs under a manual directory, subfolders included, sorted (the example
    order depends only on them): (path, name), the name being the path relative to the
    directory without ``.npz`` (it keys the log's examples, so that the same episode collected
    twice, in two subfolders, gives distinct examples). A directory without any is refused."""
    root = Path(manual_dir)
    paths = sorted(root.rglob("*.npz"), key=str)
    if not paths:
        raise FileNotFoundError(
            f"{manual_dir}: no takeover logs (*.npz) found. {TAKEOVER_INSTRUCTIONS.strip()}"
        )
    return [(str(p), p.relative_to(root).with_suffix("").as_posix()) for p in paths]


def split_town_seeds(split: str, num_towns: int) -> list[int]:
    """The town seeds of a split (disjoint between splits)."""
    return [SPLIT_TOWN_SEEDS[split] + i for i in range(num_towns)]


@dataclasses.dataclass(frozen=True)
class DriveTask:
    """One drive to generate (picklable, for worker processes)."""

    split: str
    town_seed: int
    drive_index: int
    config: SyntheticDrivingConfig


@dataclasses.dataclass(frozen=True)
class TakeoverTask:
    """The examples of one takeover log (``cict_jax.closed_loop.takeover``) to generate."""

    split: str
    path: str
    config: SyntheticDrivingConfig
    # The log's name in its examples' keys; None: its episode id.
    name: str | None = None


@dataclasses.dataclass
class DriveStats:
    """What the drives of a split held (a clean expert has no collisions or departures).

    ``perturbations`` counts action-noise episodes (runs of perturbed commands; one that the
    speed gate interrupts counts twice); ``dropped_perturbed`` the frames that
    had K past frames and a complete label but were not examples because their label window
    held a perturbed command.
    """

    drives: int = 0
    frames: int = 0
    examples: int = 0
    relabelled: int = 0
    perturbed_drives: int = 0
    perturbations: int = 0
    dropped_perturbed: int = 0
    collisions: int = 0
    lane_departures: int = 0
    emergencies: int = 0

    def add(self, other: DriveStats) -> None:
        for field in dataclasses.fields(self):
            setattr(self, field.name, getattr(self, field.name) + getattr(other, field.name))

    def report(self) -> str:
        return ", ".join(f"{f.name} {getattr(self, f.name)}" for f in dataclasses.fields(self))


def resolve_workers(workers: int) -> int:
    """The number of generator processes for a config's ``workers`` setting."""
    if workers < 0:
        return max(1, min(os.cpu_count() or 1, MAX_WORKERS))
    return workers


def run_tasks(
    tasks: list[DriveTask | TakeoverTask], workers: int, stats: DriveStats | None = None
) -> Iterator[tuple[str, dict]]:
    """Runs drive tasks in order, in ``workers`` processes (0: here), keeping at most
    2 x workers drives in flight so memory stays bounded; adds their counts to ``stats``."""
    stats = stats if stats is not None else DriveStats()
    if workers <= 0:
        for task in tasks:
            yield from drive_examples(task, stats=stats)
        return
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(workers) as pool:
        pending = collections.deque()
        queue = list(tasks)
        while queue or pending:
            while queue and len(pending) < 2 * workers:
                pending.append(pool.apply_async(_drive_examples_list, (queue.pop(0),)))
            examples, drive_stats = pending.popleft().get()
            stats.add(drive_stats)
            yield from examples


def _drive_examples_list(
    task: DriveTask | TakeoverTask,
) -> tuple[list[tuple[str, dict]], DriveStats]:
    stats = DriveStats()
    return list(drive_examples(task, stats=stats)), stats


_TOWN_CACHE: dict = {}


def _town(seed: int, config: town_lib.TownConfig) -> town_lib.Town:
    key = (seed, config)
    if key not in _TOWN_CACHE:
        _TOWN_CACHE.clear()  # one town at a time per process
        _TOWN_CACHE[key] = town_lib.generate_town(seed, config)
    return _TOWN_CACHE[key]


def drive_seed(town_seed: int, drive_index: int) -> int:
    return town_seed * 1000 + drive_index


def is_perturbed_drive(config: SyntheticDrivingConfig, drive_index: int) -> bool:
    """Whether drive ``drive_index`` of every town is recorded with the config's noise."""
    if config.noise is None:
        return False
    num_perturbed = int(round(config.perturbed_fraction * config.drives_per_town))
    return drive_index >= config.drives_per_town - num_perturbed


def example_frames(
    perturbed: np.ndarray, num_frames: int, complete_rollouts: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Which frames of a recording are examples and which must be rendered.

    Args:
      perturbed: (T,) bool, ``DriveLog.perturbed``.
      num_frames: K, past frames per example.
      complete_rollouts: (T,) bool for a relabelled log (``drive.complete_rollouts``): its
        labels are the expert's rollouts, not the recorded future; None otherwise.
    Returns:
      (is_example, needed), both (T,) bool. A frame is an example when it has K - 1 frames
      before it and a label: ``HORIZON_FRAMES`` recorded after it with no perturbed command
      in its label window, or for a relabelled log a complete rollout; it is needed when it
      is an example or one of the K - 1 frames before one.
    """
    n = len(perturbed)
    is_example = np.zeros(n, bool)
    if complete_rollouts is not None:
        is_example[num_frames - 1 :] = np.asarray(complete_rollouts, bool)[num_frames - 1 :]
    else:
        last = n - HORIZON_FRAMES
        if last > num_frames - 1:
            overlaps = drive_lib.label_overlaps_perturbation(perturbed, HORIZON_FRAMES)
            is_example[num_frames - 1 : last] = ~overlaps[num_frames - 1 : last]
    counts = np.concatenate([[0], np.cumsum(is_example)])
    idx = np.arange(n)
    needed = counts[np.minimum(idx + num_frames, n)] - counts[idx] > 0
    return is_example, needed


def drive_examples(
    task: DriveTask | TakeoverTask,
    rig: drive_lib.SensorRig | None = None,
    stats: DriveStats | None = None,
) -> Iterator[tuple[str, dict]]:
    """Records one expert drive (or reads one takeover log) and yields its examples
    ``(key, example)`` in frame order; adds the drive's counts to ``stats`` once it is done."""
    cfg = task.config
    rig = rig or drive_lib.SensorRig(lidar=lidar_lib.LidarConfig(azimuth_steps=LIDAR_AZIMUTH_STEPS))
    if isinstance(task, TakeoverTask):
        yield from _takeover_examples(task, rig, stats)
        return
    log, rng = record_task_drive(task)
    lighting = camera_lib.random_lighting(rng)
    name = f"{task.split}/town{task.town_seed}/drive{task.drive_index}"
    perturbed = is_perturbed_drive(cfg, task.drive_index)
    yield from log_examples(log, name, cfg, rig, rng, lighting, perturbed=perturbed, stats=stats)


def record_task_drive(task: DriveTask) -> tuple[drive_lib.DriveLog, np.random.Generator]:
    """Records the expert drive of ``task`` as the build does (its density, noise and length),
    without rendering; returns the log and the drive's generator after the density draw (it
    draws the lighting and the sensor noise next)."""
    cfg = task.config
    seed = drive_seed(task.town_seed, task.drive_index)
    rng = np.random.default_rng([seed, 17])
    names = [d for d, _ in cfg.densities]
    weights = np.array([w for _, w in cfg.densities], np.float64)
    density = names[int(rng.choice(len(names), p=weights / weights.sum()))]
    log = drive_lib.record_drive(
        _town(task.town_seed, cfg.town),
        seed,
        cfg.examples_per_drive + cfg.num_frames - 1 + HORIZON_FRAMES,
        world_lib.WorldConfig(density=density),
        warmup_frames=cfg.warmup_frames,
        noise=cfg.noise if is_perturbed_drive(cfg, task.drive_index) else None,
    )
    return log, rng


def _takeover_examples(
    task: TakeoverTask, rig: drive_lib.SensorRig, stats: DriveStats | None
) -> Iterator[tuple[str, dict]]:
    from cict_jax.sim import suites, takeover_log

    cfg = task.config
    spec = takeover_log.read_spec(task.path)
    train_towns = split_town_seeds("train", dict(cfg.towns)["train"])
    if task.split != "train" or spec.town_seed not in train_towns:
        raise ValueError(
            f"{task.path}: episode {spec.episode_id} was driven in town {spec.town_seed}, not "
            f"a training town of synthetic_driving/{cfg.name} ({train_towns[0]}.."
            f"{train_towns[-1]}); takeover logs only join the train split"
        )
    spec, log = takeover_log.load_log(task.path, cfg.town, town=_town(spec.town_seed, cfg.town))
    want = "relabelled" if cfg.relabelled_logs else "takeover"
    got = "relabelled" if log.expert_rollouts is not None else "takeover"
    if got != want:
        flag = " --relabel" if cfg.relabelled_logs else ""
        raise ValueError(
            f"{task.path}: a {got} log; synthetic_driving/{cfg.name} reads {want} logs "
            f"(`cict collect-takeovers{flag}`)"
        )
    rng = np.random.default_rng([spec.seed, spec.town_seed, 17])
    # The lighting the policy drove in, so that the rendered frames are the ones it saw.
    lighting = suites.episode_lighting(spec)
    kind = "relabel" if cfg.relabelled_logs else "takeover"
    log_name = (task.name if task.name is not None
                else Path(takeover_log.log_file_name(spec.episode_id)).stem)
    name = f"{task.split}/{kind}/{log_name}"
    yield from log_examples(log, name, cfg, rig, rng, lighting, perturbed=True, stats=stats,
                            on_policy=True)


def log_examples(
    log: drive_lib.DriveLog,
    name: str,
    cfg: SyntheticDrivingConfig,
    rig: drive_lib.SensorRig,
    rng: np.random.Generator,
    lighting: camera_lib.Lighting,
    *,
    perturbed: bool,
    stats: DriveStats | None = None,
    on_policy: bool = False,
) -> Iterator[tuple[str, dict]]:
    """The examples ``(key, example)`` of one recorded drive, in frame order: its frames with
    K past frames, a complete label and no perturbed command in the label window, rendered
    under ``lighting`` (GPS, LiDAR noise drawn from ``rng``); ``perturbed`` says whether the
    drive carried perturbations (the ``perturbed_drive`` feature); ``on_policy`` that another
    driver made the log (takeover or relabelled logs), whose I_gt is then drawn along the
    expert's path (``DriveLog.expert_path_world``), not the driven one."""
    k = cfg.num_frames
    density = log.density
    gps, imu_yaw = drive_lib.gnss_track(log, rng)
    raster = drive_lib.route_raster(log)
    relabelled_log = log.expert_rollouts is not None
    # Examples need 3 s of recorded future, or their own expert rollout.
    last = len(log) if relabelled_log else len(log) - HORIZON_FRAMES
    is_example, needed = example_frames(
        log.perturbed, k, drive_lib.complete_rollouts(log) if relabelled_log else None)
    since_perturbation = log.seconds_since_perturbation()
    map_png = collections.deque(maxlen=k)
    image_jpeg = collections.deque(maxlen=k)
    relabelled_count = 0
    for i in range(last):
        if not needed[i]:
            # Not an example nor the history of one: skip the rendering (the history of the
            # next example restarts from empty, so it holds only consecutive frames).
            map_png.clear()
            image_jpeg.clear()
            continue
        sensors = drive_lib.frame_sensors(log, i, rig, rng, lighting, on_policy=on_policy)
        map_png.append(ft.png_bytes(sensors["potential_map"]))
        image_jpeg.append(_jpeg_bytes(sensors["camera"]))
        if not is_example[i]:
            continue
        lab, relabelled = drive_lib.frame_labels(log, i, sensors["potential_map"])
        route_img = route_map_lib.crop_route_map(raster, gps[i], imu_yaw[i])
        example = ft.encode_label_example(
            list(map_png), log.speeds[i], lab, relabelled=relabelled,
            command=routing.COMMAND_NAMES[int(log.commands[i])], drive=name, frame=i,
            timestamp=float(log.times[i]),
        )
        example.update({
            "image": ft.png_bytes(sensors["camera"]),
            "past_images": list(image_jpeg),
            "route_map": ft.png_bytes(route_img),
            "intention": ft.png_bytes(sensors["intention"]),
            "lidar": sensors["lidar"],
            "gps": gps[i].astype(np.float64),
            "imu_yaw": float(imu_yaw[i]),
            "pose": log.poses[i].astype(np.float64),
            "accel": np.float32(log.accel[i]),
            "steer": np.float32(log.steer[i]),
            "town": int(log.town.seed),
            "density": density,
            ft.MOTION_HISTORY: ft.motion_history(
                log.times, log.poses[:, :2], log.poses[:, 2], log.speeds,
                np.arange(i - k + 1, i + 1)),
        })
        if cfg.noise is not None:
            example["perturbed_drive"] = perturbed
            example["recovering"] = np.float32(since_perturbation[i])
        relabelled_count += bool(relabelled)
        yield f"{name}/{i:05d}", example
    if stats is not None:
        overlaps = drive_lib.label_overlaps_perturbation(log.perturbed, HORIZON_FRAMES)
        starts = log.perturbed & ~np.concatenate([[False], log.perturbed[:-1]])
        stats.add(
            DriveStats(
                drives=1,
                frames=len(log),
                examples=int(is_example.sum()),
                relabelled=relabelled_count,
                perturbed_drives=int(perturbed),
                perturbations=int(starts.sum()),
                dropped_perturbed=(0 if relabelled_log
                                   else int(overlaps[k - 1 : max(last, k - 1)].sum())),
                collisions=log.collisions,
                lane_departures=log.lane_departures,
                emergencies=log.emergencies,
            )
        )


def _jpeg_bytes(rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise ValueError(f"could not JPEG-encode an image of shape {rgb.shape}")
    return buf.tobytes()
