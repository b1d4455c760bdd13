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
  ``motion_history`` (builders that record it: :func:`motion_history_feature`): the ego's
  motion at the K past frames (positions in the ego frame of t0, speeds, yaw rates), for the
  VTGNet-style baseline.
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


MOTION_HISTORY = "motion_history"


def motion_history_feature(num_frames: int = DEFAULT_NUM_FRAMES) -> tfds.features.FeaturesDict:
    """The optional per-example ``motion_history`` feature: the ego's motion at each of the K
    past frames (the frames of ``past_maps``, oldest first, the last is t0), from the
    recorded poses (:func:`motion_history`): ``positions`` (K, 2) metres in the ego frame of
    t0 (the last is (0, 0)), ``speeds`` (K,) m/s (the last is ``v0``), ``yaw_rates`` (K,)
    rad/s, counter-clockwise positive."""
    vec = lambda *shape: tfds.features.Tensor(shape=shape, dtype=np.float32)
    return tfds.features.FeaturesDict(
        {"positions": vec(num_frames, 2), "speeds": vec(num_frames),
         "yaw_rates": vec(num_frames)},
        doc="ego motion at the K past frames: positions (ego frame of t0), speeds, yaw rates",
    )


def motion_history(times: np.ndarray, xy: np.ndarray, yaw: np.ndarray, speeds: np.ndarray,
                   frames: Sequence[int] | np.ndarray) -> dict[str, np.ndarray]:
    """The :func:`motion_history_feature` value of the past frames ``frames`` (K pose
    indices, oldest first; the last is t0) of one drive.

    Args:
      times: (T,) seconds, strictly increasing; xy: (T, 2) world metres; yaw: (T,) radians;
        speeds: (T,) m/s, the speed of each pose (the builder's ``v0`` definition).
      frames: (K,) indices into the T poses.
    Returns:
      ``positions`` (K, 2) float32, metres, each past pose in the ego frame of ``frames[-1]``;
      ``speeds`` (K,) float32, m/s; ``yaw_rates`` (K,) float32, rad/s: the mean yaw rate over
      the pose interval that ends at each frame, wrap(yaw[i] - yaw[i - 1]) / (times[i] -
      times[i - 1]) (what a gyro integrated since the previous pose reads, causal), and at
      the first pose of the drive (i = 0, no interval before it) that of the interval after it.
    """
    times = np.asarray(times, np.float64)
    xy = np.asarray(xy, np.float64)
    yaw = np.asarray(yaw, np.float64)
    idx = np.asarray(frames, np.int64)
    if idx.ndim != 1 or not idx.size or idx.min() < 0 or idx.max() >= len(times):
        raise ValueError(f"frames: expected (K,) pose indices in 0..{len(times) - 1}, got {idx}")
    if len(times) < 2:
        raise ValueError("motion_history: a yaw rate needs at least 2 poses")
    origin = idx[-1]
    c, s = np.cos(yaw[origin]), np.sin(yaw[origin])
    d = xy[idx] - xy[origin]
    positions = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=-1)
    end = np.maximum(idx, 1)  # the interval (end - 1, end]; the first pose takes (0, 1]
    dyaw = (yaw[end] - yaw[end - 1] + np.pi) % (2 * np.pi) - np.pi
    return {
        "positions": positions.astype(np.float32),
        "speeds": np.asarray(speeds, np.float64)[idx].astype(np.float32),
        "yaw_rates": (dyaw / (times[end] - times[end - 1])).astype(np.float32),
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
