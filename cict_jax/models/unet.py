"""The driving-intention generator G: the pix2pix U-Net of the original release
(docs/conventions.md, "Driving intention"; paper appendix table "Architecture of the Generator").

G(V, R) -> I: camera image V and route map R (both RGB, float in [-1, 1]) to the intention mask
I in (-1, 1), the local path to the goal in image coordinates. 41,820,161 parameters at the
default width; the layer names (``down1`` .. ``down7``, ``up1`` .. ``up6``, ``final``) follow
the original's module names, and the kernel layouts (models/layers.py) convert one-to-one from
its PyTorch weights.
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from cict_jax.models.layers import (
    Conv4x4S2,
    ConvTranspose4x4S2,
    Impl,
    UpsampleConv4x4,
    instance_norm,
)

# Per block: (channel multiplier of the base width, InstanceNorm, dropout 0.5).
DOWN_BLOCKS = (
    (1, False, False),
    (2, True, False),
    (4, True, False),
    (8, True, True),
    (8, True, True),
    (8, True, True),
    (8, False, True),
)
UP_BLOCKS = ((8, True), (8, True), (8, True), (4, False), (2, False), (1, False))
# Seven stride-2 downsamplings: H and W must be multiples of 2**7.
SIZE_MULTIPLE = 2 ** len(DOWN_BLOCKS)


def check_image(x: jax.Array, name: str, channels: int, height: int, width: int) -> None:
    """Raises a ValueError naming ``name`` unless ``x`` is (B, height, width, channels)."""
    if x.ndim != 4 or tuple(x.shape[1:]) != (height, width, channels):
        raise ValueError(
            f"{name}: expected shape (B, {height}, {width}, {channels}) (NHWC, float in "
            f"[-1, 1]), got {tuple(x.shape)}"
        )


class GeneratorUNet(nn.Module):
    """pix2pix U-Net generator.

    Attributes:
      image_height, image_width: input size; multiples of 128 (default 128 x 256).
      features: base width (64 in the original; smaller widths make cheap test models).
      out_channels: channels of I (1).
      dropout_rate: dropout on down blocks 4-7 and up blocks 1-3 (0.5).
      impl: how the convolutions are computed (models/layers.py); all are exact.
      compute_dtype: None (float32, exact) or ``jnp.bfloat16``: the matmul forms' operands in
        bfloat16 with float32 accumulation, forward and backward (``layers.matmul``);
        parameters, normalisation statistics, the final few-output layer and the output stay
        float32. Several times the matmul throughput on CPUs with AMX / AVX512-BF16, at
        bfloat16's ~3 significant digits; float32 parameters get float32 gradients.
    """

    image_height: int = 128
    image_width: int = 256
    features: int = 64
    out_channels: int = 1
    dropout_rate: float = 0.5
    impl: Impl = "auto"
    compute_dtype: Any = None

    @nn.compact
    def __call__(
        self, camera: jax.Array, route: jax.Array, *, deterministic: bool = True
    ) -> jax.Array:
        """Args:
          camera: V, (B, image_height, image_width, 3) float in [-1, 1].
          route: R, (B, image_height, image_width, 3) float in [-1, 1].
          deterministic: False in training: dropout on (needs the 'dropout' rng).
        Returns:
          I: (B, image_height, image_width, out_channels) in (-1, 1).
        """
        if self.image_height % SIZE_MULTIPLE or self.image_width % SIZE_MULTIPLE:
            raise ValueError(
                f"GeneratorUNet: image_height and image_width must be multiples of "
                f"{SIZE_MULTIPLE}, got {self.image_height} x {self.image_width}"
            )
        check_image(camera, "camera", 3, self.image_height, self.image_width)
        check_image(route, "route", 3, self.image_height, self.image_width)
        if camera.shape[0] != route.shape[0]:
            raise ValueError(
                f"camera and route: batch sizes differ ({camera.shape[0]} vs {route.shape[0]})"
            )
        x = jnp.concatenate([camera, route], axis=-1)

        skips = []
        for index, (multiplier, normalize, dropout) in enumerate(DOWN_BLOCKS, start=1):
            down = Conv4x4S2(
                self.features * multiplier,
                impl=self.impl,
                compute_dtype=self.compute_dtype,
                name=f"down{index}",
            )
            x = down(x)
            if normalize:
                x = instance_norm(x)
            x = nn.leaky_relu(x, 0.2)
            if dropout:
                x = nn.Dropout(self.dropout_rate)(x, deterministic=deterministic)
            skips.append(x)

        skips.pop()  # the bottleneck is the input of up1, not a skip
        for index, (multiplier, dropout) in enumerate(UP_BLOCKS, start=1):
            up = ConvTranspose4x4S2(
                self.features * multiplier,
                impl=self.impl,
                compute_dtype=self.compute_dtype,
                name=f"up{index}",
            )
            x = up(x)
            x = nn.relu(instance_norm(x))
            if dropout:
                x = nn.Dropout(self.dropout_rate)(x, deterministic=deterministic)
            x = jnp.concatenate([x, skips.pop()], axis=-1)

        final = UpsampleConv4x4(
            self.out_channels, impl=self.impl, compute_dtype=self.compute_dtype, name="final"
        )
        x = final(x)
        return jnp.tanh(x)
