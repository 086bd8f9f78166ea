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
from acdzero_jax.envs.cc4.state import red_truth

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


def blind_observation(obs):
    """``obs`` with every alert taken away: this step's process / network event bits zeroed, their
    recency memory (``last_proc`` / ``last_net``) reset to -1 and the received messages zeroed.
    A defender that reads the network must score clearly worse on it (``cc4_eval --blind``)."""
    return obs.replace(proc_event=jnp.zeros_like(obs.proc_event), net_event=jnp.zeros_like(obs.net_event),
                       last_proc=jnp.full_like(obs.last_proc, -1), last_net=jnp.full_like(obs.last_net, -1),
                       messages=jnp.zeros_like(obs.messages))


def blinded(act: ActFn) -> ActFn:
    """``act`` fed :func:`blind_observation` at every step."""
    return lambda obs, key: act(blind_observation(obs), key)


def unanalysed_observation(obs):
    """``obs`` without what the agents' own Analyses returned: no ``cmd.sh`` / ``escalate.sh``
    found on any host (the File nodes). When each Analyse ran stays (that is the agent's own
    action). A defender that acts on its Analyses must score clearly worse on it
    (``cc4_eval --hide-analyse``)."""
    return obs.replace(found_cmd=jnp.zeros_like(obs.found_cmd), found_esc=jnp.zeros_like(obs.found_esc))


def unanalysed(act: ActFn) -> ActFn:
    """``act`` fed :func:`unanalysed_observation` at every step."""
    return lambda obs, key: act(unanalysed_observation(obs), key)


def run_episodes_chunked(env: CC4Env, act, seed: int, n_episodes: int, batch: int,
                         collect: Callable | None = None, log: Callable[[str], None] | None = print,
                         params: Any = None, runner: Callable | None = None, sees_truth: bool = False):
    """``run_episodes`` in chunks of ``batch`` parallel episodes (bounded memory), on the host.

    With ``params``, ``act(params, obs, key)`` takes them as an argument (one compilation for any
    parameters of the same shapes; pass the ``runner`` of :func:`episode_runner` to reuse it).
    Returns a list of per-chunk :class:`EpisodeResults` (numpy). Reproducible from ``seed``.
    """
    if runner is None:
        runner = episode_runner(env, act, collect, with_params=params is not None, sees_truth=sees_truth)
    call = (lambda k, n: runner(params, k, n)) if params is not None else runner
    return in_chunks(call, seed, n_episodes, batch, log)


def in_chunks(call: Callable, seed: int, n_episodes: int, batch: int, log: Callable[[str], None] | None = print):
    """``[jax.device_get(call(key, n)) ...]`` over chunks of at most ``batch`` of ``n_episodes``
    episodes, one key per chunk split from ``seed`` (the chunking of :func:`run_episodes_chunked`)."""
    import time

    chunks, done, t0 = [], 0, time.time()
    for k in jax.random.split(jax.random.key(seed), (n_episodes + batch - 1) // batch):
        n = min(batch, n_episodes - done)
        chunks.append(jax.device_get(call(k, n)))
        done += n
        if log:
            log(f"  [{done}/{n_episodes} episodes] {time.time() - t0:6.1f}s")
    return chunks


def episode_runner(env: CC4Env, act, collect: Callable | None = None, with_params: bool = False,
                   sees_truth: bool = False):
    """Jitted ``(key, n) -> EpisodeResults`` (or ``(params, key, n)`` with ``with_params``)."""
    if with_params:
        return jax.jit(lambda p, k, n: run_episodes(env, lambda o, kk: act(p, o, kk), k, n, collect=collect),
                       static_argnums=2)
    return jax.jit(lambda k, n: run_episodes(env, act, k, n, collect=collect, sees_truth=sees_truth),
                   static_argnums=1)


def run_episodes(env: CC4Env, act: ActFn, key: jax.Array, n_episodes: int,
                 collect: Callable | None = None, sees_truth: bool = False) -> EpisodeResults:
    """Play ``n_episodes`` episodes in parallel. Jit-compatible (``n_episodes`` static).

    ``sees_truth``: ``act(obs, truth, key)`` is also told where red really is
    (:class:`~acdzero_jax.envs.cc4.state.RedTruth` of the last step) -- the ceilings' runner only
    (``acdzero_jax.evaluation.ceiling_runner``); a defender never is."""
    T = env.config.episode_length
    decide = (lambda ts, k: act(ts.observation, red_truth(ts.extras), k)) if sees_truth else (
        lambda ts, k: act(ts.observation, k))

    def one(key):
        k_reset, k_run = jax.random.split(key)
        state, ts = env.reset(k_reset)

        def body(carry, k):
            state, ts, rb, eb, rc = carry
            k_act, k_env = jax.random.split(k)
            actions, messages = decide(ts, k_act)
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
    return EpisodeResults(rewards=rewards, score=episode_score(rewards, env.config.steps - 2), reward_breakdown=rb, event_breakdown=eb,
                          restore_cost=rc, collected=collected)


def play(env: CC4Env, act: ActFn, state, ts, keys: jax.Array):
    """Continue one episode from ``(state, ts)`` for ``len(keys)`` steps (one key per step, split
    into the policy's and the environment's halves, as :func:`run_episodes` does). Returns
    ``(state, ts, rewards float32[n])``; steps after the episode's end add reward 0. Jit- and
    vmap-compatible: calling it twice with the same ``keys`` and two policies gives paired
    rollouts with common random numbers."""
    def body(carry, k):
        state, ts, done = carry
        k_act, k_env = jax.random.split(k)
        actions, messages = act(ts.observation, k_act)
        state, ts = env.step(state, actions, messages, k_env)
        reward = jnp.where(done, 0.0, ts.reward)
        return (state, ts, done | ts.last()), reward

    (state, ts, _), rewards = jax.lax.scan(body, (state, ts, ts.last()), keys)
    return state, ts, rewards
