"""Official scoring: 499 executed steps, the first 498 rewards count (spec §3.1)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acdzero_jax.envs.cc4 import CC4Env
from acdzero_jax.envs.cc4.policies import sleep
from acdzero_jax.envs.cc4.rollout import policy_from_reference, run_episodes
from acdzero_jax.envs.cc4.scoring import episode_score, scored_mask


def test_score_sums_first_498():
    r = jnp.arange(499, dtype=jnp.float32)
    assert float(episode_score(r)) == float(np.arange(498).sum())
    assert scored_mask(499).sum() == 498
    with pytest.raises(ValueError):
        episode_score(jnp.zeros(100))


def test_run_episodes_matches_scoring_helper():
    env = CC4Env()
    res = jax.jit(lambda k: run_episodes(env, policy_from_reference(sleep), k, 2))(jax.random.key(0))
    assert res.rewards.shape == (2, 499)
    np.testing.assert_allclose(res.score, np.asarray(res.rewards)[:, :498].sum(1), rtol=1e-6)
    # the breakdown covers all executed steps
    np.testing.assert_allclose(np.asarray(res.reward_breakdown).sum((1, 2, 3)) + np.asarray(res.restore_cost).sum(1),
                               np.asarray(res.rewards).sum(1), rtol=1e-5)
    assert (np.asarray(res.rewards) <= 0).all()
