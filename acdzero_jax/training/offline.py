"""The paper's extension (2): ACDZero's ``h``, ``g``, ``R`` and ``f`` learned offline, from the
trajectories of existing defenders, in the recipe's own networks and with its own loss.

The paper's conclusion proposes to learn "the graph-based dynamics model from offline trajectories
collected by existing systems, such as rule-based defenders or learned baselines". Here those
systems are **behaviours**: acting functions ``act(obs, key) -> (flat actions int32[5], messages)``
that see only blue's view -- the reference policies (``envs.cc4.policies``), each of them with
epsilon-exploration over the action classes (``actions.explore_classes``), and trained actors
(a checkpoint's distilled actor, bound to its parameters by the caller). The learner never acts:
the data do not depend on the model being trained, so this is learning from a fixed distribution of
defenders' trajectories, drawn fresh at the simulator's speed instead of read from a file (an
unbounded dataset of the same behaviours).

One update (:func:`update`, jitted whole):

1. **collect**: ``rollout_steps`` steps of ``n_envs`` environments acted by behaviour ``update mod B``
   (``lax.switch``: only that behaviour runs). Every behaviour sends the messages the deployed
   agents send (``ACDZeroAgents``' summary of blue's own view), so the model is trained on the
   observations it will see at deployment.
2. **targets**: the recipe's :func:`ppo.make_batch` on that rollout with ``lambda = 1`` and no
   critic along it: each decision's value target is the behaviour's discounted return to the
   rollout's end, bootstrapped there by the network's value; the unroll's reward targets are the
   decisions' option rewards, its value targets those returns at the agent's next ``K``
   decisions; the policy target is the behaviour's own action (one-hot: cloning the mixture), or
   with ``prior`` a reference policy's target distribution at every decision
   (``policies.TEACHER_TARGETS``: ``f``'s policy, the search's prior, is then that heuristic's,
   whichever behaviour acted), and the advantage is 0.
3. **optimise**: the recipe's :func:`ppo.optimise` (epochs x minibatches of optax steps, the loss
   ``vmap``-ped over the 5 agents). With advantage 0 its PPO term is exactly 0, so the loss is
   ``distill_coef`` x the cross-entropy to the behaviour's action (``f``'s policy: cloning) +
   ``value_coef`` x the value and the K-step reward / value unroll (``g``, ``R``, ``f``'s value),
   plus the recipe's red-presence loss when its config has it (a training label).

The result is an ordinary ACDZero run folder: its actor (``f``'s policy) and its search over the
learned ``g``/``R``/``f`` evaluate with every tool (``cc4_eval --search``, ``search_advantage``).
``experiments/studies/offline_model.py`` is the command.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from acdzero_jax.agent.networks import AgentNetworks
from acdzero_jax.config import TrainConfig
from acdzero_jax.envs.cc4 import CC4Env
from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4 import obs_graph as G
from acdzero_jax.envs.cc4.actions import explore_classes
from acdzero_jax.envs.cc4.policies import TEACHER_TARGETS
from acdzero_jax.training import ppo

ActFn = Callable[[Any, jax.Array], tuple[jax.Array, jax.Array]]


class Behaviour(NamedTuple):
    """One defender whose trajectories the model learns from."""

    name: str  # as the reports label it ("alert_triage", "alert_triage+eps0.3", "actor:RUN")
    act: ActFn  # act(obs, key) -> (flat actions int32[5], messages bool[5, 8]), blue's view only
    epsilon: float = 0.0  # probability that an agent's action is replaced by a random class's action


def with_exploration(b: Behaviour, epsilon: float) -> Behaviour:
    """``b`` with epsilon-exploration over the action classes (``actions.explore_classes``)."""
    if not 0.0 <= epsilon <= 1.0:
        raise ValueError(f"epsilon must lie in [0, 1], got {epsilon}")
    return b._replace(name=f"{b.name}+eps{epsilon:g}" if epsilon else b.name, epsilon=epsilon)


class OfflineTrainer(NamedTuple):
    config: TrainConfig  # the resolved config the model trains with (see :func:`offline_config`)
    behaviours: tuple[Behaviour, ...]
    networks: AgentNetworks
    init: Callable[[jax.Array], ppo.RunnerState]  # the recipe's training state (its environments, parameters, ...)
    update: Callable[[ppo.RunnerState], tuple[ppo.RunnerState, dict]]


def offline_config(cfg: TrainConfig) -> TrainConfig:
    """The recipe's config as the offline model trains it: Monte-Carlo value targets (``lambda`` 1),
    no entropy bonus, no teacher (the behaviours are the data), the true team reward (no shaping, so
    ``R`` learns the official reward), no warm-up ramp. Networks, unroll, gamma, reward scale,
    optimiser, batch and red-presence loss stay the recipe's."""
    cfg = cfg.resolved()
    if cfg.algo != "acdzero" or not cfg.uses_search:
        raise ValueError(f"the offline model is ACDZero's g/R/f for the search: algo 'acdzero' with search, got "
                         f"{cfg.algo!r} {cfg.ablate!r}")
    aux = dataclasses.replace(cfg.aux, teacher_coef=0.0, red_shaping=0.0)
    return dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, gae_lambda=1.0, ent_coef=0.0), aux=aux,
                               warmup=0.0).resolved()


def _rollout_step(s: ppo.Setup, behaviours: tuple[Behaviour, ...], prior: str | None, which, carry: ppo.RolloutCarry,
                  key):
    """One step of every environment acted by behaviour ``which`` (a traced int)."""
    k_act, k_explore, k_env = jax.random.split(key, 3)
    ts = carry.timestep
    obs = ts.observation
    E = obs.busy.shape[0]

    def acting(b: Behaviour):
        def run(obs, k_act, k_explore):
            keys = jax.random.split(k_act, E)
            actions, _ = jax.vmap(b.act)(obs, keys)
            if b.epsilon:
                actions = jax.vmap(lambda a, m, k: explore_classes(a, m, k, b.epsilon))(
                    actions, obs.action_mask, jax.random.split(k_explore, E))
            return actions.astype(jnp.int32)
        return run

    flat = jax.lax.switch(which, [acting(b) for b in behaviours], obs, k_act, k_explore)
    messages = s.agents.outgoing_messages(obs)
    _, valid, decision = s.agents.views(obs)
    action = G.flat_to_graph(flat)
    # a masked action executes Sleep in the simulator (actions.py), so it is recorded as the Sleep it
    # is; busy agents' submissions are discarded (Sleep, no decision point)
    ok = jnp.take_along_axis(valid, action[..., None], -1)[..., 0]
    action = jnp.where(decision & ok, action, G.SLEEP_ACTION)
    env_state, ts2 = s.vec.step(carry.env_state, G.graph_to_flat(action), messages, k_env)
    reward = jnp.broadcast_to(ts2.reward[..., None], ts2.reward.shape + (C.N_BLUE,))
    scored = obs.t < C.SCORED_STEPS
    ep_score = carry.ep_score + jnp.where(scored, ts2.reward, 0.0)
    done = ts2.last()
    zeros = jnp.zeros(decision.shape, jnp.float32)
    if prior is None:
        pi = jax.nn.one_hot(action, G.N_GRAPH_ACTIONS)
    else:  # [E, 5, A]: the prior's distribution for each agent
        pi = jnp.stack([ppo.teacher_target(obs, g, prior) for g in range(C.N_BLUE)], axis=1)
    pi = pi * decision[..., None]
    tr = ppo.Transition(obs=obs, action=action, decision=decision, valid=valid, logp=zeros, pi=pi, value=zeros,
                        reward=reward, done=done, deferred=jnp.zeros(decision.shape, bool), root_value=zeros,
                        search_differs=jnp.zeros(decision.shape, bool),
                        host_red=ts.extras.host_red_user | ts.extras.host_red_root)
    carry = carry._replace(env_state=env_state, timestep=ts2, ep_score=jnp.where(done, 0.0, ep_score),
                           score_sum=carry.score_sum + jnp.where(done, ep_score, 0.0).sum(),
                           n_done=carry.n_done + done.sum())
    return carry, tr


def update(s: ppo.Setup, behaviours: tuple[Behaviour, ...], prior: str | None, state: ppo.RunnerState):
    """One rollout of behaviour ``update mod B`` and the recipe's optimisation on it: ``(state', metrics)``."""
    cfg = s.cfg
    key, k_roll, k_opt = jax.random.split(state.key, 3)
    which = state.update % len(behaviours)
    carry = ppo.RolloutCarry(params=state.params, env_state=state.env_state, timestep=state.timestep,
                             ep_score=state.ep_score, score_sum=jnp.float32(0), n_done=jnp.int32(0),
                             act_search=jnp.bool_(False))
    carry, traj = jax.lax.scan(functools.partial(_rollout_step, s, behaviours, prior, which), carry,
                               jax.random.split(k_roll, cfg.rollout_steps))
    last_value = ppo.critic(s, state.params, carry.timestep.observation)
    batch = ppo.make_batch(cfg, traj, last_value, jnp.float32(1.0), jnp.float32(0.0))
    batch = batch._replace(advantage=jnp.zeros_like(batch.advantage))  # no PPO term: the learner never acted
    params, opt_state, metrics = ppo.optimise(s, state.params, state.opt_state, batch, k_opt)
    metrics.update(episodes=carry.n_done, score_sum=carry.score_sum, behaviour=which, decisions=traj.decision.sum())
    state = state.replace(params=params, opt_state=opt_state, env_state=carry.env_state, timestep=carry.timestep,
                          key=key, update=state.update + 1, env_steps=state.env_steps + cfg.rollout_steps * cfg.n_envs,
                          ep_score=carry.ep_score)
    return state, metrics


def make_offline_train(config: TrainConfig, behaviours: list[Behaviour] | tuple[Behaviour, ...],
                       networks: AgentNetworks | None = None, env: CC4Env | None = None,
                       prior: str | None = None) -> OfflineTrainer:
    """The offline model's trainer: ``config`` is the recipe's (made :func:`offline_config`),
    ``behaviours`` the defenders whose trajectories it learns from (taken in turn, one per update),
    ``prior`` the reference policy ``f``'s policy learns (None: the behaviours' own actions)."""
    if not behaviours:
        raise ValueError("the offline model needs at least one behaviour to learn from")
    if prior is not None and prior not in TEACHER_TARGETS:
        raise ValueError(f"prior {prior!r}: choose one of {sorted(TEACHER_TARGETS)} (or none: clone the behaviours)")
    behaviours = tuple(behaviours)
    s = ppo.make_setup(offline_config(config), networks, env)
    if s.nets.observation != "graph":
        raise ValueError("the offline model is the graph recipe's (h reads the graph observation)")

    return OfflineTrainer(config=s.cfg, behaviours=behaviours, networks=s.nets, init=functools.partial(ppo.init_runner, s),
                          update=functools.partial(update, s, behaviours, prior))
