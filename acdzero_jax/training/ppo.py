"""ACDZero training (paper §III.C) in the PureJaxRL style: ``make_train(config) -> Trainer``.

Read top to bottom: the named data (transitions, batches, carries; the config is ``config.TrainConfig``), then the steps of
one update in the order they run -- :func:`collect` (a ``lax.scan`` of :func:`rollout_step` over
``rollout_steps``, ``vmap`` over ``n_envs`` environments, the 5 agents deciding together), the
returns (:func:`semi_mdp_gae`, :func:`unroll_targets`, :func:`make_batch`), the loss
(:func:`loss`), and :func:`optimise` (``n_epochs`` x ``n_minibatches`` optax steps, the loss
``vmap``-ped over the 5 agents, whose parameters and optimiser states are stacked on a leading
axis). Each step is a module-level function of a :class:`Setup` (config, networks, agents,
environments, optimiser); :func:`make_train` binds them into a ``trainer.Trainer``, the type
DQN's trainer returns too (``training/dqn.py``; ``training.make_trainer`` picks by algo).

    L = L_PPO + distill_coef * KL(pi_mcts || pi_theta) + value_coef * L_value

* ``L_PPO``: clipped surrogate (eps 0.2) on the actor ``pi_theta`` (the root prior), with ratio
  ``pi_theta(a) / pi_theta_old(a)`` and semi-MDP GAE advantages (gamma 0.99, lambda 0.95). When
  searching, ``a`` is drawn from the search policy, not from ``pi_theta_old``: the ratio is still
  taken against the actor at collection time (a trust region around the current actor, as
  MCTS-guided PPO does) rather than against the search's visit distribution, whose collapsed
  probabilities (often ~0.9 on one action with 16 simulations) would clip nearly every sample.
* ``KL(pi_mcts || pi_theta)``: distillation of the search policy (visit counts, or the Gumbel
  policy) into the actor.
* ``L_value``: squared (Huber) errors of the critic at the root and, over a ``unroll_steps``-step
  latent unroll with the actions actually taken, of the value and reward heads (targets:
  lambda-returns and decision rewards).
* Training-only terms (``AuxConfig``, off by default): the red-presence loss, the teacher's KL (its
  targets collected with the rollout; told the truth with ``aux.teacher_truth``, ``training.privileged``) and
  the red-presence shaping of the reward.

Time-extended actions: an agent decides only when idle. Each decision is one transition of a
semi-MDP: its reward is the discounted sum of the team rewards until the agent's next decision,
``sum_j gamma^j r_{t+j}``, and it is discounted by ``gamma^k`` for the ``k`` steps it took
(episode ends cut it). GAE runs over each agent's decision points
(``A_t = delta_t + gamma^k lambda A_{t+k}``); busy steps carry no loss. All rewards and values are
in scaled units (``reward_scale`` x the team reward).

Options measured and rejected (their results stay in RESULTS.md and results/JOURNAL.md) were
removed on 2026-12-20: per-zone credit (``team_credit``; back as ``AuxConfig.team_credit`` for a lever near the teacher), acting with the actor only
(``act_with``), search-bootstrapped value targets (``value_target``), the latent consistency loss
(``consistency_coef``) and the red-presence loss on the unroll (``red_probe_unroll``; back as
``AuxConfig.red_probe_unroll`` for issue 59).
``config.from_dict`` still reads the configs of runs that used them, for evaluation.
"""
from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from acdzero_jax.agent.agents import ACDZeroAgents, capacity_count, decisions_first, map_agents, split_agents
from acdzero_jax.agent.networks import AgentNetworks, make_networks
from acdzero_jax.agent.search import masked_logits
from acdzero_jax.config import ABLATIONS, ALGOS, AuxConfig, TrainConfig  # noqa: F401 (ALGOS, ABLATIONS re-exported)
from acdzero_jax.envs.cc4 import CC4Config, CC4Env
from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4 import obs_graph as G
from acdzero_jax.envs.cc4.obs_flat import flat_observation
from acdzero_jax.envs.cc4.policies import TEACHER_TARGETS
from acdzero_jax.envs.cc4.state import BlueObservation, RedTruth, red_truth
from acdzero_jax.envs.cc4.wrappers import VecCC4
from acdzero_jax.training.privileged import truth_features, truth_teacher_target
from acdzero_jax.training.trainer import Trainer, scan_updates



# ---------------------------------------------------------------------------------------------
# Named data
# ---------------------------------------------------------------------------------------------
class Transition(NamedTuple):
    """One step of ``n_envs`` environments, as :func:`rollout_step` records it."""

    obs: BlueObservation  # [E]
    action: jax.Array  # int32[E, 5] graph action
    decision: jax.Array  # bool[E, 5]
    valid: jax.Array  # bool[E, 5, A]
    logp: jax.Array  # f32[E, 5]: log pi_theta_old(action) at collection time
    pi: jax.Array  # f32[E, 5, A]: search policy
    value: jax.Array  # f32[E, 5]
    reward: jax.Array  # f32[E, 5]: each agent's credited reward (raw units; AuxConfig.team_credit, plus the shaping, red_shaping)
    done: jax.Array  # bool[E]: episode ended at this step
    deferred: jax.Array  # bool[E, 5]: idle but beyond the search capacity (waited a step)
    root_value: jax.Array  # f32[E, 5]: the search's root value (diagnostics)
    search_differs: jax.Array  # bool[E, 5]: the search chose another action than the actor's argmax
    host_red: jax.Array  # bool[E, H]: true state at the observation's step (training targets only)
    teacher: jax.Array | None = None  # f32[E, 5, A]: the teacher's target (AuxConfig.teacher_coef; None without)
    truth: jax.Array | None = None  # f32[E, 5, F]: the asymmetric critic's truth (AuxConfig.truth_critic; None without)


class Batch(NamedTuple):
    """What :func:`collect` hands to :func:`optimise` (and a minibatch of it to :func:`loss`), agent-major.

    ``obs`` is shared by the agents (``[T, E]`` from ``collect``, ``[M]`` in a minibatch) or, after
    each agent's own samples were gathered, per agent (``[5, M]``). The per-agent fields carry a
    leading agent axis (``[5, T, E, ...]`` / ``[5, M, ...]``; the loss sees one agent's, without it),
    the unroll fields ``[5, K, T, E]`` / ``[5, K, M]``.
    """

    obs: BlueObservation
    action: jax.Array  # int32: graph action taken
    decision: jax.Array  # bool: the agent decided at this step (busy steps weigh 0 in every loss)
    valid: jax.Array  # bool[..., A]: action mask
    logp: jax.Array  # f32: log pi_theta_old(action) at collection time
    pi: jax.Array  # f32[..., A]: search policy (distillation target)
    advantage: jax.Array  # f32: normalised semi-MDP GAE advantage
    target: jax.Array  # f32: value target (lambda-return)
    red_label: jax.Array  # bool[..., 48]: each host node holds red (true state; aux.red_probe_coef only)
    sample_id: jax.Array  # int32: the sample's index ``t * E + e`` in its rollout (finds chain decisions)
    unroll_action: jax.Array  # int32[K, ...]: action of chain decision k
    unroll_reward: jax.Array  # f32[K, ...]: its reward target
    unroll_value: jax.Array  # f32[K, ...]: value target of chain decision k + 1
    unroll_valid: jax.Array  # bool[K, ...]: chain decision k + 1 exists
    unroll_next: jax.Array  # int32[K, ...]: ``sample_id`` of chain decision k + 1 (none: >= T * E)
    distill_scale: jax.Array  # f32[]: warm-up ramp of the distillation weight
    teacher_scale: jax.Array  # f32[]: annealed weight of the teacher term (1 -> floor; AuxConfig.teacher_anneal)
    teacher: jax.Array | None = None  # f32[..., A]: the teacher's target at the sample (None without a teacher)
    truth: jax.Array | None = None  # f32[..., F]: the asymmetric critic's truth at the sample (None without one)


PER_AGENT_FIELDS = ("action", "decision", "valid", "logp", "pi", "advantage", "target", "red_label", "sample_id",
                    "teacher", "truth")
UNROLL_FIELDS = ("unroll_action", "unroll_reward", "unroll_value", "unroll_valid", "unroll_next")


def map_batch(b: Batch, obs=None, per_agent=None, unroll=None) -> Batch:
    """``b`` with ``obs`` (applied to every observation leaf), ``per_agent`` and ``unroll`` (applied
    to those fields) mapped; ``None`` leaves a group unchanged. The scales are never mapped."""
    rep = {}
    if obs is not None:
        rep["obs"] = jax.tree.map(obs, b.obs)
    for names, fn in ((PER_AGENT_FIELDS, per_agent), (UNROLL_FIELDS, unroll)):
        if fn is not None:
            rep.update({f: fn(getattr(b, f)) for f in names if getattr(b, f) is not None})
    return b._replace(**rep)


def batch_axes(shared_obs: bool) -> Batch:
    """``vmap`` axes of a per-agent :class:`Batch` (observations shared by the agents or their own)."""
    return Batch(obs=None if shared_obs else 0, **{f: 0 for f in PER_AGENT_FIELDS + UNROLL_FIELDS},
                 distill_scale=None, teacher_scale=None)


@struct.dataclass
class RunnerState:
    params: Any  # stacked over 5 agents
    opt_state: Any
    env_state: Any
    timestep: Any
    key: jax.Array
    update: jax.Array  # int32[]
    env_steps: jax.Array  # int32[]
    ep_score: jax.Array  # f32[E]: running official score of the current episodes


class RolloutCarry(NamedTuple):
    """The carry of :func:`rollout_step` over a rollout."""

    params: Any
    env_state: Any
    timestep: Any
    ep_score: jax.Array  # f32[E]: running official score of the current episodes
    score_sum: jax.Array  # f32[]: scores of the episodes finished in this rollout
    n_done: jax.Array  # int32[]: their number
    act_search: jax.Array  # bool[]: act with the search (past the warm-up)


class Returns(NamedTuple):
    """:func:`semi_mdp_gae`'s output, each ``[T, E, 5]``."""

    advantage: jax.Array  # f32: zero off decision points
    target: jax.Array  # f32: lambda-return (advantage + value)
    option_reward: jax.Array  # f32: at a decision, the discounted reward until the agent's next one
    next_decision: jax.Array  # int32: the time index of that next decision (T: outside the rollout or episode)


class Unroll(NamedTuple):
    """The chains of :func:`unroll_targets`, each ``[K, T, E, 5]``."""

    action: jax.Array  # int32: the action taken at chain decision k
    reward: jax.Array  # f32: its reward target (the option reward)
    value: jax.Array  # f32: the value target at chain decision k + 1
    valid: jax.Array  # bool: chain decision k + 1 exists (inside the rollout and the episode)
    next_t: jax.Array  # int32: the time index of chain decision k + 1 (``T`` if none)


class Setup(NamedTuple):
    """What every step below reads: the resolved config, the networks, the agents acting with them,
    the vectorised environments and the optimiser (static: closed over, never traced)."""

    cfg: TrainConfig
    nets: AgentNetworks
    agents: ACDZeroAgents
    vec: VecCC4
    tx: optax.GradientTransformation


# ---------------------------------------------------------------------------------------------
# Rewards (training signals only; the official score is always the team's)
# ---------------------------------------------------------------------------------------------
_HOST_AGENT = jnp.asarray(C.HOST_BLUE[:, None] == np.arange(C.N_BLUE)[None, :], jnp.float32)  # [H, 5]
_BLUE_ZONE = jnp.asarray(C.BLUE_ZONE, jnp.float32)  # [5, 9]


def zone_reward(info) -> jax.Array:
    """Each blue agent's share of the team reward ([..., 5] from a ``StepInfo`` with leading dims):
    the green-failure and Impact penalties charged to its own subnets plus its own Restore cost.
    The undefended subnets' penalties (contractor network, internet) go to no agent."""
    by_subnet = info.reward_by_type.sum(-2)  # [..., 9]
    return by_subnet @ _BLUE_ZONE.T + info.restore_cost_by_agent


def credited_reward(team, info, team_credit: float) -> jax.Array:
    """``team_credit * team + (1 - team_credit) * zone_reward`` ([..., 5]; ``team`` [...]; ``AuxConfig.team_credit``)."""
    team = jnp.broadcast_to(team[..., None], team.shape + (C.N_BLUE,))
    if team_credit == 1.0:
        return team
    return team_credit * team + (1.0 - team_credit) * zone_reward(info)


def red_potential(ts) -> jax.Array:
    """Each agent's shaping potential (before the ``red_shaping`` weight) after the step that
    produced timestep ``ts``: minus the count of its hosts holding red, plus those holding root
    red, plus those with a degraded service ([..., 5]; a host can count 3 times); 0 after an
    episode's last step (terminal) and at a reset."""
    info = ts.extras
    red = ((info.host_red_user | info.host_red_root).astype(jnp.float32) + info.host_red_root.astype(jnp.float32)
           + info.host_degraded.astype(jnp.float32))
    return jnp.where(ts.last()[..., None], 0.0, -(red @ _HOST_AGENT))


def explained_variance(pred, target, w):
    """1 - Var[target - pred] / Var[target] over the samples weighted by ``w`` (decision points)."""
    n = jnp.maximum(w.sum(), 1.0)
    var = lambda x: ((x - (x * w).sum() / n) ** 2 * w).sum() / n  # noqa: E731
    return 1.0 - var(target - pred) / jnp.maximum(var(target), 1e-8)


# ---------------------------------------------------------------------------------------------
# 1. Collect: a rollout of the agents in the environments
# ---------------------------------------------------------------------------------------------
def rollout_step(s: Setup, carry: RolloutCarry, key) -> tuple[RolloutCarry, Transition]:
    """One step of every environment: the agents decide (searching if the run does), the
    environments step, the episode scores accumulate."""
    cfg = s.cfg
    k_act, k_env = jax.random.split(key)
    ts = carry.timestep
    obs = ts.observation
    d = s.agents.decide(carry.params, obs, k_act, search=cfg.uses_search, train=True, act_with_search=carry.act_search)
    env_state, ts2 = s.vec.step(carry.env_state, d.flat_actions, d.messages, k_env)
    reward = credited_reward(ts2.reward, ts2.extras, cfg.aux.team_credit)
    if cfg.aux.red_shaping:  # ts: the previous step's timestep (its potential is 0 after a reset)
        reward = reward + cfg.aux.red_shaping * (cfg.gamma * red_potential(ts2) - red_potential(ts))
    scored = obs.t < C.SCORED_STEPS
    ep_score = carry.ep_score + jnp.where(scored, ts2.reward, 0.0)
    done = ts2.last()
    score_sum, n_done = carry.score_sum + jnp.where(done, ep_score, 0.0).sum(), carry.n_done + done.sum()
    tr = Transition(obs=obs, action=d.action, decision=d.decision, valid=d.valid, logp=d.behaviour_logp,
                    pi=d.search_policy, value=d.value, reward=reward, done=done, deferred=d.deferred,
                    root_value=d.root_value, search_differs=d.search_differs,
                    host_red=ts.extras.host_red_user | ts.extras.host_red_root,
                    teacher=teacher_targets(cfg.aux, obs, red_truth(ts.extras)) if cfg.aux.teacher_coef else None,
                    truth=truth_features(ts.extras) if cfg.aux.truth_critic else None)
    carry = carry._replace(env_state=env_state, timestep=ts2, ep_score=jnp.where(done, 0.0, ep_score),
                           score_sum=score_sum, n_done=n_done)
    return carry, tr


def critic(s: Setup, params, obs, truth=None) -> jax.Array:
    """The critic's values ``[E, 5]`` of observations ``[E]`` (the rollout's bootstrap); with
    ``truth`` f32[E, 5, F] (``AuxConfig.truth_critic``) the asymmetric critic's."""
    views, _, _ = s.agents.views(obs)
    per_agent = lambda x: jnp.swapaxes(x, 0, 1)  # noqa: E731

    def one(p, v, *tr):
        root = jax.vmap(s.nets.represent, in_axes=(None, 0))(p, v)
        if tr:
            return jax.vmap(s.nets.truth_value, in_axes=(None, 0, 0))(p, root.latent, tr[0])
        return jax.vmap(s.nets.predict, in_axes=(None, 0, 0))(p, root.latent, root.keys)[1]

    args = () if truth is None else (per_agent(truth),)
    return map_agents(s.nets, one, params, jax.tree.map(per_agent, views), *args).T


def warmup_ramp(cfg: TrainConfig, update) -> jax.Array:
    """The distillation weight's warm-up ramp (0 -> 1 over ``warmup`` of the updates; 1 without)."""
    if cfg.warmup <= 0:
        return jnp.float32(1.0)
    return jnp.minimum(1.0, update.astype(jnp.float32) / max(1, int(cfg.warmup * cfg.n_updates)))


def teacher_scale(cfg: TrainConfig, update) -> jax.Array:
    """The teacher term's weight (1 -> ``aux.teacher_floor`` over ``aux.teacher_anneal`` of the
    updates, then the floor)."""
    frac = update.astype(jnp.float32) / max(1.0, cfg.aux.teacher_anneal * cfg.n_updates)
    return jnp.maximum(cfg.aux.teacher_floor, 1.0 - frac)


def search_full_frac(s: Setup, decision) -> jax.Array:
    """Fraction of steps (``decision`` [T, E, 5]) that searched every environment because some
    agent had more decisions than the search capacity (``capacity.search_overflow="full"``)."""
    cfg, E = s.cfg, s.cfg.n_envs
    m = s.agents.search_batch(E)
    if not cfg.uses_search or m >= E or cfg.capacity.search_overflow != "full":
        return jnp.float32(0)
    return (decision.sum(1) > m).any(-1).mean()


def collect(s: Setup, runner: RunnerState):
    """Rollout + returns: ``(runner', batch, stats)``; ``batch`` feeds :func:`optimise`."""
    cfg, T, E = s.cfg, s.cfg.rollout_steps, s.cfg.n_envs
    key, k_roll = jax.random.split(runner.key)
    ramp = warmup_ramp(cfg, runner.update)
    carry = RolloutCarry(params=runner.params, env_state=runner.env_state, timestep=runner.timestep,
                         ep_score=runner.ep_score, score_sum=jnp.float32(0), n_done=jnp.int32(0),
                         act_search=ramp >= 1.0)
    carry, traj = jax.lax.scan(functools.partial(rollout_step, s), carry, jax.random.split(k_roll, T))
    actor_value = traj.value
    if cfg.aux.truth_critic:  # the asymmetric critic's values at every step, and its bootstrap
        flat = lambda x: x.reshape((T * E,) + x.shape[2:])  # noqa: E731
        values = critic(s, carry.params, jax.tree.map(flat, traj.obs), flat(traj.truth)).reshape(T, E, C.N_BLUE)
        traj = traj._replace(value=values)
        last_value = critic(s, carry.params, carry.timestep.observation, truth_features(carry.timestep.extras))
    else:
        last_value = critic(s, carry.params, carry.timestep.observation)
    batch = make_batch(cfg, traj, last_value, ramp, teacher_scale(cfg, runner.update))
    w = traj.decision.astype(jnp.float32)
    tgt = jnp.moveaxis(batch.target, 0, 2)  # [T, E, 5]
    stats = {"episodes": carry.n_done, "score_sum": carry.score_sum, "decisions": traj.decision.sum(),
             "decision_frac": w.mean(), "deferred_frac": traj.deferred.mean(),
             "search_full_frac": search_full_frac(s, traj.decision),
             "value_ev": explained_variance(actor_value, tgt, w),  # f's value (the actor's critic)
             # the search's diagnostics: its root value against the same lambda-returns, and how
             # often it overrules the actor's most likely action
             "root_value_ev": explained_variance(traj.root_value, tgt, w),
             "search_differs_frac": (traj.search_differs * w).sum() / jnp.maximum(w.sum(), 1),
             "mean_reward": traj.reward.mean(),  # per agent-step
             "value_mean": (actor_value * w).sum() / jnp.maximum(w.sum(), 1)}
    if cfg.aux.truth_critic:
        stats["truth_value_ev"] = explained_variance(traj.value, tgt, w)
    runner = runner.replace(env_state=carry.env_state, timestep=carry.timestep, key=key,
                            env_steps=runner.env_steps + T * E, ep_score=carry.ep_score)
    return runner, batch, stats


# ---------------------------------------------------------------------------------------------
# 2. Returns over decision points
# ---------------------------------------------------------------------------------------------
class GAECarry(NamedTuple):
    """The carry of :func:`semi_mdp_gae`'s reverse scan, per environment and agent."""

    g: jax.Array  # option reward accumulated back to the next decision
    gam: jax.Array  # its discount gamma^k to the next decision (0 across an episode's end)
    next_value: jax.Array  # value at the next decision
    next_adv: jax.Array  # advantage at the next decision
    next_idx: jax.Array  # time index of the next decision (T: none)
    dec_next: jax.Array  # the following step is a decision point
    v_next: jax.Array  # the following step's value
    a_next: jax.Array  # the following step's advantage


def semi_mdp_gae(reward, done, decision, value, last_value, gamma, lam) -> Returns:
    """Per-agent semi-MDP GAE over decision points.

    ``reward`` [T, E] or per agent [T, E, 5] (scaled), ``done`` [T, E], ``decision`` / ``value`` [T, E, 5],
    ``last_value`` [E, 5]. At a decision ``t``, ``option_reward`` is the discounted reward until the
    agent's next decision (``G_t``) and ``next_decision`` the index of that decision (``T`` if
    outside the rollout or after the episode's end).
    """
    T = reward.shape[0]
    r = jnp.broadcast_to(reward[..., None] if reward.ndim == 2 else reward, decision.shape)
    d = jnp.broadcast_to(done[..., None], decision.shape)

    def step(c: GAECarry, x):
        r_t, d_t, dec_t, v_t, t = x
        alive = ~d_t
        g = r_t + gamma * jnp.where(alive & ~c.dec_next, c.g, 0.0)
        gam = gamma * jnp.where(alive, jnp.where(c.dec_next, 1.0, c.gam), 0.0)
        nv = jnp.where(c.dec_next, c.v_next, c.next_value)
        na = jnp.where(c.dec_next, c.a_next, c.next_adv)
        nidx = jnp.where(alive, jnp.where(c.dec_next, t + 1, c.next_idx), T)
        adv = g + gam * nv - v_t + lam * gam * na
        adv = jnp.where(dec_t, adv, 0.0)
        return GAECarry(g, gam, nv, na, nidx, dec_t, v_t, adv), (adv, g, nidx)

    zero = jnp.zeros_like(last_value)
    init = GAECarry(g=zero, gam=jnp.ones_like(last_value), next_value=last_value, next_adv=zero,
                    next_idx=jnp.full(last_value.shape, T, jnp.int32), dec_next=jnp.ones(last_value.shape, bool),
                    v_next=last_value, a_next=zero)
    _, (adv, g, nidx) = jax.lax.scan(step, init, (r, d, decision, value, jnp.arange(T)), reverse=True)
    return Returns(adv, adv + value, g, nidx)


def unroll_targets(action, option_reward, target, next_decision, decision, k_steps) -> Unroll:
    """Chains of the next ``k_steps`` decisions for the latent unroll ([T, E, 5] inputs): chain
    decision 0 is the sample's own (if it is a decision point), decision k + 1 the agent's next
    decision after decision k (``next_decision``)."""
    T = action.shape[0]
    e_idx = jnp.arange(action.shape[1])[None, :, None]
    a_idx = jnp.arange(action.shape[2])[None, None, :]

    def take(x, idx):
        return x[jnp.minimum(idx, T - 1), e_idx, a_idx]

    if not k_steps:
        z = jnp.zeros((0,) + action.shape)
        return Unroll(z.astype(jnp.int32), z, z, z.astype(bool), z.astype(jnp.int32))
    idx = jnp.broadcast_to(jnp.arange(T)[:, None, None], action.shape)
    ok = decision
    out = []
    for _ in range(k_steps):
        nxt = take(next_decision, idx)
        ok = ok & (nxt < T)
        out.append(Unroll(take(action, idx), take(option_reward, idx), take(target, nxt), ok, jnp.where(ok, nxt, T)))
        idx = nxt
    return jax.tree.map(lambda *xs: jnp.stack(xs), *out)


def make_batch(cfg: TrainConfig, traj: Transition, last_value, distill_scale, teacher_scale) -> Batch:
    """The rollout's :class:`Batch`: advantages (normalised per agent over its decisions), value
    targets and the unroll chains, agent-major."""
    T, E = cfg.rollout_steps, cfg.n_envs
    ret = semi_mdp_gae(traj.reward * cfg.reward_scale, traj.done, traj.decision, traj.value, last_value,
                       cfg.gamma, cfg.ppo.gae_lambda)
    chain = unroll_targets(traj.action, ret.option_reward, ret.target, ret.next_decision, traj.decision,
                           cfg.unroll_steps)
    sid = lambda t: t * E + jnp.arange(E)[:, None]  # noqa: E731  sample ids t * E + e ([..., E, 5])
    t_now = jnp.broadcast_to(jnp.arange(T)[:, None, None], traj.decision.shape)
    dec = traj.decision
    w = dec.astype(jnp.float32)
    cnt = jnp.maximum(w.sum((0, 1)), 1.0)
    mean = (ret.advantage * w).sum((0, 1)) / cnt
    std = jnp.sqrt((((ret.advantage - mean) ** 2) * w).sum((0, 1)) / cnt) + 1e-8
    adv_n = jnp.where(dec, (ret.advantage - mean) / std, 0.0)
    pa = lambda x: jnp.moveaxis(x, 2, 0)  # noqa: E731  [T, E, 5, ...] -> [5, T, E, ...]
    pk = lambda x: jnp.moveaxis(x, 3, 0)  # noqa: E731  [K, T, E, 5] -> [5, K, T, E]
    return Batch(obs=traj.obs, action=pa(traj.action), decision=pa(dec), valid=pa(traj.valid),
                 logp=pa(traj.logp), pi=pa(traj.pi), advantage=pa(adv_n), target=pa(ret.target),
                 red_label=pa(red_labels(traj.host_red)), sample_id=pa(sid(t_now)),
                 unroll_action=pk(chain.action), unroll_reward=pk(chain.reward), unroll_value=pk(chain.value),
                 unroll_valid=pk(chain.valid), unroll_next=pk(sid(chain.next_t)),
                 distill_scale=distill_scale, teacher_scale=teacher_scale,
                 teacher=None if traj.teacher is None else pa(traj.teacher),
                 truth=None if traj.truth is None else pa(traj.truth))


# ---------------------------------------------------------------------------------------------
# 3. The loss (per agent; ``w`` weights decision points)
# ---------------------------------------------------------------------------------------------
def ppo_clip_loss(logp, logp_old, adv, w, eps):
    """Clipped surrogate, averaged over decisions: -E[min(r A, clip(r, 1-eps, 1+eps) A)].

    Where ``A >= 0`` the ratio's exponent is capped at 1 (r <= e): above ``1 + eps`` the clip holds
    the term at ``(1 + eps) A`` with zero gradient anyway, so value and gradient are bit for bit
    those of the plain form wherever it is finite, but a ratio that would overflow (a searched
    action the actor held at e^-2000 and has since raised) no longer turns the gradient into
    ``0 * inf = NaN`` (tests/agent/test_train.py)."""
    d = logp - logp_old
    # where A < 0 the exponent stays whole: an overflow there is the objective's own
    ratio = jnp.exp(jnp.where(adv >= 0, jnp.minimum(d, 1.0), d))
    pg = -jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - eps, 1 + eps) * adv)
    return (pg * w).sum() / jnp.maximum(w.sum(), 1.0)


def distill_kl(pi, logp_all, w):
    """KL(pi || exp(logp_all)) per decision, averaged (terms with pi = 0 vanish)."""
    kl = jnp.where(pi > 0, pi * (jnp.log(jnp.maximum(pi, 1e-30)) - logp_all), 0.0).sum(-1)
    return (kl * w).sum() / jnp.maximum(w.sum(), 1.0)


_AGENT_SLOTS = jnp.asarray(np.maximum(G.AGENT_SLOTS, 0))  # [5, 48] host slot of each host node
_SLOT_VALID = jnp.asarray(G.AGENT_SLOTS >= 0)


def host_nodes(obs, agent):
    """bool[..., 48]: the agent's host nodes that exist (``obs``: observations ``[...]``)."""
    return obs.host_exists[..., _AGENT_SLOTS[agent]] & _SLOT_VALID[agent]


def red_labels(host_red):
    """bool[..., 5, 48] from the true state ``host_red`` bool[..., H]: each agent's host nodes holding red."""
    return host_red[..., _AGENT_SLOTS] & _SLOT_VALID


def lookup_samples(sample_id, next_id, x):
    """The rows of ``x`` at each sample's chain decision k + 1, found in the minibatch by id.

    ``sample_id`` int32[M] (unique), ``next_id`` int32[M] (the id wanted by each sample), ``x``
    [M, ...] (float or bool). Returns ``(found bool[M], rows [M, ...])``: float rows under
    ``stop_gradient`` (targets), zeros / False where not found.
    """
    match = next_id[:, None] == sample_id[None, :]  # [M, M]: at most one True per row
    flat = x.reshape(x.shape[0], -1)
    rows = (match.astype(jnp.float32) @ flat.astype(jnp.float32)).reshape(x.shape)
    rows = rows > 0.5 if x.dtype == jnp.bool_ else jax.lax.stop_gradient(rows.astype(x.dtype))
    return match.any(1), rows


def red_probe_loss(logits, label, exists, w):
    """Binary cross-entropy of per-host logits ``[M, 48]`` against ``label``, averaged over the existing
    host nodes of the decision points (``w`` [M]); also returns the accuracy of ``logit > 0``."""
    y = label.astype(jnp.float32)
    bce = optax.sigmoid_binary_cross_entropy(logits, y)
    m = exists.astype(jnp.float32) * w[:, None]
    denom = jnp.maximum(m.sum(), 1.0)
    return (bce * m).sum() / denom, (((logits > 0) == label) * m).sum() / denom


_GRAPH_TO_FLAT = jnp.asarray(np.maximum(G.GRAPH_TO_FLAT, 0))
_GRAPH_HAS_FLAT = jnp.asarray(G.GRAPH_TO_FLAT >= 0)


def graph_targets(flat) -> jax.Array:
    """f32[..., 5, 242]: distributions over each agent's flat actions ``[..., 5, A_flat]`` in the graph
    action layout."""
    idx = jnp.broadcast_to(_GRAPH_TO_FLAT, flat.shape[:-1] + _GRAPH_TO_FLAT.shape[-1:])
    return jnp.where(_GRAPH_HAS_FLAT, jnp.take_along_axis(flat, idx, -1), 0.0)


def teacher_target(obs, agent, teacher: str = "analyse_oldest_restore"):
    """f32[M, 242]: the target distribution of ``teacher`` (``policies.TEACHER_TARGETS``) for
    ``agent`` on observations ``[M]``, in the graph action layout (``AuxConfig.teacher``)."""
    target = TEACHER_TARGETS[teacher]
    return jax.vmap(lambda o: graph_targets(target(o, o.action_mask))[agent])(obs)


def teacher_targets(aux: AuxConfig, obs, truth: RedTruth) -> jax.Array:
    """f32[E, 5, 242]: the teacher's targets on one step's observations ``[E]`` (collected with the
    rollout): ``aux.teacher``'s, or, with ``aux.teacher_truth``, the teacher told ``truth`` [E]
    (``training.privileged.truth_teacher_target``; the truth shapes the target only)."""
    target = TEACHER_TARGETS[aux.teacher]

    def one(o, tr):
        flat = target(o, o.action_mask)
        if aux.teacher_truth:
            flat = truth_teacher_target(o, tr, o.action_mask, flat, aux.teacher_truth)
        return graph_targets(flat)

    return jax.vmap(one)(obs, truth)


def agent_view(nets: AgentNetworks, obs, agent, compact: bool = False):
    """One agent's network input from a BlueObservation: its graph (compact for the one-subnet
    agents when ``compact``) or its flat vector."""
    if nets.observation == "graph":
        graph = G.agent_graph(obs, agent, nets.obs_version)
        return G.compact_graph(graph) if compact else graph
    return flat_observation(obs)[agent].astype(jnp.float32)


def loss(s: Setup, compact: bool, params, agent, mb: Batch):
    """``(loss, info)`` of one agent on a minibatch of its samples (vmapped over agents by
    :func:`agent_grads`): observations ``[M]``, per-agent fields ``[M, ...]``, unroll fields ``[K, M]``.
    ``compact``: the agent reads its compact graph (``AgentNetworks.compact_graphs``)."""
    cfg, nets, K = s.cfg, s.nets, s.cfg.unroll_steps
    err = ((lambda x: optax.huber_loss(x, delta=1.0)) if cfg.ppo.value_loss == "huber"
           else (lambda x: 0.5 * x ** 2))
    views = jax.vmap(lambda o: agent_view(nets, o, agent, compact))(mb.obs)
    root = jax.vmap(nets.represent, in_axes=(None, 0))(params, views)
    logits, value = jax.vmap(nets.predict, in_axes=(None, 0, 0))(params, root.latent, root.keys)
    logp_all = jax.nn.log_softmax(masked_logits(logits, mb.valid), -1)
    logp = jnp.take_along_axis(logp_all, mb.action[:, None], -1)[:, 0]
    w = mb.decision.astype(jnp.float32)
    n = jnp.maximum(w.sum(), 1.0)
    l_ppo = ppo_clip_loss(logp, mb.logp, mb.advantage, w, cfg.ppo.clip_eps)
    p_all = jnp.exp(logp_all)
    entropy = (-(jnp.where(mb.valid, p_all * logp_all, 0.0)).sum(-1) * w).sum() / n
    l_kl = distill_kl(mb.pi, logp_all, w)
    l_v = (err(value - mb.target) * w).sum() / n
    # the latent unroll with the actions taken: reward of chain decision k, value of decision k + 1
    latent = root.latent
    l_r = l_vk = l_pu = 0.0
    n_pu = n_pu_all = 0.0  # chain decisions k + 1 found in the minibatch / wanted
    head = jax.vmap(nets.host_head, in_axes=(None, 0, 0)) if cfg.aux.red_probe_coef else None
    exists = host_nodes(mb.obs, agent) if cfg.aux.red_probe_coef else None  # [M, 48]: the agent's host nodes
    for k in range(K):
        latent, r_pred = jax.vmap(nets.dynamics, in_axes=(None, 0, 0, 0))(params, latent, root.keys, mb.unroll_action[k])
        _, v_pred = jax.vmap(nets.predict, in_axes=(None, 0, 0))(params, latent, root.keys)
        wk_r = w if k == 0 else (w * mb.unroll_valid[k - 1])  # the chain reached decision k
        l_r = l_r + (err(r_pred - mb.unroll_reward[k]) * wk_r).sum() / n
        l_vk = l_vk + (err(v_pred - mb.unroll_value[k]) * w * mb.unroll_valid[k]).sum() / n
        if cfg.aux.red_probe_unroll:  # the true red hosts at chain decision k + 1, from the unrolled latent
            found, nxt = lookup_samples(mb.sample_id, mb.unroll_next[k], jnp.stack([mb.red_label, exists], -1))
            wk_u = w * mb.unroll_valid[k]
            l_k, _ = red_probe_loss(head(params, root.keys, latent), nxt[..., 0], nxt[..., 1], wk_u * found)
            l_pu = l_pu + l_k / K
            n_pu, n_pu_all = n_pu + (wk_u * found).sum(), n_pu_all + wk_u.sum()
    l_value = (l_v + l_vk + l_r) / (1 + K)
    total = l_ppo + mb.distill_scale * cfg.distill_coef * l_kl + cfg.value_coef * l_value - cfg.ppo.ent_coef * entropy
    ratio = jnp.exp(logp - mb.logp)
    clipped = (jnp.abs(ratio - 1) > cfg.ppo.clip_eps).astype(jnp.float32)
    info = {"ppo": l_ppo, "kl_distill": l_kl, "value": l_v, "value_unroll": l_vk, "reward_unroll": l_r,
            "entropy": entropy, "clip_frac": (clipped * w).sum() / n, "approx_kl": ((mb.logp - logp) * w).sum() / n}
    if cfg.aux.teacher_coef:
        l_teacher = distill_kl(mb.teacher, logp_all, w)
        total = total + mb.teacher_scale * cfg.aux.teacher_coef * l_teacher
        info["kl_teacher"] = l_teacher
    if cfg.aux.truth_critic:  # the asymmetric critic: learns the targets, never shapes the latent
        v_truth = jax.vmap(nets.truth_value, in_axes=(None, 0, 0))(params, jax.lax.stop_gradient(root.latent), mb.truth)
        l_truth = (err(v_truth - mb.target) * w).sum() / n
        total = total + cfg.value_coef * l_truth
        info["truth_value"] = l_truth
    if cfg.aux.red_probe_coef:
        l_probe, acc = red_probe_loss(head(params, root.keys, root.latent), mb.red_label, exists, w)
        total = total + cfg.aux.red_probe_coef * (l_probe + l_pu)
        info.update(red_probe=l_probe, red_probe_acc=acc)
        if cfg.aux.red_probe_unroll:
            info.update(red_probe_unroll=l_pu, red_probe_unroll_coverage=n_pu / jnp.maximum(n_pu_all, 1.0))
    info["loss"] = total
    return total, info


# ---------------------------------------------------------------------------------------------
# 4. Optimise: epochs x minibatches of optax steps, vmapped over the agents
# ---------------------------------------------------------------------------------------------
def agent_grads(s: Setup, params, minibatch: Batch, shared_obs: bool = True):
    """Per-agent gradients and infos (leading agent axis) of :func:`loss` on a minibatch whose
    observations are shared by the agents (``[M]``) or their own (``[5, M]``)."""
    grad = lambda compact: jax.grad(functools.partial(loss, s, compact), has_aux=True)  # noqa: E731
    return split_agents(s.nets, grad, params, jnp.arange(C.N_BLUE), minibatch, in_axes=(0, 0, batch_axes(shared_obs)))


def take_samples(b: Batch, idx) -> Batch:
    """Each agent's samples ``idx`` [5, M'] of a batch with shared observations [N], per-agent
    fields [5, N, ...] and unroll fields [5, K, N] -> per-agent observations [5, M']."""
    return map_batch(
        b, obs=lambda x: x[idx],
        per_agent=lambda x: jnp.take_along_axis(x, idx.reshape(idx.shape + (1,) * (x.ndim - 2)), axis=1),
        unroll=lambda x: jnp.take_along_axis(x, idx[:, None, :], axis=2))


def minibatch_grads(s: Setup, params, mb: Batch):
    """:func:`agent_grads` of a minibatch with shared observations; with ``update_overflow="full"``
    and a capacity below 1, on each agent's decision points only unless some agent overflows."""
    mb_size = s.cfg.rollout_steps * s.cfg.n_envs // s.cfg.ppo.n_minibatches
    m = capacity_count(s.cfg.capacity.update, mb_size)
    if m >= mb_size or s.cfg.capacity.update_overflow != "full":
        return agent_grads(s, params, mb)
    dec = mb.decision  # [5, M]

    def decisions_only():
        return agent_grads(s, params, take_samples(mb, decisions_first(dec, m)), shared_obs=False)

    full = (dec.sum(1) > m).any()
    grads, info = jax.lax.cond(full, lambda: agent_grads(s, params, mb), decisions_only)
    info["update_full_frac"] = jnp.broadcast_to(full.astype(jnp.float32), (C.N_BLUE,))
    return grads, info


def sgd_step(s: Setup, carry, grads_info):
    params, opt_state = carry
    grads, info = grads_info
    updates, opt_state = jax.vmap(s.tx.update)(grads, opt_state, params)
    params = optax.apply_updates(params, updates)
    info["grad_norm"] = jax.vmap(optax.tree.norm)(grads)
    return (params, opt_state), info


def update_samples(cfg: TrainConfig) -> int:
    """Samples per agent and epoch with ``update_overflow="drop"`` (a multiple of the minibatch count)."""
    n = cfg.rollout_steps * cfg.n_envs
    return -(-int(np.ceil(cfg.capacity.update * n)) // cfg.ppo.n_minibatches) * cfg.ppo.n_minibatches


def optimise(s: Setup, params, opt_state, batch: Batch, key):
    """``n_epochs`` x ``n_minibatches`` optax steps on a batch (see ``CapacityConfig``)."""
    cfg = s.cfg
    n_samples = cfg.rollout_steps * cfg.n_envs
    if update_samples(cfg) < n_samples and cfg.capacity.update_overflow == "drop":
        return optimise_compacted(s, params, opt_state, batch, key)

    def epoch(carry, key):
        perm = jax.random.permutation(key, cfg.n_envs).reshape(cfg.ppo.n_minibatches, -1)

        def minibatch(carry, idx):
            # environments idx: obs [T, E] -> [M]; per-agent [5, T, E, ...] -> [5, M, ...];
            # unroll [5, K, T, E] -> [5, K, M]
            mb = map_batch(batch, obs=lambda x: jnp.take(x, idx, axis=1).reshape((-1,) + x.shape[2:]),
                           per_agent=lambda x: jnp.take(x, idx, axis=2).reshape(x.shape[:1] + (-1,) + x.shape[3:]),
                           unroll=lambda x: jnp.take(x, idx, axis=3).reshape(x.shape[:2] + (-1,)))
            return sgd_step(s, carry, minibatch_grads(s, carry[0], mb))

        return jax.lax.scan(minibatch, carry, perm)

    (params, opt_state), infos = jax.lax.scan(epoch, (params, opt_state), jax.random.split(key, cfg.ppo.n_epochs))
    return params, opt_state, jax.tree.map(lambda x: x.mean(), infos)


def optimise_compacted(s: Setup, params, opt_state, batch: Batch, key):
    """Minibatches of each agent's own samples, decision points first (``capacity.update`` < 1, "drop")."""
    cfg = s.cfg
    n_samples, m_update = cfg.rollout_steps * cfg.n_envs, update_samples(cfg)
    flat = map_batch(batch, obs=lambda x: x.reshape((n_samples,) + x.shape[2:]),  # [N, ...]
                     per_agent=lambda x: x.reshape((C.N_BLUE, n_samples) + x.shape[3:]),  # [5, N, ...]
                     unroll=lambda x: x.reshape(x.shape[:2] + (n_samples,)))  # [5, K, N]
    dec = flat.decision

    def epoch(carry, key):
        u = jax.random.uniform(key, dec.shape)
        order = jnp.argsort(jnp.where(dec, u, 1.0 + u), axis=1)[:, :m_update]  # [5, M_update]
        # sample j goes to minibatch j mod n_minibatches: decisions spread evenly
        mbs = order.reshape(C.N_BLUE, -1, cfg.ppo.n_minibatches).transpose(2, 0, 1)  # [n_mb, 5, M]

        def minibatch(carry, idx):
            return sgd_step(s, carry, agent_grads(s, carry[0], take_samples(flat, idx), shared_obs=False))

        return jax.lax.scan(minibatch, carry, mbs)

    (params, opt_state), infos = jax.lax.scan(epoch, (params, opt_state), jax.random.split(key, cfg.ppo.n_epochs))
    infos = jax.tree.map(lambda x: x.mean(), infos)
    n_dec = dec.sum(1)
    infos["update_dropped_frac"] = jnp.maximum(n_dec - m_update, 0).sum() / jnp.maximum(n_dec.sum(), 1)
    return params, opt_state, infos


# ---------------------------------------------------------------------------------------------
# 5. One update, and the trainer
# ---------------------------------------------------------------------------------------------
def learning_rate(cfg: TrainConfig):
    """``cfg.lr`` or its schedule over the run's optimiser steps (``TrainConfig.lr_schedule``)."""
    if cfg.lr_schedule == "constant":
        return cfg.lr
    n_steps = cfg.n_updates * cfg.ppo.n_epochs * cfg.ppo.n_minibatches
    return optax.linear_schedule(cfg.lr, 0.0, n_steps)


def init_runner(s: Setup, key) -> RunnerState:
    k_params, k_env, k_run = jax.random.split(key, 3)
    params = jax.vmap(s.nets.init)(jax.random.split(k_params, C.N_BLUE))
    opt_state = jax.vmap(s.tx.init)(params)
    env_state, ts = s.vec.reset(k_env)
    return RunnerState(params=params, opt_state=opt_state, env_state=env_state, timestep=ts, key=k_run,
                       update=jnp.int32(0), env_steps=jnp.int32(0), ep_score=jnp.zeros(s.cfg.n_envs))


def update(s: Setup, runner: RunnerState):
    """One rollout and its optimisation: ``(runner', metrics)``."""
    cfg = s.cfg
    k_opt, k_next = jax.random.split(runner.key)
    runner, batch, stats = collect(s, runner.replace(key=k_next))
    params, opt_state, metrics = optimise(s, runner.params, runner.opt_state, batch, k_opt)
    metrics.update(stats)
    lr = learning_rate(cfg)
    metrics["lr"] = lr(runner.update * cfg.ppo.n_epochs * cfg.ppo.n_minibatches) if callable(lr) else jnp.float32(lr)
    return runner.replace(params=params, opt_state=opt_state, update=runner.update + 1), metrics


def make_setup(config: TrainConfig, networks: AgentNetworks | None = None, env: CC4Env | None = None) -> Setup:
    """The :class:`Setup` of a config (see :func:`make_train`; also the offline model's, ``training.offline``)."""
    cfg = config.resolved()
    if cfg.algo == "dqn_flat":
        raise ValueError("dqn_flat is trained by training.dqn.make_dqn_train (training.make_trainer picks it)")
    nets = networks or make_networks(cfg.net)
    agents = ACDZeroAgents(nets, cfg.search, messages=cfg.messages, search_capacity=cfg.capacity.search,
                           search_overflow=cfg.capacity.search_overflow)
    vec = VecCC4(env or CC4Env(CC4Config(red_team=cfg.red_team)), cfg.n_envs)
    tx = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(learning_rate(cfg)))
    return Setup(cfg=cfg, nets=nets, agents=agents, vec=vec, tx=tx)


def make_train(config: TrainConfig, networks: AgentNetworks | None = None, env: CC4Env | None = None) -> Trainer:
    """The :class:`Trainer` of a config. ``networks`` overrides the default networks of ``config.net``
    (a fork swaps ``h``, ``g``, ``R`` or ``f`` there); ``env`` the environment (default: CC4 against
    ``config.red_team``)."""
    s = make_setup(config, networks, env)
    cfg, nets = s.cfg, s.nets

    def init(key) -> RunnerState:
        return init_runner(s, key)

    def step(runner: RunnerState):
        return update(s, runner)

    return Trainer(config=cfg, init=init, update=step, train=scan_updates(init, step, cfg.n_updates), tx=s.tx,
                   networks=nets, collect=functools.partial(collect, s), optimise=functools.partial(optimise, s),
                   loss_fn=functools.partial(loss, s, False), grad_fn=functools.partial(agent_grads, s))
