"""TensorBoard images: written by the writer, read back from the event file pixel for pixel;
a wrong image is an error naming its tag; JSONL ignores images."""

import cv2
import numpy as np
import pytest

from cict_jax.io import writers


def _decode_png(data: bytes) -> np.ndarray:
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    return bgr[..., ::-1]


def test_images_and_scalars_read_back_from_the_event_file(tmp_path):
    rng = np.random.default_rng(0)
    first = rng.integers(0, 256, (6, 10, 3), dtype=np.uint8)
    second = rng.integers(0, 256, (4, 5, 3), dtype=np.uint8)
    log = writers.create_writers(tmp_path, "validation")
    log.write_scalars(3, {"ADE": 0.5})
    log.write_images(3, {"samples/panel": first})
    log.write_images(7, {"samples/panel": second})
    log.close()
    images = writers.read_tensorboard_images(tmp_path / "tensorboard" / "validation")
    assert list(images) == ["samples/panel"]
    assert [step for step, _ in images["samples/panel"]] == [3, 7]
    np.testing.assert_array_equal(_decode_png(images["samples/panel"][0][1]), first)
    np.testing.assert_array_equal(_decode_png(images["samples/panel"][1][1]), second)
    scalars = [(e.step, v.tag, v.simple_value)
               for e in writers.read_tensorboard_events(tmp_path / "tensorboard" / "validation")
               for v in e.summary.value if not v.HasField("image")]
    assert scalars == [(3, "ADE", 0.5)]
    # The JSONL has the scalars only.
    assert writers.read_jsonl(tmp_path / "metrics.jsonl") == [
        {"step": 3, "split": "validation", "ADE": 0.5}]


@pytest.mark.parametrize("image", [np.zeros((4, 4), np.uint8), np.zeros((4, 4, 3), np.float32),
                                   np.zeros((4, 4, 4), np.uint8)])
def test_an_image_that_is_not_uint8_rgb_is_refused_by_tag(tmp_path, image):
    writer = writers.TensorBoardWriter(tmp_path, "train")
    with pytest.raises(ValueError, match="image 'samples/panel': expected an \\(H, W, 3\\) uint8"):
        writer.write_images(1, {"samples/panel": image})
    writer.close()


def test_a_truncated_event_file_is_named(tmp_path):
    writer = writers.TensorBoardWriter(tmp_path, "train")
    writer.write_scalars(1, {"loss": 1.0})
    writer.close()
    (path,) = (tmp_path / "train").glob("events.out.tfevents*")
    path.write_bytes(path.read_bytes()[:-3])
    with pytest.raises(ValueError, match="truncated record"):
        writers.read_tensorboard_events(tmp_path / "train")
