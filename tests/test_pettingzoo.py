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
