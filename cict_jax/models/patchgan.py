"""The driving-intention discriminator D: the original release's PatchGAN (docs/conventions.md,
"Driving intention").

D(I, V, R) -> patch logits of shape (B, H/16, W/16, 1): one real/fake score per receptive
field (94 x 94 pixels) of the intention mask I conditioned on the camera image V and the route
map R. 2,768,832 parameters at the default width.

Bias convention (what gives the original's parameter count): the four stride-2 convolutions
keep PyTorch's default ``bias=True`` (the original does not pass ``bias``), including the
three that InstanceNorm follows, where the bias cancels in the normalisation but is still a
parameter; only the final 4 x 4 head is built with ``bias=False``:
7*64*16 + 64 + 64*128*16 + 128 + 128*256*16 + 256 + 256*512*16 + 512 + 512*16 = 2,768,832.
Input channels are ordered (I, V, R), as the original concatenates ``(img_A, img_B)`` with
img_A the intention and img_B = concat(V, R).
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from cict_jax.models.layers import Conv4x4S2, Impl, PadConv4x4, instance_norm
from cict_jax.models.unet import check_image

# Per block: (channel multiplier of the base width, InstanceNorm).
BLOCKS = ((1, False), (2, True), (4, True), (8, True))
# Four stride-2 convolutions: the patch grid is (H / 16, W / 16).
PATCH_STRIDE = 2 ** len(BLOCKS)


class PatchDiscriminator(nn.Module):
    """PatchGAN conditional discriminator.

    Attributes:
      image_height, image_width: input size; multiples of 16 (default 128 x 256).
      features: base width (64 in the original).
      intention_channels: channels of I (1).
      impl: how the convolutions are computed (models/layers.py); all are exact.
      compute_dtype: None (float32) or ``jnp.bfloat16``: the matmul forms' operands (forward
        and backward) in bfloat16 with float32 accumulation; parameters, normalisation
        statistics and the logits stay float32.
    """

    image_height: int = 128
    image_width: int = 256
    features: int = 64
    intention_channels: int = 1
    impl: Impl = "auto"
    compute_dtype: Any = None

    @nn.compact
    def __call__(self, intention: jax.Array, camera: jax.Array, route: jax.Array) -> jax.Array:
        """Args:
          intention: I, (B, H, W, intention_channels) float in [-1, 1].
          camera: V, (B, H, W, 3) float in [-1, 1].
          route: R, (B, H, W, 3) float in [-1, 1].
        Returns:
          (B, H/16, W/16, 1) float32 logits (unbounded; the losses decide their meaning).
        """
        h, w = self.image_height, self.image_width
        if h % PATCH_STRIDE or w % PATCH_STRIDE:
            raise ValueError(
                f"PatchDiscriminator: image_height and image_width must be multiples of "
                f"{PATCH_STRIDE}, got {h} x {w}"
            )
        check_image(intention, "intention", self.intention_channels, h, w)
        check_image(camera, "camera", 3, h, w)
        check_image(route, "route", 3, h, w)
        if not intention.shape[0] == camera.shape[0] == route.shape[0]:
            raise ValueError(
                "intention, camera and route: batch sizes differ "
                f"({intention.shape[0]}, {camera.shape[0]}, {route.shape[0]})"
            )
        x = jnp.concatenate([intention, camera, route], axis=-1)
        for index, (multiplier, normalize) in enumerate(BLOCKS, start=1):
            x = Conv4x4S2(
                self.features * multiplier,
                use_bias=True,
                impl=self.impl,
                compute_dtype=self.compute_dtype,
                name=f"block{index}",
            )(x)
            if normalize:
                x = instance_norm(x)
            x = nn.leaky_relu(x, 0.2)
        head = PadConv4x4(1, impl=self.impl, compute_dtype=self.compute_dtype, name="head")
        return head(x)
