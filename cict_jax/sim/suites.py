"""Closed-loop benchmark suites in the built-in world, modelled on the paper's CARLA
benchmark and NoCrash.

A suite is a list of tasks; a task fixes the kind of route and the traffic density; an episode
is one (task, town, seed). Two conditions are evaluated, as in the paper:

- ``train``: the towns the driving model was trained in (the dataset's training town seeds)
  under training weather (the lighting distribution the dataset was rendered with,
  :func:`cict_jax.sim.camera.random_lighting`);
- ``new``: towns never generated for any split of the dataset (seeds from ``NEW_TOWN_SEED``)
  under new weather (:func:`new_weather_lighting`: low sun, dim and warm light, hazy sky; every
  parameter outside the training ranges). :func:`check_new_conditions` verifies both instead of
  assuming them.

Tasks (route kind, density, route length):

=====================  ===========  =======  ===========================================
suite / task           route        traffic  what it tests
=====================  ===========  =======  ===========================================
carla straight         straight     empty    lane keeping, junctions crossed straight
carla one_turn         one turn     empty    a single left or right turn
carla navigation       navigation   empty    several turns
carla navigation_dyn.  navigation   regular  several turns among cars and pedestrians
nocrash empty          navigation   empty
nocrash regular        navigation   regular
nocrash dense          navigation   dense
=====================  ===========  =======  ===========================================

The time limit of an episode is the CARLA benchmark's: the route at 10 km/h plus 10 s. A route
with turns goes on past its task's length until it has made them, and the limit is that of the
route actually planned.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cict_jax.sim import camera as camera_lib
from cict_jax.sim import gnss as gnss_lib
from cict_jax.sim import routing
from cict_jax.sim import town as town_lib
from cict_jax.sim import world as world_lib

NEW_TOWN_SEED = 900_000  # new towns: seeds NEW_TOWN_SEED + i
TIME_LIMIT_SPEED = 10.0 / 3.6  # m/s: the CARLA benchmark's time limit speed
TIME_LIMIT_MARGIN = 10.0  # s
CONDITIONS = ("train", "new")


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """One benchmark task.

    Attributes:
      name: task name within its suite.
      route_kind: ``"straight"`` (no turn), ``"one_turn"`` (exactly one left or right turn) or
        ``"navigation"`` (at least two turns).
      density: traffic density (``cict_jax.sim.traffic.DENSITIES``).
      route_length: metres of route (at least).
    """

    name: str
    route_kind: str
    density: str
    route_length: float


SUITES: dict[str, tuple[TaskSpec, ...]] = {
    "carla": (
        TaskSpec("straight", "straight", "empty", 150.0),
        TaskSpec("one_turn", "one_turn", "empty", 200.0),
        TaskSpec("navigation", "navigation", "empty", 350.0),
        TaskSpec("navigation_dynamic", "navigation", "regular", 350.0),
    ),
    "nocrash": (
        TaskSpec("empty", "navigation", "empty", 350.0),
        TaskSpec("regular", "navigation", "regular", 350.0),
        TaskSpec("dense", "navigation", "dense", 350.0),
    ),
}


@dataclasses.dataclass(frozen=True)
class EpisodeSpec:
    """One episode: where, in which traffic and weather, on which route.

    Attributes:
      episode_id: ``suite/task/condition/NNN``.
      suite, task, condition: names (``condition`` is ``"train"`` or ``"new"``).
      town_seed: the town generator seed.
      seed: the world seed (traffic, driver, sensor noise) and the route seed.
      density: traffic density.
      route_kind, route_length: see :class:`TaskSpec`.
    """

    episode_id: str
    suite: str
    task: str
    condition: str
    town_seed: int
    seed: int
    density: str
    route_kind: str
    route_length: float


def check_suite(suite: str) -> tuple[TaskSpec, ...]:
    if suite not in SUITES:
        raise ValueError(f"suite: expected one of {sorted(SUITES)}, got {suite!r}")
    return SUITES[suite]


def check_condition(condition: str) -> str:
    if condition not in CONDITIONS:
        raise ValueError(f"towns: expected one of {list(CONDITIONS)}, got {condition!r}")
    return condition


def episode_specs(
    suite: str,
    condition: str,
    episodes_per_task: int,
    train_town_seeds: tuple[int, ...],
    *,
    num_new_towns: int = 2,
    seed: int = 0,
    tasks: tuple[str, ...] | None = None,
    route_length: float | None = None,
) -> list[EpisodeSpec]:
    """The episodes of a suite in one condition, task by task, towns used in turn.

    Args:
      suite: ``"carla"`` or ``"nocrash"``.
      condition: ``"train"`` (``train_town_seeds``) or ``"new"`` (``num_new_towns`` new towns).
      episodes_per_task: >= 1.
      train_town_seeds: the training towns of the model's dataset.
      seed: offsets every episode seed (a different draw of routes and traffic).
      tasks: a subset of the suite's task names (default: all); each episode is the one of the
        same id in the whole suite.
      route_length: metres of every route instead of the tasks' (short smoke runs).
    """
    specs = check_suite(suite)
    # An episode's seed comes from its task's place in the whole suite, so an episode id names
    # the same episode whichever subset of tasks is run.
    task_index = {t.name: k for k, t in enumerate(specs)}
    check_condition(condition)
    if route_length is not None and not route_length > 30.0:
        raise ValueError(f"route_length: expected > 30 m, got {route_length}")
    if episodes_per_task < 1:
        raise ValueError(f"episodes: expected >= 1 per task, got {episodes_per_task}")
    if tasks is not None:
        known = {t.name for t in specs}
        unknown = sorted(set(tasks) - known)
        if unknown:
            raise ValueError(
                f"tasks: {unknown} not in suite {suite!r}; expected of {sorted(known)}"
            )
        specs = tuple(t for t in specs if t.name in tasks)
    towns = (
        tuple(train_town_seeds)
        if condition == "train"
        else tuple(NEW_TOWN_SEED + i for i in range(num_new_towns))
    )
    if not towns:
        raise ValueError(f"{condition} towns: expected at least one town seed")
    out = []
    for task in specs:
        k = task_index[task.name]
        for i in range(episodes_per_task):
            out.append(
                EpisodeSpec(
                    episode_id=f"{suite}/{task.name}/{condition}/{i:03d}",
                    suite=suite,
                    task=task.name,
                    condition=condition,
                    town_seed=int(towns[i % len(towns)]),
                    seed=int(seed) * 1_000_003 + k * 10_007 + i,
                    density=task.density,
                    route_kind=task.route_kind,
                    route_length=route_length or task.route_length,
                )
            )
    return out


def time_limit(route_length: float) -> float:
    """Seconds allowed for a route of ``route_length`` metres (CARLA benchmark rule)."""
    return route_length / TIME_LIMIT_SPEED + TIME_LIMIT_MARGIN


# --- routes ------------------------------------------------------------------------------


def _turns(town: town_lib.Town, lanes: list[int]) -> int:
    return sum(town.lanes[i].kind in (town_lib.LEFT, town_lib.RIGHT) for i in lanes)


def task_route(
    town: town_lib.Town, route_kind: str, length: float, rng: np.random.Generator,
    max_tries: int = 500,
) -> routing.Route:
    """A route of ``route_kind`` and at least ``length`` metres: a random walk on the lane graph
    (straight only; one turn then straight; or free choice with at least two turns), ending on
    a road lane (never inside a junction).

    Raises:
      ValueError: unknown kind, or no such route found in ``max_tries`` walks (the town is too
        small for the length).
    """
    if route_kind not in ("straight", "one_turn", "navigation"):
        raise ValueError(
            f"route_kind: expected 'straight', 'one_turn' or 'navigation', got {route_kind!r}"
        )
    road = town.road_lanes
    for _ in range(max_tries):
        lanes = [int(rng.choice(road))]
        total = town.lanes[lanes[0]].length
        # Routes with turns go on past the length until they have made them.
        min_turns = {"straight": 0, "one_turn": 1, "navigation": 2}[route_kind]
        # ... and end on a road lane, so the arrival point lies beyond the last turn.
        while (total < length or town.lanes[lanes[-1]].kind != town_lib.ROAD or (
            _turns(town, lanes) < min_turns and total < length + 500.0
        )):
            succ = list(town.lanes[lanes[-1]].successors)
            if not succ:
                break
            kinds = [town.lanes[j].kind for j in succ]
            if route_kind == "navigation":
                choice = succ[int(rng.integers(len(succ)))]
            else:
                turned = _turns(town, lanes) > 0
                allowed = [
                    j for j, kd in zip(succ, kinds, strict=True)
                    if kd in (town_lib.ROAD, town_lib.STRAIGHT)
                    or (route_kind == "one_turn" and not turned and total > 30.0)
                ]
                if route_kind == "one_turn" and not turned and total > 30.0:
                    turns = [j for j in allowed if town.lanes[j].kind in (town_lib.LEFT,
                                                                          town_lib.RIGHT)]
                    allowed = turns or allowed
                if not allowed:
                    break
                choice = allowed[int(rng.integers(len(allowed)))]
            lanes.append(int(choice))
            total += town.lanes[choice].length
        if total < length:
            continue
        turns = _turns(town, lanes)
        wanted = {"straight": turns == 0, "one_turn": turns == 1, "navigation": turns >= 2}
        if wanted[route_kind]:
            return routing.make_route(town, lanes)
    raise ValueError(
        f"no {route_kind} route of {length:.0f} m found in town {town.seed} after {max_tries} "
        "tries; use a shorter route or a larger town"
    )


# --- weather -----------------------------------------------------------------------------

# Training weather is what camera.random_lighting draws; the new weather lies outside it.
TRAIN_GAIN = (camera_lib.BRIGHTNESS_RANGE[0] * camera_lib.WHITE_BALANCE_RANGE[0],
              camera_lib.BRIGHTNESS_RANGE[1] * camera_lib.WHITE_BALANCE_RANGE[1])
NEW_SUN_ELEVATION_DEG = (5.0, 14.0)
NEW_BRIGHTNESS = (0.55, 0.68)
NEW_AMBIENT = (0.30, 0.40)


def new_weather_lighting(rng: np.random.Generator) -> camera_lib.Lighting:
    """A lighting condition outside the training distribution: a low sun (dusk), dim, warm
    white balance (red up, blue down), a hazy orange horizon and a darker ambient term."""
    azimuth = rng.uniform(0, 2 * math.pi)
    elevation = math.radians(rng.uniform(*NEW_SUN_ELEVATION_DEG))
    sun = (
        math.cos(elevation) * math.cos(azimuth),
        math.cos(elevation) * math.sin(azimuth),
        math.sin(elevation),
    )
    brightness = rng.uniform(*NEW_BRIGHTNESS)
    gain = (brightness * 1.12, brightness * 0.98, brightness * 0.78)
    return camera_lib.Lighting(
        sun=sun,
        ambient=float(rng.uniform(*NEW_AMBIENT)),
        diffuse=float(rng.uniform(0.5, 0.6)),
        sky_zenith=(70, 80, 130),
        sky_horizon=(235, 160, 110),
        haze_distance=float(rng.uniform(90.0, 130.0)),
        gain=tuple(float(g) for g in gain),
    )


def is_training_weather(lighting: camera_lib.Lighting) -> bool:
    """True when ``lighting`` lies inside the ranges of ``camera.random_lighting``."""
    elevation = math.degrees(math.asin(max(-1.0, min(1.0, lighting.sun[2]))))
    lo, hi = camera_lib.SUN_ELEVATION_RANGE_DEG
    in_elevation = lo - 1e-6 <= elevation <= hi + 1e-6
    in_gain = all(TRAIN_GAIN[0] <= g <= TRAIN_GAIN[1] for g in lighting.gain)
    in_ambient = camera_lib.AMBIENT_RANGE[0] <= lighting.ambient <= camera_lib.AMBIENT_RANGE[1]
    return in_elevation and in_gain and in_ambient


def episode_lighting(spec: EpisodeSpec) -> camera_lib.Lighting:
    """The episode's weather: training weather or new weather, drawn from its seed."""
    rng = np.random.default_rng([spec.seed, spec.town_seed, 31])
    if spec.condition == "new":
        return new_weather_lighting(rng)
    return camera_lib.random_lighting(rng)


def check_new_conditions(
    specs: list[EpisodeSpec], dataset_town_seeds: set[int]
) -> None:
    """Raises ValueError unless every ``new`` episode is in a town outside
    ``dataset_town_seeds`` (every split of the model's dataset) under non-training weather, and
    every ``train`` episode is in a dataset town under training weather."""
    for spec in specs:
        light = episode_lighting(spec)
        if spec.condition == "new":
            if spec.town_seed in dataset_town_seeds:
                raise ValueError(f"{spec.episode_id}: new-town seed {spec.town_seed} is a "
                                 "town of the dataset")
            if is_training_weather(light):
                raise ValueError(f"{spec.episode_id}: new weather lies in the training range")
        else:
            if spec.town_seed not in dataset_town_seeds:
                raise ValueError(f"{spec.episode_id}: town {spec.town_seed} is not a town of "
                                 "the dataset")
            if not is_training_weather(light):
                raise ValueError(f"{spec.episode_id}: weather outside the training range")


def make_world(
    spec: EpisodeSpec,
    town_config: town_lib.TownConfig,
    *,
    dt: float = 0.05,
    town: town_lib.Town | None = None,
    gnss: gnss_lib.GnssConfig | None = None,
) -> world_lib.WorldState:
    """The episode's initial world (``town`` may be passed when already generated; ``gnss``
    replaces the sensors' default GPS / IMU yaw noise, e.g. for an ablation)."""
    town = town if town is not None else town_lib.generate_town(spec.town_seed, town_config)
    rng = np.random.default_rng([spec.seed, spec.town_seed, 29])
    route = task_route(town, spec.route_kind, spec.route_length, rng)
    sensors = world_lib.SensorRig() if gnss is None else world_lib.SensorRig(gnss=gnss)
    config = world_lib.WorldConfig(density=spec.density, dt=dt, route_min_length=spec.route_length,
                                   sensors=sensors)
    return world_lib.reset(town, spec.seed, config, route=route, lighting=episode_lighting(spec))
