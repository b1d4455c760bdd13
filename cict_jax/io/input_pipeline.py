"""Batches of trajectory examples from any tfds data source, through grain.

Batch ``i`` of the training stream is a pure function of (seed, i): a seeded shuffle that is
redrawn every epoch, then fixed-size batches, random access by index. Resuming at step ``s``
therefore only needs ``s`` (saved with the checkpoint) and gives the same data order as a run
that never stopped.

Given the trajectory model's config (``model=``), batches also hold what its variant reads
(:func:`model_features`): the past camera frames ``past_images`` (B, K, H, W, 3) uint8 RGB for
``inputs="camera"``, the route command ``command`` (B,) int32 for ``branches="command"`` and
the ego's motion at the past frames ``motion_history`` (B, K, 4) float32 (x, y m, speed m/s,
yaw rate rad/s) for ``motion_input="history"``.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from typing import Any, Protocol

import grain
import numpy as np

from cict_jax.config import MOTION_HISTORY_CHANNELS, ROUTE_COMMANDS, TrajectoryConfig

HOST_KEYS = ("maps", "v0", "times", "positions", "velocities", "accelerations", "valid")
# The hierarchical model's batches: the images of the intention module, then HOST_KEYS.
CICT_HOST_KEYS = ("camera", "route", "intention", *HOST_KEYS)


class ExampleError(ValueError):
    """An example does not have the trajectory features every dataset must provide."""


class ExampleAugment(Protocol):
    """A random transform of training examples (e.g. ``data_pipelines.stopped_cars``):
    ``augment(example, rng)`` returns the host example (the keys of :func:`train_dataset`
    plus the features named in ``reads``), changed or not, drawing only from ``rng``; it
    never modifies its input."""

    reads: tuple[str, ...]

    def __call__(self, example: dict[str, Any], rng: np.random.Generator) -> dict[str, Any]:
        ...


def decode_past_maps(example: dict[str, Any]) -> np.ndarray:
    """The K past potential maps of a tfds example, oldest first: (K, 200, 400) uint8."""
    try:
        return np.stack([np.asarray(m)[..., 0] for m in example["past_maps"]]).astype(np.uint8)
    except KeyError as err:
        raise ExampleError(
            "example is missing the trajectory feature 'past_maps'; expected the features of "
            "data_pipelines.features.trajectory_features"
        ) from err


def decode_trajectory_example(example: dict[str, Any]) -> dict[str, np.ndarray]:
    """tfds example (``data_pipelines.features.trajectory_features``) -> flat host dict:
    ``maps`` (K, H, W) uint8, ``v0`` () float32, ``times`` (N,), ``positions``,
    ``velocities``, ``accelerations`` (N, 2) float32, ``valid`` (N,) bool."""
    try:
        maps = decode_past_maps(example)
        trajectory = example["trajectory"]
        return {
            "maps": maps,
            "v0": np.float32(example["v0"]),
            "times": np.asarray(trajectory["times"], np.float32),
            "positions": np.asarray(trajectory["positions"], np.float32),
            "velocities": np.asarray(trajectory["velocities"], np.float32),
            "accelerations": np.asarray(trajectory["accelerations"], np.float32),
            "valid": np.asarray(trajectory["valid"], bool),
        }
    except KeyError as err:
        raise ExampleError(
            f"example is missing the trajectory feature {err}; expected the features of "
            "data_pipelines.features.trajectory_features"
        ) from err


def model_features(model: TrajectoryConfig | None) -> tuple[str, ...]:
    """The dataset features that the trajectory model ``model`` reads besides ``past_maps``,
    ``v0`` and ``trajectory`` (every trajectory dataset's): ``past_images`` for camera inputs,
    ``command`` for command branches, ``motion_history`` for ``motion_input="history"`` and
    for ``accel0_source="history"``. They are also the host batch keys they decode to."""
    if model is None:
        return ()
    return ((("past_images",) if model.inputs == "camera" else ())
            + (("command",) if model.branches == "command" else ())
            + (("motion_history",) if model.motion_input == "history"
               or model.accel0_source == "history"
               else ()))


# The features that a newer version of a builder records and an older build may lack, with
# the first builder version that records them: a dataset built before is rebuilt to get them.
REBUILD_FEATURES = {"motion_history": {"synthetic_driving": "1.1.0", "kitti_odometry": "1.1.0"}}


def check_dataset_features(
    dataset: str, declared: Iterable[str], model: TrajectoryConfig
) -> None:
    """Raises ValueError naming ``dataset`` and the features of :func:`model_features` that
    its builder does not declare (``declared``: the builder's feature names), e.g. camera
    inputs on kitti_odometry, which records no camera frames."""
    names = set(declared)
    missing = [f for f in model_features(model) if f not in names]
    hint = rebuild_hint(dataset, missing)
    if missing and hint and all(f in REBUILD_FEATURES for f in missing):
        raise ValueError(
            f"dataset {dataset!r} was built without the {', '.join(map(repr, missing))} "
            f"feature (the ego's motion at the past frames, which motion_input='history' "
            f"and accel0_source='history' read); {hint}"
        )
    if missing:
        why = {"past_images": "the past camera frames that inputs='camera' reads",
               "command": "the route command that selects the branch of branches='command'",
               "motion_history": "the ego's motion at the past frames that "
                                 "motion_input='history' and accel0_source='history' read"}
        raise ValueError(
            f"dataset {dataset!r} has no {', '.join(repr(f) for f in missing)} feature ("
            + "; ".join(why[f] for f in missing)
            + f"); train this variant on a dataset that records it (synthetic_driving), or "
            f"use TrajectoryConfig.inputs='potential_maps' / branches='none' / motion_input="
            f"'v0' (the dataset has "
            f"{sorted(names)})" + (f"; {hint}" if hint else "")
        )


def rebuild_hint(dataset: str, missing: Iterable[str]) -> str:
    """How to get those of the ``missing`` features that a newer build of ``dataset``'s
    builder records (``"rebuild it with `cict build-dataset ...`..."``), or ``""``."""
    name, _, config = dataset.partition("/")
    newer = [f for f in missing if name in REBUILD_FEATURES.get(f, {})]
    if not newer:
        return ""
    since = max(REBUILD_FEATURES[f][name] for f in newer)
    command = f"cict build-dataset {name}" + (f" --config {config}" if config else "")
    return (f"builds from version {since} on record "
            f"{', '.join(map(repr, newer))}: rebuild it with `{command} --data-dir DATA_DIR` "
            "(the older build stays readable for the models that do not need it)")


def decode_past_images(example: dict[str, Any], shape: tuple[int, int, int]) -> np.ndarray:
    """The K past camera frames of a tfds example, oldest first: (K, H, W, 3) uint8 RGB (tfds
    decodes the stored JPEGs), each checked against ``shape`` (H, W, 3)."""
    if "past_images" not in example:
        raise ExampleError(
            "example has no 'past_images' feature; a trajectory model with camera inputs "
            "(TrajectoryConfig.inputs='camera') reads the K past camera frames "
            "(synthetic_driving records them)"
        )
    frames = example["past_images"]
    try:
        return np.stack([check_image(f, shape, f"example['past_images'][{i}]")
                         for i, f in enumerate(frames)])
    except ValueError as err:
        raise ExampleError(f"{err} (TrajectoryConfig.image_height, image_width)") from None


def decode_command(example: dict[str, Any]) -> np.int32:
    """The route command of a tfds example as its index in ``ROUTE_COMMANDS`` (the dataset's
    ClassLabel integer)."""
    if "command" not in example:
        raise ExampleError(
            "example has no 'command' feature; a trajectory model with command branches "
            "(TrajectoryConfig.branches='command') reads the route command"
        )
    command = int(example["command"])
    if not 0 <= command < len(ROUTE_COMMANDS):
        raise ExampleError(f"example['command']: expected an index 0..{len(ROUTE_COMMANDS) - 1}"
                           f" of {ROUTE_COMMANDS}, got {command}")
    return np.int32(command)


def decode_motion_history(example: dict[str, Any], num_frames: int) -> np.ndarray:
    """The ego's motion at the K past frames of a tfds example (``motion_history``), oldest
    first: (K, 4) float32, columns x, y metres (ego frame of t0), speed m/s, yaw rate rad/s."""
    if "motion_history" not in example:
        raise ExampleError(
            "example has no 'motion_history' feature; a trajectory model with "
            "motion_input='history' reads the ego's motion at the past frames (recorded by "
            + ", ".join(f"{name} from version {since}"
                        for name, since in REBUILD_FEATURES["motion_history"].items())
            + ": rebuild an older build)"
        )
    m = example["motion_history"]
    out = np.concatenate([np.asarray(m["positions"], np.float32).reshape(-1, 2),
                          np.asarray(m["speeds"], np.float32).reshape(-1, 1),
                          np.asarray(m["yaw_rates"], np.float32).reshape(-1, 1)], axis=-1)
    if out.shape != (num_frames, MOTION_HISTORY_CHANNELS):
        raise ExampleError(f"example['motion_history']: expected {num_frames} past frames "
                           f"(TrajectoryConfig.num_frames), got {out.shape[0]}")
    return out


def decode_model_example(
    example: dict[str, Any], model: TrajectoryConfig | None
) -> dict[str, np.ndarray]:
    """:func:`decode_trajectory_example` plus the features of :func:`model_features`:
    ``past_images`` (K, H, W, 3) uint8, ``command`` () int32 and ``motion_history`` (K, 4)
    float32."""
    out = decode_trajectory_example(example)
    extras = model_features(model)
    if "past_images" in extras:
        out["past_images"] = decode_past_images(example, model.frame_shape)
    if "command" in extras:
        out["command"] = decode_command(example)
    if "motion_history" in extras:
        out["motion_history"] = decode_motion_history(example, model.num_frames)
    return out


def check_image(image: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    """``image`` as a uint8 array of exactly ``shape`` (H, W, C), else ValueError naming
    ``name`` and the expected form."""
    if image is None:
        raise ValueError(f"{name}: missing; expected a uint8 image of shape {shape}")
    image = np.asarray(image)
    if image.shape != tuple(shape) or image.dtype != np.uint8:
        raise ValueError(
            f"{name}: expected a uint8 image of shape {tuple(shape)}, got {image.dtype} "
            f"{image.shape}"
        )
    return image


def _image(example: dict, key: str, shape: tuple[int, int, int]) -> np.ndarray:
    if key not in example:
        raise ExampleError(
            f"example has no {key!r} feature; the hierarchical model needs camera ('image'), "
            f"route map ('route_map') and intention ('intention') images (synthetic_driving)"
        )
    try:
        return check_image(example[key], shape, f"example[{key!r}]")
    except ValueError as err:
        raise ExampleError(str(err)) from None


def decode_cict_example(
    example: dict[str, Any], image_size: tuple[int, int] = (128, 256)
) -> dict[str, np.ndarray]:
    """tfds example -> host dict of ``CICT_HOST_KEYS``: ``camera``, ``route`` (H, W, 3) uint8,
    ``intention`` (H, W, 1) uint8, plus the trajectory fields of
    :func:`decode_trajectory_example`."""
    out = decode_cict_images(example, image_size)
    out.update(decode_trajectory_example(example))
    return out


def decode_cict_images(example: dict[str, Any], image_size: tuple[int, int]
                       ) -> dict[str, np.ndarray]:
    """``camera``, ``route`` (H, W, 3) uint8 and ``intention`` (H, W, 1) uint8 of a tfds
    example."""
    h, w = image_size
    return {
        "camera": _image(example, "image", (h, w, 3)),
        "route": _image(example, "route_map", (h, w, 3)),
        "intention": _image(example, "intention", (h, w, 1)),
    }


class _Decode(grain.transforms.Map):
    """One example -> host dict: the trajectory fields (with ``model``, also what that
    trajectory model's variant reads: :func:`decode_model_example`), or with ``image_size``
    (H, W) also the hierarchical model's images (:func:`decode_cict_example`); ``extra``
    features are decoded too (``motion_history``: what an augmentation reads). A ``Map``
    transform so that worker processes can pickle it."""

    def __init__(self, image_size: tuple[int, int] | None = None,
                 model: TrajectoryConfig | None = None, extra: tuple[str, ...] = ()):
        unknown = set(extra) - {"motion_history"}
        if unknown:
            raise ValueError(f"augment.reads: {sorted(unknown)} cannot be decoded; expected "
                             "features among ['motion_history']")
        if extra and model is None:
            raise ValueError("augment: an augmentation needs the trajectory model's config "
                             "(model=), for its frame count")
        self.image_size = image_size
        self.model = model
        self.extra = tuple(extra)

    def map(self, example):
        out = decode_model_example(example, self.model)
        if "motion_history" in self.extra and "motion_history" not in out:
            out["motion_history"] = decode_motion_history(example, self.model.num_frames)
        if self.image_size is not None:
            out.update(decode_cict_images(example, self.image_size))
        return out


class _Augment(grain.transforms.RandomMap):
    """An :class:`ExampleAugment` with grain's per-example generator; drops the features it
    alone reads again."""

    def __init__(self, augment: ExampleAugment, model: TrajectoryConfig | None):
        self.augment = augment
        self.drop = set(augment.reads) - set(model_features(model))

    def random_map(self, element, rng: np.random.Generator):
        out = self.augment(element, rng)
        return {k: v for k, v in out.items() if k not in self.drop}


def train_dataset(
    source: Sequence,
    batch_size: int,
    *,
    seed: int,
    image_size: tuple[int, int] | None = None,
    model: TrajectoryConfig | None = None,
    augment: ExampleAugment | None = None,
) -> grain.MapDataset:
    """Infinite, reshuffled-per-epoch batches; ``ds[i]`` is batch ``i``. Batches hold
    ``HOST_KEYS`` (plus :func:`model_features` of the trajectory model ``model``), or with
    ``image_size`` (H, W) ``CICT_HOST_KEYS``. ``augment`` transforms each example after
    decoding (:class:`ExampleAugment`; it needs ``model``), with a generator seeded by
    ``seed`` and the example's position in the stream, so the stream stays a pure function
    of (seed, i)."""
    if len(source) < batch_size:
        raise ValueError(f"dataset has {len(source)} examples, fewer than batch_size={batch_size}")
    extra = tuple(augment.reads) if augment is not None else ()
    ds = (
        grain.MapDataset.source(source)
        .shuffle(seed=seed)
        .repeat(None)
        .map(_Decode(image_size, model, extra))
    )
    if augment is not None:
        ds = ds.random_map(_Augment(augment, model), seed=seed)
    return ds.batch(batch_size, drop_remainder=True)


def train_iterator(
    source: Sequence,
    batch_size: int,
    *,
    seed: int,
    start_step: int = 0,
    image_size: tuple[int, int] | None = None,
    model: TrajectoryConfig | None = None,
    augment: ExampleAugment | None = None,
    worker_count: int = 0,
    prefetch: int = 2,
) -> Iterator[dict[str, np.ndarray]]:
    """Iterator over training batches (:func:`train_dataset`) starting at batch ``start_step``.

    ``worker_count > 0`` decodes in that many processes (guard the entry point with
    ``if __name__ == "__main__":``); otherwise a thread pool prefetches ``prefetch`` batches.
    """
    ds = train_dataset(source, batch_size, seed=seed, image_size=image_size,
                       model=model, augment=augment)[start_step:]
    it = ds.to_iter_dataset(grain.ReadOptions(num_threads=2, prefetch_buffer_size=prefetch))
    if worker_count > 0:
        it = it.mp_prefetch(grain.MultiprocessingOptions(num_workers=worker_count))
    return iter(it)


def eval_batches(
    source: Sequence,
    batch_size: int,
    *,
    limit: int | None = None,
    image_size: tuple[int, int] | None = None,
    model: TrajectoryConfig | None = None,
) -> Iterator[dict[str, np.ndarray]]:
    """Every example once, in order; the last batch is padded by repeating its last example
    with ``valid`` all False, so padded rows drop out of every metric. Batches hold
    ``HOST_KEYS`` (plus :func:`model_features` of the trajectory model ``model``), or with
    ``image_size`` (H, W) ``CICT_HOST_KEYS``."""
    decode = _Decode(image_size, model).map
    keys = (HOST_KEYS if image_size is None else CICT_HOST_KEYS) + model_features(model)
    n = len(source) if limit is None else min(limit, len(source))
    for start in range(0, n, batch_size):
        rows = [decode(source[i]) for i in range(start, min(start + batch_size, n))]
        pad = batch_size - len(rows)
        if pad:
            filler = dict(rows[-1])
            filler["valid"] = np.zeros_like(filler["valid"])
            rows.extend([filler] * pad)
        yield {k: np.stack([r[k] for r in rows]) for k in keys}
