"""TensorBoard images: written by the writer, read back from the event file pixel for pixel;
a wrong image is an error naming its tag; JSONL ignores images; a resumed run replaces the
killed run's records after its checkpoint."""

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


def test_a_resume_drops_the_killed_runs_later_records_and_its_cut_line(tmp_path):
    path = tmp_path / "metrics.jsonl"
    lines = [f'{{"step": {s}, "split": "train", "loss": {s / 10}}}\n' for s in (1, 2, 3, 4)]
    lines.insert(2, '{"step": 2, "split": "validation", "ADE": 0.3}\n')
    path.write_text("".join(lines) + '{"step": 5, "split": "tr')  # killed mid-write
    assert writers.drop_records_after(path, 2) == 3
    assert [(r["step"], r["split"]) for r in writers.read_jsonl(path)] == [
        (1, "train"), (2, "train"), (2, "validation")]
    # The resumed run appends whole lines after them.
    log = writers.create_writers(tmp_path, "train", tensorboard=False)
    log.write_scalars(3, {"loss": 0.25})
    log.close()
    assert [r["step"] for r in writers.read_jsonl(path)] == [1, 2, 2, 3]
    assert writers.drop_records_after(path, 3) == 0
    assert writers.drop_records_after(tmp_path / "absent.jsonl", 0) == 0


def test_a_resumed_event_file_starts_with_a_purge_marker(tmp_path):
    writer = writers.TensorBoardWriter(tmp_path, "train", purge_step=5)
    writer.write_scalars(5, {"loss": 1.0})
    writer.close()
    events = writers.read_tensorboard_events(tmp_path / "train")
    assert [e.step for e in events if e.HasField("session_log")] == [5]
    assert [(e.step, v.tag) for e in events for v in e.summary.value] == [(5, "loss")]
