"""ACDZero training (paper §III.C) in the PureJaxRL style: ``make_train(config) -> train(key)``.

One update = a rollout of ``rollout_steps`` steps of ``n_envs`` environments (``lax.scan`` over
time, ``vmap`` over environments, search for all 5 agents every step), then ``n_epochs`` x
``n_minibatches`` optax steps of the fused loss, ``vmap``-ped over the 5 agents whose parameters
(and optimiser states) are stacked on a leading axis:

    L = L_PPO + distill_coef * KL(pi_mcts || pi_theta) + value_coef * L_value

* ``L_PPO``: clipped surrogate (eps 0.2) on the actor ``pi_theta`` (the root prior), with ratio
  ``pi_theta(a) / pi_theta_old(a)`` and semi-MDP GAE advantages (gamma 0.99, lambda 0.95). When
  searching, ``a`` is drawn from the search policy, not from ``pi_theta_old``: the ratio is still
  taken against the actor at collection time (a trust region around the current actor, as
  MCTS-guided PPO does) rather than against the search's visit distribution, whose collapsed
  probabilities (often ~0.9 on one action with 16 simulations) would clip nearly every sample.
* ``KL(pi_mcts || pi_theta)``: distillation of the search policy (visit counts, or the Gumbel
  policy) into the actor.
* ``L_value``: squared errors of the critic at the root and, over a ``unroll_steps``-step latent
  unroll with the actions actually taken, of the value and reward heads (targets: lambda-returns
  and decision rewards).
* Optional terms (off by default): ``consistency_coef`` x an EfficientZero-style consistency of
  the unrolled latents with the encoded observations of the chain's next decisions, and
  ``red_probe_coef`` x an auxiliary red-presence loss (``TrainConfig``).

Time-extended actions: an agent decides only when idle. Each decision is one transition of a
semi-MDP: its reward is the discounted sum of the team rewards until the agent's next decision,
``sum_j gamma^j r_{t+j}``, and it is discounted by ``gamma^k`` for the ``k`` steps it took
(episode ends cut it). GAE runs over each agent's decision points
(``A_t = delta_t + gamma^k lambda A_{t+k}``); busy steps carry no loss. All rewards and values are
in scaled units (``reward_scale`` x the team reward).
"""
from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from acdzero_jax.agent.agents import ACDZeroAgents, capacity_count, decisions_first, map_agents
from acdzero_jax.training.dqn import DQNConfig
from acdzero_jax.envs.cc4 import CC4Config, CC4Env
from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4 import obs_graph as G
from acdzero_jax.envs.cc4.obs_flat import flat_observation
from acdzero_jax.envs.cc4.policies import analyse_restore_target
from acdzero_jax.envs.cc4.state import BlueObservation, red_team_mixture
from acdzero_jax.envs.cc4.wrappers import VecCC4
from acdzero_jax.agent.networks import NETWORK_PRESETS, AgentNetworks, NetworkConfig, make_networks
from acdzero_jax.agent.search import SearchConfig, masked_logits

ALGOS = ("acdzero", "gcn_ppo", "ppo_flat", "dqn_flat")
ABLATIONS = ("", "no_mcts", "no_distill", "no_dirichlet", "fixed_c1")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Training hyper-parameters (defaults: the ``cpu`` preset's). Presets: ``train_presets``."""

    algo: str = "acdzero"  # acdzero | gcn_ppo (plain GCN + PPO) | ppo_flat (MLP on flat vectors + PPO) | dqn_flat
    ablate: str = ""  # "" | no_mcts | no_distill | no_dirichlet | fixed_c1 (acdzero only)
    net: NetworkConfig = NETWORK_PRESETS["cpu"]
    search: SearchConfig = SearchConfig()
    dqn: DQNConfig = DQNConfig()  # dqn_flat only
    n_envs: int = 16
    rollout_steps: int = 32
    total_env_steps: int = 500_000
    n_epochs: int = 2
    n_minibatches: int = 4
    lr: float = 3e-4
    # Learning-rate schedule: "constant", or "linear" from ``lr`` to 0 over the run's optimiser
    # steps (n_updates x n_epochs x n_minibatches; PureJaxRL's ``anneal_lr``). The step count lives
    # in the optimiser state, so ``--resume`` continues the schedule exactly (``--total-steps`` on
    # resume changes the run's length, hence the schedule from then on).
    lr_schedule: str = "constant"
    max_grad_norm: float = 1.0
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    distill_coef: float = 0.5
    value_coef: float = 0.5
    ent_coef: float = 0.03
    unroll_steps: int = 3
    reward_scale: float = 0.01
    # Credit assignment: each agent is trained on ``team_credit`` x the team reward plus
    # ``1 - team_credit`` x its own zone's share of it (the penalties of its subnets' greens and
    # Impacts, and its own Restore costs; ``zone_reward``). 1.0 is the team reward alone. The
    # deployed policy is unchanged (it never sees rewards); the official score is always the team's.
    team_credit: float = 1.0
    # Potential-based shaping from the simulator's true state, in training only (as a centralised
    # critic would use it): each agent's potential is -red_shaping x (hosts of its zone holding red
    # + hosts holding root red + hosts with a degraded service), and gamma * phi(s') - phi(s) is
    # added to its credited reward.
    # Telescoping over time, it leaves the optimal policy unchanged (Ng et al. 1999) but credits a
    # Remove / Restore that clears red at once. 0 = off. The policy still sees only blue's view.
    red_shaping: float = 0.0
    # Auxiliary red-presence loss, in training only (a privileged label, as the shaping above): a
    # linear head on each host node's key (``NetworkConfig.host_head``, switched on by this) is
    # trained with a binary cross-entropy to predict whether the host holds red (the simulator's
    # true state at the observation's step), averaged over the agent's existing hosts at its
    # decision points and weighted by this coefficient. The policy scores a host action with the
    # same keys, so the representation is pushed to carry what the alerts say about compromise.
    # The deployed policy still sees only blue's view; the head is never used to act. 0 = off.
    red_probe_coef: float = 0.0
    # ... and on the unrolled latents: with this on, the host head also reads the latent
    # (``NetworkConfig.host_head_latent``) and, after each of the K unroll steps, is trained on the
    # red labels of the chain's next decision (found in the minibatch as the consistency targets
    # are), so the learned model must predict which hosts hold red after the actions taken
    # (a Restore or Remove that clears a host is then visible to the search's value). Weighted as
    # the root term, averaged over the K steps. Training only, like the root term.
    red_probe_unroll: bool = False
    # Teacher distillation (the paper's proposed next step, "pre-trained policies ... as priors"):
    # ``teacher_coef`` x KL(teacher || pi_theta) at the actor's decision points, on the states the
    # actor visits (DAgger-style), where the teacher is ``policies.analyse_restore_target`` (the
    # Analyse -> Restore loop in a permutation-invariant form, read from blue's view only). Its
    # weight falls linearly to 0 over the first ``teacher_anneal`` of the updates, so PPO and the
    # search then improve past the teacher rather than copy it. 0 = off.
    teacher_coef: float = 0.0
    teacher_anneal: float = 0.5
    # Self-supervised consistency of the learned model (EfficientZero, Ye et al. 2021, without its
    # projection heads, so the ``AgentNetworks`` contract is unchanged): along the latent unroll,
    # the dynamics' latent after chain decision k's action is pulled towards the encoding ``h`` of
    # the observation at chain decision k + 1 (its negative cosine similarity, the target under
    # ``stop_gradient``), weighted by this coefficient. Targets are the minibatch's own samples
    # (with whole-environment minibatches every chain decision inside the rollout is one; with
    # ``update_overflow="drop"`` some are left out: metric ``consistency_coverage``). 0 = off.
    consistency_coef: float = 0.0
    # Value targets: "critic" (lambda-returns bootstrapped on the critic's values, the default) or
    # "search" (bootstrapped on the search's root values at the decisions, as MuZero's n-step
    # targets are; the advantages stay the critic's). Runs that search only.
    value_target: str = "critic"
    value_loss: str = "huber"  # huber (delta 1, in scaled units) | mse
    act_with: str = "search"  # search (the paper) | actor: the search only provides distillation targets
    warmup: float = 0.0  # fraction of updates before acting with the search; distill_coef ramps up over it
    messages: str = "summary"  # summary | none
    search_capacity: float = 1.0  # fraction of environments searched per agent and step (agent.py)
    search_overflow: str = "defer"  # defer | full: decisions beyond the capacity wait a step, or that
    # step searches every environment (exact; agent.ACDZeroAgents.search_overflow)
    # Fraction of each agent's samples passed through the networks per optimiser step (1.0: all of
    # them, in minibatches of whole environments). Busy steps carry zero weight in every loss term,
    # so only the decision points matter; ``update_overflow`` says what happens below 1:
    # * "full" (exact): the minibatches stay those of whole environments; each agent's decision
    #   points of a minibatch are gathered first, up to the capacity, and a minibatch in which some
    #   agent has more decisions than that is computed on all its samples instead (``lax.cond``).
    #   The gradients equal the full computation's (up to float summation order; tested);
    # * "drop": per epoch, each agent's decision points first, in random order and spread evenly
    #   over the minibatches, busy steps filling up; decisions beyond the capacity are left out of
    #   that epoch (a fresh random subset each epoch; metric ``update_dropped_frac``).
    update_capacity: float = 1.0
    update_overflow: str = "drop"  # full | drop (above)
    devices: int = 1  # data parallelism: shard the environments over this many devices (0 = all)
    # The red team trained against (CC4Config.red_team): a name of C.RED_TEAMS, or a mixture
    # "fsm:0.7,discovery_fsm:0.3" from which every episode draws its team at reset.
    red_team: str = "fsm"

    def __post_init__(self):
        if self.algo not in ALGOS:
            raise ValueError(f"TrainConfig.algo must be one of {ALGOS}, got {self.algo!r}")
        if self.ablate not in ABLATIONS:
            raise ValueError(f"TrainConfig.ablate must be one of {ABLATIONS}, got {self.ablate!r}")
        if self.ablate and self.algo != "acdzero":
            raise ValueError(f"ablations apply to algo 'acdzero' only (got algo {self.algo!r})")
        if self.ablate in ("no_dirichlet", "fixed_c1") and self.search.policy != "muzero":
            raise ValueError(f"ablation {self.ablate!r} changes nothing under {self.search.policy!r} search (it has "
                             "no Dirichlet noise and no c1); use the paper's search: --search muzero")
        if self.n_envs % self.n_minibatches:
            raise ValueError(f"n_envs ({self.n_envs}) must be divisible by n_minibatches ({self.n_minibatches})")
        for name in ("n_envs", "rollout_steps", "n_epochs", "n_minibatches", "total_env_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"TrainConfig.{name} must be >= 1")
        if self.unroll_steps < 0:
            raise ValueError("TrainConfig.unroll_steps must be >= 0")
        for name in ("search_capacity", "update_capacity"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f"TrainConfig.{name} must be in (0, 1], got {getattr(self, name)}")
        if self.search_overflow not in ("defer", "full"):
            raise ValueError(f"TrainConfig.search_overflow must be 'defer' or 'full', got {self.search_overflow!r}")
        red_team_mixture(self.red_team)  # a clear error for an unknown team or a bad weight
        if self.update_overflow not in ("drop", "full"):
            raise ValueError(f"TrainConfig.update_overflow must be 'drop' or 'full', got {self.update_overflow!r}")
        if self.act_with not in ("search", "actor"):
            raise ValueError(f"TrainConfig.act_with must be 'search' or 'actor', got {self.act_with!r}")
        if not 0.0 <= self.warmup < 1.0:
            raise ValueError(f"TrainConfig.warmup must be in [0, 1), got {self.warmup}")
        if self.red_probe_coef < 0.0:
            raise ValueError(f"TrainConfig.red_probe_coef must be >= 0, got {self.red_probe_coef}")
        if self.red_probe_coef and self.algo not in ("acdzero", "gcn_ppo"):
            raise ValueError(f"red_probe_coef needs a graph learner with per-host keys (acdzero, gcn_ppo), "
                             f"got algo {self.algo!r}")
        if self.red_probe_unroll and (not self.red_probe_coef or self.algo != "acdzero" or self.unroll_steps < 1):
            raise ValueError("red_probe_unroll trains the latent unroll with the red-presence loss: it needs "
                             f"red_probe_coef > 0, algo 'acdzero' and unroll_steps >= 1 (got {self.red_probe_coef}, "
                             f"{self.algo!r}, {self.unroll_steps})")
        if self.consistency_coef < 0.0:
            raise ValueError(f"TrainConfig.consistency_coef must be >= 0, got {self.consistency_coef}")
        if self.consistency_coef and (self.algo != "acdzero" or self.unroll_steps < 1):
            raise ValueError("consistency_coef trains the learned model along the latent unroll: it needs algo "
                             f"'acdzero' and unroll_steps >= 1 (got {self.algo!r}, {self.unroll_steps})")
        if self.red_shaping < 0.0:
            raise ValueError(f"TrainConfig.red_shaping must be >= 0, got {self.red_shaping}")
        if not 0.0 <= self.team_credit <= 1.0:
            raise ValueError(f"TrainConfig.team_credit must be in [0, 1], got {self.team_credit}")
        if self.value_target not in ("critic", "search"):
            raise ValueError(f"TrainConfig.value_target must be 'critic' or 'search', got {self.value_target!r}")
        if self.value_target == "search" and not self.uses_search:
            raise ValueError("value_target 'search' bootstraps on the search's root values: it needs a run that "
                             f"searches (algo 'acdzero' without no_mcts; got {self.algo!r} {self.ablate!r})")
        if self.lr_schedule not in ("constant", "linear"):
            raise ValueError(f"TrainConfig.lr_schedule must be 'constant' or 'linear', got {self.lr_schedule!r}")
        if self.teacher_coef < 0.0 or not 0.0 < self.teacher_anneal <= 1.0:
            raise ValueError(f"TrainConfig.teacher_coef must be >= 0 and teacher_anneal in (0, 1], got "
                             f"{self.teacher_coef}, {self.teacher_anneal}")
        if self.teacher_coef and self.algo == "dqn_flat":
            raise ValueError("teacher_coef distils into an actor: it needs an actor-critic algo, not dqn_flat")
        if self.value_loss not in ("huber", "mse"):
            raise ValueError(f"TrainConfig.value_loss must be 'huber' or 'mse', got {self.value_loss!r}")

    @property
    def uses_search(self) -> bool:
        return self.algo == "acdzero" and self.ablate != "no_mcts"

    @property
    def steps_per_update(self) -> int:
        return self.n_envs * self.rollout_steps

    @property
    def n_updates(self) -> int:
        return max(1, self.total_env_steps // self.steps_per_update)

    def resolved(self) -> "TrainConfig":
        """Apply the algorithm's and ablation's implications (idempotent)."""
        cfg = self
        rep = {"acdzero": "gnn", "gcn_ppo": "gcn", "ppo_flat": "mlp", "dqn_flat": "mlp"}[cfg.algo]
        if cfg.net.representation != rep and cfg.algo != "acdzero":
            cfg = dataclasses.replace(cfg, net=dataclasses.replace(cfg.net, representation=rep))
        if cfg.red_probe_coef and not cfg.net.host_head:
            cfg = dataclasses.replace(cfg, net=dataclasses.replace(cfg.net, host_head=True))
        if cfg.red_probe_unroll and not cfg.net.host_head_latent:
            cfg = dataclasses.replace(cfg, net=dataclasses.replace(cfg.net, host_head_latent=True))
        if cfg.ablate == "no_distill" or not cfg.uses_search:
            cfg = dataclasses.replace(cfg, distill_coef=0.0)
        if cfg.ablate == "no_dirichlet":
            cfg = dataclasses.replace(cfg, search=dataclasses.replace(cfg.search, dirichlet_fraction=0.0))
        if cfg.ablate == "fixed_c1":
            cfg = dataclasses.replace(cfg, search=dataclasses.replace(cfg.search, pb_c_base=None))
        return cfg


class Transition(NamedTuple):
    obs: BlueObservation  # [E]
    action: jax.Array  # int32[E, 5] graph action
    decision: jax.Array  # bool[E, 5]
    valid: jax.Array  # bool[E, 5, A]
    logp: jax.Array  # f32[E, 5]: log pi_theta_old(action) at collection time
    pi: jax.Array  # f32[E, 5, A]: search policy
    value: jax.Array  # f32[E, 5]
    reward: jax.Array  # f32[E, 5]: each agent's credited reward (raw units; TrainConfig.team_credit)
    done: jax.Array  # bool[E]: episode ended at this step
    deferred: jax.Array  # bool[E, 5]: idle but beyond the search capacity (waited a step)
    root_value: jax.Array  # f32[E, 5]: the search's root value (diagnostics)
    search_differs: jax.Array  # bool[E, 5]: the search chose another action than the actor's argmax
    host_red: jax.Array  # bool[E, H]: true state at the observation's step (training targets only)


class Batch(NamedTuple):
    """What ``collect`` hands to ``optimise`` (and a minibatch of it to the loss), agent-major.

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
    red_label: jax.Array  # bool[..., 48]: each host node holds red (true state; red_probe_coef only)
    unroll_action: jax.Array  # int32[K, ...]: action of chain decision k
    unroll_reward: jax.Array  # f32[K, ...]: its reward target
    unroll_value: jax.Array  # f32[K, ...]: value target of chain decision k + 1
    unroll_valid: jax.Array  # bool[K, ...]: chain decision k + 1 exists
    unroll_next: jax.Array  # int32[K, ...]: ``sample_id`` of chain decision k + 1 (none: >= T * E)
    sample_id: jax.Array  # int32: the sample's index ``t * E + e`` in its rollout (consistency targets)
    distill_scale: jax.Array  # f32[]: warm-up ramp of the distillation weight
    teacher_scale: jax.Array  # f32[]: annealed weight of the teacher term (1 -> 0; TrainConfig.teacher_anneal)


PER_AGENT_FIELDS = ("action", "decision", "valid", "logp", "pi", "advantage", "target", "red_label", "sample_id")
UNROLL_FIELDS = ("unroll_action", "unroll_reward", "unroll_value", "unroll_valid", "unroll_next")


def map_batch(b: Batch, obs=None, per_agent=None, unroll=None) -> Batch:
    """``b`` with ``obs`` (applied to every observation leaf), ``per_agent`` and ``unroll`` (applied
    to those fields) mapped; ``None`` leaves a group unchanged. ``distill_scale`` and ``teacher_scale`` are never mapped."""
    rep = {}
    if obs is not None:
        rep["obs"] = jax.tree.map(obs, b.obs)
    for names, fn in ((PER_AGENT_FIELDS, per_agent), (UNROLL_FIELDS, unroll)):
        if fn is not None:
            rep.update({f: fn(getattr(b, f)) for f in names})
    return b._replace(**rep)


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


# ---------------------------------------------------------------------------------------------
# Credit assignment
# ---------------------------------------------------------------------------------------------
_BLUE_ZONE = jnp.asarray(C.BLUE_ZONE, jnp.float32)  # [5, 9]


def zone_reward(info) -> jax.Array:
    """Each blue agent's share of the team reward ([..., 5] from a ``StepInfo`` with leading dims):
    the green-failure and Impact penalties charged to its own subnets plus its own Restore cost.
    The undefended subnets' penalties (contractor network, internet) go to no agent."""
    by_subnet = info.reward_by_type.sum(-2)  # [..., 9]
    return by_subnet @ _BLUE_ZONE.T + info.restore_cost_by_agent


_HOST_AGENT = jnp.asarray(C.HOST_BLUE[:, None] == np.arange(C.N_BLUE)[None, :], jnp.float32)  # [H, 5]


def red_potential(ts) -> jax.Array:
    """Each agent's shaping potential (before the ``red_shaping`` weight) after the step that
    produced timestep ``ts``: minus the count of its hosts holding red, plus those holding root
    red, plus those with a degraded service ([..., 5]; a host can count 3 times); 0 after an
    episode's last step (terminal) and at a reset."""
    info = ts.extras
    red = ((info.host_red_user | info.host_red_root).astype(jnp.float32) + info.host_red_root.astype(jnp.float32)
           + info.host_degraded.astype(jnp.float32))
    return jnp.where(ts.last()[..., None], 0.0, -(red @ _HOST_AGENT))


def credited_reward(team, info, team_credit: float) -> jax.Array:
    """``team_credit * team + (1 - team_credit) * zone_reward`` ([..., 5]; ``team`` [...])."""
    team = jnp.broadcast_to(team[..., None], team.shape + (C.N_BLUE,))
    if team_credit == 1.0:
        return team
    return team_credit * team + (1.0 - team_credit) * zone_reward(info)


def explained_variance(pred, target, w):
    """1 - Var[target - pred] / Var[target] over the samples weighted by ``w`` (decision points)."""
    n = jnp.maximum(w.sum(), 1.0)
    var = lambda x: ((x - (x * w).sum() / n) ** 2 * w).sum() / n  # noqa: E731
    return 1.0 - var(target - pred) / jnp.maximum(var(target), 1e-8)


# ---------------------------------------------------------------------------------------------
# Returns over decision points
# ---------------------------------------------------------------------------------------------
def semi_mdp_gae(reward, done, decision, value, last_value, gamma, lam):
    """Per-agent semi-MDP GAE over decision points.

    ``reward`` [T, E] or per agent [T, E, 5] (scaled), ``done`` [T, E], ``decision`` / ``value`` [T, E, 5], ``last_value``
    [E, 5]. Returns ``(advantage, target, option_reward, next_decision)``, each [T, E, 5]:
    at a decision ``t``, ``option_reward`` is the discounted reward until the agent's next decision
    (``G_t``) and ``next_decision`` the index of that decision (``T`` if outside the rollout or
    after the episode's end).
    """
    T = reward.shape[0]
    r = jnp.broadcast_to(reward[..., None] if reward.ndim == 2 else reward, decision.shape)
    d = jnp.broadcast_to(done[..., None], decision.shape)

    def step(carry, x):
        g_next, gam_next, nv, na, nidx, dec_next, v_next, a_next = carry
        r_t, d_t, dec_t, v_t, t = x
        alive = ~d_t
        g = r_t + gamma * jnp.where(alive & ~dec_next, g_next, 0.0)
        gam = gamma * jnp.where(alive, jnp.where(dec_next, 1.0, gam_next), 0.0)
        nv = jnp.where(dec_next, v_next, nv)
        na = jnp.where(dec_next, a_next, na)
        nidx = jnp.where(alive, jnp.where(dec_next, t + 1, nidx), T)
        adv = g + gam * nv - v_t + lam * gam * na
        adv = jnp.where(dec_t, adv, 0.0)
        return (g, gam, nv, na, nidx, dec_t, v_t, adv), (adv, g, nidx)

    zero = jnp.zeros_like(last_value)
    init = (zero, jnp.ones_like(last_value), last_value, zero, jnp.full(last_value.shape, T, jnp.int32),
            jnp.ones(last_value.shape, bool), last_value, zero)
    _, (adv, g, nidx) = jax.lax.scan(step, init, (r, d, decision, value, jnp.arange(T)), reverse=True)
    return adv, adv + value, g, nidx


class Unroll(NamedTuple):
    """The chains of :func:`unroll_targets`, each ``[K, T, E, 5]``."""

    action: jax.Array  # int32: the action taken at chain decision k
    reward: jax.Array  # f32: its reward target (the option reward)
    value: jax.Array  # f32: the value target at chain decision k + 1
    valid: jax.Array  # bool: chain decision k + 1 exists (inside the rollout and the episode)
    next_t: jax.Array  # int32: the time index of chain decision k + 1 (``T`` if none)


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


# ---------------------------------------------------------------------------------------------
# Loss pieces (per agent; ``w`` weights decision points)
# ---------------------------------------------------------------------------------------------
def ppo_clip_loss(logp, logp_old, adv, w, eps):
    """Clipped surrogate, averaged over decisions: -E[min(r A, clip(r, 1-eps, 1+eps) A)]."""
    ratio = jnp.exp(logp - logp_old)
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


def red_probe_loss(logits, label, exists, w):
    """Binary cross-entropy of per-host logits ``[M, 48]`` against ``label``, averaged over the existing
    host nodes of the decision points (``w`` [M]); also returns the accuracy of ``logit > 0``."""
    y = label.astype(jnp.float32)
    bce = optax.sigmoid_binary_cross_entropy(logits, y)
    m = exists.astype(jnp.float32) * w[:, None]
    denom = jnp.maximum(m.sum(), 1.0)
    return (bce * m).sum() / denom, (((logits > 0) == label) * m).sum() / denom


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


def cosine_distance(x, y, eps: float = 1e-6):
    """``1 - cos(x, y)`` over the last axis (0 for parallel vectors, 2 for opposite ones)."""
    norm = lambda v: v / jnp.sqrt(jnp.maximum((v ** 2).sum(-1, keepdims=True), eps ** 2))  # noqa: E731
    return 1.0 - (norm(x) * norm(y)).sum(-1)


_GRAPH_TO_FLAT = jnp.asarray(np.maximum(G.GRAPH_TO_FLAT, 0))
_GRAPH_HAS_FLAT = jnp.asarray(G.GRAPH_TO_FLAT >= 0)


def teacher_target(obs, agent):
    """f32[M, 242]: ``policies.analyse_restore_target`` of ``agent`` on observations ``[M]``, in the
    graph action layout (the teacher of ``TrainConfig.teacher_coef``)."""
    def one(o):
        flat = analyse_restore_target(o, o.action_mask)[agent]  # [A_flat]
        return jnp.where(_GRAPH_HAS_FLAT[agent], flat[_GRAPH_TO_FLAT[agent]], 0.0)

    return jax.vmap(one)(obs)


def make_loss_fn(cfg: TrainConfig, nets: AgentNetworks, compact: bool = False):
    """``loss_fn(params, agent, mb) -> (loss, info)`` for one agent (vmapped by the update).

    ``mb`` is a :class:`Batch` of that agent: observations ``[M]``, per-agent fields ``[M, ...]``,
    unroll fields ``[K, M]``.
    """
    K = cfg.unroll_steps

    def view(obs, agent):
        if nets.observation == "graph":
            graph = G.agent_graph(obs, agent, nets.obs_version)
            return G.compact_graph(graph) if compact else graph
        return flat_observation(obs)[agent].astype(jnp.float32)

    def err(x):
        return optax.huber_loss(x, delta=1.0) if cfg.value_loss == "huber" else 0.5 * x ** 2

    def loss_fn(params, agent, mb: Batch):
        obs, a, dec, valid, logp_b, pi, adv, tgt = (mb.obs, mb.action, mb.decision, mb.valid, mb.logp, mb.pi,
                                                    mb.advantage, mb.target)
        u_act, u_rew, u_val, u_ok = mb.unroll_action, mb.unroll_reward, mb.unroll_value, mb.unroll_valid
        views = jax.vmap(view, in_axes=(0, None))(obs, agent)
        root = jax.vmap(nets.represent, in_axes=(None, 0))(params, views)
        logits, value = jax.vmap(nets.predict, in_axes=(None, 0, 0))(params, root.latent, root.keys)
        logp_all = jax.nn.log_softmax(masked_logits(logits, valid), -1)
        logp = jnp.take_along_axis(logp_all, a[:, None], -1)[:, 0]
        w = dec.astype(jnp.float32)
        n = jnp.maximum(w.sum(), 1.0)
        l_ppo = ppo_clip_loss(logp, logp_b, adv, w, cfg.clip_eps)
        p_all = jnp.exp(logp_all)
        entropy = (-(jnp.where(valid, p_all * logp_all, 0.0)).sum(-1) * w).sum() / n
        l_kl = distill_kl(pi, logp_all, w)
        l_v = (err(value - tgt) * w).sum() / n
        latent = root.latent
        l_r = l_vk = l_c = l_pu = 0.0
        n_c = n_c_all = 0.0
        head = jax.vmap(nets.host_head, in_axes=(None, 0, 0)) if cfg.red_probe_coef else None
        for k in range(K):
            latent, r_pred = jax.vmap(nets.dynamics, in_axes=(None, 0, 0, 0))(params, latent, root.keys, u_act[k])
            _, v_pred = jax.vmap(nets.predict, in_axes=(None, 0, 0))(params, latent, root.keys)
            # the reward of chain decision k exists if the chain reached it; its value needs decision k+1
            wk_r = w if k == 0 else (w * u_ok[k - 1])
            l_r = l_r + (err(r_pred - u_rew[k]) * wk_r).sum() / n
            l_vk = l_vk + (err(v_pred - u_val[k]) * w * u_ok[k]).sum() / n
            if cfg.consistency_coef:
                found, target = lookup_samples(mb.sample_id, mb.unroll_next[k], root.latent)
                wk_c = w * u_ok[k]
                l_c = l_c + (cosine_distance(latent, target) * wk_c * found).sum() / n
                n_c, n_c_all = n_c + (wk_c * found).sum(), n_c_all + wk_c.sum()
            if cfg.red_probe_unroll:  # the red labels and host nodes of chain decision k + 1
                found, label = lookup_samples(mb.sample_id, mb.unroll_next[k], mb.red_label)
                _, exists = lookup_samples(mb.sample_id, mb.unroll_next[k], host_nodes(obs, agent))
                l_k, _ = red_probe_loss(head(params, root.keys, latent), label, exists, w * u_ok[k] * found)
                l_pu = l_pu + l_k / K
        l_value = (l_v + l_vk + l_r) / (1 + K)
        loss = l_ppo + mb.distill_scale * cfg.distill_coef * l_kl + cfg.value_coef * l_value - cfg.ent_coef * entropy
        ratio = jnp.exp(logp - logp_b)
        clipped = (jnp.abs(ratio - 1) > cfg.clip_eps).astype(jnp.float32)
        info = {"loss": loss, "ppo": l_ppo, "kl_distill": l_kl, "value": l_v, "value_unroll": l_vk,
                "reward_unroll": l_r, "entropy": entropy, "clip_frac": (clipped * w).sum() / n,
                "approx_kl": ((logp_b - logp) * w).sum() / n}
        if cfg.consistency_coef:
            loss = loss + cfg.consistency_coef * l_c / K
            info.update(loss=loss, consistency=l_c / K, consistency_coverage=n_c / jnp.maximum(n_c_all, 1.0))
        if cfg.teacher_coef:
            l_teacher = distill_kl(teacher_target(obs, agent), logp_all, w)
            loss = loss + mb.teacher_scale * cfg.teacher_coef * l_teacher
            info.update(loss=loss, kl_teacher=l_teacher)
        if cfg.red_probe_coef:
            l_probe, acc = red_probe_loss(head(params, root.keys, root.latent), mb.red_label, host_nodes(obs, agent), w)
            loss = loss + cfg.red_probe_coef * (l_probe + l_pu)
            info.update(loss=loss, red_probe=l_probe, red_probe_acc=acc)
            if cfg.red_probe_unroll:
                info["red_probe_unroll"] = l_pu
        return loss, info

    return loss_fn


# ---------------------------------------------------------------------------------------------
# make_train
# ---------------------------------------------------------------------------------------------
def learning_rate(cfg: TrainConfig):
    """``cfg.lr`` or its schedule over the run's optimiser steps (``TrainConfig.lr_schedule``)."""
    if cfg.lr_schedule == "constant":
        return cfg.lr
    n_steps = cfg.n_updates * cfg.n_epochs * cfg.n_minibatches
    return optax.linear_schedule(cfg.lr, 0.0, n_steps)


def make_train(config: TrainConfig, networks: AgentNetworks | None = None, env: CC4Env | None = None):
    """Returns ``(init, update, train)`` (and exposes ``collect``/``optimise``/``loss_fn`` on ``train``):

    * ``init(key) -> RunnerState``;
    * ``update(runner) -> (runner, metrics)`` -- one rollout + optimisation, jit-compiled once;
    * ``train(key, n_updates) -> (runner, metrics)`` -- ``lax.scan`` of updates (PureJaxRL style).
    ``networks`` overrides the default networks of ``config.net`` (swap representations there).
    """
    cfg = config.resolved()
    if cfg.algo == "dqn_flat":
        raise ValueError("dqn_flat is trained by acdzero_jax.training.dqn.make_dqn_train, not make_train")
    nets = networks or make_networks(cfg.net)
    agents = ACDZeroAgents(nets, cfg.search, messages=cfg.messages, search_capacity=cfg.search_capacity,
                           search_overflow=cfg.search_overflow)
    vec = VecCC4(env or CC4Env(CC4Config(red_team=cfg.red_team)), cfg.n_envs)
    lr = learning_rate(cfg)
    tx = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(lr))
    T, E, K = cfg.rollout_steps, cfg.n_envs, cfg.unroll_steps

    def init(key) -> RunnerState:
        k_params, k_env, k_run = jax.random.split(key, 3)
        params = jax.vmap(nets.init)(jax.random.split(k_params, C.N_BLUE))
        opt_state = jax.vmap(tx.init)(params)
        env_state, ts = vec.reset(k_env)
        return RunnerState(params=params, opt_state=opt_state, env_state=env_state, timestep=ts, key=k_run,
                           update=jnp.int32(0), env_steps=jnp.int32(0), ep_score=jnp.zeros(E))

    warm = max(1, int(cfg.warmup * cfg.n_updates))
    teacher_updates = max(1.0, cfg.teacher_anneal * cfg.n_updates)

    def teacher_scale(update):
        return jnp.maximum(0.0, 1.0 - update.astype(jnp.float32) / teacher_updates)

    def search_full_frac(decision):
        """Fraction of steps (``decision`` [T, E, 5]) that searched every environment because some
        agent had more decisions than the search capacity (``search_overflow="full"``)."""
        m = agents.search_batch(E)
        if not cfg.uses_search or m >= E or cfg.search_overflow != "full":
            return jnp.float32(0)
        return (decision.sum(1) > m).any(-1).mean()

    def env_step(carry, key):
        params, env_state, ts, ep_score, done_scores, act_search = carry
        k_act, k_env = jax.random.split(key)
        obs = ts.observation
        d = agents.decide(params, obs, k_act, search=cfg.uses_search, train=True, act_with_search=act_search)
        env_state, ts2 = vec.step(env_state, d.flat_actions, d.messages, k_env)
        reward = credited_reward(ts2.reward, ts2.extras, cfg.team_credit)
        if cfg.red_shaping:  # ts: the previous step's timestep (its potential is 0 after a reset)
            reward = reward + cfg.red_shaping * (cfg.gamma * red_potential(ts2) - red_potential(ts))
        scored = obs.t < C.SCORED_STEPS
        ep_score = ep_score + jnp.where(scored, ts2.reward, 0.0)
        done = ts2.last()
        done_scores = (done_scores[0] + jnp.where(done, ep_score, 0.0).sum(), done_scores[1] + done.sum())
        ep_score = jnp.where(done, 0.0, ep_score)
        tr = Transition(obs=obs, action=d.action, decision=d.decision, valid=d.valid, logp=d.behaviour_logp,
                        pi=d.search_policy, value=d.value,
                        reward=reward, done=done, deferred=d.deferred,
                        root_value=d.root_value, search_differs=d.search_differs,
                        host_red=ts.extras.host_red_user | ts.extras.host_red_root)
        return (params, env_state, ts2, ep_score, done_scores, act_search), tr

    def critic(params, obs):
        views, valid, _ = agents.views(obs)

        def one(p, v):
            root = jax.vmap(nets.represent, in_axes=(None, 0))(p, v)
            return jax.vmap(nets.predict, in_axes=(None, 0, 0))(p, root.latent, root.keys)[1]

        return map_agents(nets, one, params, jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), views)).T  # [E, 5]

    loss_fn = make_loss_fn(cfg, nets)  # distill_coef scaled per update by the warm-up (``ramp``)
    # the one-subnet agents' losses read their compact graphs (see agent.map_agents)
    split = nets.compact_graphs and nets.observation == "graph"
    loss_compact = make_loss_fn(cfg, nets, compact=True) if split else None

    def grad_fn(params, minibatch: Batch, shared_obs: bool = True):
        """Per-agent gradients and infos (leading agent axis) of ``loss_fn`` on a minibatch whose
        observations are shared by the agents (``[M]``) or their own (``[5, M]``)."""
        batch_axes = Batch(obs=None if shared_obs else 0, **{f: 0 for f in PER_AGENT_FIELDS + UNROLL_FIELDS},
                           distill_scale=None, teacher_scale=None)
        agents = jnp.arange(C.N_BLUE)
        grad = lambda f: jax.vmap(jax.grad(f, has_aux=True), in_axes=(0, 0, batch_axes))  # noqa: E731
        if not split:
            return grad(loss_fn)(params, agents, minibatch)

        def part(sl):
            cut = lambda x: x[sl]  # noqa: E731
            mb = map_batch(minibatch, obs=None if shared_obs else cut, per_agent=cut, unroll=cut)
            return jax.tree.map(cut, params), agents[sl], mb

        n = len(G.COMPACT_AGENTS)
        small, big = grad(loss_compact)(*part(slice(0, n))), grad(loss_fn)(*part(slice(n, None)))
        return jax.tree.map(lambda a, b: jnp.concatenate([a, b]), small, big)

    n_samples = T * E
    # samples per agent and epoch when compacting (a multiple of the minibatch count)
    m_update = -(-int(np.ceil(cfg.update_capacity * n_samples)) // cfg.n_minibatches) * cfg.n_minibatches
    # ... and per minibatch of whole environments ("full" overflow)
    mb_size = n_samples // cfg.n_minibatches
    mb_capacity = capacity_count(cfg.update_capacity, mb_size)

    def take_samples(b: Batch, idx) -> Batch:
        """Each agent's samples ``idx`` [5, M'] of a batch with shared observations [N], per-agent
        fields [5, N, ...] and unroll fields [5, K, N] -> per-agent observations [5, M']."""
        return map_batch(
            b, obs=lambda x: x[idx],
            per_agent=lambda x: jnp.take_along_axis(x, idx.reshape(idx.shape + (1,) * (x.ndim - 2)), axis=1),
            unroll=lambda x: jnp.take_along_axis(x, idx[:, None, :], axis=2))

    def minibatch_grads(params, mb: Batch):
        """``grad_fn`` of a minibatch with shared observations; with ``update_overflow="full"`` and a
        capacity below 1, on each agent's decision points only unless some agent overflows."""
        if mb_capacity >= mb_size or cfg.update_overflow != "full":
            return grad_fn(params, mb)
        dec = mb.decision  # [5, M]

        def decisions_only():
            idx = decisions_first(dec, mb_capacity)  # [5, capacity]
            return grad_fn(params, take_samples(mb, idx), shared_obs=False)

        full = (dec.sum(1) > mb_capacity).any()
        grads, info = jax.lax.cond(full, lambda: grad_fn(params, mb), decisions_only)
        info["update_full_frac"] = jnp.broadcast_to(full.astype(jnp.float32), (C.N_BLUE,))
        return grads, info

    def collect(runner: RunnerState):
        """Rollout + returns: ``(runner', batch, stats)``; ``batch`` feeds :func:`optimise`."""
        key, k_roll = jax.random.split(runner.key)
        ramp = jnp.minimum(1.0, runner.update.astype(jnp.float32) / warm) if cfg.warmup > 0 else jnp.float32(1.0)
        act_search = (cfg.act_with == "search") & (ramp >= 1.0)
        carry = (runner.params, runner.env_state, runner.timestep, runner.ep_score, (jnp.float32(0), jnp.int32(0)),
                 act_search)
        (params, env_state, ts, ep_score, (score_sum, n_done), _), traj = jax.lax.scan(
            env_step, carry, jax.random.split(k_roll, T))

        rew = traj.reward * cfg.reward_scale
        last_value = critic(params, ts.observation)
        adv, tgt, opt_r, nxt = semi_mdp_gae(rew, traj.done, traj.decision, traj.value, last_value,
                                            cfg.gamma, cfg.gae_lambda)
        if cfg.value_target == "search":  # lambda-returns on the root values (last one: the critic's)
            adv_s, _, _, _ = semi_mdp_gae(rew, traj.done, traj.decision, traj.root_value, last_value,
                                          cfg.gamma, cfg.gae_lambda)
            tgt = adv_s + traj.root_value
        chain = unroll_targets(traj.action, opt_r, tgt, nxt, traj.decision, K)
        # sample ids t * E + e ([..., E, 5]): consistency targets are found in a minibatch by id
        sid = lambda t: t * E + jnp.arange(E)[:, None]  # noqa: E731
        t_now = jnp.broadcast_to(jnp.arange(T)[:, None, None], traj.decision.shape)
        dec = traj.decision
        # advantage normalisation per agent over its decisions in this rollout
        w = dec.astype(jnp.float32)
        cnt = jnp.maximum(w.sum((0, 1)), 1.0)
        mean = (adv * w).sum((0, 1)) / cnt
        std = jnp.sqrt((((adv - mean) ** 2) * w).sum((0, 1)) / cnt) + 1e-8
        adv_n = jnp.where(dec, (adv - mean) / std, 0.0)
        # per-agent fields: [5, T, E, ...]; shared observations [T, E]
        pa = lambda x: jnp.moveaxis(x, 2, 0)  # noqa: E731  [T, E, 5, ...] -> [5, T, E, ...]
        pk = lambda x: jnp.moveaxis(x, 3, 0)  # noqa: E731  [K, T, E, 5] -> [5, K, T, E]
        batch = Batch(obs=traj.obs, action=pa(traj.action), decision=pa(dec), valid=pa(traj.valid),
                      logp=pa(traj.logp), pi=pa(traj.pi), advantage=pa(adv_n), target=pa(tgt),
                      red_label=pa(red_labels(traj.host_red)),
                      sample_id=pa(sid(t_now)), unroll_action=pk(chain.action), unroll_reward=pk(chain.reward),
                      unroll_value=pk(chain.value), unroll_valid=pk(chain.valid),
                      unroll_next=pk(sid(chain.next_t)), distill_scale=ramp,
                      teacher_scale=teacher_scale(runner.update))
        stats = {"episodes": n_done, "score_sum": score_sum, "decisions": dec.sum(), "decision_frac": w.mean(),
                 "deferred_frac": traj.deferred.mean(),
                 "search_full_frac": search_full_frac(dec),
                 "value_ev": explained_variance(traj.value, tgt, w),
                 # the search's diagnostics (search issue): its root value against the same
                 # lambda-returns, and how often it overrules the actor's most likely action
                 "root_value_ev": explained_variance(traj.root_value, tgt, w),
                 "search_differs_frac": (traj.search_differs * w).sum() / jnp.maximum(w.sum(), 1),
                 "mean_reward": traj.reward.mean(),  # per agent-step, credited
                 "value_mean": (traj.value * w).sum() / jnp.maximum(w.sum(), 1)}
        runner = runner.replace(env_state=env_state, timestep=ts, key=key, env_steps=runner.env_steps + T * E,
                                ep_score=ep_score)
        return runner, batch, stats

    def sgd_step(carry, grads_info):
        params, opt_state = carry
        grads, info = grads_info
        updates, opt_state = jax.vmap(tx.update)(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        info["grad_norm"] = jax.vmap(optax.tree.norm)(grads)
        return (params, opt_state), info

    def optimise(params, opt_state, batch: Batch, key):
        """``n_epochs`` x ``n_minibatches`` optax steps on a batch (see ``TrainConfig.update_capacity``)."""
        if m_update < n_samples and cfg.update_overflow == "drop":
            return optimise_compacted(params, opt_state, batch, key)

        def epoch(carry, key):
            perm = jax.random.permutation(key, E).reshape(cfg.n_minibatches, -1)

            def minibatch(carry, idx):
                # environments idx: obs [T, E] -> [M]; per-agent [5, T, E, ...] -> [5, M, ...];
                # unroll [5, K, T, E] -> [5, K, M]
                mb = map_batch(batch, obs=lambda x: jnp.take(x, idx, axis=1).reshape((-1,) + x.shape[2:]),
                               per_agent=lambda x: jnp.take(x, idx, axis=2).reshape(x.shape[:1] + (-1,) + x.shape[3:]),
                               unroll=lambda x: jnp.take(x, idx, axis=3).reshape(x.shape[:2] + (-1,)))
                return sgd_step(carry, minibatch_grads(carry[0], mb))

            return jax.lax.scan(minibatch, carry, perm)

        (params, opt_state), infos = jax.lax.scan(epoch, (params, opt_state), jax.random.split(key, cfg.n_epochs))
        return params, opt_state, jax.tree.map(lambda x: x.mean(), infos)

    def optimise_compacted(params, opt_state, batch: Batch, key):
        """Minibatches of each agent's own samples, decision points first (``update_capacity`` < 1)."""
        flat = map_batch(batch, obs=lambda x: x.reshape((n_samples,) + x.shape[2:]),  # [N, ...]
                         per_agent=lambda x: x.reshape((C.N_BLUE, n_samples) + x.shape[3:]),  # [5, N, ...]
                         unroll=lambda x: x.reshape(x.shape[:2] + (n_samples,)))  # [5, K, N]
        dec = flat.decision

        def epoch(carry, key):
            u = jax.random.uniform(key, dec.shape)
            order = jnp.argsort(jnp.where(dec, u, 1.0 + u), axis=1)[:, :m_update]  # [5, M_update]
            # sample j goes to minibatch j mod n_minibatches: decisions spread evenly
            mbs = order.reshape(C.N_BLUE, -1, cfg.n_minibatches).transpose(2, 0, 1)  # [n_mb, 5, M]

            def minibatch(carry, idx):
                return sgd_step(carry, grad_fn(carry[0], take_samples(flat, idx), shared_obs=False))

            return jax.lax.scan(minibatch, carry, mbs)

        (params, opt_state), infos = jax.lax.scan(epoch, (params, opt_state), jax.random.split(key, cfg.n_epochs))
        infos = jax.tree.map(lambda x: x.mean(), infos)
        n_dec = dec.sum(1)
        infos["update_dropped_frac"] = jnp.maximum(n_dec - m_update, 0).sum() / jnp.maximum(n_dec.sum(), 1)
        return params, opt_state, infos

    def update(runner: RunnerState):
        k_opt, k_next = jax.random.split(runner.key)
        runner, batch, stats = collect(runner.replace(key=k_next))
        params, opt_state, metrics = optimise(runner.params, runner.opt_state, batch, k_opt)
        metrics.update(stats)
        metrics["lr"] = lr(runner.update * cfg.n_epochs * cfg.n_minibatches) if callable(lr) else jnp.float32(lr)
        return runner.replace(params=params, opt_state=opt_state, update=runner.update + 1), metrics

    def train(key, n_updates: int | None = None):
        n = n_updates or cfg.n_updates
        return jax.lax.scan(lambda r, _: update(r), init(key), None, n)

    train.collect, train.optimise, train.loss_fn, train.grad_fn, train.networks = collect, optimise, loss_fn, grad_fn, nets
    train.tx = tx  # the optimiser (its state: ``jax.vmap(train.tx.init)(params)``)

    return init, update, train


# ---------------------------------------------------------------------------------------------
# Data parallelism
# ---------------------------------------------------------------------------------------------
_BATCHED_FIELDS = ("env_state", "timestep", "ep_score", "buffer", "pending")


def mesh_for(n_devices: int):
    """A 1-D ``("data",)`` mesh over the first ``n_devices`` devices (0 = all, across processes)."""
    from jax.sharding import Mesh

    devices = jax.devices()
    n = len(devices) if n_devices == 0 else n_devices
    if n > len(devices):
        raise ValueError(f"--devices {n}: only {len(devices)} device(s) available "
                         f"({', '.join(sorted({d.platform for d in devices}))})")
    return Mesh(np.array(devices[:n]), ("data",))


def jit_sharded(init, update, n_envs: int, n_devices: int):
    """``jit`` of ``init``/``update`` with the environment batch sharded over a device mesh.

    Parameters, optimiser states and the PRNG key are replicated; every leaf of the runner's
    environment fields (states, timesteps, running scores; DQN's buffers) is split along its
    leading (environment) axis. XLA's SPMD partitioner turns the loss's reductions into
    cross-device reductions, so gradients are averaged by the compiler. With one device this is
    plain ``jax.jit``. Works across processes after ``jax.distributed.initialize``.
    Returns ``(init_j, update_j, shardings)`` (``shardings`` is None without a mesh).
    """
    if n_devices == 1 and jax.process_count() == 1:
        return jax.jit(init), jax.jit(update), None
    from jax.sharding import NamedSharding, PartitionSpec as P

    mesh = mesh_for(n_devices)
    n = mesh.devices.size
    if n_envs % n:
        raise ValueError(f"n_envs ({n_envs}) must be divisible by the number of devices ({n})")
    replicated = NamedSharding(mesh, P())
    split_env = NamedSharding(mesh, P("data"))
    shape = jax.eval_shape(init, jax.random.key(0))

    fields = {}
    for f in dataclasses.fields(shape):
        leaf = getattr(shape, f.name)
        split = f.name in _BATCHED_FIELDS
        fields[f.name] = jax.tree.map(
            lambda x, split=split: split_env if split and x.ndim > 0 and x.shape[0] == n_envs else replicated, leaf)
    shardings = shape.replace(**fields)
    init_j = jax.jit(init, out_shardings=shardings)
    update_j = jax.jit(update, in_shardings=(shardings,), out_shardings=(shardings, replicated))
    return init_j, update_j, shardings


def _is_key(x) -> bool:
    """A typed PRNG key array (these cannot go through numpy)."""
    return jax.dtypes.issubdtype(getattr(x, "dtype", np.float32), jax.dtypes.prng_key)


def place(tree, shardings):
    """Put host arrays (e.g. a restored checkpoint, identical in every process) onto ``shardings``."""
    if shardings is None:
        return tree

    def put(x, s):
        if _is_key(x):
            return jax.device_put(x, s)
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, s, lambda idx: x[idx])

    return jax.tree.map(put, tree, shardings)


def barrier(name: str, timeout_s: int = 3600):
    """Wait until every process reaches ``name`` (the coordination service's barrier, not a
    collective: CPU collectives give up if a peer arrives 30 s late, e.g. still compiling)."""
    if jax.process_count() == 1:
        return
    from jax._src import distributed

    distributed.global_state.client.wait_at_barrier(name, timeout_s * 1000)


def gather(tree):
    """Fully addressable host copy of a (possibly multi-process sharded) pytree."""
    if jax.process_count() == 1:
        return jax.device_get(tree)
    from jax.experimental import multihost_utils

    def one(x):
        if _is_key(x):  # gathered through their key data
            impl = jax.random.key_impl(x)
            data = multihost_utils.process_allgather(jax.random.key_data(x), tiled=True)
            return jax.random.wrap_key_data(data, impl=impl)
        return multihost_utils.process_allgather(x, tiled=True)

    return jax.tree.map(one, tree)
