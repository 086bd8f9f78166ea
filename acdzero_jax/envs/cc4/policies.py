"""Reference blue policies as pure functions ``policy(obs, mask, key) -> int32[5]``.

* ``sleep``: every agent Sleeps (its own Sleep index: 49 for agents 0-3, 145 for agent 4).
* ``random``: every agent draws uniformly among its *unmasked* indices every step, also while busy
  (such submissions are discarded, but a discarded Restore still costs -1), as spec §11's masked
  reference did.
* ``random_unmasked``: uniform over all ``[0, n_actions)`` indices of the agent, absent-slot ones
  included (they execute Sleep): the policy behind ``reference.json``'s "random" figures.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from acdzero_jax.envs.cc4 import actions as A
from acdzero_jax.envs.cc4.sampling import choose_uniform

_SLEEP = jnp.asarray(A.SLEEP_INDEX)
_N = jnp.asarray(A.N_ACTIONS)


def sleep(obs, mask, key):
    del obs, mask, key
    return _SLEEP


def random(obs, mask, key):
    del obs
    idx, _ = choose_uniform(mask, jax.random.uniform(key, mask.shape[:-1]))
    return idx


def random_unmasked(obs, mask, key):
    del obs, mask
    u = jax.random.uniform(key, (A.N_ACTIONS.shape[0],))
    return jnp.minimum((u * _N).astype(jnp.int32), _N - 1)


POLICIES = {"sleep": sleep, "random": random, "random_unmasked": random_unmasked}


def get_policy(name: str):
    if name not in POLICIES:
        raise ValueError(f"unknown reference policy {name!r}; choose one of {sorted(POLICIES)}")
    return POLICIES[name]
