"""The simulator as a JaxMARL MultiAgentEnv (envs.cc4.jaxmarl_env), driven the way JaxMARL's IPPO
baseline drives an environment: vmapped reset and step under LogWrapper, observations batchified
over agents x environments, actions unbatchified back into the per-agent dict. Skips without jaxmarl."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

jaxmarl = pytest.importorskip("jaxmarl")

from jaxmarl.wrappers.baselines import LogWrapper  # noqa: E402

from acdzero_jax.envs.cc4 import CC4Config, CC4Env  # noqa: E402
from acdzero_jax.envs.cc4 import actions as A  # noqa: E402
from acdzero_jax.envs.cc4.jaxmarl_env import AGENTS, CC4MultiAgentEnv  # noqa: E402

CFG = CC4Config(steps=12)


def batchify(x: dict, agent_list, num_actors):  # IPPO's own helpers, as its files write them
    x = jnp.stack([x[a] for a in agent_list])
    return x.reshape((num_actors, -1))


def unbatchify(x: jnp.ndarray, agent_list, num_envs, num_actors):
    x = x.reshape((num_actors, num_envs, -1))
    return {a: x[i] for i, a in enumerate(agent_list)}


def test_it_runs_as_ippo_drives_it_with_jaxmarls_log_wrapper():
    env = LogWrapper(CC4MultiAgentEnv(CFG))
    n_envs = 3
    n_actors = env.num_agents * n_envs
    assert env.num_agents == 5 and env.agents == list(AGENTS)
    assert env.action_space(env.agents[0]).n == A.MAX_ACTIONS and env.observation_space(env.agents[4]).shape == (210,)
    obsv, state = jax.vmap(env.reset)(jax.random.split(jax.random.key(0), n_envs))

    def step(carry, key):
        obsv, state = carry
        k_act, k_env = jax.random.split(key)
        avail = jax.vmap(env._env.get_avail_actions)(state.env_state)
        logits = jnp.where(batchify(avail, env.agents, n_actors), 0.0, -1e9)
        action = jax.random.categorical(k_act, logits)
        env_act = jax.tree.map(lambda a: a.squeeze(-1), unbatchify(action, env.agents, n_envs, env.num_agents))
        obsv, state, reward, done, info = jax.vmap(env.step)(jax.random.split(k_env, n_envs), state, env_act)
        info = jax.tree.map(lambda x: x.reshape((n_actors,)), info)
        return (obsv, state), (batchify(obsv, env.agents, n_actors), batchify(reward, env.agents, n_actors),
                               batchify(done, env.agents, n_actors), info)

    (_, _), (obs, reward, done, info) = jax.jit(lambda c, k: jax.lax.scan(step, c, k))(
        (obsv, state), jax.random.split(jax.random.key(1), 2 * CFG.episode_length))
    assert obs.shape == (2 * CFG.episode_length, n_actors, 210) and obs.dtype == jnp.float32
    ends = np.where(np.asarray(done[:, 0, 0]))[0]
    np.testing.assert_array_equal(ends, [CFG.episode_length - 1, 2 * CFG.episode_length - 1])  # auto-reset
    assert not np.asarray(info["invalid_action"]).any()
    returned = np.asarray(info["returned_episode_returns"])[ends]
    r = np.asarray(reward[:, :, 0]).reshape(2, CFG.episode_length, n_actors).sum(1)  # per episode, per actor
    # info leaves are [envs, agents] (LogWrapper) and batchify's actors agent-major: compare as [agents, envs]
    np.testing.assert_allclose(returned.reshape(2, n_envs, 5).transpose(0, 2, 1), r.reshape(2, 5, n_envs), rtol=1e-5)
    assert (np.asarray(info["returned_episode"])[ends]).all()


def test_it_plays_the_simulators_episode_with_the_same_keys():
    """A differential test: the JaxMARL step is CC4Env.step with the per-agent dict stacked."""
    marl, env = CC4MultiAgentEnv(CFG), CC4Env(CFG)
    key = jax.random.key(4)
    obs, state = marl.reset(key)
    s, ts = env.reset(key)
    for t, k in enumerate(jax.random.split(jax.random.key(5), CFG.episode_length)):
        acts = np.array([t % int(A.N_ACTIONS[i]) for i in range(5)])
        obs, state, reward, done, info = marl.step_env(k, state, {a: acts[i] for i, a in enumerate(AGENTS)})
        mask = np.asarray(ts.observation.action_mask)
        valid = mask[np.arange(5), acts]
        s, ts = env.step(s, jnp.where(valid, acts, A.SLEEP_INDEX), jnp.zeros((5, 8), bool), k)
        assert float(reward["blue_agent_2"]) == float(ts.reward)
        np.testing.assert_array_equal(np.asarray(info["invalid_action"]), ~valid)
        assert bool(done["__all__"]) == bool(ts.last())
    assert float(info["episode_score"][0]) != 0.0 or float(jnp.sum(state.rewards)) == 0.0


def test_graph_observations_stack_over_agents():
    marl = CC4MultiAgentEnv(CFG, observation="graph")
    obs, state = marl.reset(jax.random.key(0))
    shapes = {a: jax.tree.map(jnp.shape, obs[a]) for a in AGENTS}
    assert all(shapes[a] == shapes[AGENTS[0]] for a in AGENTS)  # the same padded sizes for all five
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *[obs[a] for a in AGENTS])
    assert all(x.shape[0] == 5 for x in jax.tree.leaves(stacked)) and marl.observation_space(AGENTS[0]) is None
    obs, *_ = jax.jit(marl.step)(jax.random.key(1), state, {a: jnp.int32(A.SLEEP_INDEX[i]) for i, a in enumerate(AGENTS)})
    assert jax.tree.map(jnp.shape, obs[AGENTS[3]]) == shapes[AGENTS[3]]


def test_bad_input_gets_a_clear_error():
    marl = CC4MultiAgentEnv(CFG)
    _, state = marl.reset(jax.random.key(0))
    ok = {a: 0 for a in AGENTS}
    key = jax.random.key(1)
    with pytest.raises(TypeError, match="must be a dict"):
        marl.step(key, state, [0] * 5)
    with pytest.raises(ValueError, match=r"missing \['blue_agent_4'\]"):
        marl.step(key, state, {a: 0 for a in AGENTS[:4]})
    with pytest.raises(ValueError, match=r"unknown \['red_agent_0'\]"):
        marl.step(key, state, ok | {"red_agent_0": 0})
    with pytest.raises(TypeError, match="blue_agent_1 must be one integer index"):
        marl.step(key, state, ok | {"blue_agent_1": 1.5})
    with pytest.raises(ValueError, match="action 242 for blue_agent_0 is out of range"):
        marl.step(key, state, ok | {"blue_agent_0": 242})
    with pytest.raises(ValueError, match="observation must be one of"):
        CC4MultiAgentEnv(CFG, observation="pixels")
    # inside a jitted trainer an out-of-range value cannot raise: it executes Sleep and is flagged
    *_, info = jax.jit(marl.step)(key, state, ok | {"blue_agent_3": jnp.int32(500)})
    assert np.asarray(info["invalid_action"]).tolist() == [False, False, False, True, False]
