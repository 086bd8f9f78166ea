"""MuZero-style search in the learnt latent space (mctx), for a batch of one agent's decisions.

``root_fn`` = representation ``h`` + prediction ``f``; ``recurrent_fn`` = dynamics ``g`` (action
embedding + GRU), reward head ``R`` and ``f`` again. Invalid actions are masked at the root via
mctx's ``invalid_actions`` *and* inside ``recurrent_fn`` (mctx only masks the root): the action
set of an agent does not change inside an imagined trajectory, so the root's mask applies at
every depth (illegal logits are set to the dtype's minimum, as Pgx's AlphaZero does).

Defaults follow the paper: ``mctx.muzero_policy`` with 16 simulations, Dirichlet root noise
(alpha 0.3, fraction 0.25), pUCT with dynamic c1 (c_base 19652, c_init 1.25), temperature 1.0
when training and 0.1 when evaluating. ``policy="gumbel"`` uses ``mctx.gumbel_muzero_policy``
instead (Gumbel noise when training, none when evaluating).

Value scale: the networks predict rewards and values in *scaled* units (``reward_scale`` times
the team reward, 0.1 by default, so a typical step is -0.05..-2 and values stay within about
-100..0). Inside the tree, mctx's default ``qtransform_by_parent_and_siblings`` min-max normalises
Q-values per node, so the pUCT trade-off does not depend on the reward scale. The discount of an
imagined transition is ``gamma ** duration(action)``: a decision takes as many steps as its action
(Restore 5, Remove 3, Analyse/DeployDecoy 2, others 1).
"""
from __future__ import annotations

import dataclasses
import functools

import chex
import jax
import jax.numpy as jnp
import mctx

from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4 import obs_graph as G
from acdzero_jax.networks import AgentNetworks

_ACTION_DURATION = jnp.asarray(C.BLUE_DURATION[G.GRAPH_ACTION_VERB])


@dataclasses.dataclass(frozen=True)
class SearchConfig:
    """Search hyper-parameters (paper defaults). ``fixed_c1`` ablation: ``pb_c_base=None``."""

    policy: str = "muzero"  # "muzero" | "gumbel"
    num_simulations: int = 16
    dirichlet_alpha: float = 0.3
    dirichlet_fraction: float = 0.25  # 0 = the "no Dirichlet noise" ablation
    pb_c_init: float = 1.25
    pb_c_base: float | None = 19652.0  # None: constant c1 = pb_c_init (the "fixed c1" ablation)
    train_temperature: float = 1.0
    eval_temperature: float = 0.1
    gamma: float = 0.99
    max_num_considered_actions: int = 16  # gumbel only
    gumbel_value_scale: float = 0.1  # gumbel only: weight of the completed Q-values in the improved policy
    # gumbel only: 0 = the tree spans all actions; C > 0 = it spans the C root candidates with the largest
    # Gumbel-perturbed prior (see ``candidate_gumbel_policy``; must exceed max_num_considered_actions)
    num_candidates: int = 0

    def __post_init__(self):
        if self.policy not in ("muzero", "gumbel"):
            raise ValueError(f"SearchConfig.policy must be 'muzero' or 'gumbel', got {self.policy!r}")
        if self.num_simulations < 1:
            raise ValueError("SearchConfig.num_simulations must be >= 1")
        if self.num_candidates:
            if self.policy != "gumbel":
                raise ValueError("SearchConfig.num_candidates applies to policy 'gumbel' only "
                                 f"(got policy {self.policy!r}); use num_candidates=0")
            if self.num_candidates <= self.max_num_considered_actions:
                raise ValueError(f"SearchConfig.num_candidates ({self.num_candidates}) must exceed "
                                 f"max_num_considered_actions ({self.max_num_considered_actions}) or be 0")


@chex.dataclass(frozen=True)
class SearchOutput:
    action: chex.Array  # int32[B]: the action to take (sampled with the mode's temperature)
    action_weights: chex.Array  # f32[B, A]: search policy pi_mcts (normalised visit counts / Gumbel policy)
    root_value: chex.Array  # f32[B]: search value at the root (scaled units)
    prior_value: chex.Array  # f32[B]: the critic's value at the root (before search)
    prior_logits: chex.Array  # f32[B, A]: the distilled actor's masked logits at the root
    behaviour_logp: chex.Array  # f32[B]: log-probability of ``action`` under the sampling policy
    tree: object = None  # the mctx search tree (for inspection; dropped by jit when unused)


def masked_logits(logits, valid):
    return jnp.where(valid, logits, jnp.finfo(logits.dtype).min)


def root_outputs(networks: AgentNetworks, params, obs, valid):
    """Representation + prediction for a batch of one agent's observations.

    Returns ``(root, masked_logits f32[B, A], value f32[B])`` -- the search's root and the actor.
    """
    root = jax.vmap(networks.represent, in_axes=(None, 0))(params, obs)
    logits, value = jax.vmap(networks.predict, in_axes=(None, 0, 0))(params, root.latent, root.keys)
    return root, masked_logits(logits, valid), value


def make_search(networks: AgentNetworks, cfg: SearchConfig):
    """Returns ``search(params, obs, valid, key, train) -> SearchOutput`` for batched observations.

    ``obs``: a batch ``[B, ...]`` of one agent's observations (graph or flat, as the networks say);
    ``valid``: bool[B, A]; ``train``: Python bool (training adds exploration noise and uses the
    training temperature). ``search.from_root(params, root, logits, value, valid, key, train)``
    searches from precomputed :func:`root_outputs` (so a caller that also needs the actor's
    outputs computes the representation once).
    """
    from_root = make_root_search(networks, cfg)

    def search(params, obs, valid, key, train: bool) -> SearchOutput:
        root, logits, value = root_outputs(networks, params, obs, valid)
        return from_root(params, root, logits, value, valid, key, train)

    search.from_root = from_root
    return search


def make_root_search(networks: AgentNetworks, cfg: SearchConfig):
    """``from_root(params, root, logits, value, valid, key, train) -> SearchOutput`` (see make_search)."""
    c_base = 1e12 if cfg.pb_c_base is None else cfg.pb_c_base  # log((N + c_base + 1)/c_base) -> 0

    def recurrent_fn(rparams, rng, action, embedding):
        del rng
        params, keys, valid = rparams
        nxt, reward = jax.vmap(networks.dynamics, in_axes=(None, 0, 0, 0))(params, embedding, keys, action)
        logits, value = jax.vmap(networks.predict, in_axes=(None, 0, 0))(params, nxt, keys)
        discount = cfg.gamma ** _ACTION_DURATION[action].astype(jnp.float32)
        return mctx.RecurrentFnOutput(reward=reward, discount=discount, prior_logits=masked_logits(logits, valid),
                                      value=value), nxt

    qtransform = functools.partial(mctx.qtransform_completed_by_mix_value, value_scale=cfg.gumbel_value_scale)

    def from_root(params, root, logits, value, valid, key, train: bool) -> SearchOutput:
        root_out = mctx.RootFnOutput(prior_logits=logits, value=value, embedding=root.latent)
        key, _ = jax.random.split(key)  # (the second half was reserved for sampling; kept for reproducibility)
        temperature = cfg.train_temperature if train else cfg.eval_temperature
        if cfg.policy == "muzero":
            out = mctx.muzero_policy(
                params=(params, root.keys, valid), rng_key=key, root=root_out, recurrent_fn=recurrent_fn,
                num_simulations=cfg.num_simulations, invalid_actions=~valid,
                dirichlet_fraction=cfg.dirichlet_fraction if train else 0.0, dirichlet_alpha=cfg.dirichlet_alpha,
                pb_c_init=cfg.pb_c_init, pb_c_base=c_base, temperature=temperature)
            weights = out.action_weights
            # the action mctx sampled ~ weights ** (1 / temperature)
            tempered = jnp.where(weights > 0, jnp.log(jnp.maximum(weights, 1e-30)) / temperature, -jnp.inf)
            logp = jax.nn.log_softmax(tempered)[jnp.arange(weights.shape[0]), out.action]
        else:
            kw = dict(params=(params, root.keys, valid), rng_key=key, root=root_out, recurrent_fn=recurrent_fn,
                      num_simulations=cfg.num_simulations, invalid_actions=~valid,
                      max_num_considered_actions=cfg.max_num_considered_actions, gumbel_scale=1.0 if train else 0.0,
                      qtransform=qtransform)
            if cfg.num_candidates:
                out = candidate_gumbel_policy(num_candidates=cfg.num_candidates, **kw)
            else:
                out = mctx.gumbel_muzero_policy(**kw)
            weights = out.action_weights
            logp = jnp.log(jnp.maximum(weights[jnp.arange(weights.shape[0]), out.action], 1e-8))
        return SearchOutput(action=out.action.astype(jnp.int32), action_weights=weights,
                            root_value=out.search_tree.node_values[:, 0], prior_value=value, prior_logits=logits,
                            behaviour_logp=logp, tree=out.search_tree)

    return from_root


def candidate_gumbel_policy(params, rng_key, root, recurrent_fn, num_simulations, invalid_actions, *,
                            num_candidates: int, max_num_considered_actions: int, gumbel_scale, qtransform):
    """``mctx.gumbel_muzero_policy`` with the tree restricted to ``num_candidates`` root actions.

    ``params = (net_params, keys [B, ...] (networks.Root.keys), valid [B, A])`` and ``recurrent_fn`` as
    for the full search (actions index the full action set). The Gumbel noise ``g`` is drawn over all A actions
    exactly as mctx draws it; the candidates are the top ``C`` of ``prior_logits + g`` over valid
    actions (all valid actions when there are at most C). mctx then searches a tree whose nodes
    have C children; at the root it uses the same ``g`` and the unperturbed prior. The improved
    policy is returned over all A actions: ``softmax(prior_logits + sigma(completed Q))``, where the
    actions outside the candidates are unvisited and completed with the mixed value, as in mctx.

    Why: the tree's per-node arrays are ``[B, num_simulations + 1, num_children]``, so with 242
    actions most of a 16-simulation search is spent updating children that are never visited
    (BENCHMARKS.md). Exactness: Gumbel MuZero only visits root actions among the top
    ``max_num_considered_actions`` (m) of ``prior_logits + g``, which are candidates since C > m,
    and min-max normalisation of the completed Q-values sees the same set of values because some
    candidate is always unvisited. Hence when no simulation descends below a root child (for
    example ``num_simulations <= m`` with at least m valid actions: sequential halving's first
    phase visits m distinct children), and also whenever all valid actions are candidates, the
    output equals ``mctx.gumbel_muzero_policy``'s (tested). Otherwise imagined trajectories below
    the root choose among the candidates only, as in Sampled MuZero (Hubert et al., 2021).
    """
    net_params, keys, valid = params
    rng_key, gumbel_rng = jax.random.split(rng_key)  # the same draw as mctx.gumbel_muzero_policy's
    prior = masked_logits(root.prior_logits, ~invalid_actions)
    gumbel = gumbel_scale * jax.random.gumbel(gumbel_rng, shape=prior.shape, dtype=prior.dtype)
    _, cand = jax.lax.top_k(jnp.where(invalid_actions, -jnp.inf, prior + gumbel), num_candidates)  # [B, C]
    take = functools.partial(jnp.take_along_axis, indices=cand, axis=-1)
    cand_invalid = take(invalid_actions)

    def sub_recurrent_fn(sub_params, rng, action, embedding):
        cand_, nets_params = sub_params
        full_action = jnp.take_along_axis(cand_, action[:, None], -1)[:, 0]
        out, nxt = recurrent_fn((nets_params, keys, valid), rng, full_action, embedding)
        return out.replace(prior_logits=jnp.take_along_axis(out.prior_logits, cand_, -1)), nxt

    sub_root = root.replace(prior_logits=take(prior))
    tree = mctx.search(
        params=(cand, net_params), rng_key=rng_key, root=sub_root, recurrent_fn=sub_recurrent_fn,
        root_action_selection_fn=functools.partial(
            mctx.gumbel_muzero_root_action_selection, num_simulations=num_simulations,
            max_num_considered_actions=max_num_considered_actions, qtransform=qtransform),
        interior_action_selection_fn=functools.partial(mctx.gumbel_muzero_interior_action_selection,
                                                       qtransform=qtransform),
        num_simulations=num_simulations, invalid_actions=cand_invalid,
        extra_data=mctx.GumbelMuZeroExtraData(root_gumbel=take(gumbel)))
    visits = tree.summary().visit_counts  # [B, C]
    considered_visit = visits.max(-1, keepdims=True)
    completed = jax.vmap(qtransform, in_axes=(0, None))(tree, tree.ROOT_INDEX)  # [B, C]
    sub_prior = sub_root.prior_logits
    # sequential halving's final choice (mctx's score_considered), among the candidates
    score = jnp.maximum(-1e9, take(gumbel) + sub_prior - sub_prior.max(-1, keepdims=True) + completed)
    score = jnp.where((visits == considered_visit) & ~cand_invalid, score, -jnp.inf)
    action = jnp.take_along_axis(cand, jnp.argmax(score, -1)[:, None], -1)[:, 0]
    # completed Q over all actions: candidates' from the tree, the rest unvisited (= an unvisited candidate's)
    unvisited = visits == 0
    fill = (completed * unvisited).sum(-1) / jnp.maximum(unvisited.sum(-1), 1)
    rows = jnp.arange(prior.shape[0])[:, None]
    completed_all = jnp.broadcast_to(fill[:, None], prior.shape).at[rows, cand].set(completed)
    weights = jax.nn.softmax(masked_logits(prior + completed_all, ~invalid_actions))
    return mctx.PolicyOutput(action=action, action_weights=weights, search_tree=tree)


def actor_policy(networks: AgentNetworks):
    """The distilled actor alone (deployment mode): ``act(params, obs, valid, key, greedy)``."""

    def act(params, obs, valid, key, greedy: bool = True):
        _, logits, value = root_outputs(networks, params, obs, valid)
        action = jnp.argmax(logits, -1) if greedy else jax.random.categorical(key, logits, -1)
        return action.astype(jnp.int32), logits, value

    return act
