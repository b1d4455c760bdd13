"""Expert takeovers in closed loop: recordings of the states a trained policy drives into,
labelled by the expert (on-policy data in the manner of DAgger, with a gated expert as in
HG-DAgger).

The learner (any planner policy of :mod:`cict_jax.closed_loop.policies`) drives an episode of
the benchmark's runner. The expert watches every world step (its own command is computed at
every step, so its memory follows the car) and takes control

- when the car is more than ``max_offset`` metres from the route's lane centre,
- when the expert brakes harder than ``brake_trigger`` m/s^2 and the learner brakes at least
  ``brake_margin`` m/s^2 less (the learner is not stopping for what the expert stops for),
- and at random times, after ``random_gap`` seconds of learner driving (drawn per takeover
  from the episode seed), so that states the learner reaches without an alarm are labelled
  too.

It then keeps control for ``hold_s`` seconds and hands back. The planner keeps planning
throughout (its streaming history stays the car's real one).

Each episode is recorded at 10 Hz as a :class:`cict_jax.sim.drive.DriveLog` whose
``perturbed`` flag marks the frames after which the learner commanded a step (and a final
collision): the dataset builder (``synthetic_driving/drive_takeover``) keeps as examples only
frames whose 3 s label window the expert drove, so every label is the expert's, while the
frames' past potential maps are the learner's drive. With ``hold_s`` = 5 s a takeover gives
up to 2 s (20 frames) of examples, starting at the state the learner left the car in.

Logs are saved one file per episode (:func:`cict_jax.sim.takeover_log.save_log`, NumPy
``.npz`` holding the episode spec and the recorded arrays) and read back with
:func:`cict_jax.sim.takeover_log.load_log`, which regenerates the town, route and driver from
the spec (the dataset builder reads them there, below the closed-loop layer).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from cict_jax import labels
from cict_jax.sim import drive as drive_lib
from cict_jax.sim import expert as expert_lib
from cict_jax.sim import rollout as rollout_lib
from cict_jax.sim import suites as suites_lib
from cict_jax.sim import takeover_log
from cict_jax.sim import town as town_lib
from cict_jax.sim import world as world_lib

FRAME_DT = 0.1  # s, the recording rate of the dataset (10 Hz)
LABEL_HORIZON = labels.DEFAULT_HORIZON  # s, the datasets' label horizon
TAKEOVER_SEED_TAG = 43
_FRAME_FIELDS = ("t", "pose", "v", "s", "boxes", "a", "steer")
# Metres from the lane centre beyond which a frame counts as left or right of its lane in a
# collection's report.
OFF_LANE = 1.0


@dataclasses.dataclass(frozen=True)
class TakeoverConfig:
    """When the expert takes control and for how long.

    Attributes:
      max_offset: metres from the route's lane centre beyond which the expert takes over.
      brake_trigger: m/s^2; the expert braking harder than this ...
      brake_margin: m/s^2; ... while the learner brakes at least this much less takes over.
      random_gap: (min, max) seconds of learner driving before a random takeover; None: only
        the triggers above.
      hold_s: seconds the expert keeps control once it has taken it (>= the 3 s label
        horizon, or no frame of a takeover can be an example).
      min_speed: m/s; below it no random takeover starts (a car waiting at a stop line has
        nothing to recover from).
    """

    max_offset: float = 0.6
    brake_trigger: float = 2.0
    brake_margin: float = 1.5
    random_gap: tuple[float, float] | None = (2.0, 6.0)
    hold_s: float = 5.0
    min_speed: float = 1.0

    def __post_init__(self) -> None:
        for name in ("max_offset", "brake_trigger", "brake_margin", "hold_s"):
            if not getattr(self, name) > 0:
                raise ValueError(
                    f"TakeoverConfig.{name}: expected > 0, got {getattr(self, name)!r}"
                )
        if self.random_gap is not None:
            lo, hi = self.random_gap
            if not 0 < lo <= hi:
                raise ValueError(
                    "TakeoverConfig.random_gap: expected (min, max) seconds with 0 < min <= "
                    f"max, or None; got {self.random_gap!r}"
                )
        if self.min_speed < 0:
            raise ValueError(f"TakeoverConfig.min_speed: expected >= 0 m/s, got {self.min_speed}")


@dataclasses.dataclass
class _Recording:
    rng: np.random.Generator
    frames: dict
    noise: list
    expert_until: float = -math.inf  # the expert drives while time < expert_until
    next_random: float = math.inf
    takeovers: dict = dataclasses.field(
        default_factory=lambda: {"offset": 0, "brake": 0, "random": 0}
    )
    learner_steps: int = 0
    steps: int = 0
    departures: int = 0
    awaiting_post: bool = False  # the newest frame's applied accel/steer is not known yet
    rollouts: list = dataclasses.field(default_factory=list)  # RelabelRecorder's, per frame
    offsets: list = dataclasses.field(default_factory=list)  # lane offset per frame, m (left +)


def takeover_trigger(
    config: TakeoverConfig, offset: float, expert_accel: float, learner_accel: float
) -> str | None:
    """Why the expert takes control now (``"offset"``, ``"brake"``) or None.

    Args:
      offset: the car's signed distance from the route's lane centre, m.
      expert_accel, learner_accel: the two commanded accelerations, m/s^2.
    """
    if abs(offset) > config.max_offset:
        return "offset"
    if expert_accel < -config.brake_trigger and learner_accel > expert_accel + config.brake_margin:
        return "brake"
    return None


class _FrameRecorder:
    """What the two recorders share: per car, the 10 Hz frames of the drive the runner makes
    (pose, speed, route progress, moving boxes, and the command applied after each frame),
    turned into a DriveLog as the episode ends."""

    def __init__(self, dt: float, on_log) -> None:
        every = FRAME_DT / dt
        if abs(every - round(every)) > 1e-9 or round(every) < 1:
            raise ValueError(
                f"{type(self).__name__}: the world step {dt} s must divide the {FRAME_DT} s frame"
            )
        self.frame_every = int(round(every))
        self.on_log = on_log
        self._recordings: dict[int, _Recording] = {}

    def _new_recording(self, slot) -> _Recording:
        rng = np.random.default_rng([int(slot.spec.seed), TAKEOVER_SEED_TAG])
        return _Recording(rng=rng, frames={k: [] for k in _FRAME_FIELDS}, noise=[])

    def start(self, index: int, slot) -> None:
        self._recordings[index] = self._new_recording(slot)

    def _record_applied(self, rec: _Recording, state: world_lib.WorldState) -> None:
        """The command applied after the newest frame, once the world has stepped past it."""
        if rec.awaiting_post:
            rec.frames["a"].append(state.ego_accel)
            rec.frames["steer"].append(state.ego_steer)
            rec.awaiting_post = False

    def _record_frame(self, rec: _Recording, state: world_lib.WorldState) -> bool:
        """Records a frame if ``state`` falls on the 10 Hz grid; returns whether it did."""
        if state.step_index % self.frame_every != 0:
            return False
        sc_boxes = world_lib.scene(state).boxes[len(state.static.town.static_boxes):]
        rec.frames["t"].append(state.time)
        rec.frames["pose"].append(state.ego_pose)
        rec.frames["v"].append(float(state.ego.v))
        rec.frames["s"].append(state.route_s)
        rec.frames["boxes"].append(sc_boxes)
        rec.offsets.append(world_lib.route_offset(state))
        rec.noise.append([0.0, 0.0, 0.0])
        rec.awaiting_post = True
        return True

    def _extra_log_fields(self, rec: _Recording) -> dict:
        return {}

    def _info(self, rec: _Recording) -> dict:
        offsets = np.asarray(rec.offsets, np.float64)
        return {
            "learner_share": rec.learner_steps / max(rec.steps, 1),
            # Which side of the lane the frames lie on: on-policy labels from a car that
            # keeps to one side all steer back the other way.
            "frames_left_1m": int((offsets > OFF_LANE).sum()),
            "frames_right_1m": int((offsets < -OFF_LANE).sum()),
            "lane_offset_median_m": float(np.median(offsets)) if len(offsets) else None,
        }

    def finish(self, index: int, slot, record: dict) -> None:
        rec = self._recordings.pop(index)
        state = slot.state
        self._record_applied(rec, state)
        noise = np.array(rec.noise, np.float64).reshape(-1, 3)
        if slot.collision is not None and len(noise):
            noise[-1, 0] = 1.0  # a drive into a collision is no example, whoever drove
        log = drive_lib.drive_log_from_frames(
            state, rec.frames, collisions=int(slot.collision is not None),
            lane_departures=slot.lane_departures, noise=noise, **self._extra_log_fields(rec),
        )
        info = {
            "episode_id": slot.spec.episode_id,
            "frames": len(log),
            **self._info(rec),
            "failure": record.get("failure"),
            "success": record.get("success"),
        }
        self.on_log(slot.spec, log, info)


class TakeoverRecorder(_FrameRecorder):
    """The supervisor of :func:`cict_jax.closed_loop.episodes.run_episodes` that lets the
    expert take over and records each episode as a DriveLog.

    ``on_log(spec, log, info)`` is called as each episode ends, with ``info`` a dict of
    counts (frames, learner share, takeovers by cause).
    """

    def __init__(self, config: TakeoverConfig, dt: float, on_log) -> None:
        super().__init__(dt, on_log)
        self.config = config

    def _random_gap(self, rec: _Recording) -> float:
        if self.config.random_gap is None:
            return math.inf
        return float(rec.rng.uniform(*self.config.random_gap))

    def start(self, index: int, slot) -> None:
        rec = self._new_recording(slot)
        rec.next_random = slot.state.time + self._random_gap(rec)
        self._recordings[index] = rec

    def command(
        self, index: int, slot, learner: expert_lib.Control
    ) -> expert_lib.Control:
        """The control executed over the next world step of car ``index``; updates the expert's
        memory in ``slot.state`` and records a frame every ``FRAME_DT``."""
        rec = self._recordings[index]
        self._record_applied(rec, slot.state)
        expert, slot.state = world_lib.expert_control(slot.state)
        state = slot.state
        now = state.time
        if now >= rec.expert_until:
            cause = takeover_trigger(
                self.config, world_lib.route_offset(state), expert.accel, learner.accel
            )
            if cause is None and now >= rec.next_random:
                if float(state.ego.v) >= self.config.min_speed:
                    cause = "random"
                else:
                    rec.next_random = now + self._random_gap(rec)
            if cause is not None:
                rec.takeovers[cause] += 1
                rec.expert_until = now + self.config.hold_s
                rec.next_random = rec.expert_until + self._random_gap(rec)
        by_expert = now < rec.expert_until
        framed = self._record_frame(rec, state)
        rec.steps += 1
        if not by_expert:
            rec.learner_steps += 1
            row = rec.noise[-1] if rec.noise else [0.0, 0.0, 0.0]
            # The step after the newest frame was the learner's: no label may hold it.
            row[0] = 1.0
            if framed:
                row[1] = learner.steer - expert.steer
                row[2] = learner.accel - expert.accel
        return expert if by_expert else learner

    def _info(self, rec: _Recording) -> dict:
        return {**super()._info(rec), "takeovers": dict(rec.takeovers)}


class RelabelRecorder(_FrameRecorder):
    """The supervisor that lets the learner drive every step and labels every recorded frame
    by the expert (DAgger's relabelling): at each 10 Hz frame the world is forked and the
    expert takes over from the car as it is (``sim.rollout.takeover_memory``: the car's
    current command, a settled perception) and drives on for ``horizon`` seconds; that path,
    with exact derivatives, is the frame's label (``DriveLog.expert_rollouts``). The past
    frames of every example are then the learner's own drive, as in closed loop.

    A rollout that collides before the horizon ends early and gives no example. Every frame is
    flagged perturbed (the learner's command follows it), with the learner's command minus the
    expert's as the offsets.
    """

    def __init__(self, dt: float, on_log, horizon: float = LABEL_HORIZON) -> None:
        super().__init__(dt, on_log)
        if not horizon > 0:
            raise ValueError(f"RelabelRecorder: horizon expected > 0 s, got {horizon!r}")
        self.horizon = float(horizon)

    def command(
        self, index: int, slot, learner: expert_lib.Control
    ) -> expert_lib.Control:
        """The learner's control, unchanged; records a frame and its expert rollout every
        ``FRAME_DT`` and keeps the expert's memory following the car."""
        rec = self._recordings[index]
        self._record_applied(rec, slot.state)
        expert, slot.state = world_lib.expert_control(slot.state)
        state = slot.state
        if self._record_frame(rec, state):
            rec.noise[-1] = [1.0, learner.steer - expert.steer, learner.accel - expert.accel]
            rec.rollouts.append(self._rollout(state))
        rec.steps += 1
        rec.learner_steps += 1
        return learner

    def _rollout(self, state: world_lib.WorldState) -> np.ndarray:
        config = state.static.config
        samples, _ = rollout_lib.expert_rollout(
            state, self.horizon, rollout_lib.takeover_memory(state))
        track = rollout_lib.rollout_track(samples, float(config.dt),
                                          float(config.vehicle.wheelbase))
        full = int(round(self.horizon / float(config.dt))) + 1
        out = np.full((full, len(rollout_lib.TRACK_COLUMNS)), np.nan)
        out[: len(track)] = track
        return out

    def _extra_log_fields(self, rec: _Recording) -> dict:
        width = len(rollout_lib.TRACK_COLUMNS)
        rollouts = np.array(rec.rollouts, np.float64).reshape(len(rec.rollouts), -1, width)
        return {"expert_rollouts": rollouts}

    def _info(self, rec: _Recording) -> dict:
        complete = sum(bool(np.isfinite(r[-1, 0])) for r in rec.rollouts)  # reached the horizon
        return {**super()._info(rec), "complete_rollouts": complete}


# --- files ---------------------------------------------------------------------------------


# --- a collection run on disk --------------------------------------------------------------


def collect_takeovers(
    out_dir: str | Path,
    specs: list[suites_lib.EpisodeSpec],
    policy,
    settings: dict,
    *,
    town_config: town_lib.TownConfig,
    clock,
    batch_size: int,
    config: TakeoverConfig | None,
    progress: bool = True,
) -> list[dict]:
    """Drives ``specs`` with ``policy`` under expert takeovers (``config``), or with every
    frame relabelled by the expert and no takeover (``config`` None, :class:`RelabelRecorder`),
    and writes

        out/run.json          the run's settings (a resumed run must match them)
        out/logs/*.npz        one takeover log per episode (``sim.takeover_log.save_log``)
        out/takeovers.jsonl   per episode: frames, learner share, takeovers by cause (or the
                              complete rollouts), outcome

    Episodes whose log exists are not driven again (resumable). Returns the info of every
    episode of ``specs``.
    """
    from tqdm.auto import tqdm

    from cict_jax.closed_loop import episodes as episodes_lib
    from cict_jax.closed_loop import runner as runner_lib
    from cict_jax.io import locks

    out = Path(out_dir)
    logs = out / "logs"
    with locks.exclusive(out, "takeover output directory"):
        runner_lib.check_settings(out, settings)
        logs.mkdir(exist_ok=True)
        jsonl = out / "takeovers.jsonl"
        infos = {r["episode_id"]: r for r in runner_lib.read_episodes(jsonl)}
        todo = [s for s in specs if not (logs / takeover_log.log_file_name(s.episode_id)).exists()
                or s.episode_id not in infos]
        bar = tqdm(total=len(specs), initial=len(specs) - len(todo), desc="episodes",
                   unit="ep", disable=not progress)

        def on_log(spec, log, info) -> None:
            takeover_log.save_log(logs / takeover_log.log_file_name(spec.episode_id), spec,
                                      log)
            runner_lib.append_line(jsonl, info)
            infos[spec.episode_id] = info
            bar.update(1)

        if todo:
            recorder = (RelabelRecorder(clock.dt, on_log) if config is None
                        else TakeoverRecorder(config, clock.dt, on_log))
            episodes_lib.run_episodes(todo, policy, town_config=town_config, clock=clock,
                                      batch_size=batch_size, supervisor=recorder)
        bar.close()
    return [infos[s.episode_id] for s in specs]
