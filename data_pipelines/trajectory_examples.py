"""Turns one continuous drive into trajectory examples (the shared features of
``data_pipelines.features``), for every real-data builder.

For a drive of T frames and K past maps, frame i (the planning instant t0) becomes an example
when frames i-K+1 .. i exist (the first K-1 frames of each drive only serve as history) and at
least ``min_future`` seconds are recorded after it (so that every label has a future). Maps
are rendered once per frame and kept for the next K-1 examples only, so memory is bounded by
K maps plus the drive's poses.
"""

from __future__ import annotations

import collections
import dataclasses
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from cict_jax import labels as lb
from cict_jax import relabel as rl
from data_pipelines import features as ft
from data_pipelines.drives import BuildSummary


@dataclasses.dataclass(frozen=True)
class LabelSettings:
    """How examples are cut: K past maps, the label grid, the shortest future kept (s),
    the future path length of the intention (m), and relabelling (SPEC section 9)."""

    num_frames: int = ft.DEFAULT_NUM_FRAMES
    horizon: float = lb.DEFAULT_HORIZON
    num_times: int = ft.DEFAULT_NUM_TIMES
    min_future: float = 1.0
    path_length: float = lb.DEFAULT_PATH_LENGTH
    relabel: bool = True
    deceleration: float = rl.DEFAULT_DECELERATION


def drive_examples(
    drive: str,
    times: np.ndarray,
    xy: np.ndarray,
    yaw: np.ndarray,
    frame_ids: np.ndarray,
    potential_map: Callable[[int], np.ndarray],
    settings: LabelSettings,
    summary: BuildSummary,
    *,
    velocities: np.ndarray | None = None,
    accelerations: np.ndarray | None = None,
    extras: Callable[[int], dict[str, Any]] | None = None,
) -> Iterator[tuple[str, dict]]:
    """Yields ``(key, example)`` for every usable frame of one continuous drive.

    Args:
      drive: drive name (the ``drive`` feature; keys are ``drive/frame``).
      times: (T,) seconds, strictly increasing.
      xy, yaw: (T, 2) metres and (T,) radians, world frame of the rear axle.
      frame_ids: (T,) int, the recording's frame numbers (the ``frame`` feature).
      potential_map: i -> (200, 400) uint8 potential map of frame i (called once per frame,
        in order).
      settings: :class:`LabelSettings`.
      summary: counts dropped frames.
      velocities, accelerations: optional measured (T, 2) world-frame values; otherwise
        ``labels.smooth_derivatives``.
      extras: i -> extra features of the example at frame i.
    """
    times = np.asarray(times, dtype=np.float64)
    if velocities is None or accelerations is None:
        velocities, accelerations = lb.smooth_derivatives(times, xy)
    speed = np.linalg.norm(velocities, axis=-1)
    k = settings.num_frames
    recent_png: collections.deque = collections.deque(maxlen=k)
    for i in range(len(times)):
        cmap = potential_map(i)
        recent_png.append(ft.png_bytes(cmap))
        if i < k - 1:
            summary.drop(f"fewer than {k} past frames (drive start)")
            continue
        if times[-1] - times[i] < settings.min_future - 1e-9:
            summary.drop(f"less than {settings.min_future:g} s of future (drive end)")
            continue
        label = lb.trajectory_labels(
            times,
            xy,
            yaw,
            i,
            horizon=settings.horizon,
            num_times=settings.num_times,
            velocities=velocities,
            accelerations=accelerations,
        )
        relabelled = False
        if settings.relabel:
            label, relabelled = rl.relabel_causal_stop(
                label, cmap, deceleration=settings.deceleration
            )
        command = lb.command_from_heading_change(
            lb.heading_change(xy, yaw, i, settings.path_length)
        )
        example = {
            "past_maps": list(recent_png),
            "v0": np.float32(speed[i]),
            "trajectory": {
                "times": label["times"].astype(np.float32),
                "positions": label["positions"].astype(np.float32),
                "velocities": label["velocities"].astype(np.float32),
                "accelerations": label["accelerations"].astype(np.float32),
                "valid": label["valid"].astype(np.bool_),
            },
            "relabelled": bool(relabelled),
            "command": command,
            "drive": drive,
            "frame": int(frame_ids[i]),
            "timestamp": float(times[i]),
        }
        if extras is not None:
            example.update(extras(i))
        summary.examples += 1
        yield f"{drive}/{int(frame_ids[i]):06d}", example
