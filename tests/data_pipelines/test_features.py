import cv2
import numpy as np
import pytest

from cict_jax import geometry
from cict_jax import potential_map as pm
from data_pipelines import features as ft


def _label(n=4):
    t = np.linspace(0.0, 0.3, n)
    return {"times": t, "positions": np.stack([2 * t, 0 * t], -1),
            "velocities": np.full((n, 2), [2.0, 0.0]), "accelerations": np.zeros((n, 2)),
            "valid": np.ones(n, bool)}


def test_encoded_maps_and_arrays_give_the_same_example():
    rng = np.random.default_rng(0)
    maps = rng.integers(0, 256, (3, pm.MAP_HEIGHT, pm.MAP_WIDTH), dtype=np.uint8)
    from_arrays = ft.encode_label_example(maps, 2.0, _label(), command="left", frame=7)
    from_png = ft.encode_label_example([ft.png_bytes(m) for m in maps], 2.0, _label(),
                                       command="left", frame=7)
    assert from_arrays["past_maps"] == from_png["past_maps"]
    for png, m in zip(from_png["past_maps"], maps, strict=True):  # decodes to the map (OpenCV)
        np.testing.assert_array_equal(cv2.imdecode(np.frombuffer(png, np.uint8), 0), m)
    assert from_png["trajectory"]["positions"].dtype == np.float32
    assert from_png["frame"] == 7 and from_png["command"] == "left"


def test_bad_examples_name_the_field():
    maps = np.zeros((2, pm.MAP_HEIGHT, pm.MAP_WIDTH), np.uint8)
    with pytest.raises(ValueError, match="past_maps: expected"):
        ft.encode_label_example(np.zeros((2, 10, 10), np.uint8), 1.0, _label())
    with pytest.raises(ValueError, match="PNG-encoded"):
        ft.encode_label_example([b"not a png"], 1.0, _label())
    bad = {**_label(), "valid": np.ones(3, bool)}
    with pytest.raises(ValueError, match=r"valid: expected shape \(4,\)"):
        ft.encode_label_example(maps, 1.0, bad)
    with pytest.raises(ValueError, match="command"):
        ft.encode_label_example(maps, 1.0, _label(), command="uturn")


def test_camera_feature_round_trip_and_metadata():
    cam = geometry.carla_camera()
    back = ft.example_camera({"camera": ft.camera_example(cam)})
    np.testing.assert_allclose(back.K, cam.K, rtol=1e-6)
    np.testing.assert_allclose(back.R @ back.R.T, np.eye(3), atol=1e-12)  # a rotation again
    np.testing.assert_allclose(back.R, cam.R, atol=1e-6)
    np.testing.assert_allclose(back.t, cam.t, atol=1e-6)
    metadata: dict = {}
    ft.record_camera(metadata, cam, 2)
    ft.record_camera(metadata, cam, 2)  # the same camera again: still one
    assert len(metadata["cameras"]) == 1 and metadata["camera"] == metadata["cameras"][0]
    ft.record_camera(metadata, geometry.carla_camera(z=1.6), 2)
    assert len(metadata["cameras"]) == 2 and "camera" not in metadata
    with pytest.raises(KeyError, match="no 'camera' feature"):
        ft.example_camera({})
