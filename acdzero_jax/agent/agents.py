"""The five ACDZero blue agents acting on CC4: observation views, search or actor, messages.

Parameters of the 5 agents are stacked on a leading axis and every per-agent computation is
``vmap``-ped over it. An agent decides only when it is idle (``obs.busy`` False): a submission
while its previous action runs would be discarded by the simulator -- and would still cost -1 if
it were a Restore -- so busy agents submit Sleep and their step is not a decision point.

Messages (8 bits per agent and step, received by the others on their Subnet nodes) follow a
fixed summary protocol of the sender's own observation (``summary_messages``); the paper does not
specify the content, and a fixed protocol keeps the action space that of the original.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any

import chex
import jax
import jax.numpy as jnp
import numpy as np

from acdzero_jax.envs.cc4 import actions as A
from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4 import obs_graph as G
from acdzero_jax.envs.cc4.obs_flat import flat_observation
from acdzero_jax.envs.cc4.state import BlueObservation
from acdzero_jax.agent.networks import AgentNetworks
from acdzero_jax.agent.search import SearchConfig, actor_policy, make_search, root_outputs

_ZONE_SLOTS = jnp.asarray(C.HOST_BLUE[None, :] == jnp.arange(C.N_BLUE)[:, None])  # [B, H]


def summary_messages(obs: BlueObservation) -> jax.Array:
    """bool[5, 8]: per agent, bits of its own zone this step -- process event, network event,
    process / network event in the last 10 steps, running Restore, running Remove, events on >= 2
    hosts, busy."""
    zone = _ZONE_SLOTS
    t = obs.t - 1
    recent = lambda last: (zone & (last[None, :] >= 0) & (t - last[None, :] < 10)).any(1)  # noqa: E731
    verb = jnp.asarray(A.ACTION_VERB)[jnp.arange(C.N_BLUE), obs.action]
    running = obs.remaining > 0
    hot = (zone & (obs.proc_event | obs.net_event)[None, :]).sum(1)
    return jnp.stack([(zone & obs.proc_event[None]).any(1), (zone & obs.net_event[None]).any(1),
                      recent(obs.last_proc), recent(obs.last_net), running & (verb == C.B_RESTORE),
                      running & (verb == C.B_REMOVE), hot >= 2, obs.busy], axis=1)


def capacity_count(fraction: float, n: int) -> int:
    """Items kept out of ``n`` by a capacity ``fraction`` in (0, 1]: ``ceil(fraction * n)``, at least 1."""
    return min(n, max(1, int(np.ceil(fraction * n))))


def decisions_first(decision, m: int):
    """int32[5, m]: per agent (row of ``decision`` [5, N]), the indices of its decision points
    first, in order, then its other entries -- the first ``m``."""
    return jnp.argsort(~decision, axis=1, stable=True)[:, :m]


def per_agent(tree):
    """``[B, 5, ...]`` -> ``[5, B, ...]``."""
    return jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), tree)


def split_agents(networks: AgentNetworks, fn_for, *args, in_axes=0):
    """``jax.vmap(fn_for(False), in_axes)(*args)`` over the leading agent axis, where the one-subnet
    agents (0..3) get ``fn_for(True)`` when the networks take compact graphs
    (``AgentNetworks.compact_graphs``): the one place the agents are split into the two groups.

    ``in_axes`` is ``jax.vmap``'s (a prefix of ``args``); arguments with axis None are shared by the
    agents. Outputs must have a leading agent axis (they are concatenated back in agent order).
    """
    if not (networks.compact_graphs and networks.observation == "graph"):
        return jax.vmap(fn_for(False), in_axes=in_axes)(*args)
    n = len(G.COMPACT_AGENTS)
    axes = in_axes if isinstance(in_axes, (tuple, list)) else (in_axes,) * len(args)

    def part(sl):
        def cut(ax, x):  # ax: None (shared), 0 (agent axis) or a pytree prefix of them
            if ax is None:
                return x
            if isinstance(ax, int):
                return jax.tree.map(lambda v: v[sl], x)
            return jax.tree.map(cut, ax, x, is_leaf=lambda v: v is None)

        return [cut(ax, a) for ax, a in zip(axes, args)]

    small = jax.vmap(fn_for(True), in_axes=in_axes)(*part(slice(0, n)))
    big = jax.vmap(fn_for(False), in_axes=in_axes)(*part(slice(n, None)))
    return jax.tree.map(lambda a, b: jnp.concatenate([a, b]), small, big)


def map_agents(networks: AgentNetworks, fn, params, views, *args):
    """``jax.vmap(fn)(params, views, *args)`` over the leading agent axis of every argument.

    ``views`` are per-agent observations ``[5, B, ...]``. When the networks take compact graphs
    (``AgentNetworks.compact_graphs``), the one-subnet agents (0..3) get theirs
    (``obs_graph.compact_graph``): the same outputs, with a third of the host-level work
    (:func:`split_agents`).
    """
    def fn_for(compact):
        return (lambda p, v, *a: fn(p, jax.vmap(G.compact_graph)(v), *a)) if compact else fn

    return split_agents(networks, fn_for, params, views, *args)


def search_agents(networks: AgentNetworks, search, params, views, valid, keys, train: bool):
    """``search`` (from ``search.make_search``) for every agent's ``[5, M, ...]`` views -> SearchOutput
    fields ``[5, M, ...]``: the roots per group of agents (``map_agents``: compact graphs for the
    one-subnet agents), then one search ``vmap``-ped over all 5 agents -- roots of both groups have
    the same shapes, and one search instead of two halves the number of (small, overhead-bound)
    tree operations per step. The vmap axis is named, so that the search takes its batch-wide
    choices (``SearchConfig.batched_root_expansion``) once for all agents."""
    roots = map_agents(networks, lambda p, o, v: root_outputs(networks, p, o, v), params, views, valid)
    from_root = functools.partial(search.from_root, train=train, axis_name="agent")
    return jax.vmap(from_root, axis_name="agent")(params, *roots, valid, keys)


@chex.dataclass(frozen=True)
class Decision:
    """What the agents did at one step, for a batch of environments (shapes [B, 5, ...])."""

    flat_actions: chex.Array  # int32[B, 5]: submitted to the simulator
    messages: chex.Array  # bool[B, 5, 8]
    action: chex.Array  # int32[B, 5]: graph action (Sleep when busy)
    decision: chex.Array  # bool[B, 5]: the agent was idle (a decision point)
    valid: chex.Array  # bool[B, 5, A]
    behaviour_logp: chex.Array  # f32[B, 5]: log pi_theta_old(action) (the actor at collection time)
    search_policy: chex.Array  # f32[B, 5, A] (the actor's own policy when no search runs)
    value: chex.Array  # f32[B, 5]: critic value (scaled)
    deferred: chex.Array  # bool[B, 5]: idle, but beyond the search capacity: waits a step (Sleep)
    # diagnostics of the search (where it ran; the actor's own values elsewhere)
    root_value: chex.Array  # f32[B, 5]: the search's value at the root (scaled; = value without search)
    search_differs: chex.Array  # bool[B, 5]: the search's choice is not the actor's most likely action


@dataclasses.dataclass(frozen=True)
class ACDZeroAgents:
    networks: AgentNetworks
    search_cfg: SearchConfig = SearchConfig()
    messages: str = "summary"  # "summary" | "none"
    # Fraction of a batch's environments searched per agent and step (1.0: all). Below 1, each
    # agent's deciding environments are searched first, up to ``ceil(search_capacity * B)`` of them
    # (a fixed size, so shapes stay static), and only those are passed through the networks: busy
    # agents' steps are no decision points and need neither search nor actor. Deciding agents
    # beyond the capacity (rare when it exceeds the decision rate, ~0.3-0.5 in training) are
    # handled as ``search_overflow`` says:
    # * "defer": they wait: they submit Sleep and decide at the next step (``Decision.deferred``;
    #   not a decision point) -- this changes when agents act;
    # * "full": at a step where any agent has more deciding environments than the capacity, all
    #   environments are searched instead (``lax.cond`` on one flag for the whole batch, so only
    #   the branch taken runs). Every decision is then searched when it comes, exactly as with
    #   capacity 1.0; only the random draws of the search differ (it runs on another batch).
    search_capacity: float = 1.0
    search_overflow: str = "defer"

    def __post_init__(self):
        if self.search_overflow not in ("defer", "full"):
            raise ValueError(f"search_overflow must be 'defer' or 'full', got {self.search_overflow!r}")

    def views(self, obs: BlueObservation):
        """Per-agent observations ``[B, 5, ...]``, valid masks ``[B, 5, A]`` and decision flags."""
        if self.networks.observation == "graph":
            views = jax.vmap(lambda o: G.graph_observation(o, self.networks.obs_version))(obs)
        else:
            views = jax.vmap(flat_observation)(obs).astype(jnp.float32)
        return views, jax.vmap(G.graph_action_mask)(obs), ~obs.busy

    def outgoing_messages(self, obs: BlueObservation):
        """The messages the agents send with their actions (``[B, 5, 8]``): a function of blue's own view."""
        if self.messages == "none":
            return jnp.zeros(obs.busy.shape + (C.MESSAGE_BITS,), bool)
        return jax.vmap(summary_messages)(obs)

    def decide(self, params: Any, obs: BlueObservation, key: jax.Array, search: bool, train: bool,
               act_with_search=True) -> Decision:
        """One decision for every agent of a batch of environments (``obs`` batched [B]).

        With ``search``, the search runs and its policy is returned as ``search_policy``; the action
        is the search's when ``act_with_search`` (a bool, may be traced) and otherwise sampled from
        the actor (the search then only provides distillation targets).
        """
        views, valid, decision = self.views(obs)
        k_search, k_actor = jax.random.split(key)
        keys = jax.random.split(k_search, C.N_BLUE)
        idle = decision
        if search:
            out = self._search(params, per_agent(views), per_agent(valid), per_agent(decision), keys, train)
            decision = decision & out.searched.T
            # PPO's baseline is the critic's root value (not the search value), and its ratio is taken
            # against the actor at collection time (see train.py)
            # only searched agents decide (the others submit Sleep), so the actor's own sample is
            # needed only when not acting with the search (a scalar: the draw is skipped otherwise)
            action = jax.lax.cond(
                act_with_search, lambda: out.action,
                lambda: jax.random.categorical(k_actor, out.prior_logits, -1).astype(jnp.int32))
            weights, value, root_value = out.action_weights, out.prior_value, out.root_value
            logp = jnp.take_along_axis(jax.nn.log_softmax(out.prior_logits, -1), action[..., None], -1)[..., 0]
            differs = out.action != jnp.argmax(out.prior_logits, -1)
        else:
            act = actor_policy(self.networks)
            action, logits, value = map_agents(self.networks, lambda p, o, v, k: act(p, o, v, k, greedy=not train),
                                               params, per_agent(views), per_agent(valid), keys)
            weights = jax.nn.softmax(logits, -1)
            logp = jnp.take_along_axis(jax.nn.log_softmax(logits, -1), action[..., None], -1)[..., 0]
            root_value, differs = value, jnp.zeros(action.shape, bool)
        action, weights, logp, value, root_value, differs = (
            per_agent(x) for x in (action, weights, logp, value, root_value, differs))
        action = jnp.where(decision, action, G.SLEEP_ACTION)
        return Decision(flat_actions=G.graph_to_flat(action), messages=self.outgoing_messages(obs), action=action,
                        decision=decision, valid=valid, behaviour_logp=logp, search_policy=weights, value=value,
                        deferred=idle & ~decision, root_value=root_value, search_differs=differs & decision)

    def search_batch(self, n: int) -> int:
        """Environments searched per agent and step out of ``n`` (``ceil(search_capacity * n)``)."""
        return capacity_count(self.search_capacity, n)

    def _search(self, params, views, valid, decision, keys, train: bool):
        """Per-agent search over ``[5, B, ...]`` inputs -> SearchResult fields ``[5, B, ...]``."""
        n = valid.shape[1]
        m = self.search_batch(n)
        if m >= n:
            return self._search_all(params, views, valid, keys, train)
        if self.search_overflow == "defer":
            return self._search_first(params, views, valid, decision, keys, train, m)
        overflow = (decision.sum(1) > m).any()
        return jax.lax.cond(overflow, lambda: self._search_all(params, views, valid, keys, train),
                            lambda: self._search_first(params, views, valid, decision, keys, train, m))

    def _search_views(self, params, views, valid, keys, train: bool):
        return search_agents(self.networks, make_search(self.networks, self.search_cfg), params, views, valid,
                             keys, train)

    def _search_all(self, params, views, valid, keys, train: bool):
        out = self._search_views(params, views, valid, keys, train)
        return _SearchResult(action=out.action, action_weights=out.action_weights, prior_logits=out.prior_logits,
                             prior_value=out.prior_value, root_value=out.root_value,
                             searched=jnp.ones(valid.shape[:2], bool))

    def _search_first(self, params, views, valid, decision, keys, train: bool, m: int):
        """Search each agent's first ``m`` deciding environments (the others count as not searched)."""
        order = decisions_first(decision, m)  # [5, m]: deciding environments first

        def pick(x):
            return jnp.take_along_axis(x, order.reshape(order.shape + (1,) * (x.ndim - 2)), axis=1)

        out = self._search_views(params, jax.tree.map(pick, views), pick(valid), keys, train)
        rows = jnp.arange(C.N_BLUE)[:, None]
        searched = jnp.zeros(valid.shape[:2], bool).at[rows, order].set(pick(decision))

        def scatter(x, base=None):
            base = jnp.zeros(valid.shape[:2] + x.shape[2:], x.dtype) if base is None else base
            return base.at[rows, order].set(x)

        # environments not searched are no decision points, so their fields are never used (the
        # policy there is uniform over valid actions and the logits are zero)
        uniform = valid / jnp.maximum(valid.sum(-1, keepdims=True), 1)
        return _SearchResult(action=scatter(out.action), action_weights=scatter(out.action_weights, uniform),
                             prior_logits=scatter(out.prior_logits), prior_value=scatter(out.prior_value),
                             root_value=scatter(out.root_value),
                             searched=searched)

    def act(self, params, obs: BlueObservation, key, search: bool = False, greedy: bool = False,
            search_explore: bool = False):
        """Deployment: actions for one environment (unbatched ``obs``) -> (flat int32[5], bool[5, 8]).

        ``search=False`` is the paper's deployment mode: the distilled actor alone, sampling from
        ``pi_theta`` (``greedy=True``: its argmax -- markedly worse for these entropy-regularised
        policies, which rely on acting stochastically). ``search=True`` runs MCTS at the evaluation
        temperature (0.1); ``search_explore=True`` runs it as in training instead (root noise and
        temperature 1.0 for MuZero search, Gumbel noise for Gumbel search), i.e. sampling.
        """
        batched = jax.tree.map(lambda x: x[None], obs)
        train = search_explore if search else not greedy
        d = self.decide(params, batched, key, search=search, train=train)
        return d.flat_actions[0], d.messages[0]


@chex.dataclass(frozen=True)
class _SearchResult:
    action: chex.Array  # int32[5, B] (meaningful where ``searched``)
    action_weights: chex.Array  # f32[5, B, A]: pi_mcts (uniform over valid actions where not searched)
    prior_logits: chex.Array  # f32[5, B, A]: masked actor logits (zero where not searched)
    prior_value: chex.Array  # f32[5, B]
    root_value: chex.Array  # f32[5, B]: the search's value at the root
    searched: chex.Array  # bool[5, B]: a decision was searched (the others are busy or deferred)
