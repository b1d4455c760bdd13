"""The two-thread runtime on the wall clock: the controller keeps its rate while an injected
planner is slow, tracks the newest plan at t_now - t_start (from when a standing car adopted
it, for plans made at rest), and surfaces planner errors."""

import threading
import time

import numpy as np
import pytest

from cict_jax.closed_loop import realtime


class FakeCar:
    """A car standing at the origin of its odometry frame; records the commands."""

    def __init__(self, speed=5.0):
        self.speed = speed
        self.t0 = time.monotonic()
        self.commands = []
        self.lock = threading.Lock()

    def read(self):
        return {"time": time.monotonic() - self.t0, "pose": np.zeros(3), "speed": self.speed}

    def apply(self, control):
        with self.lock:
            self.commands.append((time.monotonic() - self.t0, control))


def test_controller_keeps_its_rate_while_the_planner_is_slow():
    car = FakeCar()
    plan_times = []

    def slow_planner(state):
        time.sleep(0.25)  # four times the plan period
        plan_times.append(state["time"])
        return (lambda t: (np.array([5.0 * t, 0.0]), np.array([5.0, 0.0]), np.zeros(2))), 3.0

    rt = realtime.RealtimeRuntime(slow_planner, car.read, car.apply, plan_hz=10.0,
                                  control_hz=50.0, keep_query_log=True)
    with rt:
        time.sleep(1.2)
    stats = rt.stats
    assert 3 <= stats.plans <= 5
    # 50 Hz for 1.2 s despite 0.25 s plans (generous bounds for a loaded machine).
    assert stats.control_ticks >= 30
    assert stats.ticks_without_plan >= 5  # before the first plan arrived
    log = np.array(stats.query_times)
    # The query time is t_now - t_start of the plan in use, which is never newer than now.
    np.testing.assert_allclose(log[:, 2], log[:, 0] - log[:, 1], atol=1e-9)
    assert set(np.round(log[:, 1], 9)) <= set(np.round(plan_times, 9))
    assert (log[:, 2] >= 0.25 - 1e-3).all()  # every plan was at least 0.25 s old when used
    # The last command brakes.
    assert car.commands[-1][1].accel < 0


def test_a_standing_car_reads_each_late_plan_from_when_it_arrives():
    # Plans made at rest reach a car that still stands 0.25 s late: each is read from the tick
    # that adopted it (t = 0 there), not 0.25 s along its time axis.
    car = FakeCar(speed=0.0)

    def slow_planner(state):
        time.sleep(0.25)
        return (lambda t: (np.array([t * t, 0.0]), np.array([2.0 * t, 0.0]),
                           np.array([2.0, 0.0]))), 3.0

    rt = realtime.RealtimeRuntime(slow_planner, car.read, car.apply, plan_hz=10.0,
                                  control_hz=50.0, keep_query_log=True)
    with rt:
        time.sleep(1.0)
    log = np.array(rt.stats.query_times)  # (t_now, t_start, t_query)
    first = np.concatenate([[True], np.diff(log[:, 1]) != 0])
    assert first.sum() >= 2
    assert (log[first, 0] - log[first, 1] >= 0.25 - 1e-3).all()  # each plan arrived late
    np.testing.assert_array_equal(log[first, 2], 0.0)
    assert (log[:, 2] < log[:, 0] - log[:, 1]).all()


def test_planner_errors_are_raised_on_stop():
    car = FakeCar()

    def broken(state):
        raise RuntimeError("G exploded")

    rt = realtime.RealtimeRuntime(broken, car.read, car.apply)
    rt.start()
    time.sleep(0.2)
    with pytest.raises(RuntimeError, match="G exploded"):
        rt.stop()
    assert all(c.accel <= 0 for _, c in car.commands)
