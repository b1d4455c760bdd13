import numpy as np
import pytest

from cict_jax.io import input_pipeline
from data_pipelines import build


def test_batches_are_a_pure_function_of_seed_and_step(toy_data_dir):
    src = build.data_source("toy_trajectories/tiny", "train", toy_data_dir)
    ds = input_pipeline.train_dataset(src, 8, seed=3)
    first = [ds[i] for i in range(8)]  # 8 batches of 8 > 48 examples: crosses an epoch
    assert first[0]["maps"].shape == (8, 10, 200, 400) and first[0]["maps"].dtype == np.uint8
    resumed = input_pipeline.train_iterator(src, 8, seed=3, start_step=5)
    for i in range(5, 8):
        np.testing.assert_array_equal(next(resumed)["v0"], first[i]["v0"])
    other = input_pipeline.train_dataset(src, 8, seed=4)[0]
    assert not np.array_equal(other["v0"], first[0]["v0"])
    # epochs are reshuffled: epoch 2 is a different order of the same examples
    epoch1 = np.concatenate([first[i]["v0"] for i in range(6)])
    epoch2 = np.concatenate([ds[i]["v0"] for i in range(6, 12)])
    assert sorted(epoch1) == sorted(epoch2) and not np.array_equal(epoch1, epoch2)


def test_eval_batches_pad_with_invalid_rows(toy_data_dir):
    src = build.data_source("toy_trajectories/tiny", "test", toy_data_dir)
    batches = list(input_pipeline.eval_batches(src, 10))
    assert len(batches) == 2
    assert batches[1]["valid"][:6].all() and not batches[1]["valid"][6:].any()


def test_missing_features_are_named():
    with pytest.raises(input_pipeline.ExampleError, match="past_maps"):
        input_pipeline.decode_trajectory_example({"v0": 1.0})
    with pytest.raises(ValueError, match="fewer than batch_size"):
        input_pipeline.train_dataset([{}] * 3, 8, seed=0)
