"""Training and evaluation of the hierarchical model (impure: data, files, clocks, progress).

    from cict_jax.cict_config import preset
    from cict_jax.train import cict_loop
    summary = cict_loop.train_and_evaluate(preset("tiny"), "/tmp/cict_tiny")
    config, params, step = cict_loop.load_cict_checkpoint("/tmp/cict_tiny")

The data stream is a grain MapDataset whose batch ``i`` is a pure function of (seed, i), and the
checkpoint holds the step (``meta["data_position"]``), so a run that is killed and restarted
continues exactly like one that never stopped. The step runs data parallel over every local
device (``cict_jax.parallel``).
"""

from __future__ import annotations

import functools
import json
import os
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import cv2
import grain
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from tqdm.auto import tqdm

from cict_jax import config as config_lib
from cict_jax import metrics as metrics_lib
from cict_jax import parallel, viz
from cict_jax.cict_config import CICTTrainConfig
from cict_jax.evaluate import constant_velocity
from cict_jax.io import checkpoints, input_pipeline, writers
from cict_jax.io.input_pipeline import ExampleError, decode_trajectory_example
from cict_jax.train import combined

MODEL_KIND = "cict"
CICT_HOST_KEYS = (
    "camera", "route", "intention", "maps", "v0", "times", "positions", "velocities",
    "accelerations", "valid",
)


@struct.dataclass
class CICTParams:
    """The trained pipeline's parameters: G (``generator``) and the trajectory model."""

    generator: Any
    trajectory: Any


def _image(example: dict, key: str, shape: tuple[int, int, int]) -> np.ndarray:
    if key not in example:
        raise ExampleError(
            f"example has no {key!r} feature; the hierarchical model needs camera ('image'), "
            f"route map ('route_map') and intention ('intention') images (synthetic_driving)"
        )
    img = np.asarray(example[key])
    if img.shape != shape or img.dtype != np.uint8:
        raise ExampleError(
            f"example[{key!r}]: expected a uint8 image of shape {shape}, got {img.dtype} "
            f"{img.shape}"
        )
    return img


def decode_cict_example(example: dict, image_size: tuple[int, int] = (128, 256)) -> dict:
    """tfds example -> host dict of ``CICT_HOST_KEYS``: ``camera``, ``route`` (H, W, 3) uint8,
    ``intention`` (H, W, 1) uint8, plus the trajectory fields of
    ``input_pipeline.decode_trajectory_example``."""
    h, w = image_size
    out = {
        "camera": _image(example, "image", (h, w, 3)),
        "route": _image(example, "route_map", (h, w, 3)),
        "intention": _image(example, "intention", (h, w, 1)),
    }
    out.update(decode_trajectory_example(example))
    return out


class _Decode(grain.transforms.Map):
    def __init__(self, image_size: tuple[int, int]):
        self.image_size = image_size

    def map(self, example):
        return decode_cict_example(example, self.image_size)


def train_dataset(
    source: Sequence, batch_size: int, *, seed: int, image_size: tuple[int, int]
) -> grain.MapDataset:
    """Infinite, reshuffled-per-epoch batches of ``CICT_HOST_KEYS``; ``ds[i]`` is batch ``i``."""
    return input_pipeline.train_dataset(source, batch_size, seed=seed, decode=_Decode(image_size))


def train_iterator(source, config: CICTTrainConfig, start_step: int = 0) -> Iterator[dict]:
    size = (config.intention.image_height, config.intention.image_width)
    ds = train_dataset(source, config.batch_size, seed=config.seed, image_size=size)
    it = ds[start_step:].to_iter_dataset(grain.ReadOptions(num_threads=2, prefetch_buffer_size=2))
    return iter(it)


def eval_batches(
    source: Sequence, batch_size: int, *, limit: int | None = None,
    image_size: tuple[int, int] = (128, 256),
) -> Iterator[dict[str, np.ndarray]]:
    """Every example once, in order, as batches of ``CICT_HOST_KEYS``; padding as
    ``input_pipeline.eval_batches`` (padded rows have ``valid`` all False)."""
    return input_pipeline.eval_batches(
        source, batch_size, limit=limit,
        decode=functools.partial(decode_cict_example, image_size=image_size),
        keys=CICT_HOST_KEYS,
    )


def checkpoint_meta(config: CICTTrainConfig, step: int) -> dict[str, Any]:
    return {"model": MODEL_KIND, "dataset": config.dataset, "seed": config.seed,
            "data_position": int(step)}


def _check_model_kind(workdir, meta: dict) -> None:
    if meta.get("model") != MODEL_KIND:
        raise checkpoints.CheckpointError(
            f"{workdir}: checkpoint holds a {meta.get('model')!r} model, expected {MODEL_KIND!r} "
            "(a hierarchical model written by `cict train`)"
        )


def _model_sections(config_dict: dict) -> dict:
    return {k: config_lib.architecture(config_dict.get(k)) for k in ("intention", "trajectory")}


def create_state(config: CICTTrainConfig) -> combined.CICTState:
    """A fresh state from ``config.seed``, jit-compiled (eager initialisation of the U-Net
    dispatches hundreds of small ops and is several times slower)."""
    create = jax.jit(functools.partial(combined.create_cict_state, config=config))
    return create(jax.random.key(config.seed))


def restore_or_create(config: CICTTrainConfig, workdir: str | Path):
    """(state, start_step): the newest checkpoint of ``workdir`` if any, else a fresh state.
    A checkpoint of another model or model config is a CheckpointError."""
    if checkpoints.latest_step(workdir) is None:
        return create_state(config), 0
    step, saved, meta = checkpoints.read_json_items(workdir)
    _check_model_kind(workdir, meta)
    wanted = _model_sections(config_lib.to_dict(config))
    if _model_sections(saved) != wanted:
        raise checkpoints.CheckpointError(
            f"{workdir}: checkpoint model config {_model_sections(saved)} differs from the "
            f"requested {wanted}; use another workdir"
        )
    abstract = jax.eval_shape(lambda: combined.create_cict_state(jax.random.key(0), config))
    step, state = checkpoints.restore(workdir, abstract, step)
    return state, step


def load_cict_checkpoint(workdir: str | Path, step: int | None = None):
    """(config, CICTParams, step) of a trained hierarchical model, from the workdir alone."""
    step, saved, meta = checkpoints.read_json_items(workdir, step)
    _check_model_kind(workdir, meta)
    config = config_lib.from_dict(CICTTrainConfig, saved, f"{workdir} config")
    abstract = jax.eval_shape(lambda: combined.create_cict_state(jax.random.key(0), config))
    step, state = checkpoints.restore(workdir, abstract, step)
    params = CICTParams(generator=state.gan.generator.params,
                        trajectory=state.trajectory.params)
    return config, params, step


def checkpoint_kind(workdir: str | Path) -> str | None:
    """The ``model`` entry of the newest checkpoint's metadata (``"cict"``, ``"trajectory"``),
    or None when ``workdir`` holds no checkpoint."""
    if checkpoints.latest_step(workdir) is None:
        return None
    return checkpoints.read_json_items(workdir)[2].get("model")


def evaluate_cict(
    params: CICTParams,
    config: CICTTrainConfig,
    source: Sequence,
    *,
    batch_size: int = 16,
    limit: int | None = None,
    eval_step=None,
) -> dict[str, dict[str, float]]:
    """SPEC section 10 metrics of the hierarchical model (CI+CT), of its trajectory model on
    the dataset's potential maps (maps from I_gt), and of the constant-velocity baseline; the
    CI+CT row also has ``IoU``, the mean intention-mask IoU of G against I_gt."""
    step = eval_step or jax.jit(combined.make_cict_eval_step(config))
    size = (config.intention.image_height, config.intention.image_width)
    model_rows, oracle_rows, cv_rows, ious = [], [], [], []
    for batch in eval_batches(source, batch_size, limit=limit, image_size=size):
        out = jax.tree.map(np.asarray, step(params.generator, params.trajectory,
                                             jax.tree.map(jnp.asarray, batch)))
        model_rows.append({k: v for k, v in out.items() if "/" not in k and "iou" not in k})
        oracle_rows.append({k.split("/", 1)[1]: v for k, v in out.items()
                            if k.startswith("gt_maps/")})
        cv_rows.append(constant_velocity(batch))
        ious.append(out["iou"][out["iou_valid"]])
    model = metrics_lib.aggregate(model_rows)
    all_iou = np.concatenate(ious)
    model["IoU"] = float(all_iou.mean()) if all_iou.size else float("nan")
    return {
        "CICT (CI+CT)": model,
        "CT on I_gt maps": metrics_lib.aggregate(oracle_rows),
        "constant velocity": metrics_lib.aggregate(cv_rows),
    }


def write_png(path: str | Path, rgb: np.ndarray) -> None:
    """Writes an RGB uint8 image as PNG atomically (temporary file, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.png")
    if not cv2.imwrite(str(tmp), np.ascontiguousarray(rgb[..., ::-1])):
        raise OSError(f"could not write {tmp}")
    os.replace(tmp, path)


def sample_panel(host: dict, out: dict, index: int = 0) -> np.ndarray:
    """(rows, cols, 3) uint8 panel of one sample: V, R, I (G), I_gt, C (from G) and C with the
    predicted (red) and ground-truth (green) trajectories. ``out`` is ``make_cict_predict``'s
    output for the host batch ``host`` (NumPy)."""
    intention = np.clip((np.asarray(out["intention"][index, ..., 0]) + 1) * 127.5, 0, 255)
    cmap = potential_map_uint8(out["maps"][index])
    valid = np.asarray(host["valid"][index], bool)
    cmap_rgb = viz.potential_map_rgb(cmap)
    with_traj = viz.draw_trajectory_on_map(cmap_rgb, host["positions"][index][valid],
                                           (0, 200, 0))
    with_traj = viz.draw_trajectory_on_map(
        with_traj, np.asarray(out["kinematics"].position[index]), (230, 0, 0))
    return viz.compose_panel([
        ("V camera", host["camera"][index]),
        ("R route", host["route"][index]),
        ("I from G", intention.astype(np.uint8)),
        ("I_gt", host["intention"][index, ..., 0]),
        ("C from G", cmap_rgb),
        ("trajectory (red) vs label (green)", with_traj),
    ], columns=2, cell_height=128)


def train_and_evaluate(
    config: CICTTrainConfig,
    workdir: str | Path,
    *,
    data_dir: str | Path | None = None,
    progress: bool = True,
    stop_after: int | None = None,
) -> dict[str, Any]:
    """Trains for ``config.num_steps`` steps (resuming from the newest checkpoint), logging
    every ``log_every`` steps (JSONL + TensorBoard), writing sample panels to
    ``workdir/samples/step_NNNNNN.png`` every ``sample_every``, evaluating on the validation
    split every ``eval_every`` and checkpointing every ``checkpoint_every`` (and at the end).

    Args:
      stop_after: stop after this many steps of this call (tests of kill / resume).
    Returns:
      summary: ``start_step``, ``step``, last ``train`` metrics (with ``steps_per_s``,
      ``samples_per_s``), last ``validation`` metrics, ``params_finite``.
    """
    from data_pipelines import build

    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    train_src = build.data_source(config.dataset, "train", data_dir, build_missing=True)
    val_src = build.data_source(config.dataset, "validation", data_dir)
    state, start = restore_or_create(config, workdir)
    tmp = workdir / "config.json.tmp"
    tmp.write_text(json.dumps(config_lib.to_dict(config), indent=2))
    os.replace(tmp, workdir / "config.json")

    mesh = parallel.make_data_mesh()
    if config.batch_size % mesh.devices.size:
        raise ValueError(
            f"batch_size {config.batch_size} is not divisible by the {mesh.devices.size} devices "
            "of the data mesh"
        )
    grid = combined.camera_ipm_grid(config)
    step_fn = parallel.jit_sharded(combined.make_cict_train_step(config, grid), mesh)
    predict = jax.jit(combined.make_cict_predict(config, grid))
    eval_step = jax.jit(combined.make_cict_eval_step(config, grid))
    state = parallel.replicate(state, mesh)
    batches = train_iterator(train_src, config, start)
    size = (config.intention.image_height, config.intention.image_width)
    sample_host = next(eval_batches(val_src, 1, limit=1, image_size=size))

    end = config.num_steps if stop_after is None else min(config.num_steps, start + stop_after)
    log = writers.create_writers(workdir, "train")
    val_log = writers.create_writers(workdir, "validation")
    manager = checkpoints.create_manager(workdir, config.max_to_keep)
    last_train: dict[str, float] = {}
    last_val: dict[str, float] = {}
    bar = tqdm(total=end - start, disable=not progress, desc="cict train", unit="step")
    tick, tick_step = time.perf_counter(), start
    step = start
    every = lambda n, s: n > 0 and s % n == 0  # noqa: E731
    try:
        for step in range(start + 1, end + 1):
            host = next(batches)
            state, metrics = step_fn(state, parallel.shard_batch(host, mesh))
            if every(config.log_every, step) or step == end:
                last_train = {k: float(v) for k, v in jax.device_get(metrics).items()}
                now = time.perf_counter()
                rate = (step - tick_step) / max(now - tick, 1e-9)
                tick, tick_step = now, step
                last_train.update(steps_per_s=rate, samples_per_s=rate * config.batch_size)
                log.write_scalars(step, last_train)
                log.flush()  # so that the JSONL can be followed while training runs
                bar.set_postfix(L_int=f"{last_train['g_l1']:.3f}",
                                L_T=f"{last_train['traj_loss']:.4f}",
                                D=f"{last_train['d_loss']:.3f}",
                                sps=f"{rate * config.batch_size:.1f}")
            if every(config.sample_every, step) or step == end:
                g_params = state.gan.generator.params
                out = jax.device_get(predict(g_params, state.trajectory.params, sample_host,
                                             sample_host["times"]))
                write_png(workdir / "samples" / f"step_{step:06d}.png",
                           sample_panel(sample_host, out))
            if every(config.eval_every, step):
                params = CICTParams(state.gan.generator.params, state.trajectory.params)
                rows = evaluate_cict(params, config, val_src, batch_size=config.batch_size,
                                     limit=config.eval_limit, eval_step=eval_step)
                last_val = {**rows["CICT (CI+CT)"]}
                val_log.write_scalars(step, last_val)
            if every(config.checkpoint_every, step) or step == end:
                checkpoints.save(manager, step, jax.device_get(state),
                                 config_lib.to_dict(config), checkpoint_meta(config, step))
            bar.update(1)
    finally:
        bar.close()
        log.close()
        val_log.close()
        manager.close()
    leaves = jax.tree.leaves((state.gan.generator.params, state.trajectory.params))
    return {
        "start_step": start,
        "step": step,
        "train": last_train,
        "validation": last_val,
        "params_finite": bool(all(np.all(np.isfinite(np.asarray(x))) for x in leaves)),
    }


def potential_map_uint8(network_map: np.ndarray) -> np.ndarray:
    """[-1, 1] map -> uint8 (0 obstacle, 127 free, 255 intention)."""
    return np.clip((np.asarray(network_map) + 1.0) * 127.5, 0, 255).round().astype(np.uint8)

