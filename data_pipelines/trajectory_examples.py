"""Turns one continuous drive into trajectory examples (the shared features of
``data_pipelines.features``), for every real-data builder.

A drive is a pose series (T poses: times, planar rear-axle positions, headings and optional
measured velocities / accelerations) and F frames (the instants with sensor data, each at one
pose; by default every pose). With K past maps taken every ``map_step`` frames, frame f (the
planning instant t0) becomes an example when frames f - map_step (K-1) .. f exist (the first
frames of each drive only serve as history) and at least ``min_future`` seconds of poses are
recorded after it (so that every label has a future). Maps are made once per frame and kept
only while a later example needs them, so memory is bounded by map_step (K-1) + 1 maps plus
the drive's poses.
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
    the future path length of the intention (m), and relabelling (docs/conventions.md,
    "Relabelling")."""

    num_frames: int = ft.DEFAULT_NUM_FRAMES
    horizon: float = lb.DEFAULT_HORIZON
    num_times: int = ft.DEFAULT_NUM_TIMES
    min_future: float = 1.0
    map_step: int = 1
    path_length: float = lb.DEFAULT_PATH_LENGTH
    relabel: bool = True
    deceleration: float = rl.DEFAULT_DECELERATION


def drive_examples(
    drive: str,
    times: np.ndarray,
    xy: np.ndarray,
    yaw: np.ndarray,
    frame_ids: np.ndarray,
    potential_map: Callable[[int], np.ndarray | None],
    settings: LabelSettings,
    summary: BuildSummary,
    *,
    velocities: np.ndarray | None = None,
    accelerations: np.ndarray | None = None,
    frame_pose_index: np.ndarray | None = None,
    obstacle_map: Callable[[np.ndarray], np.ndarray] | None = None,
    extras: Callable[[int], dict[str, Any] | None] | None = None,
    time_origin: float = 0.0,
    motion_history: bool = False,
) -> Iterator[tuple[str, dict]]:
    """Yields ``(key, example)`` for every usable frame of one continuous drive.

    Args:
      drive: drive name (the ``drive`` feature; keys are ``drive/frame``).
      times: (T,) seconds, strictly increasing.
      xy, yaw: (T, 2) metres and (T,) radians, world frame of the rear axle.
      frame_ids: (F,) int, the recording's frame numbers (the ``frame`` feature).
      potential_map: f -> (200, 400) uint8 potential map of frame f, called once per frame in
        order; None drops the frame (a missing or undecodable file; the callee counts why)
        and restarts the history, since the past maps must be consecutive.
      settings: :class:`LabelSettings`.
      summary: counts dropped frames.
      velocities, accelerations: optional measured (T, 2) world-frame values; otherwise
        ``labels.smooth_derivatives``.
      frame_pose_index: (F,) index of each frame's pose; default: frame f is pose f.
      obstacle_map: map -> map with obstacles exactly 0 (for relabelling maps whose
        obstacles are encoded otherwise); default: the map itself.
      extras: f -> extra features of the example at frame f, or None to drop it (counted by
        the callee).
      time_origin: seconds subtracted from ``times`` for the ``timestamp`` feature. tfds
        stores float64 features as float32 (protobuf float lists), which cannot hold
        Unix times; so ``timestamp`` is seconds since the drive's first record and
        ``source_time_us`` (int64, exact) is the dataset's own time in microseconds.
      motion_history: also give each example the ``motion_history`` feature
        (``data_pipelines.features.motion_history``) at the poses of its K past frames, with
        the example's speeds (``v0``'s definition); the builder declares it with
        ``features.motion_history_feature``.
    """
    times = np.asarray(times, dtype=np.float64)
    if velocities is None or accelerations is None:
        velocities, accelerations = lb.smooth_derivatives(times, xy)
    if frame_pose_index is None:
        frame_pose_index = np.arange(len(times))
    speed = np.linalg.norm(velocities, axis=-1)
    k, step = settings.num_frames, settings.map_step
    history = (k - 1) * step + 1
    recent: collections.deque = collections.deque(maxlen=history)
    for f, i in enumerate(frame_pose_index):
        cmap = potential_map(f)
        if cmap is None:
            recent.clear()
            continue
        recent.append((ft.png_bytes(cmap), cmap, int(i)))
        if len(recent) < history:
            summary.drop(f"fewer than {k} past frames (drive start)")
            continue
        if times[-1] - times[i] < settings.min_future - 1e-9:
            summary.drop(f"less than {settings.min_future:g} s of future (drive end)")
            continue
        extra = extras(f) if extras is not None else {}
        if extra is None:
            continue
        label = lb.trajectory_labels(
            times,
            xy,
            yaw,
            int(i),
            horizon=settings.horizon,
            num_times=settings.num_times,
            velocities=velocities,
            accelerations=accelerations,
        )
        relabelled = False
        if settings.relabel:
            current = cmap if obstacle_map is None else obstacle_map(cmap)
            label, relabelled = rl.relabel_causal_stop(
                label, current, deceleration=settings.deceleration
            )
        command = lb.command_from_heading_change(
            lb.heading_change(xy, yaw, int(i), settings.path_length)
        )
        past = list(recent)[::step]
        example = ft.encode_label_example(
            [png for png, _, _ in past], speed[i], label, relabelled=relabelled,
            command=command, drive=drive, frame=int(frame_ids[f]),
            timestamp=float(times[i] - time_origin),
        )
        example["source_time_us"] = int(round(times[i] * 1e6))
        if motion_history:
            example[ft.MOTION_HISTORY] = ft.motion_history(
                times, xy, yaw, speed, [pose for _, _, pose in past])
        example.update(extra)
        summary.examples += 1
        summary.relabelled += int(relabelled)
        yield f"{drive}/{int(frame_ids[f]):06d}", example
