"""GeneratorUNet: the original's parameter count and layer shapes, output shape and range, equality
with a plain port built from reference ops, dropout behaviour, and bad-input errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

from cict_jax.models import layers
from cict_jax.models.unet import GeneratorUNet

DIMS = ("NHWC", "HWIO", "NHWC")


def _count(params):
    return sum(p.size for p in jax.tree.leaves(params))


def _abstract_params(model, height=128, width=256):
    image = jax.ShapeDtypeStruct((1, height, width, 3), jnp.float32)
    return jax.eval_shape(model.init, jax.random.key(0), image, image)["params"]


def test_parameter_count_is_the_originals():
    assert _count(_abstract_params(GeneratorUNet())) == 41_820_161


def test_layer_shapes_follow_the_architecture_table():
    """Each layer's PyTorch weight shape (after conversion) is the original's."""
    params = _abstract_params(GeneratorUNet())
    downs = [(6, 64), (64, 128), (128, 256), (256, 512), (512, 512), (512, 512), (512, 512)]
    for i, (c, o) in enumerate(downs, start=1):
        assert params[f"down{i}"]["kernel"].shape == (o, 2, 2, 4 * c)  # torch (o, c, 4, 4)
        assert set(params[f"down{i}"]) == {"kernel"}  # bias=False
    ups = [(512, 512), (1024, 512), (1024, 512), (1024, 256), (512, 128), (256, 64)]
    for i, (c, o) in enumerate(ups, start=1):
        assert params[f"up{i}"]["kernel"].shape == (4 * o, 2, 2, c)  # torch (c, o, 4, 4)
    assert params["final"]["kernel"].shape == (1, 4, 4, 128)
    assert params["final"]["bias"].shape == (1,)


def torch_weights(params):
    """PyTorch-layout weights of every layer of the fast model (NumPy)."""
    params = jax.tree.map(np.asarray, params)
    weights = {
        f"down{i}": layers.conv_kernel_to_torch(params[f"down{i}"]["kernel"]) for i in range(1, 8)
    }
    for i in range(1, 7):
        weights[f"up{i}"] = layers.conv_transpose_kernel_to_torch(params[f"up{i}"]["kernel"])
    weights["final"] = params["final"]
    return weights


def reference_unet(weights, camera, route):
    """A plain port of the original GeneratorUNet (eval mode) from lax's strided and transposed
    convolutions, with PyTorch-layout ``weights``."""

    def conv(x, w):  # Conv2d(k=4, s=2, p=1), w (O, C, 4, 4)
        return lax.conv_general_dilated(
            x,
            jnp.asarray(w).transpose(2, 3, 1, 0),
            (2, 2),
            ((1, 1), (1, 1)),
            dimension_numbers=DIMS,
        )

    def conv_t(x, w):  # ConvTranspose2d(k=4, s=2, p=1), w (C, O, 4, 4)
        return lax.conv_transpose(
            x,
            jnp.asarray(w).transpose(2, 3, 0, 1)[::-1, ::-1],
            (2, 2),
            ((2, 2), (2, 2)),
            dimension_numbers=DIMS,
        )

    def norm(x):
        mean = jnp.mean(x, axis=(1, 2), keepdims=True)
        var = jnp.var(x, axis=(1, 2), keepdims=True)
        return (x - mean) / jnp.sqrt(var + 1e-5)

    x = jnp.concatenate([camera, route], axis=-1)
    skips = []
    for i in range(1, 8):
        x = conv(x, weights[f"down{i}"])
        if 2 <= i <= 6:
            x = norm(x)
        x = jnp.where(x > 0, x, 0.2 * x)
        skips.append(x)
    skips.pop()
    for i in range(1, 7):
        x = conv_t(x, weights[f"up{i}"])
        x = jnp.maximum(norm(x), 0.0)
        x = jnp.concatenate([x, skips.pop()], axis=-1)
    x = jnp.repeat(jnp.repeat(x, 2, axis=1), 2, axis=2)
    x = jnp.pad(x, ((0, 0), (1, 0), (1, 0), (0, 0)))
    x = lax.conv_general_dilated(
        x,
        weights["final"]["kernel"].transpose(1, 2, 3, 0),
        (1, 1),
        ((1, 1), (1, 1)),
        dimension_numbers=DIMS,
    )
    return jnp.tanh(x + weights["final"]["bias"].reshape(1, 1, 1, -1))


@pytest.fixture(scope="module")
def small_unet():
    """Same architecture at width 4 on 128 x 128 images (cheap to compile and run)."""
    model = GeneratorUNet(image_height=128, image_width=128, features=4)
    rng = np.random.default_rng(0)
    camera = jnp.asarray(rng.uniform(-1, 1, (2, 128, 128, 3)), jnp.float32)
    route = jnp.asarray(rng.uniform(-1, 1, (2, 128, 128, 3)), jnp.float32)
    params = jax.jit(model.init)(jax.random.key(1), camera, route)["params"]
    return model, params, camera, route


def test_output_shape_range_and_equality_with_plain_port(small_unet):
    model, params, camera, route = small_unet
    out = jax.jit(lambda p, v, r: model.apply({"params": p}, v, r))(params, camera, route)
    assert out.shape == (2, 128, 128, 1) and out.dtype == jnp.float32
    assert float(jnp.max(jnp.abs(out))) < 1.0
    expected = jax.jit(reference_unet)(torch_weights(params), camera, route)
    np.testing.assert_allclose(out, expected, rtol=1e-4, atol=1e-5)
    # The output depends on the route, not only on the camera.
    other = model.apply({"params": params}, camera, route[::-1])
    assert float(jnp.max(jnp.abs(other - out))) > 1e-4


def test_dropout_is_on_only_when_not_deterministic(small_unet):
    model, params, camera, route = small_unet
    apply = jax.jit(
        lambda key: model.apply(
            {"params": params}, camera, route, deterministic=False, rngs={"dropout": key}
        )
    )
    a, b = apply(jax.random.key(0)), apply(jax.random.key(1))
    assert float(jnp.max(jnp.abs(a - b))) > 1e-4
    np.testing.assert_array_equal(a, apply(jax.random.key(0)))
    eval_out = model.apply({"params": params}, camera, route)
    np.testing.assert_array_equal(eval_out, model.apply({"params": params}, camera, route))
    with pytest.raises(Exception, match="dropout"):
        model.apply({"params": params}, camera, route, deterministic=False)


@pytest.mark.parametrize(
    "camera_shape, route_shape, message",
    [
        ((1, 128, 256, 4), (1, 128, 256, 3), r"camera: expected shape \(B, 128, 256, 3\)"),
        ((1, 128, 256, 3), (1, 64, 256, 3), r"route: expected shape \(B, 128, 256, 3\)"),
        ((1, 128, 256), (1, 128, 256, 3), r"camera: expected shape"),
        ((2, 128, 256, 3), (1, 128, 256, 3), r"batch sizes differ"),
    ],
)
def test_bad_input_names_the_argument_and_the_expected_shape(camera_shape, route_shape, message):
    model = GeneratorUNet()
    with pytest.raises(ValueError, match=message):
        jax.eval_shape(
            model.init,
            jax.random.key(0),
            jax.ShapeDtypeStruct(camera_shape, jnp.float32),
            jax.ShapeDtypeStruct(route_shape, jnp.float32),
        )


def test_image_size_must_be_a_multiple_of_128():
    with pytest.raises(ValueError, match="multiples of 128"):
        _abstract_params(GeneratorUNet(image_height=96), height=96)


def test_bfloat16_inference_is_close_to_float32(small_unet):
    """compute_dtype=bfloat16 (with bfloat16 parameters) stays within bfloat16 rounding of the
    float32 generator and returns float32."""
    from cict_jax.pipeline import inference_params

    model, params, camera, route = small_unet
    fast = GeneratorUNet(image_height=128, image_width=128, features=4, compute_dtype=jnp.bfloat16)
    apply = jax.jit(lambda m, p: m.apply({"params": p}, camera, route), static_argnums=0)
    exact = apply(model, params)
    approx = apply(fast, inference_params(params))
    assert approx.dtype == jnp.float32
    assert float(jnp.max(jnp.abs(approx - exact))) < 0.05
    assert float(jnp.mean(jnp.abs(approx - exact))) < 0.01
