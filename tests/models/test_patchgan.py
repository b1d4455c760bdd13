"""PatchDiscriminator: the original's parameter count (bias convention), the H/16 x W/16 patch
grid, equality with a plain port built from reference ops, and bad-input errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

from cict_jax.models import layers
from cict_jax.models.patchgan import PatchDiscriminator

DIMS = ("NHWC", "HWIO", "NHWC")


def _abstract(model, height=128, width=256, batch=1):
    image = jax.ShapeDtypeStruct((batch, height, width, 3), jnp.float32)
    intention = jax.ShapeDtypeStruct((batch, height, width, 1), jnp.float32)
    params = jax.eval_shape(model.init, jax.random.key(0), intention, image, image)
    logits = jax.eval_shape(model.apply, params, intention, image, image)
    return params["params"], logits


def test_parameter_count_and_bias_convention_are_the_originals():
    params, _ = _abstract(PatchDiscriminator())
    assert sum(p.size for p in jax.tree.leaves(params)) == 2_768_832
    for i, (c, o) in enumerate([(7, 64), (64, 128), (128, 256), (256, 512)], start=1):
        assert params[f"block{i}"]["kernel"].shape == (o, 2, 2, 4 * c)
        assert params[f"block{i}"]["bias"].shape == (o,)  # PyTorch's default bias=True
    assert set(params["head"]) == {"kernel"}  # bias=False
    assert params["head"]["kernel"].shape == (1, 4, 4, 512)


@pytest.mark.parametrize("height, width", [(128, 256), (64, 128), (32, 48)])
def test_patch_grid_is_h_over_16_by_w_over_16(height, width):
    _, logits = _abstract(
        PatchDiscriminator(image_height=height, image_width=width), height, width, batch=3
    )
    assert logits.shape == (3, height // 16, width // 16, 1)


def test_equals_plain_port_of_the_original():
    model = PatchDiscriminator(image_height=64, image_width=128, features=8)
    rng = np.random.default_rng(0)
    intention, camera, route = (
        jnp.asarray(rng.uniform(-1, 1, (2, 64, 128, c)), jnp.float32) for c in (1, 3, 3)
    )
    params = jax.jit(model.init)(jax.random.key(0), intention, camera, route)["params"]
    out = jax.jit(lambda p: model.apply({"params": p}, intention, camera, route))(params)

    x = jnp.concatenate([intention, camera, route], axis=-1)  # (I, V, R), as the original
    for i in range(1, 5):
        w = layers.conv_kernel_to_torch(np.asarray(params[f"block{i}"]["kernel"]))
        x = lax.conv_general_dilated(
            x,
            jnp.asarray(w).transpose(2, 3, 1, 0),
            (2, 2),
            ((1, 1), (1, 1)),
            dimension_numbers=DIMS,
        )
        x = x + params[f"block{i}"]["bias"].reshape(1, 1, 1, -1)
        if i > 1:
            x = (x - x.mean(axis=(1, 2), keepdims=True)) / jnp.sqrt(
                x.var(axis=(1, 2), keepdims=True) + 1e-5
            )
        x = jnp.where(x > 0, x, 0.2 * x)
    x = jnp.pad(x, ((0, 0), (1, 0), (1, 0), (0, 0)))
    expected = lax.conv_general_dilated(
        x,
        params["head"]["kernel"].transpose(1, 2, 3, 0),
        (1, 1),
        ((1, 1), (1, 1)),
        dimension_numbers=DIMS,
    )
    assert out.shape == (2, 4, 8, 1)
    np.testing.assert_allclose(out, expected, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize(
    "shapes, message",
    [
        (
            ((1, 128, 256, 3), (1, 128, 256, 3), (1, 128, 256, 3)),
            r"intention: expected shape \(B, 128, 256, 1\)",
        ),
        (
            ((1, 128, 256, 1), (1, 128, 128, 3), (1, 128, 256, 3)),
            r"camera: expected shape \(B, 128, 256, 3\)",
        ),
        (
            ((1, 128, 256, 1), (1, 128, 256, 3), (1, 128, 256, 1)),
            r"route: expected shape \(B, 128, 256, 3\)",
        ),
        (((1, 128, 256, 1), (2, 128, 256, 3), (1, 128, 256, 3)), r"batch sizes differ"),
    ],
)
def test_bad_input_names_the_argument_and_the_expected_shape(shapes, message):
    args = [jax.ShapeDtypeStruct(s, jnp.float32) for s in shapes]
    with pytest.raises(ValueError, match=message):
        jax.eval_shape(PatchDiscriminator().init, jax.random.key(0), *args)
