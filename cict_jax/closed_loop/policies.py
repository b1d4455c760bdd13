"""Driving policies behind one interface, for the closed-loop runner.

Two kinds:

- ``"expert"``: drives the world directly (``world.expert_control``); the benchmark's upper
  bound and its self-check.
- ``"planner"``: turns a batch of observations into plans (:meth:`plan`), and answers batched
  queries of those plans at any times (:meth:`query`), which the controller tracks. Plans are
  expressed in the ego frame at the instant their observation was taken.

Planner policies here: the expert's own future as the plan (:class:`ExpertPlanPolicy`: the world
rolled forward under the expert for the plan's horizon, privileged; what the labels of the
datasets are, so it checks the tracker, the odometry and the latency handling on perfect
plans), the trained CICT model (:class:`CICTPolicy`: G + potential map +
trajectory model, one batched call per planning tick over all cars, the CNN feature cache kept
per car across plans; with ``intention="oracle"`` the route's lane centre drawn as I_gt replaces
G, which separates perception failures from planning ones), and the constant-velocity baseline
(:class:`ConstantVelocityPolicy`: straight ahead at the measured speed).

A policy may have an ``observe`` attribute: what its cars sense (the runner's default is
``world.observe``).
"""

from __future__ import annotations

import collections
import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cict_jax import geometry
from cict_jax import potential_map as pm
from cict_jax.control import tracking
from cict_jax.models import trajectory_api as traj
from cict_jax.pipeline import planner
from cict_jax.pipeline.models import inference_params
from cict_jax.sim import rollout as rollout_lib
from cict_jax.sim import world as world_lib

INTENTION_SOURCES = ("generator", "oracle")

# G's slice in a batched planning call. On a 2-core AVX2 EPYC (small preset, float32) a
# tick for 8 cars took 50 ms in slices of 4 against 70 ms in one slice of 8; at 32 cars the
# slice made no difference (250 ms).
GENERATOR_CHUNK = 4
DRAW_TIMES = np.linspace(0.0, 3.0, 16, dtype=np.float32)  # plan positions kept for videos


@dataclasses.dataclass(frozen=True)
class PlanRecord:
    """One plan of one car.

    Attributes:
      payload: what :meth:`query` needs (a CICT condition vector (D,), or a
        ``control.tracking.ConstantVelocityPlan``).
      horizon: seconds the plan is defined for.
      finite: False when the plan holds a non-finite value (the tracker stops the car).
      positions: (16,) x 2 positions at ``DRAW_TIMES`` (m, plan frame), for figures.
      intention: (H, W) uint8 G's mask, or None; potential_map: (200, 400) uint8, or None.
    """

    payload: Any
    horizon: float
    finite: bool
    positions: np.ndarray
    intention: np.ndarray | None = None
    potential_map: np.ndarray | None = None


class ExpertPolicy:
    """The world's expert driver (privileged: sees the true state)."""

    name = "expert"
    kind = "expert"

    def reset_slot(self, slot: int) -> None:  # the expert's memory lives in the world state
        del slot


class ExpertPlanPolicy:
    """Plans with the expert's own future: the world (traffic included) rolled forward under
    the expert for ``horizon`` seconds from the observed state, the ego's rear-axle path in the
    ego frame of that instant, sampled every world step. These are the trajectories the
    datasets label, so this policy is the planner an ideal trajectory model would be: it runs
    through the same runtime, latency, odometry and controller as :class:`CICTPolicy`, and
    where it fails and the expert does not, the tracker is at fault, not the plans.

    Privileged: it observes the world state itself (``observe``), including the traffic's
    future. A plan whose rollout collides keeps the poses driven until then.

    The expert's memory (perception delay buffer, jerk-limited acceleration, rate-limited
    steering, wander) is carried from plan to plan: each rollout starts from the memory the
    slot's previous rollout had reached at the new plan's time, never from the controller's
    commands, so that the car's tracking does not feed back into the expert's decisions.
    """

    name = "expert_plan"
    kind = "planner"

    def __init__(self, batch_size: int, horizon: float = 3.0):
        if not horizon > 0:
            raise ValueError(f"horizon: expected > 0 seconds, got {horizon}")
        self.batch_size = int(batch_size)
        self.horizon = float(horizon)
        # slot -> (time of its last plan s, expert memories after 0, 1, ... steps of it)
        self._memories: dict[int, tuple[float, list]] = {}

    @staticmethod
    def observe(state: world_lib.WorldState) -> dict:
        return {"state": state, "speed": float(state.ego.v)}

    def reset_slot(self, slot: int) -> None:
        self._memories.pop(slot, None)

    def rollout(
        self, state: world_lib.WorldState, memory: Any = None
    ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray], list]:
        """The expert driving on from ``state`` for the horizon.

        Args:
          memory: the expert's ``ExpertMemory`` to start from (default: ``state.expert``).
        Returns:
          (times (K,) s, (positions, velocities, accelerations) each (K, 2) of the rear axle
          in the ego frame of ``state``, the expert's memory after 0 .. K - 1 steps). The
          derivatives are exact, as the neural trajectory's are: velocity v (cos yaw, sin yaw)
          and acceleration a (cos yaw, sin yaw) + v^2 kappa (-sin yaw, cos yaw) with the
          command (a, steering angle) the expert applies from each sample, kappa =
          tan(steer) / L.
        """
        dt = float(state.static.config.dt)
        wheelbase = float(state.static.config.vehicle.wheelbase)
        samples, memories = rollout_lib.expert_rollout(state, self.horizon, memory)
        origin = samples[0, :3]
        # The track in the ego frame of its first sample: its yaw there is 0.
        track = rollout_lib.rollout_track(
            np.column_stack([samples[:, :2], samples[:, 2] - origin[2], samples[:, 3:]]),
            dt, wheelbase)
        positions = geometry.world_to_ego(samples[:, :2], origin)
        velocities, accelerations = track[:, 4:6], track[:, 6:8]
        if len(positions) == 1:  # collided at once: stand still
            positions, velocities, accelerations = (
                np.concatenate([a, a]) for a in (positions, velocities * 0, accelerations * 0))
        times = dt * np.arange(len(positions))
        return times, (positions, velocities, accelerations), memories

    @staticmethod
    def takeover_memory(state: world_lib.WorldState):
        """The expert's memory for taking over ``state`` now from another driver
        (``sim.rollout.takeover_memory``)."""
        return rollout_lib.takeover_memory(state)

    def _start_memory(self, slot: int, state: world_lib.WorldState):
        last = self._memories.get(slot)
        if last is None:
            return None
        t_last, memories = last
        k = int(round((state.time - t_last) / float(state.static.config.dt)))
        return memories[min(max(k, 0), len(memories) - 1)]

    def plan(self, observations: list[dict | None]) -> list[PlanRecord | None]:
        out: list[PlanRecord | None] = []
        for slot, obs in enumerate(observations):
            if obs is None:
                out.append(None)
                continue
            if "state" not in obs:
                raise ValueError("observation: the expert-plan policy needs the world 'state' "
                                 f"(ExpertPlanPolicy.observe); the observation has {sorted(obs)}")
            state = obs["state"]
            times, kinematics, memories = self.rollout(state, self._start_memory(slot, state))
            self._memories[slot] = (float(state.time), memories)
            plan = tracking.SampledPlan(times, *kinematics, horizon=self.horizon)
            out.append(PlanRecord(plan, self.horizon, True, plan.kinematics(DRAW_TIMES)[0]))
        return out

    def query(self, plans: list[PlanRecord | None], t: np.ndarray):
        """(pos, vel, acc) each (N, 2) of the plans at times t (N,) seconds; NaN where no plan."""
        return _query_payloads(plans, t)


def _query_payloads(plans: list[PlanRecord | None], t: np.ndarray):
    n = len(plans)
    pos = np.full((n, 2), np.nan)
    vel = np.full((n, 2), np.nan)
    acc = np.full((n, 2), np.nan)
    for i, p in enumerate(plans):
        if p is not None:
            pos[i], vel[i], acc[i] = p.payload.kinematics(t[i])
    return pos, vel, acc


class ConstantVelocityPolicy:
    """Straight ahead at the speed measured when planning, at least ``min_speed`` (so that it
    starts from rest): the open-loop baseline in closed loop. It cannot turn, so it fails every
    route with a turn: a lower bound."""

    name = "constant_velocity"
    kind = "planner"
    horizon = 3.0

    def __init__(self, batch_size: int, min_speed: float = 5.0):
        if not min_speed >= 0:
            raise ValueError(f"min_speed: expected >= 0 m/s, got {min_speed}")
        self.batch_size = batch_size
        self.min_speed = float(min_speed)

    @staticmethod
    def observe(state: world_lib.WorldState) -> dict:
        """The speedometer and the clock: all a constant-velocity plan reads, so the runner
        renders no camera, LiDAR or route map for it (videos render their own camera)."""
        return {"speed": float(state.ego.v), "time": state.time}

    def reset_slot(self, slot: int) -> None:
        del slot

    def plan(self, observations: list[dict | None]) -> list[PlanRecord | None]:
        out = []
        for obs in observations:
            if obs is None:
                out.append(None)
                continue
            plan = tracking.ConstantVelocityPlan(max(float(obs["speed"]), self.min_speed),
                                                 horizon=self.horizon)
            out.append(PlanRecord(plan, self.horizon, True, plan.kinematics(DRAW_TIMES)[0]))
        return out

    def query(self, plans: list[PlanRecord | None], t: np.ndarray):
        """(pos, vel, acc) each (N, 2) of the plans at times t (N,) seconds; NaN where no plan."""
        return _query_payloads(plans, t)


class CICTPolicy:
    """The trained hierarchical model: camera + route map + LiDAR + speed -> trajectory.

    Each planning tick is one jitted call over the cars that plan (padded to the next power of
    two, at most ``batch_size``; padded outputs are discarded), because G at batch 1 is limited
    by its weight bandwidth; a car's first plan, which has no feature history yet, goes in a
    second call. Each slot keeps the CNN features of its last K - 1 frames (streaming); a slot's
    first plan fills the history with its own frame, as the planner does without history.

    Args:
      config: the checkpoint's ``CICTTrainConfig``.
      params: its ``CICTParams``.
      batch_size: number of cars planned together.
      precision: ``"bfloat16"`` (G with bfloat16 matmul operands, float32 accumulation; the
        trajectory encoder keeps the checkpoint's compute dtype), ``"float32"`` (everything
        float32, the reference) or ``"auto"`` (bfloat16 where the hardware multiplies it
        natively, else float32: ``pipeline.planner.resolve_precision``); see
        ``pipeline.planner.with_precision``. ``self.precision`` holds the resolved one.
      intention: ``"generator"`` (G's mask: the model under test) or ``"oracle"`` (the
        route's lane centre rendered as I_gt, ``world.route_intention``, in place of G: a
        privileged ablation; the policy's name is then ``cict_oracle_intention``).
      generator_chunk: G runs on slices of this many cars within the one call (None: all
        at once); see ``pipeline.planner.make_batched_plan_fn``.
    """

    kind = "planner"

    def __init__(self, config, params, batch_size: int, *, precision: str = "auto",
                 intention: str = "generator", generator_chunk: int | None = GENERATOR_CHUNK):
        if intention not in INTENTION_SOURCES:
            raise ValueError(f"intention: expected one of {', '.join(INTENTION_SOURCES)}, "
                             f"got {intention!r}")
        self.intention_source = intention
        self.name = "cict" if intention == "generator" else "cict_oracle_intention"
        if intention == "oracle":
            self.observe = world_lib.observe_with_intention
        precision = planner.resolve_precision(precision)
        self.precision = precision
        config = planner.with_precision(config, precision)
        self.config = config
        self.batch_size = int(batch_size)
        self.horizon = float(config.trajectory.max_t)
        gen = params.generator
        if precision != "float32":
            gen = inference_params(gen, jnp.dtype(precision).type)
        self.params = dataclasses.replace(params, generator=gen)
        plan_fn = planner.make_batched_plan_fn(config, generator_chunk=generator_chunk,
                                               from_intention=intention == "oracle")
        self._plan_history = jax.jit(plan_fn)
        self._plan_fresh = jax.jit(
            lambda p, c, r, o, v, t, a: plan_fn(p, c, r, o, None, v, t, a))
        # A model anchored at the measured acceleration reads the IMU's accelerometer.
        self.reads_accel = config.trajectory.reads_accel0
        m = config.trajectory
        self._query = jax.jit(
            lambda tp, cond, t: traj.batch_kinematics(tp, cond, t[:, None], m, order=2)
        )
        self._cache: dict[int, collections.deque] = {}

    def reset_slot(self, slot: int) -> None:
        self._cache.pop(slot, None)

    def _inputs(self, observations):
        cfg = self.config
        h, w = cfg.intention.image_height, cfg.intention.image_width
        n = self.batch_size
        camera = np.zeros((n, h, w, 3), np.uint8)
        route = np.zeros((n, h, w, 3), np.uint8)
        obstacles = np.zeros((n, cfg.trajectory.map_height, cfg.trajectory.map_width), bool)
        v0 = np.zeros((n,), np.float32)
        accel0 = np.zeros((n, 2), np.float32) if self.reads_accel else None
        if self.intention_source == "oracle":
            camera = np.zeros((n, h, w, 1), np.float32)  # the intention in [-1, 1]
            route = np.zeros((n,), np.float32)
        for i, obs in enumerate(observations):
            if obs is None:
                continue
            if self.intention_source == "oracle":
                camera[i] = self._oracle_intention(obs, h, w)
            else:
                camera[i] = planner.check_image(obs["camera"], cfg, "camera")
                route[i] = planner.check_image(obs["route_map"], cfg, "route_map")
            obstacles[i] = planner.obstacles_from_lidar(obs["lidar"])
            v0[i] = obs["speed"]
            if accel0 is not None:
                accel0[i] = planner.check_accel0(obs.get("imu_accel"), cfg,
                                                 "observation['imu_accel']")
        return camera, route, obstacles, v0, accel0

    @staticmethod
    def _oracle_intention(obs: dict, h: int, w: int) -> np.ndarray:
        mask = obs.get("intention")
        if mask is None:
            raise ValueError("observation: the oracle-intention policy needs 'intention' (I_gt, "
                             "world.observe_with_intention); the observation has "
                             f"{sorted(obs)}")
        mask = np.asarray(mask)
        if mask.shape != (h, w) or mask.dtype != np.uint8:
            raise ValueError(f"observation['intention']: expected ({h}, {w}) uint8 I_gt, got "
                             f"{mask.shape} {mask.dtype}")
        return pm.to_network_input(mask)[..., None]

    def _rows(self, slots: list[int]) -> np.ndarray:
        """The input rows of one batched call for ``slots``: those slots, then padding up to
        the next power of two (at most ``batch_size``). A tick that plans few cars (the tail
        of a run, a car that just started) so costs about their share of a full batch, and
        each variant compiles for at most log2(batch_size) + 2 batch sizes."""
        size = min(1 << (len(slots) - 1).bit_length(), self.batch_size)
        return np.array(list(slots) + [slots[0]] * (size - len(slots)), np.intp)

    def plan(self, observations: list[dict | None]) -> list[PlanRecord | None]:
        """Plans for every slot whose observation is not None (``len == batch_size``)."""
        if len(observations) != self.batch_size:
            raise ValueError(f"observations: expected {self.batch_size}, got {len(observations)}")
        camera, route, obstacles, v0, accel0 = self._inputs(observations)
        k = self.config.trajectory.num_frames
        wanted = [i for i, o in enumerate(observations) if o is not None]
        fresh = [i for i in wanted if i not in self._cache]
        history = [i for i in wanted if i in self._cache]
        results: dict[int, dict] = {}
        if fresh:
            rows = self._rows(fresh)
            out = jax.device_get(self._plan_fresh(self.params, camera[rows], route[rows],
                                                  obstacles[rows], v0[rows], DRAW_TIMES,
                                                  None if accel0 is None else accel0[rows]))
            for j, i in enumerate(fresh):
                results[i] = jax.tree.map(lambda a, j=j: a[j], out)
        if history:
            rows = self._rows(history)
            feat_dim = next(iter(self._cache.values()))[0].shape[0]
            past = np.zeros((len(rows), k - 1, feat_dim), np.float32)
            for j, i in enumerate(history):
                past[j] = np.stack(self._cache[i])
            out = jax.device_get(self._plan_history(self.params, camera[rows], route[rows],
                                                    obstacles[rows], past, v0[rows],
                                                    DRAW_TIMES,
                                                    None if accel0 is None else accel0[rows]))
            for j, i in enumerate(history):
                results[i] = jax.tree.map(lambda a, j=j: a[j], out)
        plans: list[PlanRecord | None] = [None] * self.batch_size
        for i, res in results.items():
            cache = self._cache.get(i)
            if cache is None:
                cache = collections.deque([res["frame_features"]] * (k - 1), maxlen=k - 1)
                self._cache[i] = cache
            cache.append(res["frame_features"])
            cond = np.asarray(res["condition"], np.float32)
            pos = np.asarray(res["kinematics"].position)
            finite = bool(np.isfinite(cond).all() and np.isfinite(pos).all())
            plans[i] = PlanRecord(
                payload=cond,
                horizon=self.horizon,
                finite=finite,
                positions=pos,
                intention=pm.from_network_output(res["intention"][..., 0]),
                potential_map=pm.from_network_output(res["potential_map"]),
            )
        return plans

    def query(self, plans: list[PlanRecord | None], t: np.ndarray):
        """(pos, vel, acc) each (N, 2) of the plans at times t (N,) seconds after their
        observation (one batched call); NaN where a slot has no plan."""
        n = self.batch_size
        dim = self.config.trajectory.condition_dim
        cond = np.zeros((n, dim), np.float32)
        has = np.zeros(n, bool)
        for i, p in enumerate(plans):
            if p is not None:
                cond[i] = p.payload
                has[i] = True
        tq = np.clip(np.asarray(t, np.float32), 0.0, None)
        kin = jax.device_get(self._query(self.params.trajectory, jnp.asarray(cond),
                                         jnp.asarray(tq)))
        pos, vel, acc = (np.asarray(a[:, 0], np.float64)
                         for a in (kin.position, kin.velocity, kin.acceleration))
        for a in (pos, vel, acc):
            a[~has] = np.nan
        return pos, vel, acc

