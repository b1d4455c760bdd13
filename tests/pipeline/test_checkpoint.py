"""pipeline.checkpoint.load_checkpoint / cict_jax.load: dispatch on the saved model kind (the
two kinds' loads themselves are tested with training and with `cict import-torch`)."""

import numpy as np
import pytest

import cict_jax
from cict_jax.io import checkpoints
from cict_jax.pipeline import load_checkpoint


def test_a_checkpoint_of_an_unknown_kind_or_none_at_all_is_a_clear_error(tmp_path):
    with pytest.raises(checkpoints.CheckpointError, match="no checkpoints in"):
        cict_jax.load(tmp_path / "empty")
    with checkpoints.create_manager(tmp_path) as manager:
        checkpoints.save(manager, 3, {"params": {"w": np.zeros(2, np.float32)}}, {},
                         {"model": "tokenizer"})
    with pytest.raises(checkpoints.CheckpointError,
                       match="holds a 'tokenizer' model; expected 'cict' or 'trajectory'"):
        load_checkpoint(tmp_path)
