"""CI+DWA: the dynamic window approach (Fox, Burgard and Thrun, 1997) on the potential map, a
classical planner with nothing learned.

    config = DWAConfig()                                   # 11 speeds x 21 yaw rates, 3 s
    speed, yaw_rate = plan(cmap, v0, config)               # one map (H, W), jitted
    speed, yaw_rate = plan_batch(maps, v0, config)         # (B, H, W), one compiled call
    kin = trajectory(speed, yaw_rate, t)                   # the chosen arc, analytic derivatives
    rows = dwa_metrics(host_batch, config)                 # per-sample metrics, like kinematic

The planner searches the velocity space (v, omega) of constant-curvature arcs. The dynamic
window is the set the car can reach within ``window_s`` from its current speed v0 and yaw rate
omega0:

    v     in [v0 - max_decel window_s, v0 + max_accel window_s] cut to [0, max(max_speed, v0)]
    omega in [omega0 - max_yaw_accel window_s, omega0 + max_yaw_accel window_s]
          cut to [-max_yaw_rate, max_yaw_rate]

sampled on a regular ``num_speeds`` x ``num_yaw_rates`` grid. ``max_speed`` is the speed the
planner may accelerate to; a car already faster (real drives on open roads: KITTI's faster
sequences run at 12-25 m/s) may hold or lower its speed, but is not braked to the cap within
one window. Each candidate is the arc of
:func:`cict_jax.baselines.kinematic.constant_turn_rate` from the ego origin along x, sampled at
``num_arc_points`` times in [0, horizon_s] and looked up in the potential map (bilinear for the
map value and the obstacle distance, nearest pixel for the collision test), all arcs and points
in one vectorised gather. Its score is

    w_intention  * intention    mean map value along the arc in [-1, 1] (obstacle -1, free 0,
                                intention 1)
  + w_clearance  * clearance    min distance from the arc to the nearest obstacle pixel,
                                capped at clearance_cap_m, / clearance_cap_m, in [0, 1]
  + w_progress   * progress     arc length travelled on the intention (each step weighted by
                                max(map value, 0)) / (max_speed horizon_s), in [0, 1]
  - w_smoothness * smoothness   |omega - omega0| / max_yaw_rate

Points outside the map do not count (the map says nothing there): the means and the minimum run
over the points inside it. An arc that reaches an obstacle pixel within the horizon is
admissible only if it can stop before it, DWA's admissible-velocity rule v^2 <= 2 max_decel d,
with d the arc length to the last sampled point before the first obstacle point. The planner
returns the admissible arc of the highest score; when no arc is admissible (an obstacle that
cannot be avoided) it brakes as hard as the window allows, the window's lowest speed, with the
yaw rate whose arc runs farthest before an obstacle.

DWA re-plans every control tick and executes each arc only until the next one. Here, as for
every other model of the open-loop tables, one plan at t0 is scored over the whole 3 s horizon:
the chosen (v, omega) is committed as a constant arc from t = 0 (open loop), so the trajectory
neither ramps from v0 to v nor brakes for an obstacle it has judged stoppable later.

The obstacle distance is a JAX transform (:func:`obstacle_distance`), not OpenCV's
``cv2.distanceTransform`` on the host, so that :func:`plan` is one pure function of the map,
jit-compiled and batched (vmap or lax.map) without a host round trip per map; since the clearance is
capped, an exact separable transform over a window of the cap's size is cheap.

Maps are the potential-map grid of ``docs/conventions.md``, "Potential map" (200 x 400 at
0.125 m per pixel, x ahead, y left, the vehicle at the bottom centre), either uint8 (obstacle 0,
free 127, intention 255; a dataset's maps) or floating in the networks' [-1, 1]
(``potential_map.to_network_input``; a map made from G's intention). A pixel is an obstacle
when its value is below the midpoint of the obstacle and free codes (uint8 < 64, float < -0.5).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cict_jax import metrics as metrics_lib
from cict_jax import potential_map as pm
from cict_jax.baselines import kinematic
from cict_jax.config import ConfigError, check_field_types
from cict_jax.datatypes import Kinematics, TrajectoryLabels

MAP_SHAPE = (pm.MAP_HEIGHT, pm.MAP_WIDTH)
# Obstacle when below the midpoint of the obstacle code (0) and the free code (127).
OBSTACLE_THRESHOLD_UINT8 = (pm.OBSTACLE + pm.FREE) / 2.0
OBSTACLE_THRESHOLD_UNIT = OBSTACLE_THRESHOLD_UINT8 / 127.5 - 1.0
# Dilated obstacles are at least 2 vehicle half-widths (2 m) thick; arc points at most 1 m apart
# cannot step over one.
MAX_ARC_POINT_SPACING_M = pm.VEHICLE_HALF_WIDTH


@dataclasses.dataclass(frozen=True)
class DWAConfig:
    """The dynamic window, the candidate arcs and the score weights of :func:`plan`.

    Attributes:
      horizon_s: seconds each arc is scored over (the label horizon, 3 s).
      num_speeds: speeds sampled across the window (>= 1).
      num_yaw_rates: yaw rates sampled across the window (odd, so that the current yaw rate,
        the window's centre, is a candidate).
      num_arc_points: points per arc in [0, horizon_s]; at most 1 m apart at max_speed (above
        it, the spacing grows with v0: 61 points stay within 1 m up to 20 m/s).
      window_s: seconds of the dynamic window (how far v and omega may change).
      max_accel: m/s^2, the fastest speed-up within the window.
      max_decel: m/s^2 (positive), the hardest braking: the window's lower speed and the
        admissible-velocity rule.
      max_speed: m/s, the highest speed the window accelerates to; from a faster v0 the window
        is cut at v0 instead (hold or brake).
      max_yaw_rate: rad/s, the largest |omega| sampled.
      max_yaw_accel: rad/s^2, the fastest change of omega within the window.
      clearance_cap_m: metres; clearances above it score the same.
      w_intention: weight of the mean map value along the arc.
      w_clearance: weight of the capped clearance.
      w_progress: weight of the distance travelled on the intention.
      w_smoothness: weight of the change of yaw rate (a penalty).
    """

    horizon_s: float = 3.0
    num_speeds: int = 11
    num_yaw_rates: int = 21
    num_arc_points: int = 61
    window_s: float = 0.1
    max_accel: float = 2.0
    max_decel: float = 4.0
    max_speed: float = 10.0
    max_yaw_rate: float = 1.0
    max_yaw_accel: float = 1.0
    clearance_cap_m: float = 2.0
    # The weights and the window chosen on synthetic_driving/small's validation split
    # (experiments/dwa_tuning.py). The clearance term did not help there, so its weight is 0:
    # obstacles count through admissibility and the intention term (obstacle pixels are -1).
    w_intention: float = 0.5
    w_clearance: float = 0.0
    w_progress: float = 0.1
    w_smoothness: float = 0.5

    def __post_init__(self) -> None:
        check_field_types(self)
        positive = ("horizon_s", "window_s", "max_accel", "max_decel", "max_speed",
                    "max_yaw_rate", "max_yaw_accel", "clearance_cap_m")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ConfigError(
                    f"DWAConfig.{name}: expected a positive number, got {getattr(self, name)!r}"
                )
        for name in ("w_intention", "w_clearance", "w_progress", "w_smoothness"):
            if getattr(self, name) < 0:
                raise ConfigError(
                    f"DWAConfig.{name}: expected a weight >= 0, got {getattr(self, name)!r}"
                )
        if self.num_speeds < 1:
            raise ConfigError(f"DWAConfig.num_speeds: expected >= 1, got {self.num_speeds}")
        if self.num_yaw_rates < 1 or self.num_yaw_rates % 2 == 0:
            raise ConfigError(
                "DWAConfig.num_yaw_rates: expected an odd count >= 1 (the current yaw rate is "
                f"the window's centre), got {self.num_yaw_rates}"
            )
        if self.num_arc_points < 2:
            raise ConfigError(
                f"DWAConfig.num_arc_points: expected >= 2, got {self.num_arc_points}"
            )
        spacing = self.max_speed * self.horizon_s / (self.num_arc_points - 1)
        if spacing > MAX_ARC_POINT_SPACING_M:
            needed = int(np.ceil(self.max_speed * self.horizon_s / MAX_ARC_POINT_SPACING_M)) + 1
            raise ConfigError(
                f"DWAConfig.num_arc_points: {self.num_arc_points} points put arc points "
                f"{spacing:.2f} m apart at max_speed; expected at most "
                f"{MAX_ARC_POINT_SPACING_M} m (an arc must not step over a dilated obstacle), "
                f"i.e. num_arc_points >= {needed}"
            )

    @property
    def clearance_cap_px(self) -> int:
        """The clearance cap in whole pixels (the distance transform's window)."""
        return int(np.ceil(self.clearance_cap_m * pm.PIXELS_PER_METRE))


# --------------------------------------------------------------------------------------------
# Map lookups (pure jnp)
# --------------------------------------------------------------------------------------------


@functools.partial(jax.jit, static_argnames="cap_px")
def obstacle_distance(obstacles: jax.Array, cap_px: int) -> jax.Array:
    """Euclidean distance (pixels) from every pixel centre to the nearest obstacle pixel
    centre, capped at ``cap_px``: exact wherever the distance is at most ``cap_px``.

    Squared Euclidean distance is separable: min over rows of (dr^2 + min over columns of
    (dc^2 + [obstacle ? 0 : inf])). An obstacle within ``cap_px`` is within ``cap_px`` rows and
    columns, so each 1-D pass only looks ``cap_px`` pixels either way (2 cap_px + 1 shifted
    minima per pass). Beyond the map there are no obstacles.

    Args:
      obstacles: (..., H, W) bool; leading axes are a batch.
      cap_px: positive int (static).
    Returns:
      (..., H, W) float32 pixels in [0, cap_px].
    """
    far = jnp.float32(2 * (cap_px + 1) ** 2)  # above any squared distance the passes keep
    squared = jnp.where(obstacles, 0.0, far).astype(jnp.float32)
    for axis in (squared.ndim - 1, squared.ndim - 2):
        size = squared.shape[axis]
        pad = [(0, 0)] * squared.ndim
        pad[axis] = (cap_px, cap_px)
        padded = jnp.pad(squared, pad, constant_values=far)

        def shifted_min(i, best, padded=padded, axis=axis, size=size):
            offset = (i - cap_px).astype(jnp.float32)
            window = jax.lax.dynamic_slice_in_dim(padded, i, size, axis=axis)
            return jnp.minimum(best, window + offset * offset)

        # A loop, not 2 cap_px + 1 unrolled minima: XLA fuses those into every consumer (the
        # next pass, each bilinear tap of the arc lookups) and recomputes them per element read.
        squared = jax.lax.fori_loop(0, 2 * cap_px + 1, shifted_min, squared)
    return jnp.minimum(jnp.sqrt(squared), jnp.float32(cap_px))


def ego_to_pixel_jnp(x: jax.Array, y: jax.Array) -> tuple[jax.Array, jax.Array]:
    """:func:`cict_jax.potential_map.ego_to_pixel` in jnp: metres -> continuous (row, col)."""
    row = (pm.MAP_HEIGHT - 0.5) - x * pm.PIXELS_PER_METRE
    col = pm.MAP_WIDTH / 2 - 0.5 + y * pm.PIXELS_PER_METRE
    return row, col


def sample_bilinear(image: jax.Array, row: jax.Array, col: jax.Array) -> jax.Array:
    """Bilinear value of ``image`` (H, W) at continuous pixel coordinates (any shape; integer
    values are pixel centres), coordinates clamped to the image."""
    h, w = image.shape
    row = jnp.clip(row, 0.0, h - 1.0)
    col = jnp.clip(col, 0.0, w - 1.0)
    r0 = jnp.clip(jnp.floor(row).astype(jnp.int32), 0, h - 2)
    c0 = jnp.clip(jnp.floor(col).astype(jnp.int32), 0, w - 2)
    fr, fc = row - r0, col - c0
    top = image[r0, c0] * (1 - fc) + image[r0, c0 + 1] * fc
    bottom = image[r0 + 1, c0] * (1 - fc) + image[r0 + 1, c0 + 1] * fc
    return top * (1 - fr) + bottom * fr


def sample_nearest(image: jax.Array, row: jax.Array, col: jax.Array) -> jax.Array:
    """``image`` (H, W) at the pixel holding each continuous (row, col) (``floor(v + 0.5)``,
    clamped to the image)."""
    h, w = image.shape
    r = jnp.clip(jnp.floor(row + 0.5).astype(jnp.int32), 0, h - 1)
    c = jnp.clip(jnp.floor(col + 0.5).astype(jnp.int32), 0, w - 1)
    return image[r, c]


def arc_positions(speed: jax.Array, yaw_rate: jax.Array, t: jax.Array) -> jax.Array:
    """Positions of constant (v, omega) arcs from the origin along x, in jnp (the position of
    :func:`cict_jax.baselines.kinematic.constant_turn_rate`); broadcasts ``speed``,
    ``yaw_rate`` and ``t``; returns (..., 2) metres."""
    theta = yaw_rate * t
    x = speed * t * jnp.sinc(theta / jnp.pi)
    y = speed * t * jnp.sin(theta / 2) * jnp.sinc(theta / (2 * jnp.pi))
    return jnp.stack([x, y], axis=-1)


# --------------------------------------------------------------------------------------------
# The planner
# --------------------------------------------------------------------------------------------


def dynamic_window(v0: jax.Array, yaw_rate0: jax.Array,
                   config: DWAConfig) -> tuple[jax.Array, jax.Array]:
    """The candidate speeds (num_speeds,) m/s and yaw rates (num_yaw_rates,) rad/s reachable
    from ``v0`` and ``yaw_rate0`` within ``config.window_s`` (module docstring), cut to
    [0, max(max_speed, v0)] and [-max_yaw_rate, max_yaw_rate] (a window wholly beyond a bound
    is the bound alone)."""
    dt = config.window_s
    v_cap = jnp.maximum(config.max_speed, v0)
    v_lo = jnp.clip(v0 - config.max_decel * dt, 0.0, v_cap)
    v_hi = jnp.clip(v0 + config.max_accel * dt, 0.0, v_cap)
    w_lo = jnp.clip(yaw_rate0 - config.max_yaw_accel * dt, -config.max_yaw_rate,
                    config.max_yaw_rate)
    w_hi = jnp.clip(yaw_rate0 + config.max_yaw_accel * dt, -config.max_yaw_rate,
                    config.max_yaw_rate)
    speeds = jnp.linspace(v_lo, v_hi, config.num_speeds)
    yaw_rates = jnp.linspace(w_lo, w_hi, config.num_yaw_rates)
    return speeds, yaw_rates


@functools.partial(jax.jit, static_argnames="config")
def score_arcs(cmap_unit: jax.Array, obstacles: jax.Array, v0: jax.Array, yaw_rate0: jax.Array,
               config: DWAConfig) -> dict[str, jax.Array]:
    """Every candidate of the dynamic window, scored on one map (pure, jitted per config).

    Args:
      cmap_unit: (H, W) float32 potential map in [-1, 1].
      obstacles: (H, W) bool obstacle pixels.
      v0: () m/s; yaw_rate0: () rad/s.
    Returns:
      dict of (num_speeds, num_yaw_rates) arrays: ``speed``, ``yaw_rate``, ``intention``,
      ``clearance``, ``progress``, ``smoothness`` (the score terms), ``score``,
      ``free_distance`` (m along the arc before its first obstacle point, inf if none within
      the horizon) and ``admissible`` (bool).
    """
    distance_px = obstacle_distance(obstacles, config.clearance_cap_px)
    speeds, yaw_rates = dynamic_window(v0, yaw_rate0, config)
    speed = jnp.broadcast_to(speeds[:, None], (config.num_speeds, config.num_yaw_rates))
    yaw_rate = jnp.broadcast_to(yaw_rates[None, :], speed.shape)
    t = jnp.linspace(0.0, config.horizon_s, config.num_arc_points)[None, None, :]
    xy = arc_positions(speed[..., None], yaw_rate[..., None], t)  # (S, Y, P, 2)
    row, col = ego_to_pixel_jnp(xy[..., 0], xy[..., 1])
    h, w = cmap_unit.shape
    inside = (row >= -0.5) & (row <= h - 0.5) & (col >= -0.5) & (col <= w - 0.5)
    value = sample_bilinear(cmap_unit, row, col)
    distance_m = sample_bilinear(distance_px, row, col) * pm.RESOLUTION
    hit = sample_nearest(obstacles, row, col) & inside

    arc_length = speed[..., None] * t  # (S, Y, P) metres from the origin
    step = speed[..., None] * (config.horizon_s / (config.num_arc_points - 1))
    # The last sampled point before the first obstacle point: conservative by one step.
    free_distance = jnp.min(jnp.where(hit, jnp.maximum(arc_length - step, 0.0), jnp.inf),
                            axis=-1)
    admissible = speed**2 <= 2.0 * config.max_decel * free_distance

    count = jnp.maximum(jnp.sum(inside, axis=-1), 1)
    intention = jnp.sum(jnp.where(inside, value, 0.0), axis=-1) / count
    clearance = jnp.min(jnp.where(inside, distance_m, config.clearance_cap_m), axis=-1)
    clearance = jnp.minimum(clearance, config.clearance_cap_m) / config.clearance_cap_m
    on_intention = jnp.where(inside[..., 1:], jnp.maximum(value[..., 1:], 0.0), 0.0)
    progress = jnp.sum(on_intention * step, axis=-1) / (config.max_speed * config.horizon_s)
    smoothness = jnp.abs(yaw_rate - yaw_rate0) / config.max_yaw_rate
    score = (config.w_intention * intention + config.w_clearance * clearance
             + config.w_progress * progress - config.w_smoothness * smoothness)
    return {
        "speed": speed, "yaw_rate": yaw_rate, "intention": intention, "clearance": clearance,
        "progress": progress, "smoothness": smoothness, "score": score,
        "free_distance": free_distance, "admissible": admissible,
    }


def choose_arc(arcs: dict[str, jax.Array]) -> tuple[jax.Array, jax.Array]:
    """(speed, yaw_rate) of the best admissible arc of :func:`score_arcs`; with none
    admissible, the lowest speed of the window and, of its arcs, the one that runs farthest
    before an obstacle (the higher score among equals)."""
    flat = {k: v.reshape(-1) for k, v in arcs.items()}
    best = jnp.argmax(jnp.where(flat["admissible"], flat["score"], -jnp.inf))
    slowest = {k: v[0] for k, v in arcs.items()}  # row 0 holds the window's lowest speed
    farthest = slowest["free_distance"] == jnp.max(slowest["free_distance"])
    brake = jnp.argmax(jnp.where(farthest, slowest["score"], -jnp.inf))
    any_admissible = jnp.any(flat["admissible"])
    speed = jnp.where(any_admissible, flat["speed"][best], slowest["speed"][brake])
    yaw_rate = jnp.where(any_admissible, flat["yaw_rate"][best], slowest["yaw_rate"][brake])
    return speed, yaw_rate


def _map_in_unit_scale(potential_map: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(..., H, W) uint8 or float [-1, 1] -> (float32 [-1, 1], bool obstacles)."""
    if potential_map.dtype == jnp.uint8:
        values = potential_map.astype(jnp.float32)
        return values / 127.5 - 1.0, values < OBSTACLE_THRESHOLD_UINT8
    values = potential_map.astype(jnp.float32)
    return values, values < OBSTACLE_THRESHOLD_UNIT


def _plan_core(potential_map: jax.Array, v0: jax.Array, yaw_rate0: jax.Array,
               config: DWAConfig) -> tuple[jax.Array, jax.Array]:
    cmap_unit, obstacles = _map_in_unit_scale(potential_map)
    v0 = jnp.asarray(v0, jnp.float32)
    yaw_rate0 = jnp.asarray(yaw_rate0, jnp.float32)
    return choose_arc(score_arcs(cmap_unit, obstacles, v0, yaw_rate0, config))


_plan_one = jax.jit(_plan_core, static_argnames="config")


@functools.partial(jax.jit, static_argnames=("config", "sequential"))
def _plan_many(maps: jax.Array, v0: jax.Array, yaw_rate0: jax.Array, config: DWAConfig,
               sequential: bool) -> tuple[jax.Array, jax.Array]:
    def one(args):
        return _plan_core(*args, config)

    if sequential:
        return jax.lax.map(one, (maps, v0, yaw_rate0))
    return jax.vmap(lambda m, v, w: one((m, v, w)))(maps, v0, yaw_rate0)


def _is_concrete(x: Any) -> bool:
    return not isinstance(x, jax.core.Tracer)


def check_potential_map(potential_map: Any, name: str = "potential_map",
                        batched: bool = False) -> jax.Array:
    """Checks a potential map (``batched``: a batch of them) and returns it as a jnp array.

    Expected: shape (200, 400) ((B, 200, 400) batched), uint8 (obstacle 0, free 127,
    intention 255) or floating in [-1, 1] (the networks' scale); the range of a floating map is
    checked when its values are known (not under ``jit`` / ``vmap`` tracing).
    """
    lead = "(B, " if batched else "("
    expected = f"{lead}{MAP_SHAPE[0]}, {MAP_SHAPE[1]})"
    form = (f"shape {expected}, uint8 (obstacle 0, free 127, intention 255) or float in "
            "[-1, 1] (potential_map.to_network_input)")
    if not hasattr(potential_map, "dtype"):
        potential_map = np.asarray(potential_map)
    shape = tuple(np.shape(potential_map))
    ok_shape = (len(shape) == 3 and shape[1:] == MAP_SHAPE) if batched else shape == MAP_SHAPE
    if not ok_shape:
        raise ValueError(f"{name}: expected {form}, got shape {shape}")
    dtype = np.dtype(potential_map.dtype)
    if dtype != np.uint8 and not np.issubdtype(dtype, np.floating):
        raise ValueError(f"{name}: expected {form}, got dtype {dtype}")
    if np.issubdtype(dtype, np.floating) and _is_concrete(potential_map):
        values = np.asarray(potential_map)
        if not np.all(np.isfinite(values)):
            raise ValueError(f"{name}: a float map must be finite ({form})")
        low, high = float(values.min()), float(values.max())
        if low < -1.0 - 1e-5 or high > 1.0 + 1e-5:
            raise ValueError(
                f"{name}: a float map must be in [-1, 1], got values in [{low:g}, {high:g}]; a "
                "uint8-scale map (0..255) as float? pass the uint8 map itself or "
                "potential_map.to_network_input(map)"
            )
    return jnp.asarray(potential_map)


def _check_state(value: Any, name: str, lower: float | None, batch: int | None) -> jax.Array:
    array = jnp.asarray(value, jnp.float32) if _is_concrete(value) else value
    expected = "a scalar" if batch is None else f"shape ({batch},) or a scalar"
    if batch is None and np.ndim(array) != 0:
        raise ValueError(f"{name}: expected {expected}, got shape {np.shape(array)}")
    if batch is not None and np.shape(array) not in ((), (batch,)):
        raise ValueError(f"{name}: expected {expected}, got shape {np.shape(array)}")
    if _is_concrete(array):
        values = np.asarray(array)
        if not np.all(np.isfinite(values)):
            raise ValueError(f"{name}: expected finite values, got {values}")
        if lower is not None and np.any(values < lower):
            raise ValueError(f"{name}: expected >= {lower} (m/s), got {values.min():g}")
    return array if batch is None else jnp.broadcast_to(array, (batch,))


def _check_config(config: Any) -> DWAConfig:
    if not isinstance(config, DWAConfig):
        raise ConfigError(f"config: expected a DWAConfig, got {type(config).__name__}")
    return config


def plan(potential_map: jax.Array | np.ndarray, v0: float | jax.Array, config: DWAConfig,
         yaw_rate0: float | jax.Array = 0.0) -> tuple[jax.Array, jax.Array]:
    """The DWA choice (speed m/s, yaw rate rad/s, each a () float32) on one potential map.

    Jit-compiled (per ``config``) and vmap-able: ``jax.vmap(lambda m, v: plan(m, v, cfg))``
    works; :func:`plan_batch` checks a whole batch and plans it in one compiled call.

    Args:
      potential_map: (200, 400) uint8 (obstacle 0, free 127, intention 255) or float in
        [-1, 1] (the range is checked when the values are known, not while traced).
      v0: () current speed, m/s, >= 0 (checked when known).
      config: the window, the arcs and the weights.
      yaw_rate0: () current yaw rate, rad/s (positive turns left).
    Raises:
      ValueError: a map of another shape or dtype, a float map outside [-1, 1], a negative or
        non-finite v0; ConfigError: ``config`` is not a DWAConfig.
    """
    config = _check_config(config)
    potential_map = check_potential_map(potential_map)
    v0 = _check_state(v0, "v0", 0.0, None)
    yaw_rate0 = _check_state(yaw_rate0, "yaw_rate0", None, None)
    return _plan_one(potential_map, v0, yaw_rate0, config)


def plan_batch(maps: jax.Array | np.ndarray, v0: Any, config: DWAConfig,
               yaw_rate0: Any = 0.0, *, sequential: bool | None = None
               ) -> tuple[jax.Array, jax.Array]:
    """:func:`plan` of every map of a batch in one compiled call: ``maps`` (B, 200, 400),
    ``v0`` and ``yaw_rate0`` (B,) or scalars; returns (speed, yaw_rate) (B,) each.

    ``sequential``: plan one map after the other (``jax.lax.map``) instead of ``jax.vmap``;
    None (the default) picks it on the CPU, where it is faster."""
    config = _check_config(config)
    maps = check_potential_map(maps, "maps", batched=True)
    batch = maps.shape[0]
    v0 = _check_state(v0, "v0", 0.0, batch)
    yaw_rate0 = _check_state(yaw_rate0, "yaw_rate0", None, batch)
    # On XLA:CPU one map after the other inside the compiled call is 3-6 times faster than
    # vmap, whose batched gathers and window slices of a (B, H, W) batch miss the cache that a
    # single map's working set (about 1 MB) fits in.
    sequential = jax.default_backend() == "cpu" if sequential is None else sequential
    return _plan_many(maps, v0, yaw_rate0, config, sequential)


def trajectory(speed: Any, yaw_rate: Any, t: Any) -> Kinematics:
    """The chosen arc: constant ``speed`` (m/s) and ``yaw_rate`` (rad/s), (B,) or scalars,
    from the origin along x, at times ``t`` (B, N) or (N,) seconds, with analytic velocity,
    acceleration and jerk (:func:`cict_jax.baselines.kinematic.constant_turn_rate`).

    Returns:
      Kinematics (B, N, 2) NumPy float32 (or (N, 2) for scalar speed and yaw rate and (N,)
      times).
    """
    speed = np.asarray(speed, np.float64)
    yaw_rate = np.asarray(yaw_rate, np.float64)
    t = np.asarray(t, np.float64)
    if speed.shape != yaw_rate.shape or speed.ndim > 1:
        raise ValueError(
            f"speed, yaw_rate: expected the same shape, (B,) or scalars, got {speed.shape} and "
            f"{yaw_rate.shape}"
        )
    scalar = speed.ndim == 0
    speed, yaw_rate = np.atleast_1d(speed), np.atleast_1d(yaw_rate)
    times = np.broadcast_to(t, (len(speed), t.shape[-1])) if t.ndim == 1 else t
    if times.ndim != 2 or len(times) != len(speed):
        raise ValueError(
            f"t: expected ({len(speed)}, N) or (N,) seconds, got shape {t.shape}"
        )
    kin = kinematic.constant_turn_rate(speed, yaw_rate, times)
    if scalar and t.ndim == 1:
        kin = jax.tree.map(lambda a: a[0], kin)
    return kin


def dwa_predictions(host_batch: dict[str, np.ndarray], config: DWAConfig) -> dict[str, Any]:
    """The DWA plan of every sample of an eval batch (``input_pipeline.eval_batches``): the map
    of t0 is the last of ``maps`` (B, K, H, W) uint8, the state is ``v0`` and the labels' yaw
    rate at t = 0 (as the CTRV row reads it, ``kinematic.initial_state``).

    Returns:
      ``speed``, ``yaw_rate`` (B,) and ``kinematics`` at the labels' times (B, N, 2).
    """
    maps = np.asarray(host_batch["maps"])
    if maps.ndim != 4 or maps.shape[2:] != MAP_SHAPE or maps.dtype != np.uint8:
        raise ValueError(
            f"host_batch['maps']: expected (B, K, {MAP_SHAPE[0]}, {MAP_SHAPE[1]}) uint8 past "
            f"potential maps, got {maps.dtype} {maps.shape}"
        )
    v0, _, yaw_rate0 = kinematic.initial_state(host_batch)
    speed, yaw_rate = plan_batch(maps[:, -1], v0.astype(np.float32), config,
                                 yaw_rate0.astype(np.float32))
    speed, yaw_rate = np.asarray(speed), np.asarray(yaw_rate)
    return {"speed": speed, "yaw_rate": yaw_rate,
            "kinematics": trajectory(speed, yaw_rate, host_batch["times"])}


def dwa_metrics(host_batch: dict[str, np.ndarray], config: DWAConfig) -> dict[str, np.ndarray]:
    """Per-sample metrics (ADE, FDE, E_x, E_y, E_v, S exact jerk, ``valid``) (B,) of the DWA
    arc of each sample (:func:`dwa_predictions`) against the batch's labels."""
    kin = dwa_predictions(host_batch, config)["kinematics"]
    labels = TrajectoryLabels(host_batch["times"], host_batch["positions"],
                              host_batch["velocities"], host_batch["accelerations"],
                              host_batch["valid"])
    return jax.tree.map(np.asarray, metrics_lib.trajectory_metrics(kin, labels))
