"""The drop-in interfaces: a PettingZoo ParallelEnv in the original wrapper's conventions (API
test, spaces, masks, the official score) and the batched numpy interface."""
import numpy as np
import pytest

from acdzero_jax.envs.cc4 import actions as A
from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4.pettingzoo import AGENTS, HostVecEnv, parallel_env

needs_pettingzoo = pytest.mark.skipif(__import__("importlib").util.find_spec("pettingzoo") is None,
                                      reason="pettingzoo not installed (pip install 'acdzero-jax[interop]')")


def original_style_policy(obs: dict, infos: dict, rng) -> dict:
    """A policy as written for CybORG's EnterpriseMAE: a random valid action from each mask."""
    return {a: int(rng.choice(np.nonzero(np.asarray(infos[a]["action_mask"]))[0])) for a in obs}


@needs_pettingzoo
def test_parallel_api():
    from pettingzoo.test import parallel_api_test

    parallel_api_test(parallel_env(seed=0), num_cycles=600)


@needs_pettingzoo
@pytest.mark.parametrize("pad", [False, True])
def test_spaces_masks_and_the_official_score(pad):
    env = parallel_env(seed=1, pad_spaces=pad)
    obs, infos = env.reset(seed=4)
    assert env.agents == list(AGENTS)
    for i, a in enumerate(AGENTS):
        n_obs, n_act = (210, 242) if pad or i == 4 else (92, 82)
        assert env.observation_space(a).shape == (n_obs,) and env.action_space(a).n == n_act
        assert obs[a].shape == (n_obs,) and env.observation_space(a).contains(obs[a])
        assert infos[a]["action_mask"].shape == (n_act,) and infos[a]["action_mask"][A.SLEEP_INDEX[i]]
    rng, rewards, steps = np.random.default_rng(0), [], 0
    while env.agents:
        obs, r, term, trunc, infos = env.step(original_style_policy(obs, infos, rng),
                                              messages={a: rng.random(8) < 0.5 for a in AGENTS})
        rewards.append(r["blue_agent_0"])
        assert len(set(r.values())) == 1 and not any(term.values())
        steps += 1
    assert steps == C.EPISODE_STEPS - 1 and all(trunc.values())
    assert infos["blue_agent_3"]["episode_score"] == pytest.approx(sum(rewards[:C.SCORED_STEPS]))
    with pytest.raises(RuntimeError, match="reset"):
        env.step({a: 0 for a in AGENTS})
    with pytest.raises(ValueError, match="unknown red team 'apt'"):
        parallel_env(red="apt")


def test_host_vec_env_plays_the_chosen_red_team():
    env = HostVecEnv(2, seed=0, red="sleep")  # a sleeping red never Impacts nor Degrades
    env.reset()
    sleep = np.broadcast_to(np.asarray(A.SLEEP_INDEX), (2, C.N_BLUE))
    total = sum(float(np.abs(env.step(sleep)[1]).sum()) for _ in range(40))
    assert total == 0.0


@needs_pettingzoo
def test_the_same_seed_replays_the_same_episode():
    def play(seed):
        env = parallel_env()
        obs, infos = env.reset(seed=seed)
        rng, out = np.random.default_rng(7), []
        for _ in range(30):
            obs, r, *_ , infos = env.step(original_style_policy(obs, infos, rng))
            out.append((r["blue_agent_0"], obs["blue_agent_4"].copy()))
        return out

    a, b, c = play(11), play(11), play(12)
    assert all(x[0] == y[0] and np.array_equal(x[1], y[1]) for x, y in zip(a, b))
    assert any(x[0] != y[0] or not np.array_equal(x[1], y[1]) for x, y in zip(a, c))


def test_host_vec_env_auto_resets_and_reports_scores():
    env = HostVecEnv(n_envs=3, seed=0)
    obs, mask = env.reset()
    assert obs.shape == (3, 5, 210) and mask.shape == (3, 5, 242) and obs.dtype == np.int64
    sleep = np.tile(A.SLEEP_INDEX, (3, 1))
    for t in range(C.EPISODE_STEPS - 1):
        obs, reward, done, mask, info = env.step(sleep)
        assert reward.shape == (3,) and done.shape == (3,)
        if t < C.EPISODE_STEPS - 2:
            assert not done.any() and np.isnan(info["episode_score"]).all()
    assert done.all() and (info["episode_score"] < -1000).all()  # Sleep loses thousands
    with pytest.raises(ValueError, match="shape"):
        env.step(sleep[:2])


@needs_pettingzoo
def test_parallel_env_rejects_bad_actions_with_a_clear_error():
    env = parallel_env(seed=0)
    env.reset()
    actions = {a: int(A.SLEEP_INDEX[i]) for i, a in enumerate(AGENTS)}
    for bad, error, words in ((999, ValueError, ["blue_agent_0", "999", "0..81"]),
                              (-1, ValueError, ["blue_agent_0", "-1", "0..81"]),
                              (1.5, TypeError, ["blue_agent_0", "1.5", "integer"]),
                              ("Sleep", TypeError, ["blue_agent_0", "'Sleep'", "integer"]),
                              (True, TypeError, ["blue_agent_0", "True"])):
        with pytest.raises(error) as e:
            env.step({**actions, "blue_agent_0": bad})
        assert all(w in str(e.value) for w in words), str(e.value)
    with pytest.raises(TypeError, match="dict"):
        env.step([0, 0, 0, 0, 0])
    env.step({**actions, "blue_agent_4": np.int64(241)})  # numpy integers, the last index of agent 4


@needs_pettingzoo
def test_parallel_env_missing_agent_sleeps_and_masked_actions_execute_sleep():
    """A missing agent Sleeps and an in-range masked index executes Sleep, as in the original: both
    play exactly the episode that explicit Sleeps play."""
    def play(make_actions):
        env = parallel_env(seed=3)
        obs, infos = env.reset(seed=3)
        out = []
        for _ in range(25):
            obs, r, *_, infos = env.step(make_actions(infos))
            out.append((r["blue_agent_0"], obs["blue_agent_4"].copy()))
        return out

    sleep = lambda infos: {a: int(A.SLEEP_INDEX[i]) for i, a in enumerate(AGENTS)}  # noqa: E731

    def masked(infos):  # agent 0 submits a masked (absent-host) index, the others Sleep
        idx = np.nonzero(~np.asarray(infos["blue_agent_0"]["action_mask"], bool))[0]
        return {**sleep(infos), "blue_agent_0": int(idx[0])} if len(idx) else sleep(infos)

    ref = play(sleep)
    for other in (play(lambda infos: {a: v for a, v in sleep(infos).items() if a != "blue_agent_2"}), play(masked)):
        assert all(x[0] == y[0] and np.array_equal(x[1], y[1]) for x, y in zip(ref, other))


def test_host_vec_env_rejects_out_of_range_actions():
    env = HostVecEnv(n_envs=2, seed=0)
    env.reset()
    acts = np.tile(A.SLEEP_INDEX, (2, 1))
    for agent, value, top in ((0, 500, 81), (4, 500, 241), (1, -1, 81), (0, 82, 81)):
        bad = acts.copy()
        bad[1, agent] = value
        with pytest.raises(ValueError, match=rf"actions\[1, {agent}\] = {value} for blue_agent_{agent} .*0\.\.{top}"):
            env.step(bad)
    with pytest.raises(ValueError, match="integers"):
        env.step(acts.astype(float) + 0.5)
    env.step(acts)  # still usable after the errors
