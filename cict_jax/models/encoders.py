"""The trajectory model's encoders (``TrajectoryConfig.encoder``): the paper's recurrent one
(:class:`cict_jax.models.trajectory.MapEncoder`: the CNN on every frame, a GRU over the K
features; ``"lstm"``: the same with LSTM layers, the VTGNet-style baseline's, which may also
read the ego's motion history beside the frames: ``TrajectoryConfig.motion_input``) and the
stacked one of the "w/o RNN" baselines (:class:`StackedEncoder`: the K frames concatenated
along channels into one CNN, no recurrence; CI+DT vs CI+DT+RNN and NI+DT vs NI+DT+RNN in the
paper's comparative study).

All read potential maps (B, K, H, W) or camera frames (B, K, H, W, 3)
(``TrajectoryConfig.inputs``) and return r (B, gru_hidden).
"""

from __future__ import annotations

import flax.linen as nn
import jax

from cict_jax.config import TrajectoryConfig
from cict_jax.models.trajectory import FrameCNN, MapEncoder


def stack_frames(frames: jax.Array) -> jax.Array:
    """K frames concatenated along channels, oldest first: (B, K, H, W) -> (B, H, W, K) and
    (B, K, H, W, C) -> (B, H, W, K * C), channel k * C + c holding channel c of frame k."""
    if frames.ndim == 4:
        return frames.transpose(0, 2, 3, 1)
    if frames.ndim != 5:
        raise ValueError(
            f"stack_frames: expected (B, K, H, W) or (B, K, H, W, C) frames, got {frames.shape}"
        )
    b, k, h, w, c = frames.shape
    return frames.transpose(0, 2, 3, 1, 4).reshape(b, h, w, k * c)


class StackedEncoder(nn.Module):
    """One CNN over the K frames stacked along channels (:func:`stack_frames`): (B, K, H, W)
    or (B, K, H, W, C) -> r (B, conv_features[-1]) (= gru_hidden, checked by the config). The
    CNN is the recurrent encoder's :class:`FrameCNN` with a first convolution of K x C input
    channels; its last LeakyReLU output is r. ``train`` is accepted for the encoders' common
    signature: there is no dropout without the GRU."""

    config: TrajectoryConfig

    def setup(self) -> None:
        self.cnn = FrameCNN(self.config)

    def __call__(self, frames: jax.Array, history: jax.Array | None = None, *,
                 train: bool = False) -> jax.Array:
        del train
        if history is not None:
            raise ValueError("history: the stacked encoder reads no motion history "
                             "(TrajectoryConfig.motion_input='history' needs a recurrent one)")
        return self.cnn(stack_frames(frames))


ENCODERS: dict[str, type[nn.Module]] = {"recurrent": MapEncoder, "stacked": StackedEncoder,
                                        "lstm": MapEncoder}
