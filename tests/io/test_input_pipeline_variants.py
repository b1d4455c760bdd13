"""What the input pipeline delivers for the trajectory model's variants: the past camera frames
(TrajectoryConfig.inputs='camera') and the route command (branches='command'), and the
refusal of datasets that lack them."""

import cv2
import numpy as np
import pytest
from tensorflow_datasets.core import example_parser

from cict_jax import config as config_lib
from cict_jax.config import ROUTE_COMMANDS, TrajectoryConfig
from cict_jax.io import input_pipeline
from cict_jax.pipeline.predict import batch_from_host
from data_pipelines import build
from data_pipelines import features as ft

CAMERA = TrajectoryConfig(inputs="camera")
BRANCHED_CAMERA = TrajectoryConfig(inputs="camera", branches="command")


def _stored_jpegs(data_dir, split: str, index: int) -> list[bytes]:
    """The JPEG bytes of an example's ``past_images`` as stored in the record file."""
    builder = build.get_builder("synthetic_driving/tiny", data_dir)
    record = builder.as_data_source()[split].data_source[index]
    parser = example_parser.ExampleParserNp(builder.info.features.get_serialized_info())
    return list(parser.parse_example(record)["past_images"])


def test_camera_frames_are_the_stored_jpegs_decoded_and_scaled_to_unit_range(
        synthetic_tiny_dir):
    source = build.data_source("synthetic_driving/tiny", "validation", synthetic_tiny_dir)
    host = next(input_pipeline.eval_batches(source, 2, model=BRANCHED_CAMERA))
    assert host["past_images"].shape == (2, 10, 128, 256, 3)
    assert host["past_images"].dtype == np.uint8
    assert host["maps"].shape == (2, 10, 200, 400)  # still there, for the sample panels
    batch = batch_from_host(host)
    for i in range(2):
        jpegs = _stored_jpegs(synthetic_tiny_dir, "validation", i)
        assert len(jpegs) == 10
        for k, jpeg in enumerate(jpegs):
            rgb = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
            np.testing.assert_array_equal(host["past_images"][i, k], rgb)
            np.testing.assert_allclose(np.asarray(batch.images[i, k]), rgb / 255.0,
                                       rtol=1.2e-7, atol=0)
        # Oldest first: the newest frame is the (lossless PNG) camera image of t0, up to the
        # JPEG's error.
        error = np.abs(host["past_images"][i, -1].astype(float) - source[i]["image"]).mean()
        assert error < 4.0
    assert np.asarray(batch.images).min() >= 0.0 and np.asarray(batch.images).max() <= 1.0


def test_route_command_is_the_datasets_class_label_index(synthetic_tiny_dir):
    assert ROUTE_COMMANDS == ft.COMMANDS
    source = build.data_source("synthetic_driving/tiny", "train", synthetic_tiny_dir)
    host = next(input_pipeline.eval_batches(source, len(source),
                                            model=TrajectoryConfig(branches="command")))
    assert "past_images" not in host
    want = [int(source[i]["command"]) for i in range(len(source))]
    np.testing.assert_array_equal(host["command"], want)
    batch = batch_from_host(host)
    assert batch.command.dtype == np.int32 and batch.images is None
    train = next(input_pipeline.train_iterator(source, 4, seed=0, model=BRANCHED_CAMERA))
    assert train["command"].shape == (4,) and train["past_images"].shape == (4, 10, 128, 256, 3)


def test_default_batches_are_unchanged():
    assert input_pipeline.model_features(None) == ()
    assert input_pipeline.model_features(TrajectoryConfig()) == ()
    assert input_pipeline.model_features(BRANCHED_CAMERA) == ("past_images", "command")


def test_datasets_without_camera_frames_are_refused_naming_the_dataset_and_feature(tmp_path):
    declared = build.get_builder("kitti_odometry/default", tmp_path).info.features.keys()
    with pytest.raises(ValueError, match=r"dataset 'kitti_odometry/default' has no "
                                         r"'past_images' feature \(the past camera frames"):
        input_pipeline.check_dataset_features("kitti_odometry/default", declared, CAMERA)
    input_pipeline.check_dataset_features(  # kitti_odometry records the turn command
        "kitti_odometry/default", declared, TrajectoryConfig(branches="command"))
    with pytest.raises(ValueError, match=r"has no 'command' feature \(the route command"):
        input_pipeline.check_dataset_features("mine", ["past_maps", "past_images"],
                                              BRANCHED_CAMERA)


def test_training_a_camera_model_on_a_dataset_without_frames_fails_before_building(tmp_path):
    from cict_jax.train import loop

    config = config_lib.replace(config_lib.trajectory_preset("tiny"),
                                {"model.inputs": "camera"})  # on toy_trajectories/tiny
    with pytest.raises(ValueError, match=r"dataset 'toy_trajectories/tiny' has no "
                                         r"'past_images' feature"):
        loop.make_task(config, tmp_path / "tfds")
    assert not (tmp_path / "tfds").exists()  # refused on the declared features


def test_examples_without_the_features_or_with_other_frame_sizes_are_named():
    example = {"past_maps": [np.zeros((200, 400, 1), np.uint8)] * 2, "v0": 1.0,
               "trajectory": {k: np.zeros((3, 2), np.float32) for k in
                              ("positions", "velocities", "accelerations")}
               | {"times": np.zeros(3, np.float32), "valid": np.ones(3, bool)}}
    with pytest.raises(input_pipeline.ExampleError, match="no 'past_images' feature"):
        input_pipeline.decode_model_example(example, CAMERA)
    with pytest.raises(input_pipeline.ExampleError, match="no 'command' feature"):
        input_pipeline.decode_model_example(example, TrajectoryConfig(branches="command"))
    small = example | {"past_images": [np.zeros((64, 128, 3), np.uint8)] * 2}
    with pytest.raises(input_pipeline.ExampleError,
                       match=r"example\['past_images'\]\[0\]: expected a uint8 image of shape "
                             r"\(128, 256, 3\), got uint8 \(64, 128, 3\).*image_height"):
        input_pipeline.decode_model_example(small, CAMERA)
    with pytest.raises(input_pipeline.ExampleError, match=r"example\['command'\]: expected"):
        input_pipeline.decode_model_example(example | {"command": 7},
                                            TrajectoryConfig(branches="command"))
    decoded = input_pipeline.decode_model_example(example | {"command": 2},
                                                  TrajectoryConfig(branches="command"))
    assert decoded["command"] == 2 and decoded["maps"].shape == (2, 200, 400)
