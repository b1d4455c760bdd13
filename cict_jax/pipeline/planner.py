"""The trained pipeline: camera V + route map R + LiDAR -> continuous trajectory
(docs/conventions.md, "Pipeline").

    plan = jax.jit(make_plan_fn(config))                      # pure; jit once per config
    out = plan(params, camera, route, obstacles, past_features, v0, times)
    result = plan_from_sensors(params, config, camera, route, lidar, v0, past_maps=maps)

G turns (V, R) into the intention mask I, the fixed IPM grid of the camera maps I to the bird's
eye view, it is fused with the LiDAR obstacle raster into the current potential map C(t0), the
trajectory model's CNN encodes this one new frame, and its GRU runs over the cached features of
the K - 1 previous frames plus the new one (streaming: a planner keeps the last K - 1 frame
features, so each plan runs the CNN once). The condition is then queried at any times, with
exact velocity, acceleration and jerk.

Without a history (``past_features=None``, e.g. the first plan of a drive or a single saved
camera image), the new frame's features fill all K slots, as if the car had been standing in
front of the same scene.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cict_jax import geometry
from cict_jax import potential_map as pm
from cict_jax.config import CICTTrainConfig
from cict_jax.io import input_pipeline
from cict_jax.models import trajectory_api as traj
from cict_jax.pipeline.models import generator_model
from cict_jax.pipeline.predict import camera_ipm_grid, config_camera

DEFAULT_QUERY_TIMES = np.linspace(0.0, 3.0, 33, dtype=np.float32)  # 33 queries over 3 s
# What planning runs with: G with bfloat16 matmul operands (float32 accumulation) or float32.
# bfloat16 moves the small model's test plans by well under 1 cm from float32
# (tests/test_cli_train.py). The trajectory encoder keeps its config's compute_dtype (float32
# by default: in bfloat16 its memory-bound patch matmuls and batch-1 GRU were not faster on
# a 2-core AMX CPU); the trajectory queries are always float32. "auto" picks bfloat16 where
# the hardware multiplies it natively (an accelerator, or a CPU with AMX-BF16 or AVX512-BF16:
# G about 2x faster on a 2-core AMX Xeon) and float32 elsewhere (a planning tick for 8 cars
# took 82 ms in bfloat16 against 67 ms in float32 on a 2-core AVX2 EPYC).
DEFAULT_PRECISION = "bfloat16"  # what "auto" resolves to on bfloat16 hardware
PRECISIONS = ("auto", "bfloat16", "float32")
BF16_CPU_FLAGS = frozenset({"amx_bf16", "avx512_bf16"})


def cpu_flags(cpuinfo: str = "/proc/cpuinfo") -> frozenset[str]:
    """The CPU feature flags the kernel reports (the first ``flags`` line of ``cpuinfo``);
    empty where there is no such file (not Linux)."""
    try:
        with open(cpuinfo) as f:
            for line in f:
                if line.startswith("flags"):
                    return frozenset(line.partition(":")[2].split())
    except OSError:
        pass
    return frozenset()


def resolve_precision(
    precision: str, *, platform: str | None = None, flags: frozenset[str] | None = None
) -> str:
    """``"bfloat16"`` or ``"float32"`` for a requested precision (one of ``PRECISIONS``).

    ``"auto"`` is bfloat16 on an accelerator (``platform`` other than ``"cpu"``; default: JAX's
    default backend) and on a CPU whose ``flags`` (default: :func:`cpu_flags`) include one of
    ``BF16_CPU_FLAGS``, else float32.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision: expected one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision != "auto":
        return precision
    platform = jax.default_backend() if platform is None else platform
    if platform != "cpu":
        return DEFAULT_PRECISION
    flags = cpu_flags() if flags is None else flags
    return DEFAULT_PRECISION if flags & BF16_CPU_FLAGS else "float32"


class PlannerInputError(ValueError):
    """A sensor input does not have the documented form."""


def check_image(image: Any, config: CICTTrainConfig, name: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB at the configured size, else PlannerInputError naming ``name``."""
    expected = (config.intention.image_height, config.intention.image_width, 3)
    try:
        return input_pipeline.check_image(image, expected, name)
    except ValueError as err:
        raise PlannerInputError(str(err)) from None


def check_camera(camera: geometry.Camera, config: CICTTrainConfig,
                 name: str = "camera_model") -> None:
    """Raises PlannerInputError unless ``camera`` (the camera of the images to plan on) is the
    checkpoint's camera (``config.camera``, at the intention image size): another camera would
    project the intention to the wrong place on the ground without any error."""
    expected = config_camera(config)
    if not isinstance(camera, geometry.Camera):
        raise PlannerInputError(f"{name}: expected a geometry.Camera, got {type(camera)}")
    if camera.image_shape != expected.image_shape:
        camera = camera.resized(*expected.image_shape)
    for part, unit in (("K", "intrinsics, pixels"), ("R", "rotation ego -> camera"),
                       ("t", "translation, metres")):
        got, want = getattr(camera, part), getattr(expected, part)
        if not np.allclose(got, want, rtol=1e-6, atol=1e-6):
            raise PlannerInputError(
                f"{name}: the images' camera differs from the checkpoint's ({part}, {unit}: "
                f"{np.round(got, 4).tolist()} vs {np.round(want, 4).tolist()}); the model "
                "was trained for the checkpoint's camera (config.camera)"
            )


def obstacles_from_lidar(points: Any, name: str = "lidar") -> np.ndarray:
    """(N, 4) or (N, 3) ego-frame LiDAR points (metres, finite) -> (200, 400) bool obstacle
    raster (returns above the ground threshold, dilated by the vehicle half-width)."""
    if points is None:
        raise PlannerInputError(f"{name}: missing; expected (N, 4) ego-frame points, metres")
    try:
        return pm.obstacle_mask_from_lidar(points, name=name)
    except ValueError as err:
        raise PlannerInputError(str(err)) from err


def check_accel0(accel0: Any, config: CICTTrainConfig, name: str = "accel0"
                 ) -> np.ndarray | None:
    """(2,) float32 finite acceleration at t0 (ego frame: forward, left; m/s^2) for a model
    with ``trajectory.anchor="origin_acceleration"``, None for the others; else
    PlannerInputError naming ``name``."""
    reads = config.trajectory.reads_accel0
    if accel0 is None:
        if reads:
            raise PlannerInputError(
                f"{name}: missing; the model (trajectory.anchor='origin_acceleration') reads "
                "the acceleration at t0, (2,) m/s^2 in the ego frame (forward, left)")
        return None
    if not reads:
        raise PlannerInputError(
            f"{name}: the model (trajectory.anchor={config.trajectory.anchor!r}) does not read "
            "the acceleration at t0; give it only to an 'origin_acceleration' model")
    a = np.asarray(accel0, np.float64)
    if a.shape != (2,) or not np.isfinite(a).all():
        raise PlannerInputError(
            f"{name}: expected a finite (2,) acceleration at t0, m/s^2 (forward, left), got "
            f"{np.asarray(accel0).tolist()!r}")
    return a.astype(np.float32)


def check_past_maps(maps: Any, config: CICTTrainConfig, name: str = "past_maps") -> np.ndarray:
    """(K - 1, 200, 400) uint8 potential maps of the previous frames, oldest first."""
    maps = np.asarray(maps)
    m = config.trajectory
    expected = (m.num_frames - 1, m.map_height, m.map_width)
    if maps.shape != expected or maps.dtype != np.uint8:
        raise PlannerInputError(
            f"{name}: expected uint8 potential maps of shape {expected} (the K - 1 frames before "
            f"t0, oldest first), got {maps.dtype} {maps.shape}"
        )
    return maps


def with_precision(
    config: CICTTrainConfig, precision: str, trajectory_precision: str | None = None
) -> CICTTrainConfig:
    """``config`` with G's and D's ``compute_dtype`` set to ``precision`` (``"float32"`` or
    ``"bfloat16"``) and the trajectory encoder's to ``trajectory_precision`` (None: float32
    when ``precision`` is float32, the reference, else the config's own). The parameters a
    checkpoint of either precision holds are float32 and run in both."""
    if trajectory_precision is None:
        trajectory_precision = "float32" if precision == "float32" else (
            config.trajectory.compute_dtype)
    return dataclasses.replace(
        config,
        intention=dataclasses.replace(config.intention, compute_dtype=precision),
        trajectory=dataclasses.replace(config.trajectory, compute_dtype=trajectory_precision),
    )


def make_plan_fn(
    config: CICTTrainConfig, grid: pm.IpmGrid | None = None, *, generator_dtype: Any = None
) -> Callable:
    """plan(params, camera, route, obstacles, past_features, v0, times, accel0=None) -> dict;
    pure.

    G and the trajectory encoder compute in ``config``'s ``compute_dtype`` (see
    :func:`with_precision`); ``generator_dtype`` overrides G's (``jnp.bfloat16`` or
    ``jnp.float32``). With a bfloat16 G pass ``params.generator`` cast once with
    ``cict_jax.pipeline.inference_params`` for full speed.

    Args of the returned function:
      params: ``cict_jax.pipeline.CICTParams`` (``generator``, ``trajectory``).
      camera, route: (H, W, 3) uint8 RGB.
      obstacles: (200, 400) bool obstacle raster (:func:`obstacles_from_lidar`).
      past_features: (K - 1, F) float32 cached CNN features of the previous frames, or None.
      v0: () float32 speed at t0, m/s.
      times: (N,) float32 seconds after t0.
      accel0: (2,) float32 acceleration at t0 in the ego frame (forward, left), m/s^2, for a
        model with ``trajectory.anchor="origin_acceleration"`` (the world's ``imu_accel``);
        None otherwise.
    Returns:
      ``intention`` (H, W, 1) in (-1, 1); ``potential_map`` (200, 400) in [-1, 1];
      ``frame_features`` (F,) of the new frame (push it into the cache); ``condition`` (D,);
      ``kinematics``: Kinematics (N, 2) position m, velocity m/s, acceleration m/s^2,
      jerk m/s^3.
    """
    grid = grid if grid is not None else camera_ipm_grid(config)
    g_model = generator_model(config.intention, generator_dtype)
    plan_from_intention = make_plan_from_intention_fn(config, grid)

    def plan(params, camera, route, obstacles, past_features, v0, times, accel0=None):
        v = pm.to_network_input(jnp.asarray(camera)[None])
        r = pm.to_network_input(jnp.asarray(route)[None])
        intention = g_model.apply({"params": params.generator}, v, r, deterministic=True)[0]
        return plan_from_intention(params, intention.astype(jnp.float32), obstacles,
                                   past_features, v0, times, accel0)

    return plan


def make_batched_plan_fn(
    config: CICTTrainConfig,
    grid: pm.IpmGrid | None = None,
    *,
    generator_dtype: Any = None,
    generator_chunk: int | None = None,
    from_intention: bool = False,
) -> Callable:
    """:func:`make_plan_fn` for B cars at once; pure (jit it once per config):
    plan(params, camera (B, H, W, 3), route (B, H, W, 3), obstacles (B, 200, 400),
    past_features (B, K - 1, F) or None, v0 (B,), times (N,), accel0 (B, 2) or None) -> the
    same dict with a leading B on every entry.

    G runs on the batch dimension itself, in slices of ``generator_chunk`` cars (None: the
    whole batch in one slice); what follows G is vmapped over the cars. ``jax.vmap`` of
    :func:`make_plan_fn` gives the same values, but on XLA:CPU its G is markedly slower: the
    vmapped U-Net's layout changes cost about 1.6 x the batched G at B = 8 (2-core EPYC), and
    slices of 4 run faster than one slice of 8 there (activations that stay in cache).

    With ``from_intention``, ``camera`` is G's output instead, (B, H, W, 1) in [-1, 1] (e.g.
    an oracle mask), ``route`` is not read and ``params.generator`` neither.
    """
    grid = grid if grid is not None else camera_ipm_grid(config)
    g_model = generator_model(config.intention, generator_dtype)
    from_mask = make_plan_from_intention_fn(config, grid)
    if generator_chunk is not None and generator_chunk < 1:
        raise ValueError(f"generator_chunk: expected a positive number of cars or None, got "
                         f"{generator_chunk!r}")

    def intention_of(params, camera, route):
        if from_intention:
            return jnp.asarray(camera, jnp.float32)
        v = pm.to_network_input(jnp.asarray(camera))
        r = pm.to_network_input(jnp.asarray(route))
        b = v.shape[0]
        step = b if generator_chunk is None else generator_chunk
        parts = [g_model.apply({"params": params.generator}, v[i:i + step], r[i:i + step],
                               deterministic=True) for i in range(0, b, step)]
        return jnp.concatenate(parts).astype(jnp.float32)

    def plan(params, camera, route, obstacles, past_features, v0, times, accel0=None):
        intention = intention_of(params, camera, route)

        def one_car(intention, obstacles, past, v0, accel0):
            return from_mask(params, intention, obstacles, past, v0, times, accel0)

        in_axes = (0, 0, None if past_features is None else 0, 0,
                   None if accel0 is None else 0)
        return jax.vmap(one_car, in_axes=in_axes)(intention, obstacles, past_features, v0,
                                                   accel0)

    return plan


def make_plan_from_intention_fn(config: CICTTrainConfig, grid: pm.IpmGrid | None = None
                                ) -> Callable:
    """plan(params, intention, obstacles, past_features, v0, times, accel0=None) -> dict; pure:
    the planner below G (:func:`make_plan_fn` is G followed by this). ``intention`` is (H, W, 1)
    in [-1, 1], G's output range (``potential_map.to_network_input`` of a uint8 mask); the
    other arguments and the returned dict are :func:`make_plan_fn`'s (``params.generator``
    is not read)."""
    grid = grid if grid is not None else camera_ipm_grid(config)
    m = config.trajectory

    def plan(params, intention, obstacles, past_features, v0, times, accel0=None):
        intention = jnp.asarray(intention, jnp.float32)
        cmap = pm.potential_map_jnp(intention, obstacles, grid)
        feature = traj.frame_features(params.trajectory, cmap[None], m)[0]
        if past_features is None:
            past = jnp.broadcast_to(feature, (m.num_frames - 1, feature.shape[0]))
        else:
            past = jnp.asarray(past_features)
        features = jnp.concatenate([past, feature[None]], axis=0)
        condition = traj.encode_features(
            params.trajectory, features[None], jnp.reshape(jnp.asarray(v0, jnp.float32), (1,)), m,
            accel0=None if accel0 is None else jnp.reshape(jnp.asarray(accel0, jnp.float32),
                                                           (1, 2)),
        )[0]
        kin = traj.kinematics(params.trajectory, condition, jnp.asarray(times, jnp.float32), m,
                              order=3)
        return {
            "intention": intention,
            "potential_map": cmap,
            "frame_features": feature,
            "condition": condition,
            "kinematics": kin,
        }

    return plan


def past_frame_features(params, maps: np.ndarray, config: CICTTrainConfig) -> jax.Array:
    """(K - 1, F) CNN features of the previous frames' uint8 maps (K - 1, 200, 400): fills the
    streaming cache from recorded maps."""
    maps = check_past_maps(maps, config)
    return traj.frame_features(params.trajectory, pm.to_network_input(jnp.asarray(maps)),
                               config.trajectory)


def plan_from_sensors(
    params,
    config: CICTTrainConfig,
    camera: Any,
    route: Any,
    lidar: Any,
    v0: float,
    *,
    past_maps: Any = None,
    times: Any = DEFAULT_QUERY_TIMES,
    plan_fn: Callable | None = None,
    camera_model: geometry.Camera | None = None,
    accel0: Any = None,
) -> dict[str, np.ndarray]:
    """Checks the sensor inputs and plans once (host arrays in, NumPy out).

    Args:
      camera, route: (H, W, 3) uint8 RGB at the configured size.
      lidar: (N, 4) or (N, 3) finite ego-frame points, metres.
      v0: speed at t0, m/s (finite, >= 0).
      past_maps: (K - 1, 200, 400) uint8 maps of the previous frames, or None (no history).
      times: (N,) query times, seconds in [0, ...).
      plan_fn: a jitted :func:`make_plan_fn` to reuse across calls.
      camera_model: the ``geometry.Camera`` that took ``camera``, when known (a dataset's
        ``build.dataset_camera``, a vehicle's calibration); planning refuses one that is not
        the checkpoint's (:func:`check_camera`).
      accel0: (2,) acceleration at t0 in the ego frame (forward, left), m/s^2: required by a
        model with ``trajectory.anchor="origin_acceleration"`` and refused by the others.
    Returns:
      ``times`` (N,), ``positions``, ``velocities``, ``accelerations``, ``jerk`` (N, 2),
      ``intention`` (H, W) uint8, ``potential_map`` (200, 400) uint8, ``condition`` (D,)
      (query more times with ``trajectory.kinematics``).
    """
    if camera_model is not None:
        check_camera(camera_model, config)
    camera = check_image(camera, config, "camera")
    route = check_image(route, config, "route")
    obstacles = obstacles_from_lidar(lidar)
    if not np.isfinite(v0) or v0 < 0:
        raise PlannerInputError(f"v0: expected a finite speed >= 0 m/s, got {v0}")
    times = np.asarray(times, np.float32)
    traj.check_times(times, "times")
    accel0 = check_accel0(accel0, config)
    past = None if past_maps is None else past_frame_features(params, past_maps, config)
    fn = plan_fn or jax.jit(make_plan_fn(config))
    out = jax.device_get(fn(params, camera, route, obstacles, past, np.float32(v0), times,
                            accel0))
    kin = out["kinematics"]
    return {
        "times": times,
        "positions": np.asarray(kin.position),
        "velocities": np.asarray(kin.velocity),
        "accelerations": np.asarray(kin.acceleration),
        "jerk": np.asarray(kin.jerk),
        "intention": pm.from_network_output(out["intention"][..., 0]),
        "potential_map": pm.from_network_output(out["potential_map"]),
        "condition": np.asarray(out["condition"]),
    }


def plan_panel(
    camera_image: np.ndarray,
    result: dict[str, np.ndarray],
    config: CICTTrainConfig,
    label_positions: np.ndarray | None = None,
) -> np.ndarray:
    """(rows, cols, 3) uint8 figure of one plan: the camera image with G's intention and the
    trajectory projected into it, and the potential map C(t0) with the trajectory (planned in
    red, the label's positions (T, 2) m in green when given)."""
    from cict_jax import viz

    camera = config_camera(config)
    on_map = viz.potential_map_rgb(result["potential_map"])
    on_image = viz.overlay_mask(camera_image, result["intention"])
    if label_positions is not None:
        on_map = viz.draw_trajectory_on_map(on_map, label_positions, (0, 200, 0))
        on_image = viz.draw_trajectory_on_image(on_image, label_positions, camera, (0, 200, 0))
    on_map = viz.draw_trajectory_on_map(on_map, result["positions"], (230, 0, 0))
    on_image = viz.draw_trajectory_on_image(on_image, result["positions"], camera, (230, 0, 0))
    return viz.compose_panel([("camera + I (planned red, label green)", on_image),
                              ("potential map C", on_map)], columns=2, cell_height=200)
