"""Builds and opens the project's datasets from Python (the ``tfds build`` CLI needs
TensorFlow). Dataset names are ``NAME`` or ``NAME/CONFIG``.
"""

from __future__ import annotations

import errno
import importlib
import re
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import tensorflow_datasets as tfds

# name -> module whose import registers the builder class ``Builder``.
BUILDERS = {
    "toy_trajectories": "data_pipelines.toy_trajectories.toy_trajectories_dataset_builder",
    "kitti_odometry": "data_pipelines.kitti_odometry.kitti_odometry_dataset_builder",
    "cict_recording": "data_pipelines.cict_recording.cict_recording_dataset_builder",
    "synthetic_driving": "data_pipelines.synthetic_driving.synthetic_driving_dataset_builder",
    "kitti_raw": "data_pipelines.kitti_raw.kitti_raw_dataset_builder",
    "robotcar": "data_pipelines.robotcar.robotcar_dataset_builder",
}


def default_data_dir() -> Path:
    """The tfds default data directory (``$TFDS_DATA_DIR`` or ``~/tensorflow_datasets``)."""
    return Path(tfds.core.constants.DATA_DIR).expanduser()


def split_name(dataset: str) -> tuple[str, str | None]:
    """``"toy_trajectories/tiny"`` -> ``("toy_trajectories", "tiny")``."""
    name, _, config = dataset.partition("/")
    if name not in BUILDERS:
        raise ValueError(f"unknown dataset {name!r}; expected one of {sorted(BUILDERS)}")
    return name, (config or None)


def builder_class(name: str) -> type:
    """The builder class of a dataset name (importing its module registers it with tfds)."""
    split_name(name)
    return importlib.import_module(BUILDERS[name]).Builder


def get_builder(dataset: str, data_dir: str | Path | None = None, *,
                version: str | None = None) -> tfds.core.DatasetBuilder:
    """A builder for ``NAME/CONFIG`` writing array_record files under ``data_dir``.

    ``version`` None: the builder's current ``VERSION`` if that is built under ``data_dir``,
    else the newest older version of its ``SUPPORTED_VERSIONS`` that is (a dataset built by
    an earlier release stays readable, with the features it was built with; a model that
    needs a newer feature is told to rebuild), else the current version. A version string
    gives exactly that version."""
    name, config = split_name(dataset)
    cls = builder_class(name)
    configs = [c.name for c in getattr(cls, "BUILDER_CONFIGS", [])]
    if config is not None and configs and config not in configs:
        raise ValueError(f"dataset {name!r}: unknown config {config!r}; expected one of {configs}")
    make = lambda v: cls(config=config, data_dir=str(data_dir or default_data_dir()),
                         file_format="array_record", version=v)
    builder = make(version)
    if version is not None or _complete(builder):
        return builder
    for older in sorted(builder.supported_versions, reverse=True):
        candidate = make(str(older))
        if _complete(candidate):
            return candidate
    return builder


def _complete(builder: tfds.core.DatasetBuilder) -> bool:
    return Path(builder.data_dir, "dataset_info.json").exists()


def current_version(dataset: str) -> str:
    """The version that a build of ``dataset`` writes now (its builder's ``VERSION``)."""
    return str(builder_class(split_name(dataset)[0]).VERSION)


def is_built(dataset: str, data_dir: str | Path | None = None) -> bool:
    """True when the dataset's files are complete (tfds writes dataset_info.json last), at the
    current version or an older supported one (:func:`get_builder`)."""
    return _complete(get_builder(dataset, data_dir))


def build(
    dataset: str, data_dir: str | Path | None = None, manual_dir: str | Path | None = None
) -> tfds.core.DatasetBuilder:
    """Builds ``dataset`` at its current version if that is not built yet and returns its
    builder (a build of an older version beside it is left as it is).

    tfds writes into a temporary directory and renames it when complete, so an interrupted
    build never leaves a directory that looks complete; a killed one leaves that temporary
    directory behind, which this removes first (:func:`remove_stale_incomplete`). A build
    holds the exclusive lock of ``DATA_DIR/NAME/CONFIG`` (``cict_jax.io.locks``): a second
    build of the same config at the same time is refused, naming the first one's PID. A
    built dataset is returned as it is (so a read-only data directory serves built datasets);
    otherwise the data directory must be writable (an OSError says why not before any work).
    """
    from cict_jax.io import files, locks

    builder = get_builder(dataset, data_dir, version=current_version(dataset))
    if _complete(builder):
        return builder
    instructions = getattr(builder, "MANUAL_DOWNLOAD_INSTRUCTIONS", None)
    files.check_output_dir(Path(builder.data_dir).parent, f"dataset build directory of {dataset}")
    if instructions:
        if manual_dir is None:
            raise FileNotFoundError(
                f"{dataset}: reads downloaded files; give their folder with --manual-dir "
                f"(manual_dir). {instructions.strip()}"
            )
        if not Path(manual_dir).is_dir():
            raise FileNotFoundError(f"--manual-dir {manual_dir}: no such directory. "
                                    f"{instructions.strip()}")
    with locks.exclusive(Path(builder.data_dir).parent, f"dataset build directory of {dataset}"):
        remove_stale_incomplete(builder)
        config = tfds.download.DownloadConfig(manual_dir=str(manual_dir) if manual_dir else None)
        try:
            builder.download_and_prepare(download_config=config)
        except RuntimeError as err:  # array_record reports a full disk as a RuntimeError
            if "No space left on device" not in str(err):
                raise
            raise OSError(
                errno.ENOSPC, f"{dataset}: no space left on the device of {builder.data_dir} "
                f"while writing the dataset ({err})"
            ) from None
    return builder


def remove_stale_incomplete(builder: tfds.core.DatasetBuilder) -> list[Path]:
    """Removes the temporary directories that killed builds of ``builder``'s config and
    version left, printing each, and returns them.

    tfds builds ``DATA_DIR/NAME/CONFIG/VERSION`` in ``DATA_DIR/NAME/CONFIG/incomplete.XXXXXX_
    VERSION`` (six random capitals or digits) and renames it when done, so only directories
    named exactly so, next to the version folder, are removed: other versions, other
    configs, files and anything else are left alone.
    """
    version_dir = Path(builder.data_dir)
    pattern = re.compile(
        rf"{re.escape(tfds.core.constants.INCOMPLETE_PREFIX)}[A-Z0-9]{{6}}_"
        rf"{re.escape(version_dir.name)}"
    )
    if not version_dir.parent.is_dir():
        return []
    config = builder.builder_config
    name = builder.name if config is None else f"{builder.name}/{config.name}"
    removed = []
    for path in sorted(version_dir.parent.iterdir()):
        if pattern.fullmatch(path.name) and path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
            removed.append(path)
            print(f"removed {path}: left by an interrupted build of {name}", flush=True)
    return removed


def dataset_camera(dataset: str, data_dir: str | Path | None = None):
    """The ``cict_jax.config.CameraConfig`` that ``dataset`` records (its builder's metadata:
    the camera of its images and the IPM sampling of its maps), or None when it records none;
    see :func:`metadata_camera`."""
    return metadata_camera(get_builder(dataset, data_dir).info.metadata or {}, dataset)


def camera_of_example(example: Mapping[str, Any], dataset: str,
                      data_dir: str | Path | None = None):
    """The ``geometry.Camera`` that took a decoded example's ``image``: its own ``camera``
    feature where the builder records one per example, else the dataset's
    (:func:`dataset_camera`), else None."""
    if "camera" in example:
        from data_pipelines import features

        return features.example_camera(example)
    recorded = dataset_camera(dataset, data_dir)
    return None if recorded is None else recorded.to_camera()


def metadata_camera(metadata: Mapping[str, Any], dataset: str):
    """The ``CameraConfig`` of a builder's metadata (``camera``), or None.

    Raises ValueError when the build mixes cameras (``cameras`` lists several: real drives of
    several calibration days, each example's own being its ``camera`` feature), since a
    hierarchical model projects its intention with one camera."""
    from cict_jax import config as config_lib

    cameras = metadata.get("cameras", [])
    if len(cameras) > 1:
        raise ValueError(
            f"dataset {dataset!r}: its examples come from {len(cameras)} different cameras "
            "(metadata 'cameras'; each example's is its 'camera' feature), but a hierarchical "
            "model projects with one: build it from drives of one calibration"
        )
    if "camera" not in metadata:
        return None
    return config_lib.from_dict(config_lib.CameraConfig, metadata["camera"],
                                f"{dataset} metadata camera")


def data_source(
    dataset: str, split: str, data_dir: str | Path | None = None, *, build_missing=False
):
    """Random-access source of one split (``len``, ``__getitem__``), no TensorFlow needed.

    With ``build_missing``, a missing generated dataset (``toy_trajectories``,
    ``synthetic_driving``) is built first; a dataset of downloaded files (KITTI, RobotCar,
    recordings) never is: nothing is downloaded, and the error says how to build it."""
    builder = get_builder(dataset, data_dir)
    manual = bool(getattr(builder, "MANUAL_DOWNLOAD_INSTRUCTIONS", None))
    if build_missing and not manual and not is_built(dataset, data_dir):
        builder = build(dataset, data_dir)
    if not is_built(dataset, data_dir):
        data = data_dir or default_data_dir()
        how = f" --data-dir {data}"
        if manual:
            how = " --manual-dir DOWNLOADED_FILES" + how
        raise FileNotFoundError(
            f"dataset {dataset!r} is not built under {builder.data_dir}; run "
            f"`cict build-dataset {dataset}{how}`"
        )
    sources = builder.as_data_source()
    if split not in sources:
        raise ValueError(f"dataset {dataset!r}: unknown split {split!r}; has {sorted(sources)}")
    return sources[split]
