"""Episode frames (the plan lands where the camera model projects it) and the video writer
(MP4 and GIF round trips through imageio)."""

import os

import imageio.v3 as iio
import numpy as np
import pytest

from cict_jax import geometry
from cict_jax import potential_map as pm
from cict_jax.closed_loop import video

CAMERA_SHAPE = (128, 256, 3)
TOP = 320


def _red_centroid(cell):
    """(u, v) centroid of the pure-red ink in a black cell, weighted by its red value."""
    weight = cell[..., 0].astype(np.float64) * (cell[..., 1] < 60) * (cell[..., 2] < 60)
    vs, us = np.nonzero(weight)
    w = weight[vs, us]
    assert w.sum() > 0, "nothing red was drawn"
    return np.array([(us * w).sum() / w.sum(), (vs * w).sum() / w.sum()])


@pytest.mark.parametrize("fov_deg", [120.0, 90.0])
def test_plan_point_lands_where_the_camera_model_projects_it(fov_deg):
    model = geometry.carla_camera(128, 256, fov_deg=fov_deg)
    # A short lateral segment 10 m ahead: both ends at one depth, so its midpoint (10, 0)
    # projects to the midpoint of the projected ends.
    plan = np.array([[10.0, 0.4], [10.0, -0.4]])
    frame = video.episode_frame(
        np.zeros(CAMERA_SHAPE, np.uint8),
        np.zeros((TOP, TOP, 3), np.uint8),
        plan_positions=plan,
        camera_model=model,
    )
    layout = video.frame_layout(CAMERA_SHAPE, (TOP, TOP))
    assert frame.shape[:2] == layout.frame_shape
    u0, v0 = layout.camera_origin
    ch, cw = layout.camera_size
    uv, depth = geometry.project_points(model, np.array([[10.0, 0.0, 0.0]]))
    assert depth[0] > 0
    # Pixel centres at integers: scaling the image by s maps u -> (u + 0.5) s - 0.5.
    scale = cw / 256
    assert ch / 128 == pytest.approx(scale)
    expected = (uv[0] + 0.5) * scale - 0.5
    cell = frame[v0 : v0 + ch, u0 : u0 + cw].copy()
    cell[:24, :140] = 0  # the panel's label
    np.testing.assert_allclose(_red_centroid(cell), expected, atol=0.35)


def test_plan_on_potential_map_lands_on_the_map_pixel():
    frame = video.episode_frame(
        np.zeros(CAMERA_SHAPE, np.uint8),
        np.zeros((TOP, TOP, 3), np.uint8),
        plan_positions=np.array([[15.0, 3.0]]),
        potential_map=np.zeros((pm.MAP_HEIGHT, pm.MAP_WIDTH), np.uint8),
    )
    layout = video.frame_layout(CAMERA_SHAPE, (TOP, TOP))
    mu, mv = layout.map_origin
    mh, mw = layout.map_size
    cell = frame[mv : mv + mh, mu : mu + mw].copy()
    cell[:24, :160] = 0
    # Stored map: row 199.5 - 15 / 0.125 = 79.5, column 199.5 + 3 / 0.125 = 223.5 (columns
    # grow to the ego's left); the picture is flipped left-right so that the ego's left is on
    # the left: column 399 - 223.5 = 175.5; then it is scaled into its cell.
    col_flipped, row = 175.5, 79.5
    scale = mw / pm.MAP_WIDTH
    expected = (np.array([col_flipped, row]) + 0.5) * scale - 0.5
    np.testing.assert_allclose(_red_centroid(cell), expected, atol=0.5)


def test_intention_tints_the_camera_and_frames_keep_one_size():
    camera = np.zeros(CAMERA_SHAPE, np.uint8)
    top = np.zeros((TOP, TOP, 3), np.uint8)
    full = video.episode_frame(
        camera,
        top,
        intention=np.full(CAMERA_SHAPE[:2], 255, np.uint8),
        plan_positions=np.array([[5.0, 0.0], [20.0, 0.0]]),
        potential_map=np.full((pm.MAP_HEIGHT, pm.MAP_WIDTH), 255, np.uint8),
        text=("t = 1.0 s", "v = 2.0 m/s", "ok"),
    )
    bare = video.episode_frame(camera, top)
    assert full.shape == bare.shape and full.shape[0] % 2 == 0 and full.shape[1] % 2 == 0
    layout = video.frame_layout(CAMERA_SHAPE, (TOP, TOP))
    u0, v0 = layout.camera_origin
    # A pixel away from the plan and the label: black tinted 45 % magenta.
    tinted = full[v0 + 100, u0 + 30].astype(int)
    np.testing.assert_allclose(tinted, np.rint(0.45 * np.array([255, 0, 255])), atol=1)
    assert bare[v0 + 100, u0 + 30].tolist() == [0, 0, 0]


def test_episode_frame_bad_input_is_named():
    camera = np.zeros(CAMERA_SHAPE, np.uint8)
    top = np.zeros((TOP, TOP, 3), np.uint8)
    with pytest.raises(ValueError, match="intention"):
        video.episode_frame(camera, top, intention=np.zeros((64, 128)))
    with pytest.raises(ValueError, match="camera_model"):
        video.episode_frame(camera, top, camera_model=geometry.carla_camera(64, 128))
    with pytest.raises(ValueError, match="plan_positions"):
        video.episode_frame(camera, top, plan_positions=np.zeros((3,)))
    with pytest.raises(ValueError, match="potential_map"):
        video.episode_frame(camera, top, potential_map=np.zeros((10, 10), np.uint8))
    with pytest.raises(ValueError, match="camera"):
        video.episode_frame(camera.astype(np.float32), top)


def _gray_frames(n, shape):
    levels = np.linspace(20, 230, n).round().astype(np.uint8)
    return [np.full((*shape, 3), level, np.uint8) for level in levels], levels


@pytest.mark.skipif(not video.ffmpeg_available(), reason="imageio-ffmpeg not available")
@pytest.mark.parametrize("shape", [(64, 96), (65, 97)])
def test_mp4_round_trip(tmp_path, shape):
    frames, levels = _gray_frames(7, shape)
    path = video.write_video(frames, tmp_path / "sub" / "episode.mp4", fps=10)
    assert path == tmp_path / "sub" / "episode.mp4" and path.is_file()
    back = iio.imread(path)
    even = (shape[0] + shape[0] % 2, shape[1] + shape[1] % 2)
    assert back.shape == (7, *even, 3)
    # Lossy, but each frame's grey level survives the yuv420p round trip closely.
    np.testing.assert_allclose(back.reshape(7, -1).mean(1), levels, atol=4)
    assert os.listdir(path.parent) == ["episode.mp4"]  # no temp file left


def test_gif_fallback_when_ffmpeg_is_missing(tmp_path, monkeypatch):
    monkeypatch.setattr(video, "ffmpeg_available", lambda: False)
    frames, levels = _gray_frames(5, (40, 60))
    path = video.write_video(frames, tmp_path / "episode.mp4", fps=5)
    assert path == tmp_path / "episode.gif"
    back = iio.imread(path, index=None)
    assert back.shape[:3] == (5, 40, 60)
    np.testing.assert_allclose(back[..., :3].reshape(5, -1).mean(1), levels, atol=2)
    assert os.listdir(tmp_path) == ["episode.gif"]


def test_write_video_bad_input_is_named(tmp_path):
    frame = np.zeros((8, 8, 3), np.uint8)
    with pytest.raises(ValueError, match="at least one frame"):
        video.write_video([], tmp_path / "a.mp4")
    with pytest.raises(ValueError, match="frame 1"):
        video.write_video([frame, np.zeros((8, 10, 3), np.uint8)], tmp_path / "a.gif")
    with pytest.raises(ValueError, match=r"\.mp4 or \.gif"):
        video.write_video([frame], tmp_path / "a.avi")
    with pytest.raises(ValueError, match="fps"):
        video.write_video([frame], tmp_path / "a.gif", fps=0)


@pytest.mark.skipif(not video.ffmpeg_available(), reason="imageio-ffmpeg not available")
def test_mp4_bad_frames_leave_no_file(tmp_path):
    frame = np.zeros((8, 8, 3), np.uint8)
    with pytest.raises(ValueError, match="at least one frame"):
        video.write_video(iter([]), tmp_path / "a.mp4")
    with pytest.raises(ValueError, match="frame 2"):
        video.write_video((f for f in [frame, frame, frame[:4]]), tmp_path / "a.mp4")
    assert os.listdir(tmp_path) == []
