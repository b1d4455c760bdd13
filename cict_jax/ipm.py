"""Inverse perspective mapping: the camera-image intention mask to the bird's-eye potential map
(SPEC section 5), in two implementations that agree within interpolation error:

* NumPy/OpenCV (:func:`ipm_opencv`, :func:`potential_map_from_sensors`), used to build datasets;
* JAX (:func:`make_ipm_grid`, :func:`ipm_jnp`, :func:`potential_map_jnp`), a fixed bilinear
  sampling grid, jit-, vmap- and grad-compatible, so a trajectory loss can reach the generator.

Sampling. Each map pixel is the mean of ``supersample`` x ``supersample`` bilinear samples of
the image at the ground points of a regular sub-grid of the pixel (``supersample = 1``: one
sample at the pixel centre, exactly ``cv2.warpPerspective``). Near the car one map pixel
covers about 3 x 3 image pixels, so point sampling would skip image pixels (and give them no
gradient); the default of 4 covers every image pixel that sees the map. The OpenCV path does
the same by warping to a ``supersample``-times finer grid and area-averaging it back.

Map pixels whose ground point is behind (or on) the camera's near plane, or whose image
point falls outside the image, read 0. The original release instead thresholds I > 200/255
and scatters image pixels into the map; :func:`ipm_scatter_parity` keeps that for comparison.
"""

from __future__ import annotations

import functools

import cv2
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from cict_jax import geometry
from cict_jax import potential_map as pm

DEFAULT_SUPERSAMPLE = 4
PARITY_THRESHOLD = 200  # the original's intention threshold, out of 255
GROUND_THRESHOLD = 0.2  # metres above the ground that make a LiDAR return an obstacle


# --------------------------------------------------------------------------------------------
# Input checks shared by both paths
# --------------------------------------------------------------------------------------------


def check_intention_mask(
    mask: np.ndarray, camera: geometry.Camera, name: str = "intention_mask"
) -> np.ndarray:
    """Validates an intention mask and returns it as (H, W) float32 in [0, 1].

    Accepts (H, W) or (H, W, 1) of the camera's image size; uint8 in [0, 255] or float in
    [0, 1].
    """
    mask = np.asarray(mask)
    expected = (camera.height, camera.width)
    if mask.ndim == 3 and mask.shape[-1] == 1:
        mask = mask[..., 0]
    if mask.shape != expected:
        raise ValueError(
            f"{name}: expected shape {expected} or {expected + (1,)} (one channel, the "
            f"camera's image size), got {np.shape(mask)}"
        )
    if mask.dtype == np.uint8:
        return mask.astype(np.float32) / 255.0
    if not np.issubdtype(mask.dtype, np.floating) and mask.dtype != bool:
        raise ValueError(f"{name}: expected uint8 [0, 255] or float [0, 1], got {mask.dtype}")
    mask = mask.astype(np.float32)
    if not np.all(np.isfinite(mask)) or mask.min(initial=0) < 0 or mask.max(initial=0) > 1:
        raise ValueError(f"{name}: float masks must be finite and in [0, 1]")
    return mask


def check_lidar_points(points: np.ndarray, name: str = "lidar_points") -> np.ndarray:
    """Validates LiDAR points: (N, 3) or (N, 4) finite, ego frame; returns (N, 3) float64."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] not in (3, 4):
        raise ValueError(
            f"{name}: expected shape (N, 4) (x, y, z, intensity) or (N, 3), ego frame metres, "
            f"got {points.shape}"
        )
    bad = ~np.all(np.isfinite(points), axis=1)
    if bad.any():
        rows = np.flatnonzero(bad)
        raise ValueError(
            f"{name}: {len(rows)} rows are not finite (NaN or inf), first rows {rows[:5].tolist()}"
        )
    return points[:, :3].astype(np.float64)


# --------------------------------------------------------------------------------------------
# Sample positions
# --------------------------------------------------------------------------------------------


def map_sample_points(supersample: int = DEFAULT_SUPERSAMPLE) -> np.ndarray:
    """(H*s, W*s, 2) map-pixel (col, row) coordinates of the sub-pixel sample points.

    Sub-sample (i, j) of map pixel (r, c) sits at (c + (j + 0.5)/s - 0.5, r + (i + 0.5)/s -
    0.5); row-major, so block (r, c) is ``[r*s:(r+1)*s, c*s:(c+1)*s]``.
    """
    if supersample < 1:
        raise ValueError(f"supersample: expected an integer >= 1, got {supersample}")
    s = supersample
    offs = (np.arange(s) + 0.5) / s - 0.5
    rows = (np.arange(pm.MAP_HEIGHT)[:, None] + offs[None, :]).reshape(-1)
    cols = (np.arange(pm.MAP_WIDTH)[:, None] + offs[None, :]).reshape(-1)
    rr, cc = np.meshgrid(rows, cols, indexing="ij")
    return np.stack([cc, rr], axis=-1)


def ipm_sample_coordinates(
    camera: geometry.Camera, supersample: int = DEFAULT_SUPERSAMPLE
) -> tuple[np.ndarray, np.ndarray]:
    """Image coordinates of every map sample point.

    Returns:
      uv: (H*s, W*s, 2) float64 image (u, v) of each sample's ground point.
      valid: (H*s, W*s) bool, False where the ground point is not in front of the camera's
        near plane (such samples read 0).
    """
    uv, depth = geometry.apply_homography(
        geometry.map_to_image_homography(camera), map_sample_points(supersample)
    )
    valid = depth > geometry.NEAR_PLANE
    return np.where(valid[..., None], uv, -1e6), valid


# --------------------------------------------------------------------------------------------
# NumPy / OpenCV path
# --------------------------------------------------------------------------------------------


def ipm_opencv(
    mask: np.ndarray, camera: geometry.Camera, *, supersample: int = DEFAULT_SUPERSAMPLE
) -> np.ndarray:
    """Brings an image-space mask to the bird's-eye map through the ground homography.

    Args:
      mask: (H, W) or (H, W, 1) camera-image mask, uint8 [0, 255] or float [0, 1].
      camera: the camera that saw it.
      supersample: sub-samples per map pixel side (see the module docstring).
    Returns:
      (MAP_HEIGHT, MAP_WIDTH) float32 in [0, 1].
    """
    mask = check_intention_mask(mask, camera, "mask")
    s = supersample
    scale = np.array([[1.0 / s, 0.0, 0.5 / s - 0.5], [0.0, 1.0 / s, 0.5 / s - 0.5], [0, 0, 1]])
    m = geometry.map_to_image_homography(camera) @ scale
    fine = cv2.warpPerspective(
        mask, m, (pm.MAP_WIDTH * s, pm.MAP_HEIGHT * s),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )
    fine *= _valid_samples(camera, s)
    if s == 1:
        return fine
    return cv2.resize(fine, (pm.MAP_WIDTH, pm.MAP_HEIGHT), interpolation=cv2.INTER_AREA)


def _valid_samples(camera: geometry.Camera, supersample: int) -> np.ndarray:
    # Samples behind the camera map through the homography to mirrored image points above
    # the horizon; they must read 0, not the mask there. Cached: it is fixed per camera.
    key = (camera.K.tobytes(), camera.R.tobytes(), camera.t.tobytes(), supersample)
    valid = _VALID_CACHE.get(key)
    if valid is None:
        _, valid = ipm_sample_coordinates(camera, supersample)
        valid = valid.astype(np.float32)
        if len(_VALID_CACHE) >= 8:
            _VALID_CACHE.pop(next(iter(_VALID_CACHE)))
        _VALID_CACHE[key] = valid
    return valid


_VALID_CACHE: dict[tuple, np.ndarray] = {}


def ipm_scatter_parity(
    mask: np.ndarray, camera: geometry.Camera, threshold: int = PARITY_THRESHOLD
) -> np.ndarray:
    """The original release's IPM: pixels with mask > ``threshold``/255 are sent to the ground
    and marked in the map (no interpolation; far rows leave gaps).

    Returns:
      (MAP_HEIGHT, MAP_WIDTH) float32 in {0, 1}.
    """
    mask = check_intention_mask(mask, camera, "mask")
    v, u = np.nonzero(mask * 255.0 > threshold)
    xy, valid = geometry.image_to_ground(camera, np.stack([u, v], -1).astype(np.float64))
    hit = pm.rasterize_points(xy[valid])
    return hit.astype(np.float32)


def potential_map_from_sensors(
    intention_mask: np.ndarray,
    lidar_points: np.ndarray,
    camera: geometry.Camera,
    *,
    supersample: int = DEFAULT_SUPERSAMPLE,
    half_width: float = pm.VEHICLE_HALF_WIDTH,
    sigma_px: float = 2.0,
    min_height: float = GROUND_THRESHOLD,
    max_height: float | None = None,
) -> np.ndarray:
    """The potential map C from an image intention mask and a LiDAR sweep (dataset path).

    Args:
      intention_mask: (H, W) or (H, W, 1) camera-image mask, uint8 [0, 255] or float [0, 1].
      lidar_points: (N, 4) or (N, 3) ego-frame points, metres.
      camera: the camera of the mask.
      supersample: IPM sub-samples per map pixel side.
      half_width: obstacle dilation radius, metres.
      sigma_px: goal smoothing, map pixels.
      min_height, max_height: the height band (metres above ground) of obstacle returns.
    Returns:
      (MAP_HEIGHT, MAP_WIDTH) uint8 in {0} U [127, 255]. The zero set is exactly
      :func:`cict_jax.potential_map.obstacle_mask_from_lidar` of the sweep (the intention only
      raises values above 127).
    """
    intention_mask = check_intention_mask(intention_mask, camera, "intention_mask")
    lidar_points = check_lidar_points(lidar_points, "lidar_points")
    goal = ipm_opencv(intention_mask, camera, supersample=supersample)
    obstacles = pm.obstacle_mask_from_lidar(
        lidar_points, min_height=min_height, max_height=max_height, half_width=half_width
    )
    return pm.fuse(goal, obstacles, sigma_px)


# --------------------------------------------------------------------------------------------
# JAX path
# --------------------------------------------------------------------------------------------


@struct.dataclass
class IpmGrid:
    """A fixed linear map image -> bird's-eye map, as a sparse list of bilinear taps.

    ``map.ravel()[dst[k]] += weight[k] * image.ravel()[src[k]]``; ``dst`` is sorted.

    Attributes:
      src: (M,) int32 flat image index (row * W + col).
      dst: (M,) int32 flat map index (row * MAP_WIDTH + col), sorted.
      weight: (M,) float32 tap weights (bilinear weight / supersample^2).
      image_shape: (H, W) of the camera image (static).
      supersample: sub-samples per map pixel side (static).
    """

    src: jax.Array
    dst: jax.Array
    weight: jax.Array
    image_shape: tuple[int, int] = struct.field(pytree_node=False)
    supersample: int = struct.field(pytree_node=False)


def make_ipm_grid(camera: geometry.Camera, supersample: int = DEFAULT_SUPERSAMPLE) -> IpmGrid:
    """Precomputes the bilinear sampling grid of ``camera`` (once per camera; ~0.1-0.5 s)."""
    h, w = camera.height, camera.width
    s = supersample
    uv, valid = ipm_sample_coordinates(camera, s)
    # Map index of each sample's map pixel.
    rr, cc = np.meshgrid(np.arange(pm.MAP_HEIGHT * s) // s, np.arange(pm.MAP_WIDTH * s) // s,
                         indexing="ij")
    dst_all = (rr * pm.MAP_WIDTH + cc).reshape(-1)
    u = uv[..., 0].reshape(-1)
    v = uv[..., 1].reshape(-1)
    keep = valid.reshape(-1) & (u > -1) & (u < w) & (v > -1) & (v < h)
    u, v, dst_all = u[keep], v[keep], dst_all[keep]
    u0 = np.floor(u).astype(np.int64)
    v0 = np.floor(v).astype(np.int64)
    fu, fv = u - u0, v - v0
    srcs, dsts, weights = [], [], []
    for du, dv, wt in (
        (0, 0, (1 - fu) * (1 - fv)),
        (1, 0, fu * (1 - fv)),
        (0, 1, (1 - fu) * fv),
        (1, 1, fu * fv),
    ):
        uu, vv = u0 + du, v0 + dv
        ok = (uu >= 0) & (uu < w) & (vv >= 0) & (vv < h) & (wt > 0)
        srcs.append((vv * w + uu)[ok])
        dsts.append(dst_all[ok])
        weights.append(wt[ok])
    src = np.concatenate(srcs)
    dst = np.concatenate(dsts)
    weight = np.concatenate(weights) / (s * s)
    # Merge repeated (dst, src) pairs: far rows sample the same image pixels many times.
    key = dst * (h * w) + src
    unique, inverse = np.unique(key, return_inverse=True)
    merged = np.bincount(inverse, weights=weight, minlength=len(unique))
    return IpmGrid(
        src=jnp.asarray(unique % (h * w), jnp.int32),
        dst=jnp.asarray(unique // (h * w), jnp.int32),
        weight=jnp.asarray(merged, jnp.float32),
        image_shape=(h, w),
        supersample=s,
    )


def ipm_jnp(mask: jax.Array, grid: IpmGrid) -> jax.Array:
    """Differentiable IPM of one image mask.

    Args:
      mask: (H, W) or (H, W, 1) float, the intention in [0, 1] (use
        :func:`intention_to_unit` for the generator's (-1, 1) output).
      grid: from :func:`make_ipm_grid`.
    Returns:
      (MAP_HEIGHT, MAP_WIDTH) float32 goal potential. Linear in ``mask``; ``jax.vmap`` it for
      batches.
    """
    mask = jnp.asarray(mask)
    if mask.ndim == 3 and mask.shape[-1] == 1:
        mask = mask[..., 0]
    if mask.shape != tuple(grid.image_shape):
        raise ValueError(
            f"mask: expected shape {tuple(grid.image_shape)} or {tuple(grid.image_shape) + (1,)}"
            f" (the grid's camera image, one channel), got {mask.shape}"
        )
    values = mask.reshape(-1).astype(jnp.float32)[grid.src] * grid.weight
    out = jax.ops.segment_sum(
        values, grid.dst, num_segments=pm.MAP_HEIGHT * pm.MAP_WIDTH, indices_are_sorted=True
    )
    return out.reshape(pm.MAP_HEIGHT, pm.MAP_WIDTH)


def intention_to_unit(intention: jax.Array) -> jax.Array:
    """Generator output I in (-1, 1) -> mask in (0, 1)."""
    return (jnp.asarray(intention) + 1.0) * 0.5


def potential_map_jnp(
    intention: jax.Array,
    obstacles: jax.Array,
    grid: IpmGrid,
    *,
    sigma_px: float = 2.0,
) -> jax.Array:
    """Differentiable potential map from the generator's intention and an obstacle raster.

    Args:
      intention: (H, W) or (H, W, 1) generator output in (-1, 1).
      obstacles: (MAP_HEIGHT, MAP_WIDTH) bool, dilated (see
        :func:`cict_jax.potential_map.obstacle_mask_from_lidar`).
      grid: the camera's IPM grid.
      sigma_px: goal smoothing, map pixels.
    Returns:
      (MAP_HEIGHT, MAP_WIDTH) float32 in [-1, 1] (the network input scale: 0 -> -1, 255 -> 1).
    """
    intention = jnp.asarray(intention)
    image_shape = tuple(grid.image_shape)
    if intention.shape not in (image_shape, image_shape + (1,)):
        raise ValueError(
            f"intention: expected shape {image_shape} or {image_shape + (1,)} (the generator's "
            f"one-channel output at the camera's image size), got {intention.shape}"
        )
    obstacles = jnp.asarray(obstacles)
    if obstacles.shape != (pm.MAP_HEIGHT, pm.MAP_WIDTH):
        raise ValueError(
            f"obstacles: expected shape {(pm.MAP_HEIGHT, pm.MAP_WIDTH)} bool (see "
            f"potential_map.obstacle_mask_from_lidar), got {obstacles.shape}"
        )
    goal = ipm_jnp(intention_to_unit(intention), grid)
    cmap = pm.fuse_jnp(goal, obstacles, sigma_px)
    return pm.clip_straight_through(cmap / 127.5 - 1.0, -1.0, 1.0)


def potential_maps_jnp(
    intentions: jax.Array, obstacles: jax.Array, grid: IpmGrid, *, sigma_px: float = 2.0
) -> jax.Array:
    """Batched :func:`potential_map_jnp`: (B, H, W[, 1]) intentions and (B, MAP_HEIGHT,
    MAP_WIDTH) obstacles -> (B, MAP_HEIGHT, MAP_WIDTH) float32 in [-1, 1]."""
    fn = functools.partial(potential_map_jnp, sigma_px=sigma_px)
    return jax.vmap(fn, in_axes=(0, 0, None))(intentions, obstacles, grid)
