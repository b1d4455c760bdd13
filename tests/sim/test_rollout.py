"""The expert's rollout in the world frame: its samples are the world stepped under the expert,
its track's derivatives agree with finite differences, and the takeover memory starts from the
car as another driver left it."""

import numpy as np
import pytest

from cict_jax.sim import frozen, rollout
from cict_jax.sim import town as town_lib
from cict_jax.sim import world as world_lib


def _driven_state(steps: int):
    state = world_lib.reset(town_lib.generate_town(31), 0, world_lib.WorldConfig(density="empty"))
    for _ in range(steps):
        control, state = world_lib.expert_control(state)
        state = world_lib.step(state, control)
    return state


@pytest.fixture(scope="module")
def rolled():
    state = _driven_state(80)  # 4 s: moving
    samples, memories = rollout.expert_rollout(state, 3.0)
    return state, samples, memories


def test_the_samples_are_the_world_stepped_under_the_expert(rolled):
    state, samples, memories = rolled
    dt = state.static.config.dt
    assert samples.shape == (round(3.0 / dt) + 1, 6) and len(memories) == len(samples)
    for k in range(len(samples)):
        control, after = world_lib.expert_control(state)
        np.testing.assert_array_equal(samples[k, :3], state.ego_pose)
        assert samples[k, 3] == float(state.ego.v)
        assert (samples[k, 4], samples[k, 5]) == (control.accel, control.steer)
        if k + 1 < len(samples):
            state = world_lib.step(after, control)
    assert samples[-1, 3] > 1.0  # it drives on


def test_the_track_s_derivatives_match_finite_differences(rolled):
    state, samples, _ = rolled
    dt = state.static.config.dt
    track = rollout.rollout_track(samples, dt, state.static.config.vehicle.wheelbase)
    assert track.shape == (len(samples), len(rollout.TRACK_COLUMNS))
    np.testing.assert_allclose(track[:, 0], dt * np.arange(len(samples)))
    np.testing.assert_array_equal(track[:, 1:4], samples[:, :3])
    xy, vel, acc = track[:, 1:3], track[:, 4:6], track[:, 6:8]
    central = (xy[2:] - xy[:-2]) / (2 * dt)
    np.testing.assert_allclose(vel[1:-1], central, atol=0.05 * np.abs(central).max())
    np.testing.assert_allclose(acc[1:-1], (vel[2:] - vel[:-2]) / (2 * dt), atol=0.2)
    np.testing.assert_allclose(np.hypot(*vel.T), samples[:, 3])


def test_a_rollout_from_a_takeover_memory_starts_from_the_car_s_command():
    state = frozen.replace(_driven_state(30), ego_steer=0.15, ego_accel=1.0)
    memory = rollout.takeover_memory(state)
    assert memory.steer == 0.15 and memory.accel == 1.0
    samples, _ = rollout.expert_rollout(state, 0.5, memory)
    rate = 0.8 * state.static.config.dt  # the expert's steering rate limit over one step
    assert abs(samples[0, 5] - 0.15) <= rate + 1e-12
    own, _ = rollout.expert_rollout(state, 0.5)
    assert abs(own[0, 5] - 0.15) > rate  # the car's own memory steers from elsewhere


def test_the_car_s_steering_barely_moves_the_rollout_s_path():
    # The labels of on-policy relabelling do not continue the car's own steering: in the
    # closed-loop world (20 Hz) the expert's steering wheel catches up within a few steps, so
    # the paths from a steering angle 0.1 rad off and from the expert's own differ by
    # centimetres where the labels span metres.
    town = town_lib.generate_town(31)
    state = world_lib.reset(town, 0, world_lib.WorldConfig(density="empty", dt=0.05))
    for _ in range(160):
        control, state = world_lib.expert_control(state)
        state = world_lib.step(state, control)
    own, _ = rollout.expert_rollout(state, 3.0, rollout.takeover_memory(state))
    assert own[-1, 3] > 3.0  # moving
    for offset in (-0.1, 0.1):
        other = frozen.replace(state, ego_steer=float(state.ego_steer + offset))
        off, _ = rollout.expert_rollout(other, 3.0, rollout.takeover_memory(other))
        gap = np.hypot(*(off[:, :2] - own[:, :2]).T)
        assert 0.001 < gap.max() < 0.05
