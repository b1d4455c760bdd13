"""`cict plan --workdir DIR (--sample SPLIT:INDEX | --camera V.png --route R.png --lidar L.npy
--v0 SPEED) [--out DIR]`: run the trained pipeline once and write the trajectory."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from cict_jax.commands import arguments


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "plan",
        help="plan one trajectory with a trained hierarchical model",
        description=(
            "Camera + route map + LiDAR -> trajectory with the checkpoint in --workdir. Input: a "
            "dataset sample (--sample test:0) or saved files (--camera, --route: RGB PNG of the "
            "model's image size; --lidar: .npy (N, 4) ego-frame points; --v0 m/s). Writes "
            "plan.json (times, positions, velocities, accelerations, jerk) and plan.png (the "
            "trajectory on the potential map and in the camera image) to --out."
        ),
    )
    p.add_argument("--workdir", required=True, type=arguments.existing_dir)
    p.add_argument("--sample", default=None, type=arguments.split_index,
                   help="SPLIT:INDEX of the dataset, e.g. test:0")
    p.add_argument("--dataset", default=None, type=arguments.dataset_name,
                   help="default: the dataset the model trained on")
    p.add_argument("--data-dir", default=None, type=arguments.data_dir)
    p.add_argument("--camera", default=None, type=arguments.input_file, help="camera RGB PNG")
    p.add_argument("--route", default=None, type=arguments.input_file, help="route map RGB PNG")
    p.add_argument("--lidar", default=None, type=arguments.input_file,
                   help=".npy (N, 4) LiDAR points, ego frame, metres")
    p.add_argument("--v0", type=arguments.non_negative_float, default=None,
                   help="current speed, m/s")
    p.add_argument("--accel0", type=arguments.finite_float, nargs=2, default=None,
                   metavar=("AX", "AY"),
                   help="current acceleration, m/s^2, ego frame (forward, left): needed by a "
                   "model trained with trajectory.anchor=origin_acceleration (with --sample: the "
                   "sample's, as training reads it)")
    p.add_argument("--out", default=None, type=arguments.output_dir,
                   help="output directory (default: workdir/plan)")
    p.add_argument(
        "--precision",
        choices=arguments.PRECISIONS,
        default="auto",
        help="operand dtype of G's matmuls (float32 accumulation). bfloat16 is about 2x faster "
        "on CPUs with AVX512-BF16 / AMX (slower on others) and moves the plan by millimetres; "
        "float32 is the reference (G and the trajectory encoder in float32; the trajectory "
        "queries are float32 in both); auto (default): bfloat16 on such CPUs and on an "
        "accelerator, else float32",
    )
    p.set_defaults(func=run)


def read_lidar(path: str) -> np.ndarray:
    """A ``--lidar`` file: an ``.npy`` (N, 3) or (N, 4) array of finite ego-frame points
    (metres) -> float32. Raises ValueError naming the file otherwise (not an .npy array,
    pickled data, another shape or dtype, a non-finite value)."""
    try:
        points = np.load(path, allow_pickle=False)
    except Exception as err:  # noqa: BLE001 (a damaged header fails in many ways, e.g. tokenize)
        raise ValueError(f"--lidar {path}: not a readable .npy array ({err})") from None
    if not isinstance(points, np.ndarray) or points.dtype.kind not in "fiu":
        raise ValueError(f"--lidar {path}: expected a numeric .npy array of (N, 4) points, got "
                         f"{getattr(points, 'dtype', type(points))}")
    if points.ndim != 2 or points.shape[1] not in (3, 4):
        raise ValueError(f"--lidar {path}: expected (N, 4) or (N, 3) points (x, y, z[, "
                         f"intensity]), got shape {points.shape}")
    if len(points) == 0:
        raise ValueError(f"--lidar {path}: no points (a sweep always has returns, the ground)")
    bad = ~np.all(np.isfinite(points), axis=1)
    if np.any(bad):
        raise ValueError(f"--lidar {path}: {int(bad.sum())} of {len(points)} points are not "
                         f"finite (NaN or inf), first rows {np.flatnonzero(bad)[:10].tolist()}")
    return points.astype(np.float32)


def _read_rgb(path: str, what: str) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"--{what} {path}: not a readable image")
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"--{what} {path}: expected an RGB image (3 channels), got {img.shape}")
    if img.dtype != np.uint8:
        raise ValueError(f"--{what} {path}: expected 8-bit channels, got {img.dtype}")
    return np.ascontiguousarray(img[..., ::-1])


def _sample_inputs(args, config):
    from cict_jax.io.input_pipeline import decode_past_maps
    from data_pipelines import build

    split, sep, index = args.sample.partition(":")
    if not sep or not index.isdigit():
        raise ValueError(f"--sample {args.sample!r}: expected SPLIT:INDEX, e.g. test:0")
    dataset = args.dataset or config.dataset
    source = build.data_source(dataset, split, args.data_dir, build_missing=True)
    if int(index) >= len(source):
        raise ValueError(f"--sample {args.sample}: {dataset} {split} has {len(source)} examples")
    ex = source[int(index)]
    maps = decode_past_maps(ex)
    label = {k: np.asarray(v) for k, v in ex["trajectory"].items()}
    camera_model = build.camera_of_example(ex, dataset, args.data_dir)
    return (ex.get("image"), ex.get("route_map"), ex.get("lidar"), float(ex["v0"]), maps[:-1],
            label, camera_model, _sample_accel0(ex, label, config.trajectory))


def _sample_accel0(example, label, model) -> np.ndarray | None:
    """The a0 that training reads from a sample (``TrajectoryConfig.accel0_source``), for a
    model anchored at it; else None."""
    if not model.reads_accel0:
        return None
    if model.accel0_source == "labels":
        return label["accelerations"][0]
    from cict_jax.io.input_pipeline import decode_motion_history
    from cict_jax.models.inputs import accel0_from_motion

    motion = decode_motion_history(example, model.num_frames)
    return np.asarray(accel0_from_motion(motion, model.past_frame_interval), np.float64)


def run(args: argparse.Namespace) -> int:
    from cict_jax import pipeline
    from cict_jax.io import files
    from cict_jax.pipeline import planner

    out_dir = Path(args.out or Path(args.workdir) / "plan")
    files.check_output_dir(out_dir, "--out" if args.out else "--workdir (default --out)")
    config, params, step = pipeline.load_cict_checkpoint(args.workdir)
    label, camera_model = None, None
    accel0 = None if args.accel0 is None else np.asarray(args.accel0)
    if args.sample:
        camera, route, lidar, v0, past_maps, label, camera_model, sample_a0 = _sample_inputs(
            args, config)
        accel0 = sample_a0 if accel0 is None else accel0
    else:
        missing = [n for n in ("camera", "route", "lidar", "v0") if getattr(args, n) is None]
        if missing:
            raise ValueError(f"give --sample, or all of --camera --route --lidar --v0 "
                             f"(missing {', '.join('--' + m for m in missing)})")
        camera, route = _read_rgb(args.camera, "camera"), _read_rgb(args.route, "route")
        for image, what in ((camera, "camera"), (route, "route")):
            planner.check_image(image, config, f"--{what} {getattr(args, what)}")
        lidar, v0, past_maps = read_lidar(args.lidar), args.v0, None
    import jax

    precision = planner.resolve_precision(args.precision)
    config = planner.with_precision(config, precision)
    if precision != "float32":
        params = params.replace(generator=pipeline.inference_params(params.generator))
    plan_fn = jax.jit(planner.make_plan_fn(config))
    result = planner.plan_from_sensors(params, config, camera, route, lidar, v0,
                                       past_maps=past_maps, plan_fn=plan_fn,
                                       camera_model=camera_model, accel0=accel0)
    out_dir.mkdir(parents=True, exist_ok=True)
    record = {
        "checkpoint_step": step,
        "generator_compute": str(np.dtype(jax.tree.leaves(params.generator)[0].dtype)),
        "precision": precision,
        "v0": v0,
        "accel0": None if accel0 is None else np.asarray(accel0, float).tolist(),
        **{k: result[k].tolist() for k in ("times", "positions", "velocities", "accelerations",
                                           "jerk")},
        "units": {"times": "s", "positions": "m", "velocities": "m/s",
                  "accelerations": "m/s^2", "jerk": "m/s^3"},
        "frame": "ego at t0: x forward, y left",
    }
    files.write_json(out_dir / "plan.json", record)
    label_positions = None if label is None else label["positions"][label["valid"].astype(bool)]
    panel = planner.plan_panel(camera, result, config, label_positions)
    files.write_png(out_dir / "plan.png", panel)
    print(f"plan: {out_dir / 'plan.json'}, figure: {out_dir / 'plan.png'}")
    return 0
