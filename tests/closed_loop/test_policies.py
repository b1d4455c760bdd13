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
from cict_jax.sim import suites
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
