"""Feature specs shared by every trajectory-capable builder, so that every model, command and
metric works on every dataset unchanged.

Per example:
  ``past_maps``: K potential maps (uint8 PNG, 200 x 400 x 1), oldest first; the last is t0.
  ``v0``: speed at t0, m/s.
  ``trajectory``: label times (s after t0), positions (m), velocities (m/s), accelerations
  (m/s^2) in the ego frame of t0, padded to ``num_times`` with a ``valid`` mask.
  ``relabelled``: True where the label was replaced by a causal stop (docs/conventions.md,
  "Relabelling").
  ``command``: discrete route command at t0 (for the discrete-intention baselines).
  ``drive``, ``frame``, ``timestamp``: where the example comes from (build-time shuffling
  changes record order, so keep these to recover it).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import tensorflow_datasets as tfds

from cict_jax import potential_map as pm

COMMANDS = ("left", "straight", "right", "follow")
DEFAULT_NUM_FRAMES = 10
DEFAULT_NUM_TIMES = 31  # 0.0 .. 3.0 s at 10 Hz


def png_bytes(image: np.ndarray) -> bytes:
    """Encodes a uint8 image (H, W), (H, W, 1) or RGB (H, W, 3) as PNG bytes.

    tfds cannot encode arrays without TensorFlow; it decodes PNG with OpenCV and returns RGB,
    so RGB input is swapped to OpenCV's BGR here (the round trip is exact).
    """
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise ValueError(f"png_bytes: expected uint8 image, got {image.dtype}")
    if image.ndim == 3 and image.shape[-1] == 3:
        image = image[..., ::-1]
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise ValueError(f"png_bytes: OpenCV could not encode an image of shape {image.shape}")
    return buf.tobytes()


def trajectory_features(
    num_frames: int = DEFAULT_NUM_FRAMES, num_times: int = DEFAULT_NUM_TIMES
) -> dict:
    """The feature dict every trajectory dataset provides (extend it with dataset extras)."""
    vec = lambda *shape: tfds.features.Tensor(shape=shape, dtype=np.float32)
    return {
        "past_maps": tfds.features.Sequence(
            tfds.features.Image(shape=(pm.MAP_HEIGHT, pm.MAP_WIDTH, 1), encoding_format="png"),
            length=num_frames,
        ),
        "v0": tfds.features.Scalar(dtype=np.float32, doc="speed at t0, m/s"),
        "trajectory": tfds.features.FeaturesDict(
            {
                "times": vec(num_times),
                "positions": vec(num_times, 2),
                "velocities": vec(num_times, 2),
                "accelerations": vec(num_times, 2),
                "valid": tfds.features.Tensor(shape=(num_times,), dtype=np.bool_),
            }
        ),
        "relabelled": tfds.features.Scalar(dtype=np.bool_),
        "command": tfds.features.ClassLabel(names=list(COMMANDS)),
        "drive": tfds.features.Text(),
        "frame": tfds.features.Scalar(dtype=np.int64),
        "timestamp": tfds.features.Scalar(dtype=np.float64),
    }


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def encode_trajectory_example(
    past_maps: np.ndarray | Sequence[bytes],
    v0: float,
    times: np.ndarray,
    positions: np.ndarray,
    velocities: np.ndarray,
    accelerations: np.ndarray,
    valid: np.ndarray,
    *,
    relabelled: bool = False,
    command: str = "follow",
    drive: str = "",
    frame: int = 0,
    timestamp: float = 0.0,
) -> dict:
    """Checks shapes and packs one example for :func:`trajectory_features`.

    ``past_maps`` is (K, 200, 400) uint8, or the K maps already PNG-encoded (:func:`png_bytes`),
    which builders that slide a window over a drive encode once per frame, not per example.
    """
    if isinstance(past_maps, list | tuple) and all(isinstance(m, bytes) for m in past_maps):
        if not past_maps or not all(m.startswith(PNG_SIGNATURE) for m in past_maps):
            raise ValueError("past_maps: expected a non-empty list of PNG-encoded maps")
        encoded = list(past_maps)
    else:
        past_maps = np.asarray(past_maps)
        if past_maps.ndim != 3 or past_maps.shape[1:] != (pm.MAP_HEIGHT, pm.MAP_WIDTH):
            raise ValueError(
                f"past_maps: expected (K, {pm.MAP_HEIGHT}, {pm.MAP_WIDTH}) uint8, got "
                f"{past_maps.shape}"
            )
        encoded = [png_bytes(m) for m in past_maps]
    if command not in COMMANDS:
        raise ValueError(f"command: expected one of {COMMANDS}, got {command!r}")
    n = len(np.asarray(times))
    for name, value, shape in (("positions", positions, (n, 2)), ("velocities", velocities, (n, 2)),
                               ("accelerations", accelerations, (n, 2)), ("valid", valid, (n,))):
        if np.shape(value) != shape:
            raise ValueError(f"{name}: expected shape {shape} (one per label time), got "
                             f"{np.shape(value)}")
    return {
        "past_maps": encoded,
        "v0": np.float32(v0),
        "trajectory": {
            "times": np.asarray(times, np.float32),
            "positions": np.asarray(positions, np.float32),
            "velocities": np.asarray(velocities, np.float32),
            "accelerations": np.asarray(accelerations, np.float32),
            "valid": np.asarray(valid, np.bool_),
        },
        "relabelled": bool(relabelled),
        "command": command,
        "drive": drive,
        "frame": int(frame),
        "timestamp": float(timestamp),
    }


def encode_label_example(past_maps: np.ndarray | Sequence[bytes], v0: float,
                         label: dict[str, np.ndarray], **kwargs: Any) -> dict:
    """:func:`encode_trajectory_example` of a ``cict_jax.labels.trajectory_labels`` dict
    (``times``, ``positions``, ``velocities``, ``accelerations``, ``valid``)."""
    return encode_trajectory_example(
        past_maps, v0, label["times"], label["positions"], label["velocities"],
        label["accelerations"], label["valid"], **kwargs,
    )


class BuilderMetadata(tfds.core.MetadataDict):
    """Builder metadata (written as ``metadata.json`` beside the dataset) that keeps the
    builder's own values when a dataset built before the metadata existed is read (such a
    build has no ``metadata.json``)."""

    def load_metadata(self, data_dir) -> None:
        if (Path(str(data_dir)) / "metadata.json").exists():
            super().load_metadata(data_dir)


def camera_feature() -> tfds.features.FeaturesDict:
    """The per-example ``camera`` feature: the pinhole camera that took the example's
    ``image`` (``intrinsics`` K row-major (9,), ``rotation`` R ego -> camera (9,),
    ``translation`` t (3,) metres with p_cam = R p_ego + t, ``height`` / ``width`` of the
    stored image in pixels). Builders of real drives record it because calibrations change
    between recording days."""
    vec = lambda n: tfds.features.Tensor(shape=(n,), dtype=np.float32)
    return tfds.features.FeaturesDict(
        {
            "intrinsics": vec(9),
            "rotation": vec(9),
            "translation": vec(3),
            "height": tfds.features.Scalar(dtype=np.int32),
            "width": tfds.features.Scalar(dtype=np.int32),
        }
    )


def camera_example(camera) -> dict:
    """The :func:`camera_feature` value of a ``cict_jax.geometry.Camera``."""
    return {
        "intrinsics": np.asarray(camera.K, np.float32).ravel(),
        "rotation": np.asarray(camera.R, np.float32).ravel(),
        "translation": np.asarray(camera.t, np.float32).ravel(),
        "height": np.int32(camera.height),
        "width": np.int32(camera.width),
    }


def example_camera(example: dict):
    """The ``cict_jax.geometry.Camera`` of a decoded example's ``camera`` feature."""
    from cict_jax import geometry

    if "camera" not in example:
        raise KeyError("example: has no 'camera' feature (its builder records no camera)")
    c = example["camera"]
    # The stored values are float32: R is made orthonormal again (the nearest rotation).
    u, _, vt = np.linalg.svd(np.reshape(np.asarray(c["rotation"], np.float64), (3, 3)))
    return geometry.Camera(
        np.reshape(np.asarray(c["intrinsics"], np.float64), (3, 3)),
        u @ vt,
        np.asarray(c["translation"], np.float64),
        int(c["height"]),
        int(c["width"]),
    )


def record_camera(metadata: dict, camera, ipm_supersample: int) -> None:
    """Adds ``camera`` (a ``geometry.Camera``; its maps sampled with ``ipm_supersample``) to a
    builder's metadata while it generates: ``cameras`` lists every distinct camera of the
    build, and ``camera`` is set while there is exactly one (the camera a hierarchical model
    trained on the dataset projects with; ``data_pipelines.build.dataset_camera``)."""
    from cict_jax import config as config_lib

    # Stored examples hold float32: compare and record what a reader gets back.
    camera = example_camera({"camera": camera_example(camera)})
    entry = config_lib.to_dict(config_lib.CameraConfig.from_camera(camera, ipm_supersample))
    cameras = list(metadata.get("cameras", []))
    if entry not in cameras:
        cameras.append(entry)
    metadata["cameras"] = cameras
    if len(cameras) == 1:
        metadata["camera"] = cameras[0]
    else:
        metadata.pop("camera", None)
