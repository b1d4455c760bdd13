"""The expert driving on from a world state: the future it would drive from there, with exact
derivatives, in the world frame.

Used to plan with the expert's own future (``closed_loop.policies.ExpertPlanPolicy``) and to
label on-policy recordings (``closed_loop.takeover.RelabelRecorder``): at each recorded frame
of a drive made by another driver, the world is forked and the expert takes over from the car
as it is, and the path it drives for the label horizon becomes that frame's label.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cict_jax.sim import expert as expert_lib
from cict_jax.sim import frozen
from cict_jax.sim import world as world_lib

# Columns of a rollout track: time since the rollout's start (s), rear-axle x, y (m) and yaw
# (rad), world-frame velocity (m/s) and acceleration (m/s^2).
TRACK_COLUMNS = ("t", "x", "y", "yaw", "vx", "vy", "ax", "ay")


def takeover_memory(state: world_lib.WorldState) -> expert_lib.ExpertMemory:
    """The expert's memory for taking over ``state`` now from another driver: the car's
    current steering angle and acceleration (clipped to the expert's comfort limits), a
    settled perception of the present, the wander it had."""
    memory = state.expert
    return dataclasses.replace(
        memory,
        perceived=np.tile(np.asarray(world_lib.ego_perception(state), np.float64),
                          (len(memory.perceived), 1)),
        accel=float(np.clip(state.ego_accel, -expert_lib.MAX_DECEL, expert_lib.MAX_ACCEL)),
        steer=float(state.ego_steer),
    )


def expert_rollout(
    state: world_lib.WorldState, horizon: float, memory: expert_lib.ExpertMemory | None = None
) -> tuple[np.ndarray, list]:
    """The world (traffic included) rolled forward under the expert for ``horizon`` seconds.

    Args:
      memory: the expert's memory to start from (default: ``state.expert``).
    Returns:
      (samples (K, 6): per world step from 0, the ego's rear-axle x, y (m), yaw (rad), speed
      (m/s) and the command (acceleration m/s^2, steering angle rad) the expert applies from
      it; the expert's memory after 0 .. K - 1 steps). K = horizon / dt + 1, fewer when the
      ego collides first: the rollout stops at the first sample in collision.
    """
    dt = float(state.static.config.dt)
    steps = int(round(horizon / dt))
    if memory is not None:
        state = frozen.replace(state, expert=memory)
    samples = []
    memories = [state.expert]
    for k in range(steps + 1):
        control, next_state = world_lib.expert_control(state)
        samples.append((*state.ego_pose, float(state.ego.v), float(control.accel),
                        float(control.steer)))
        if k == steps or world_lib.collided(state):
            break
        state = world_lib.step(next_state, control)
        memories.append(state.expert)
    return np.asarray(samples, np.float64), memories


def rollout_track(samples: np.ndarray, dt: float, wheelbase: float) -> np.ndarray:
    """A rollout's samples as a track (K, 8) of ``TRACK_COLUMNS``.

    The derivatives are exact for the bicycle model: velocity v (cos yaw, sin yaw) and
    acceleration a (cos yaw, sin yaw) + v^2 kappa (-sin yaw, cos yaw), kappa = tan(steer) / L,
    with the command applied from each sample.
    """
    x, y, yaw, v, accel, steer = np.asarray(samples, np.float64).T
    tangent = np.stack([np.cos(yaw), np.sin(yaw)], -1)
    normal = np.stack([-np.sin(yaw), np.cos(yaw)], -1)
    kappa = np.tan(steer) / wheelbase
    velocities = v[:, None] * tangent
    accelerations = accel[:, None] * tangent + (v**2 * kappa)[:, None] * normal
    times = dt * np.arange(len(x))
    return np.column_stack([times, x, y, yaw, velocities, accelerations])
