"""CICTPolicy's intention sources: G's mask, or the oracle (the route's lane centre as I_gt)
that replaces G; what each needs from an observation, and the runner sensing with the policy's
own ``observe``."""

import jax
import numpy as np
import pytest

from cict_jax.closed_loop import episodes, policies
from cict_jax.config import preset
from cict_jax.models import trajectory_api as traj
from cict_jax.pipeline import models
from cict_jax.sim import expert as expert_lib
from cict_jax.sim import frozen, suites
from cict_jax.sim import town as town_lib
from cict_jax.sim import world as world_lib


@pytest.fixture(scope="module")
def tiny():
    config = preset("tiny")
    k1, k2 = jax.random.split(jax.random.key(0))
    params = models.CICTParams(
        # jitted: eager initialisation of G takes a minute
        generator=jax.jit(models.init_generator_params, static_argnums=1)(k1, config.intention),
        trajectory=jax.jit(traj.init, static_argnums=1)(k2, config.trajectory),
    )
    return config, params


@pytest.fixture(scope="module")
def observation():
    state = world_lib.reset(town_lib.generate_town(31), 0, world_lib.WorldConfig(density="empty"))
    return world_lib.observe_with_intention(state)


def test_oracle_plans_on_the_given_intention_and_g_on_its_own(tiny, observation):
    config, params = tiny
    oracle = policies.CICTPolicy(config, params, 1, precision="float32", intention="oracle")
    assert oracle.name == "cict_oracle_intention" and oracle.observe is not None
    plan = oracle.plan([observation])[0]
    np.testing.assert_array_equal(plan.intention, observation["intention"])
    assert plan.finite and plan.positions.shape == (len(policies.DRAW_TIMES), 2)
    generator = policies.CICTPolicy(config, params, 1, precision="float32")
    assert generator.name == "cict" and not hasattr(generator, "observe")
    g_plan = generator.plan([observation])[0]
    # Freshly initialised G draws nothing like the route: the sources differ.
    assert (g_plan.intention != observation["intention"]).mean() > 0.05


def test_oracle_needs_the_intention_in_the_observation(tiny, observation):
    config, params = tiny
    oracle = policies.CICTPolicy(config, params, 1, precision="float32", intention="oracle")
    plain = {k: v for k, v in observation.items() if k != "intention"}
    with pytest.raises(ValueError, match="needs 'intention'"):
        oracle.plan([plain])
    with pytest.raises(ValueError, match=r"expected \(128, 256\) uint8 I_gt"):
        oracle.plan([{**observation, "intention": observation["intention"][:64]}])
    with pytest.raises(ValueError, match="intention: expected one of generator, oracle"):
        policies.CICTPolicy(config, params, 1, intention="lidar")


class _SensingConstantVelocity(policies.ConstantVelocityPolicy):
    """Constant velocity that senses with observe_with_intention and counts what it saw."""

    def __init__(self):
        super().__init__(1)
        self.seen = []

    def observe(self, state):
        obs = world_lib.observe_with_intention(state)
        self.seen.append(sorted(obs))
        return obs


def test_the_runner_senses_with_the_policy_s_observe():
    policy = _SensingConstantVelocity()
    specs = suites.episode_specs("carla", "train", 1, (100_000,), tasks=("straight",),
                                 route_length=40.0)
    records = episodes.run_episodes(specs, policy, town_config=town_lib.TownConfig(),
                                    batch_size=1)
    assert records[0]["plans"] >= 1 and len(policy.seen) == records[0]["plans"]
    assert all("intention" in keys for keys in policy.seen)
    # The plain policy reads only its speedometer (no camera, LiDAR or route map is rendered
    # for it) and drives exactly the same episode.
    plain = policies.ConstantVelocityPolicy(1)
    assert sorted(plain.observe(suites.make_world(specs[0], town_lib.TownConfig()))) == [
        "speed", "time"]
    assert episodes.run_episodes(specs, plain, town_config=town_lib.TownConfig(),
                                 batch_size=1) == records


def _recording(policy):
    """Wraps the policy's two jitted plan calls to record the batch each one is given."""
    sizes = []
    for name in ("_plan_fresh", "_plan_history"):
        fn = getattr(policy, name)

        def wrapped(*args, fn=fn, name=name):
            sizes.append((name, args[1].shape[0]))
            return fn(*args)

        setattr(policy, name, wrapped)
    return sizes


def test_a_tick_plans_only_its_cars_padded_to_a_power_of_two(tiny, observation):
    config, params = tiny
    one = policies.CICTPolicy(config, params, 1, precision="float32")
    many = policies.CICTPolicy(config, params, 6, precision="float32")
    sizes = _recording(many)
    ref_first = one.plan([observation])[0]
    ref_second = one.plan([observation])[0]  # with the first plan's features as history
    # Slot 4 alone (fresh), then slot 4 again (history) beside slots 0, 1, 2 (fresh).
    first = many.plan([None, None, None, None, observation, None])
    second = many.plan([observation] * 3 + [None, observation, None])
    assert sizes == [("_plan_fresh", 1), ("_plan_fresh", 4), ("_plan_history", 1)]
    for got, want in [(first[4], ref_first), (second[4], ref_second), (second[0], ref_first)]:
        np.testing.assert_allclose(got.payload, want.payload, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(got.positions, want.positions, rtol=1e-5, atol=1e-5)
    assert [p is None for p in second] == [False, False, False, True, False, True]
    many.plan([observation] * 6)  # slots 3 and 5 fresh, the four others with history
    many.plan([observation] * 6)  # all six with history: 8 capped at the batch size
    assert sizes[3:] == [("_plan_fresh", 2), ("_plan_history", 4), ("_plan_history", 6)]


def _driven_state(steps: int):
    """A world in which the expert has driven ``steps`` world steps (its memory settled)."""
    state = world_lib.reset(town_lib.generate_town(31), 0, world_lib.WorldConfig(density="regular"))
    for _ in range(steps):
        control, state = world_lib.expert_control(state)
        state = world_lib.step(state, control)
    return state


def test_expert_plan_is_the_expert_s_own_future_in_the_ego_frame():
    state = _driven_state(80)  # 8 s: moving
    policy = policies.ExpertPlanPolicy(1)
    times, (positions, velocities, accelerations), _ = policy.rollout(state)
    dt = state.static.config.dt
    np.testing.assert_allclose(times, dt * np.arange(round(3.0 / dt) + 1))
    # Drive on with the expert in the world itself and carry its poses into the ego frame of
    # the start by hand.
    x0, y0, yaw0 = state.ego_pose
    c, s = np.cos(yaw0), np.sin(yaw0)
    driven = [(0.0, 0.0)]
    for _ in range(len(times) - 1):
        control, state = world_lib.expert_control(state)
        state = world_lib.step(state, control)
        dx, dy = state.ego_pose[0] - x0, state.ego_pose[1] - y0
        driven.append((c * dx + s * dy, -s * dx + c * dy))
    np.testing.assert_allclose(positions, np.array(driven), atol=1e-9)
    assert positions[-1, 0] > 10.0  # it drives on, it does not stand
    # The exact derivatives against central differences of the positions (a few mm/s: the
    # world integrates over each step what the derivatives give at its start).
    central = (positions[2:] - positions[:-2]) / (2 * dt)
    np.testing.assert_allclose(velocities[1:-1], central, atol=0.05 * np.abs(central).max())
    central_acc = (velocities[2:] - velocities[:-2]) / (2 * dt)
    np.testing.assert_allclose(accelerations[1:-1], central_acc, atol=0.2)


def test_expert_plan_carries_the_expert_s_memory_from_plan_to_plan():
    state = _driven_state(60)
    policy = policies.ExpertPlanPolicy(1)
    policy.plan([policy.observe(state)])
    for _ in range(2):  # 0.2 s of the expert driving in the world
        control, state = world_lib.expert_control(state)
        state = world_lib.step(state, control)
    _, (want, _, _), _ = policy.rollout(state)
    # A car driven by a planner carries a stale expert memory in its state; the policy's
    # next plan starts from the memory its previous rollout reached at this time instead.
    stale = frozen.replace(state, expert=expert_lib.initial_memory(state.static.driver))
    _, (without_carry, _, _), _ = policy.rollout(stale)
    assert np.abs(without_carry - want).max() > 0.01
    np.testing.assert_allclose(policy.plan([policy.observe(stale)])[0].payload.positions, want,
                               atol=1e-9)
    policy.reset_slot(0)
    np.testing.assert_allclose(policy.plan([policy.observe(stale)])[0].payload.positions,
                               without_carry, atol=1e-9)


def test_expert_plan_records_and_errors():
    state = _driven_state(40)
    policy = policies.ExpertPlanPolicy(2)
    plans = policy.plan([None, policy.observe(state)])
    assert plans[0] is None and plans[1].finite and plans[1].horizon == 3.0
    times, (positions, _, _), _ = policy.rollout(state)
    np.testing.assert_allclose(plans[1].positions[-1], positions[-1])
    pos, vel, _ = policy.query(plans, np.array([0.0, 1.0]))
    assert np.isnan(pos[0]).all()
    np.testing.assert_allclose(pos[1], positions[np.searchsorted(times, 1.0)], atol=1e-9)
    assert 0.0 < np.hypot(*vel[1]) < 9.0
    with pytest.raises(ValueError, match="needs the world 'state'"):
        policy.plan([None, {"speed": 1.0}])
    with pytest.raises(ValueError, match="horizon: expected > 0"):
        policies.ExpertPlanPolicy(1, horizon=0.0)


def test_expert_plan_policy_drives_its_episodes_like_the_expert():
    specs = suites.episode_specs("nocrash", "train", 1, (100_001,), tasks=("empty",),
                                 route_length=40.0)
    small = town_lib.TownConfig(num_blocks_x=2, num_blocks_y=2, link_removal=0.0)
    # 1.5 s plans (the tracker reads at most 0.4 s into them here) halve the rollouts' cost.
    records = episodes.run_episodes(specs, policies.ExpertPlanPolicy(1, horizon=1.5),
                                    town_config=small, batch_size=1)
    assert records[0]["policy"] == "expert_plan"
    assert records[0]["success"], records[0]["failure"]
    assert records[0]["plans"] >= 10 * 0.9 * records[0]["time_s"]


def test_takeover_memory_starts_from_the_car_s_command_and_the_present():
    state = _driven_state(30)
    state = frozen.replace(state, ego_steer=0.2, ego_accel=-6.0)  # as another driver left it
    memory = policies.ExpertPlanPolicy.takeover_memory(state)
    assert memory.steer == 0.2 and memory.accel == -expert_lib.MAX_DECEL
    np.testing.assert_array_equal(memory.perceived,
                                  np.tile(world_lib.ego_perception(state),
                                          (len(state.expert.perceived), 1)))
    assert memory.wander == state.expert.wander
    # The rollout from it starts steering from 0.2 rad: its first curvature is near
    # tan(0.2) / L, within the expert's steering rate of one step.
    _, (_, vel, acc), _ = policies.ExpertPlanPolicy(1).rollout(state, memory)
    kappa = (vel[0, 0] * acc[0, 1] - vel[0, 1] * acc[0, 0]) / np.hypot(*vel[0]) ** 3
    wheelbase = state.static.config.vehicle.wheelbase
    rate = 0.8 * state.static.config.dt
    assert np.tan(0.2 - rate) / wheelbase - 1e-9 <= kappa <= np.tan(0.2 + rate) / wheelbase


def test_a_model_anchored_at_a0_plans_from_the_imu_accelerometer(tiny, observation):
    from cict_jax import config as config_lib
    from cict_jax.pipeline import planner

    config, params = tiny
    anchored = config_lib.replace(config, {"trajectory.anchor": "origin_acceleration",
                                           "trajectory.accel0_source": "history"})
    params = params.replace(trajectory=jax.jit(traj.init, static_argnums=1)(
        jax.random.key(3), anchored.trajectory))
    policy = policies.CICTPolicy(anchored, params, 2, precision="float32")
    turning = {**observation, "imu_accel": np.array([0.8, -0.3]), "speed": 6.0}
    plans = policy.plan([observation, turning])
    pos, vel, acc = policy.query(plans, np.zeros(2))
    # y(0) = 0, y'(0) = (v0, 0), y''(0) = the accelerometer's reading, for each car.
    np.testing.assert_allclose(pos, 0.0, atol=1e-5)
    np.testing.assert_allclose(vel, [[observation["speed"], 0.0], [6.0, 0.0]], atol=1e-4)
    np.testing.assert_allclose(acc, [observation["imu_accel"], [0.8, -0.3]], atol=1e-3)
    # The same car planned alone gives the same plan (the batch does not mix cars).
    alone = policies.CICTPolicy(anchored, params, 1, precision="float32").plan([turning])[0]
    np.testing.assert_allclose(alone.payload, plans[1].payload, rtol=1e-5, atol=1e-5)
    without = {k: v for k, v in observation.items() if k != "imu_accel"}
    with pytest.raises(planner.PlannerInputError, match=r"observation\['imu_accel'\]: missing"):
        policy.plan([without, None])
