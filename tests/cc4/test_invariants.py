"""Invariants under long random play (seeded; both reference policies, several topologies)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4.policies import random as random_policy, random_unmasked

from .helpers import random_play

N_ENVS, T = 6, 499


def _fields(state, ts):
    red = state.red
    leaves = jax.tree.leaves(state)
    finite = jnp.array([jnp.isfinite(x).all() for x in leaves if jnp.issubdtype(x.dtype, jnp.floating)]).all()
    return ts.reward, red.sess_alive, red.sess_host, red.host_state, red.active, state.topo.host_exists, finite


def _play(policy, seed):
    return random_play(_fields, policy, seed, N_ENVS, T)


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
