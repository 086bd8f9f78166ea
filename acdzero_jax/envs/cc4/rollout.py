"""Vectorised episode runner for evaluation and calibration (official protocol, spec §3.1).

``run_episodes`` plays ``n`` full episodes in parallel (one fresh topology each), with a policy
``act(obs, key) -> (actions int32[5], messages bool[5, 8])`` that sees only the blue observation,
and returns per-episode results: the 499 per-step team rewards (score = first 498), the reward
and event breakdown by phase x type x zone over all executed steps (as ``reference.json``
reports it), and whatever an optional ``collect(timestep)`` function extracts per step.
"""
from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct

from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4.env import CC4Env
from acdzero_jax.envs.cc4.scoring import episode_score

ActFn = Callable[[Any, jax.Array], tuple[jax.Array, jax.Array]]


@struct.dataclass
class EpisodeResults:
    rewards: jax.Array  # float32[N, T]: per-step team reward, T = executed steps (499)
    score: jax.Array  # float32[N]: official score (sum of the first 498)
    reward_breakdown: jax.Array  # float32[N, 3 phases, 3 types (LWF, ASF, RIA), 9 zones]
    event_breakdown: jax.Array  # int32[N, 3, 3, 9]
    restore_cost: jax.Array  # float32[N, 3 phases]
    collected: Any = None  # stacked output of ``collect`` ([N, T, ...]) if given


def policy_from_reference(policy) -> ActFn:
    """Adapt a reference policy ``policy(obs, mask, key)`` to the ``act`` signature."""
    def act(obs, key):
        return policy(obs, obs.action_mask, key), jnp.zeros((C.N_BLUE, C.MESSAGE_BITS), bool)
    return act


def run_episodes_chunked(env: CC4Env, act: ActFn, seed: int, n_episodes: int, batch: int,
                         collect: Callable | None = None, log: Callable[[str], None] | None = print):
    """``run_episodes`` in chunks of ``batch`` parallel episodes (bounded memory), on the host.

    Returns a list of per-chunk :class:`EpisodeResults` (numpy). Reproducible from ``seed``.
    """
    import time

    runner = jax.jit(lambda k, n: run_episodes(env, act, k, n, collect=collect), static_argnums=1)
    chunks, done, t0 = [], 0, time.time()
    for k in jax.random.split(jax.random.key(seed), (n_episodes + batch - 1) // batch):
        n = min(batch, n_episodes - done)
        chunks.append(jax.device_get(runner(k, n)))
        done += n
        if log:
            log(f"  [{done}/{n_episodes} episodes] {time.time() - t0:6.1f}s")
    return chunks


def run_episodes(env: CC4Env, act: ActFn, key: jax.Array, n_episodes: int,
                 collect: Callable | None = None) -> EpisodeResults:
    """Play ``n_episodes`` episodes in parallel. Jit-compatible (``n_episodes`` static)."""
    T = env.config.episode_length

    def one(key):
        k_reset, k_run = jax.random.split(key)
        state, ts = env.reset(k_reset)

        def body(carry, k):
            state, ts, rb, eb, rc = carry
            k_act, k_env = jax.random.split(k)
            actions, messages = act(ts.observation, k_act)
            state, ts = env.step(state, actions, messages, k_env)
            info = ts.extras
            rb = rb.at[info.phase].add(info.reward_by_type)
            eb = eb.at[info.phase].add(info.events_by_type)
            rc = rc.at[info.phase].add(info.restore_cost)
            out = (ts.reward, collect(ts) if collect is not None else None)
            return (state, ts, rb, eb, rc), out

        init = (state, ts, jnp.zeros((3, 3, C.N_SUBNETS), jnp.float32), jnp.zeros((3, 3, C.N_SUBNETS), jnp.int32),
                jnp.zeros(3, jnp.float32))
        (_, _, rb, eb, rc), (rewards, collected) = jax.lax.scan(body, init, jax.random.split(k_run, T))
        return rewards, rb, eb, rc, collected

    rewards, rb, eb, rc, collected = jax.vmap(one)(jax.random.split(key, n_episodes))
    return EpisodeResults(rewards=rewards, score=episode_score(rewards), reward_breakdown=rb, event_breakdown=eb,
                          restore_cost=rc, collected=collected)
