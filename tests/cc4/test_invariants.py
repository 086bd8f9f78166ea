"""Invariants under long random play (seeded; both reference policies, several topologies)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acdzero_jax.envs.cc4 import CC4Env, constants as C
from acdzero_jax.envs.cc4.policies import random as random_policy, random_unmasked

from .helpers import NO_MSG

N_ENVS, T = 6, 499


def _play(policy, seed):
    env = CC4Env()

    def one(key):
        k0, k1 = jax.random.split(key)
        state, ts = env.reset(k0)

        def body(carry, k):
            state, ts = carry
            ka, ks = jax.random.split(k)
            state, ts = env.step(state, policy(ts.observation, ts.observation.action_mask, ka), NO_MSG, ks)
            red = state.red
            obs = (ts.reward, red.sess_alive, red.sess_host, red.host_state, red.active,
                   state.topo.host_exists, jax.tree.leaves(state))
            return (state, ts), obs[:6] + (jnp.array([jnp.isfinite(x).all() for x in obs[6]
                                                      if jnp.issubdtype(x.dtype, jnp.floating)]).all(),)

        return jax.lax.scan(body, (state, ts), jax.random.split(k1, T))[1]

    return jax.device_get(jax.jit(jax.vmap(one))(jax.random.split(jax.random.key(seed), N_ENVS)))


@pytest.mark.parametrize("policy,seed", [(random_policy, 0), (random_unmasked, 1)])
def test_invariants_under_random_play(policy, seed):
    reward, alive, host, hstate, active, exists, finite = _play(policy, seed)
    assert finite.all()
    assert (reward <= 0).all()
    # red sessions only on existing, non-router hosts
    on = alive
    assert exists[np.arange(N_ENVS)[:, None, None, None], np.arange(T)[None, :, None, None], host][on].all()
    assert (C.HOST_K[host][on] >= 0).all()
    # red_agent_0 never loses its contractor-network foothold
    cn0 = (alive[:, :, 0] & (C.HOST_SUBNET[host[:, :, 0]] == C.CN)).any(-1)
    assert cn0.all() and active[:, :, 0].all()
    # an agent is active iff it holds a session
    np.testing.assert_array_equal(active, alive.any(-1))
    # F is permanent, and only foreign hosts are ever F
    f = hstate == C.H_F
    assert not (f[:, :-1] & ~f[:, 1:]).any()
    assert not (f & ~C.RED_LOCAL_FOREIGN[None, None]).any()
    # knowledge only about reachable slots
    assert not ((hstate > 0) & ~C.RED_LOCAL_VALID[None, None]).any()
    # sessions stay inside each agent's own zone
    sess_subnet = C.HOST_SUBNET[host]
    allowed = C.RED_ALLOWED[np.arange(6)[None, None, :, None], sess_subnet]
    assert allowed[on].all()
