"""Batched use of the CC4 environment: vmapped reset/step and an auto-reset wrapper.

Episodes of CC4 all have the same length (499 executed steps), so a batch of environments reset
together stays in lock-step. :class:`VecCC4` exploits that: its auto-reset runs the (relatively
expensive) topology sampling under a scalar ``lax.cond`` only on the steps where some environment
finished, instead of computing a reset for every environment at every step as a per-environment
``jnp.where`` auto-reset must under ``vmap``. Environments that finish at different steps are
still handled correctly (each is replaced by a fresh episode exactly when it ends).

Auto-reset convention (gymnax-style): on the step that ends an episode the returned state and
``timestep.observation`` belong to the *new* episode, while ``reward``, ``discount`` (0),
``step_type`` (LAST) and ``extras`` describe the final step of the old one.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from acdzero_jax.envs.cc4.env import CC4Env
from acdzero_jax.envs.cc4.state import CC4State, TimeStep


def _select(mask, a, b):
    """Per-environment select over pytrees with a leading batch axis."""
    return jax.tree.map(lambda x, y: jnp.where(mask.reshape((-1,) + (1,) * (x.ndim - 1)), x, y), a, b)


class VecCC4:
    """``n_envs`` CC4 environments stepped together, with auto-reset."""

    def __init__(self, env: CC4Env | None = None, n_envs: int = 1):
        if n_envs < 1:
            raise ValueError(f"VecCC4: n_envs must be >= 1, got {n_envs}")
        self.env = env or CC4Env()
        self.n_envs = n_envs

    def reset(self, key: jax.Array) -> tuple[CC4State, TimeStep]:
        return jax.vmap(self.env.reset)(jax.random.split(key, self.n_envs))

    def step(self, state: CC4State, actions, messages, key: jax.Array, auto_reset: bool = True):
        """``actions``: int32[n_envs, 5]; ``messages``: bool[n_envs, 5, 8]."""
        n = self.n_envs
        if actions.shape != (n, self.env.n_agents):
            raise ValueError(f"VecCC4.step: `actions` must have shape {(n, self.env.n_agents)}, got {actions.shape}")
        k_step, k_reset = jax.random.split(key)
        state, ts = jax.vmap(self.env.step)(state, actions, messages, jax.random.split(k_step, n))
        if not auto_reset:
            return state, ts
        done = ts.last()

        def do_reset(operand):
            state, ts = operand
            fresh_state, fresh_ts = self.reset(k_reset)
            state = _select(done, fresh_state, state)
            return state, ts.replace(observation=_select(done, fresh_ts.observation, ts.observation))

        return jax.lax.cond(done.any(), do_reset, lambda operand: operand, (state, ts))
