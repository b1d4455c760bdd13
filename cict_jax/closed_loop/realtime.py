"""The asynchronous runtime for deployment: a planner thread and a control thread on the wall
clock.

    runtime = RealtimeRuntime(plan_fn, read_state, apply_control)
    with runtime:                # starts both threads
        time.sleep(60.0)         # the car drives
    print(runtime.stats)

The planner thread reads the sensors, plans (as slowly as it has to) and publishes the plan
with the time and odometry pose of its sensor reading. The control thread runs at its own rate
and never waits for the planner: at every tick it tracks the newest published plan at
t = t_now - t_start (``cict_jax.control.tracking.track``), so a late plan only means an older
plan is tracked further along its time axis (a plan made while the car stood is read from the
instant it set off: ``tracking.plan_time_origin``). The simulated counterpart, with deterministic
latency, is ``cict_jax.closed_loop.episodes``.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Callable

import numpy as np

from cict_jax.control import controller as controller_lib
from cict_jax.control import tracking


@dataclasses.dataclass(frozen=True)
class PublishedPlan:
    """A plan and the instant its inputs were read.

    Attributes:
      t_start: clock seconds of the sensor reading the plan was made from.
      origin: (3,) odometry pose (x m, y m, yaw rad) at ``t_start``.
      kinematics: t (seconds after t_start, scalar) -> (position, velocity, acceleration),
        each (2,), in the plan's ego frame.
      horizon: seconds the plan is defined for.
      speed: m/s measured at ``t_start`` (a plan made while the car stood is read from the
        instant it set off: ``ControllerConfig.rest_speed``); inf when unknown.
    """

    t_start: float
    origin: np.ndarray
    kinematics: Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]
    horizon: float
    speed: float = math.inf


@dataclasses.dataclass
class RuntimeStats:
    plans: int = 0
    control_ticks: int = 0
    ticks_without_plan: int = 0
    status_counts: dict = dataclasses.field(default_factory=dict)
    query_times: list = dataclasses.field(default_factory=list)  # (t_now, t_start, t_query)


class RealtimeRuntime:
    """Planner and controller on two threads.

    Args:
      plan_fn: state -> (kinematics_fn, horizon): plans from a sensor reading (may be slow).
      read_state: () -> dict with ``time`` (clock seconds), ``pose`` (3,) odometry pose and
        ``speed`` m/s, plus whatever ``plan_fn`` needs; called by both threads.
      apply_control: Control -> None, called at every control tick.
      plan_hz, control_hz: rates; the planner starts a new plan at most ``plan_hz`` times a
        second, and immediately when a plan took longer than its period.
      config: the controller's gains and limits.
      clock: seconds, monotonic (``time.monotonic``; tests may inject another).
      keep_query_log: record (t_now, t_start, t_query) of every tick (tests, diagnostics).
    """

    def __init__(
        self,
        plan_fn: Callable[[dict], tuple[Callable, float]],
        read_state: Callable[[], dict],
        apply_control: Callable[[object], None],
        *,
        plan_hz: float = 10.0,
        control_hz: float = 20.0,
        config: controller_lib.ControllerConfig = controller_lib.ControllerConfig(),
        clock: Callable[[], float] = time.monotonic,
        keep_query_log: bool = False,
    ):
        if not (plan_hz > 0 and control_hz > 0):
            raise ValueError(f"rates: expected > 0 Hz, got plan {plan_hz}, control {control_hz}")
        self._plan_fn = plan_fn
        self._read_state = read_state
        self._apply = apply_control
        self._plan_period = 1.0 / plan_hz
        self._control_period = 1.0 / control_hz
        self._config = config
        self._clock = clock
        self._keep_log = keep_query_log
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._plan: PublishedPlan | None = None
        # The control thread's own: the plan it tracks, where that plan's time axis starts,
        # and the last tick at which the car stood.
        self._tracked: tuple[PublishedPlan, float] | None = None
        self._last_rest = -math.inf
        self._threads: list[threading.Thread] = []
        self._error: BaseException | None = None
        self.stats = RuntimeStats()

    @property
    def latest_plan(self) -> PublishedPlan | None:
        with self._lock:
            return self._plan

    def _run_planner(self) -> None:
        try:
            while not self._stop.is_set():
                begin = self._clock()
                state = self._read_state()
                kinematics, horizon = self._plan_fn(state)
                plan = PublishedPlan(float(state["time"]), np.asarray(state["pose"], float),
                                     kinematics, float(horizon), float(state["speed"]))
                with self._lock:
                    if self._plan is None or plan.t_start > self._plan.t_start:
                        self._plan = plan
                    self.stats.plans += 1
                self._stop.wait(max(0.0, self._plan_period - (self._clock() - begin)))
        except BaseException as err:  # surfaced by stop(); the controller keeps the car safe
            self._error = err
            self._stop.set()

    def _control_once(self) -> None:
        state = self._read_state()
        plan = self.latest_plan
        v = float(state["speed"])
        if plan is None:
            self.stats.ticks_without_plan += 1
            self._apply(controller_lib.Control(steer=0.0, accel=-self._config.stop_decel
                                               if v > 0 else 0.0))
            return
        t_now = float(state["time"])
        if v < self._config.rest_speed:
            self._last_rest = t_now
        if self._tracked is None or self._tracked[0] is not plan:
            self._tracked = (plan, float(tracking.plan_time_origin(
                plan.t_start, plan.speed, self._last_rest, self._config.rest_speed)))
        t_since = max(t_now - self._tracked[1], 0.0)
        t_query = float(tracking.query_time(t_since, plan.horizon,
                                                 self._config.preview))
        pos, vel, acc = (np.asarray(a, float) for a in plan.kinematics(t_query))
        control, status = tracking.track(pos, vel, acc, plan.origin, state["pose"], v, t_since,
                                         plan.horizon, self._config)
        code = int(status)
        self.stats.status_counts[code] = self.stats.status_counts.get(code, 0) + 1
        if self._keep_log:
            self.stats.query_times.append((t_now, plan.t_start, t_query))
        self._apply(control)

    def _run_controller(self) -> None:
        next_tick = self._clock()
        while not self._stop.is_set():
            self._control_once()
            self.stats.control_ticks += 1
            next_tick += self._control_period
            self._stop.wait(max(0.0, next_tick - self._clock()))
        # Leave the car braking when the runtime stops.
        self._apply(controller_lib.Control(steer=0.0, accel=-self._config.stop_decel))

    def start(self) -> RealtimeRuntime:
        if self._threads:
            raise RuntimeError("RealtimeRuntime: already started")
        self._stop.clear()
        self._threads = [
            threading.Thread(target=self._run_planner, name="cict-planner", daemon=True),
            threading.Thread(target=self._run_controller, name="cict-control", daemon=True),
        ]
        for t in self._threads:
            t.start()
        return self

    def stop(self, timeout: float = 10.0) -> None:
        """Stops both threads (the last command brakes); re-raises a planner error."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout)
        self._threads = []
        if self._error is not None:
            err, self._error = self._error, None
            raise RuntimeError(f"planner thread failed: {err!r}") from err

    def __enter__(self) -> RealtimeRuntime:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
