"""Episode videos: one frame per planning tick (the camera with the intention and the plan, the
potential map with the plan, the top view of the town and a status line), written as MP4
(H.264 through imageio-ffmpeg, whose wheel ships the ffmpeg binary) or as a GIF where ffmpeg
is not available.

Frame layout (all frames of an episode have the same size when their inputs do)::

    +----------------------+----------------+
    | camera + I + plan    |                |
    +----------------------+    top view    |
    | potential map + plan |                |
    +----------------------+----------------+
    | t = 12.3 s   v = 5.1 m/s   status ... |
    +---------------------------------------+

For a top view of ``S`` rows, the left column's two cells are ``S // 2`` rows by ``2 (S // 2)``
columns; the camera image is scaled to fit its cell (aspect kept, centred) and the plan is
drawn at that scale, so the picture stays sharp.

Typical use, once per planning tick of an episode::

    plan_world = geometry.ego_to_world(plan_ego, state.ego_pose)
    top = top_view.render_top_view(state, np.asarray(driven_xy), plan_world)
    frames.append(episode_frame(obs["camera"], top, intention=mask, plan_positions=plan_ego,
                                potential_map=cmap, text=(f"t = {state.time:.1f} s", ...)))
    ...
    write_video(frames, out_dir / "videos" / "episode.mp4", fps=10)
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import cv2
import numpy as np

from cict_jax import geometry, viz
from cict_jax import potential_map as pm

GAP = 4  # pixels between panels
TEXT_BAR_HEIGHT = 22  # pixels
PANEL_BACKGROUND = (24, 24, 24)
TEXT_COLOR = (235, 235, 235)
PLAN_COLOR = (235, 30, 30)  # the plan, in every panel
INTENTION_COLOR = (255, 0, 255)


@dataclasses.dataclass(frozen=True)
class FrameLayout:
    """Where each panel lies in a frame; origins are the (column, row) of the panel's top-left
    pixel, sizes are (rows, columns).

    Attributes:
      frame_shape: (rows, columns) of the whole frame (both even, as H.264 needs).
      camera_origin, camera_size: the scaled camera image (inside the top-left cell).
      map_origin, map_size: the potential map (bottom-left cell).
      top_view_origin, top_view_size: the top view (right).
      text_origin: (column, row) of the status bar's top-left pixel.
    """

    frame_shape: tuple[int, int]
    camera_origin: tuple[int, int]
    camera_size: tuple[int, int]
    map_origin: tuple[int, int]
    map_size: tuple[int, int]
    top_view_origin: tuple[int, int]
    top_view_size: tuple[int, int]
    text_origin: tuple[int, int]


def frame_layout(camera_shape: Sequence[int], top_view_shape: Sequence[int]) -> FrameLayout:
    """The layout of :func:`episode_frame` for a camera image of ``camera_shape`` (H, W[, 3])
    and a top view of ``top_view_shape`` (S, S'[, 3])."""
    cam_h, cam_w = int(camera_shape[0]), int(camera_shape[1])
    top_h, top_w = int(top_view_shape[0]), int(top_view_shape[1])
    if min(cam_h, cam_w) <= 0 or min(top_h, top_w) < 16:
        raise ValueError(
            f"frame_layout: expected a non-empty camera image and a top view of at least 16 x 16 "
            f"pixels, got camera {camera_shape} and top view {top_view_shape}"
        )
    cell_h = top_h // 2
    cell_w = 2 * cell_h
    scale = min(cell_h / cam_h, cell_w / cam_w)
    cam_size = (max(1, int(round(cam_h * scale))), max(1, int(round(cam_w * scale))))
    cam_origin = ((cell_w - cam_size[1]) // 2, (cell_h - cam_size[0]) // 2)
    map_origin = (0, top_h - cell_h)
    top_origin = (cell_w + GAP, 0)
    rows = top_h + TEXT_BAR_HEIGHT
    cols = cell_w + GAP + top_w
    return FrameLayout(
        frame_shape=(rows + rows % 2, cols + cols % 2),
        camera_origin=cam_origin,
        camera_size=cam_size,
        map_origin=map_origin,
        map_size=(cell_h, cell_w),
        top_view_origin=top_origin,
        top_view_size=(top_h, top_w),
        text_origin=(0, top_h),
    )


def _label(image: np.ndarray, text: str) -> None:
    """Writes a small label on a darkened strip in the top-left corner (in place)."""
    (w, h), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1)
    strip = image[0 : h + 8, 0 : w + 10]
    strip[:] = (strip.astype(np.uint16) * 2 // 5).astype(np.uint8)
    cv2.putText(image, text, (5, h + 3), cv2.FONT_HERSHEY_SIMPLEX, 0.4, TEXT_COLOR, 1,
                cv2.LINE_AA)


def _ascii(text: str) -> str:
    # OpenCV's Hershey fonts draw ASCII only; anything else would print as '?'.
    return str(text).encode("ascii", "replace").decode("ascii")


def _placeholder(shape: tuple[int, int], text: str) -> np.ndarray:
    cell = np.empty((*shape, 3), np.uint8)
    cell[:] = PANEL_BACKGROUND
    cv2.putText(cell, text, (8, shape[0] // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (150, 150, 150),
                1, cv2.LINE_AA)
    return cell


def _check_positions(positions: np.ndarray | None) -> np.ndarray | None:
    if positions is None:
        return None
    positions = np.asarray(positions, np.float64)
    if positions.ndim != 2 or positions.shape[1] != 2:
        raise ValueError(
            f"plan_positions: expected shape (K, 2) ego-frame metres, got {positions.shape}"
        )
    return positions[np.all(np.isfinite(positions), axis=1)]


def episode_frame(
    camera: np.ndarray,
    top_view: np.ndarray,
    *,
    intention: np.ndarray | None = None,
    plan_positions: np.ndarray | None = None,
    potential_map: np.ndarray | None = None,
    text: Sequence[str] = (),
    camera_model: geometry.Camera | None = None,
) -> np.ndarray:
    """One video frame of an episode (layout in the module docstring and :func:`frame_layout`).

    Args:
      camera: (H, W, 3) uint8 RGB front camera image.
      top_view: (S, S', 3) uint8 RGB, e.g. from ``top_view.render_top_view``.
      intention: (H, W) intention map I over the camera image: bool, uint8 [0, 255] or float
        [0, 1]; tinted magenta. None: not drawn.
      plan_positions: (K, 2) the current plan's positions in the ego frame now, metres
        (x forward, y left); drawn in red into the camera image and onto the potential map.
        Non-finite rows are skipped.
      potential_map: (200, 400) uint8 potential map (as ``potential_map.build_potential_map``
        stores it). None: the cell says so.
      text: status strings (time, speed, status, ...) joined on the bottom bar; ASCII only.
      camera_model: the camera that took ``camera`` (default: the CARLA rig at the image's
        size, ``geometry.carla_camera(H, W)``).
    Returns:
      (rows, cols, 3) uint8 RGB, ``frame_layout(camera.shape, top_view.shape).frame_shape``.
    """
    camera = np.asarray(camera)
    top_view = np.asarray(top_view)
    for name, image in (("camera", camera), ("top_view", top_view)):
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(
                f"episode_frame: {name} must be (H, W, 3) uint8 RGB, got {image.dtype} "
                f"{image.shape}"
            )
    cam_h, cam_w = camera.shape[:2]
    model = camera_model if camera_model is not None else geometry.carla_camera(cam_h, cam_w)
    if model.image_shape != (cam_h, cam_w):
        raise ValueError(
            f"episode_frame: camera_model is for {model.image_shape} images but the camera "
            f"image is {(cam_h, cam_w)}"
        )
    positions = _check_positions(plan_positions)
    layout = frame_layout(camera.shape, top_view.shape)
    frame = np.zeros((*layout.frame_shape, 3), np.uint8)

    # Camera cell: scale first, then tint and draw at the output resolution.
    ch, cw = layout.camera_size
    interp = cv2.INTER_AREA if ch < cam_h else cv2.INTER_LINEAR
    cam = cv2.resize(camera, (cw, ch), interpolation=interp)
    if intention is not None:
        mask = np.asarray(intention)
        if mask.ndim == 3 and mask.shape[2] == 1:
            mask = mask[..., 0]
        if mask.shape != (cam_h, cam_w):
            raise ValueError(
                f"episode_frame: intention must have the camera image's shape {(cam_h, cam_w)}, "
                f"got {mask.shape}"
            )
        weight = mask.astype(np.float32) / (255.0 if mask.dtype == np.uint8 else 1.0)
        weight = cv2.resize(weight, (cw, ch), interpolation=cv2.INTER_LINEAR)
        cam = viz.overlay_mask(cam, weight, INTENTION_COLOR, alpha=0.45)
    if positions is not None and len(positions) > 1:
        cam = viz.draw_trajectory_on_image(cam, positions, model.resized(ch, cw), PLAN_COLOR)
    cell_h, cell_w = layout.map_size
    cam_cell = _placeholder((cell_h, cell_w), "")
    u0, v0 = layout.camera_origin
    cam_cell[v0 : v0 + ch, u0 : u0 + cw] = cam
    _label(cam_cell, "camera + I + plan")

    # Potential-map cell.
    if potential_map is None:
        map_cell = _placeholder((cell_h, cell_w), "no potential map yet")
    else:
        cmap = np.asarray(potential_map)
        if cmap.dtype != np.uint8 or cmap.shape != (pm.MAP_HEIGHT, pm.MAP_WIDTH):
            raise ValueError(
                f"episode_frame: potential_map must be ({pm.MAP_HEIGHT}, {pm.MAP_WIDTH}) uint8, "
                f"got {cmap.dtype} {cmap.shape}"
            )
        rgb = viz.potential_map_rgb(cmap)
        if positions is not None and len(positions):
            rgb = viz.draw_trajectory_on_map(rgb, positions, PLAN_COLOR)
        interp = cv2.INTER_AREA if cell_h < pm.MAP_HEIGHT else cv2.INTER_LINEAR
        map_cell = cv2.resize(rgb, (cell_w, cell_h), interpolation=interp)
    _label(map_cell, "potential map + plan")

    mu, mv = layout.map_origin
    frame[0:cell_h, 0:cell_w] = cam_cell
    frame[mv : mv + cell_h, mu : mu + cell_w] = map_cell
    tu, tv = layout.top_view_origin
    th, tw = layout.top_view_size
    frame[tv : tv + th, tu : tu + tw] = top_view
    _label(frame[tv : tv + th, tu : tu + tw], "top view, heading up")

    bu, bv = layout.text_origin
    frame[bv:, :] = PANEL_BACKGROUND
    line = _ascii("   ".join(str(t) for t in text))
    cv2.putText(frame, line, (bu + 6, bv + TEXT_BAR_HEIGHT - 7), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                TEXT_COLOR, 1, cv2.LINE_AA)
    return frame


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------


def ffmpeg_available() -> bool:
    """True when imageio can encode MP4 (imageio-ffmpeg installed and its binary found)."""
    try:
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError, OSError):
        return False
    return True


def _checked_frames(frames: Iterable[np.ndarray]) -> Iterator[np.ndarray]:
    """Yields the frames after checking each (lazily, so a long episode is never held in
    memory by the MP4 path); raises on a bad frame or when there is none."""
    first_shape = None
    for i, f in enumerate(frames):
        f = np.asarray(f)
        if f.dtype != np.uint8 or f.ndim != 3 or f.shape[2] != 3:
            raise ValueError(f"write_video: frame {i} must be (H, W, 3) uint8 RGB, got "
                             f"{f.dtype} {f.shape}")
        if first_shape is None:
            first_shape = f.shape
        elif f.shape != first_shape:
            raise ValueError(f"write_video: frame {i} has shape {f.shape}, frame 0 has "
                             f"{first_shape}; all frames of a video must have one size")
        yield f
    if first_shape is None:
        raise ValueError("write_video: expected at least one frame, got none")


def _even(frame: np.ndarray) -> np.ndarray:
    """Pads a frame by edge replication to even rows and columns (yuv420p needs them)."""
    h, w = frame.shape[:2]
    return np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")


def write_video(frames: Iterable[np.ndarray], path: str | os.PathLike, fps: float = 10) -> Path:
    """Writes frames as a video file, atomically (temp file in the same folder, then rename).

    ``path`` ending in ``.mp4``: H.264 (yuv420p, fast start, plays in browsers) through
    imageio-ffmpeg; where ffmpeg is not available the video is written as a GIF next to it
    (same name, ``.gif``) instead. ``path`` ending in ``.gif``: a looping GIF.

    Args:
      frames: (H, W, 3) uint8 RGB frames, all of one size (odd sizes are padded to even for
        MP4); any iterable: MP4 frames are encoded as they come, GIF frames are gathered first.
      path: output file, ``.mp4`` or ``.gif``; its folder is created.
      fps: frames per second (> 0).
    Returns:
      The path written (``.gif`` when the MP4 fell back).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".mp4", ".gif"):
        raise ValueError(f"write_video: path must end in .mp4 or .gif, got {str(path)!r}")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"write_video: fps must be > 0, got {fps!r}")
    frames = _checked_frames(frames)
    if suffix == ".mp4" and not ffmpeg_available():
        path, suffix = path.with_suffix(".gif"), ".gif"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.partial{suffix}")
    try:
        if suffix == ".mp4":
            import imageio.v2 as iio

            writer = iio.get_writer(
                tmp,
                format="FFMPEG",
                mode="I",
                fps=float(fps),
                codec="libx264",
                pixelformat="yuv420p",
                macro_block_size=1,
                ffmpeg_log_level="error",
                output_params=["-movflags", "+faststart"],
            )
            try:
                for f in frames:
                    writer.append_data(_even(f))
            finally:
                writer.close()
        else:
            import imageio.v3 as iio3

            # GIF frame durations are in milliseconds; loop=0 repeats forever.
            stack = np.stack(list(frames))
            iio3.imwrite(tmp, stack, extension=".gif", duration=1000.0 / fps, loop=0)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


__all__ = [
    "FrameLayout",
    "episode_frame",
    "ffmpeg_available",
    "frame_layout",
    "write_video",
]
