"""`cict show-sample --dataset NAME/CONFIG --split S --index N --out F.png [--data-dir D]`.

Writes one panel of a dataset example: the camera image with the intention mask and the
LiDAR obstacle points overlaid, the route map, and the current potential map with the label
trajectory drawn on it (red; relabelled labels in orange). Panels the dataset has no data for
(e.g. no camera in kitti_odometry) are left out.
"""

from __future__ import annotations

import argparse

import numpy as np

from cict_jax.commands import arguments


# Cameras of datasets whose images we can project LiDAR points into.
def register(subparsers) -> None:
    p = subparsers.add_parser(
        "show-sample",
        help="draw one dataset example (camera, intention, LiDAR, route map, potential map)",
        description=(
            "Draw one example of a built dataset as a PNG panel: camera with the intention "
            "mask and LiDAR points, route map, potential map with the label trajectory."
        ),
    )
    p.add_argument("--dataset", required=True, type=arguments.dataset_name,
                   help="NAME/CONFIG, e.g. synthetic_driving/small")
    p.add_argument("--split", default="train", choices=arguments.SPLITS)
    p.add_argument("--index", type=arguments.non_negative_int, default=0,
                   help="record index in the split")
    p.add_argument("--out", required=True, type=arguments.output_file, help="output PNG path")
    p.add_argument("--data-dir", default=None, type=arguments.data_dir)
    p.set_defaults(func=run)


def sample_panel(example: dict, camera=None) -> np.ndarray:
    """The panel of one decoded example (a ``data_source`` record).

    Args:
      example: dict with the shared trajectory features (``past_maps``, ``trajectory``,
        ``relabelled``, ...) and optionally ``image``, ``intention``, ``lidar``, ``route_map``.
      camera: the ``geometry.Camera`` of ``image``, for drawing LiDAR points; None skips them.
    Returns:
      (H, W, 3) uint8 RGB.
    """
    from cict_jax import viz

    cells = []
    if "image" in example:
        img = np.asarray(example["image"])
        if "intention" in example:
            img = viz.overlay_mask(img, np.asarray(example["intention"]), color=(255, 0, 255))
        if camera is not None and "lidar" in example:
            img = viz.draw_lidar_on_image(img, np.asarray(example["lidar"]), camera, min_height=0.2)
        cells.append(("camera + intention + LiDAR", img))
    if "route_map" in example:
        cells.append(("route map", np.asarray(example["route_map"])))
    cmap = np.asarray(example["past_maps"][-1])[..., 0]
    traj = example["trajectory"]
    valid = np.asarray(traj["valid"], bool)
    relabelled = bool(example.get("relabelled", False))
    picture = viz.draw_trajectory_on_map(
        viz.potential_map_rgb(cmap),
        np.asarray(traj["positions"])[valid],
        color=(255, 140, 0) if relabelled else (255, 0, 0),
    )
    v0 = float(example.get("v0", 0.0))
    title = f"potential map + 3 s label (v0 {v0:.1f} m/s{', relabelled' if relabelled else ''})"
    cells.append((title, picture))
    return viz.compose_panel(cells, columns=len(cells), cell_height=200)


def run(args: argparse.Namespace) -> int:
    from cict_jax.io import files
    from data_pipelines import build

    source = build.data_source(args.dataset, args.split, args.data_dir)
    if not 0 <= args.index < len(source):
        raise ValueError(
            f"--index {args.index}: split {args.split!r} of {args.dataset} has {len(source)} "
            f"records (0 .. {len(source) - 1})"
        )
    example = source[args.index]
    camera = build.camera_of_example(example, args.dataset, args.data_dir)
    files.write_png(args.out, sample_panel(example, camera))
    drive = example.get("drive", b"")
    drive = drive.decode() if isinstance(drive, bytes) else drive
    print(
        f"wrote {args.out}: {args.dataset} {args.split}[{args.index}] {drive} frame "
        f"{int(example.get('frame', 0))}"
    )
    return 0
