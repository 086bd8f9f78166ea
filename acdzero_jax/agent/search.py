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
from acdzero_jax.agent.networks import AgentNetworks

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
    # gumbel with num_candidates only: when every simulation must expand a new child of the root
    # (num_simulations <= max_num_considered_actions and at least num_simulations valid candidates
    # at every root of the batch), evaluate those children in one batched network call and write
    # the tree mctx.search would build, instead of running mctx's 16 sequential simulations; the
    # same output (``root_children_tree``, tested). False: always mctx.search.
    batched_root_expansion: bool = True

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


def one_step_values(networks: AgentNetworks, gamma: float, params, obs, actions):
    """The model's value of taking each of ``actions`` at one agent's observations: ``R(s, a) +
    gamma^duration(a) V(g(s, a))``, what the search's recurrent step scores a root child with (the
    network's scaled units). ``obs``: a batch ``[B, ...]`` of one agent's observations; ``actions``
    int32[B, C] graph actions. Returns f32[B, C]."""
    root = jax.vmap(networks.represent, in_axes=(None, 0))(params, obs)

    def one(latent, keys, acts):
        def q(a):
            nxt, reward = networks.dynamics(params, latent, keys, a)
            _, value = networks.predict(params, nxt, keys)
            return reward + gamma ** _ACTION_DURATION[a].astype(jnp.float32) * value
        return jax.vmap(q)(acts)

    return jax.vmap(one)(root.latent, root.keys, actions)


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
    """``from_root(params, root, logits, value, valid, key, train, axis_name=None) -> SearchOutput``
    (see make_search). ``axis_name``: when ``from_root`` is ``vmap``-ped (over agents), that vmap's
    axis name, so that the choice of ``SearchConfig.batched_root_expansion``'s path is taken once for
    all of them (a data-dependent ``lax.cond`` under ``vmap`` would otherwise run both paths)."""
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

    def from_root(params, root, logits, value, valid, key, train: bool, axis_name=None) -> SearchOutput:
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
                out = candidate_gumbel_policy(num_candidates=cfg.num_candidates,
                                              batched_root_expansion=cfg.batched_root_expansion,
                                              axis_name=axis_name, **kw)
            else:
                out = mctx.gumbel_muzero_policy(**kw)
            weights = out.action_weights
            logp = jnp.log(jnp.maximum(weights[jnp.arange(weights.shape[0]), out.action], 1e-8))
        return SearchOutput(action=out.action.astype(jnp.int32), action_weights=weights,
                            root_value=out.search_tree.node_values[:, 0], prior_value=value, prior_logits=logits,
                            behaviour_logp=logp, tree=out.search_tree)

    return from_root


def candidate_gumbel_policy(params, rng_key, root, recurrent_fn, num_simulations, invalid_actions, *,
                            num_candidates: int, max_num_considered_actions: int, gumbel_scale, qtransform,
                            batched_root_expansion: bool = True, axis_name=None):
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

    Batched root expansion (``batched_root_expansion``, the default): with ``num_simulations`` (n)
    <= m and at least n valid candidates at every root, sequential halving's first phase gives
    every simulation a new root child, the next best of ``prior + g`` -- candidate ``i`` is
    expanded by simulation ``i``, and no simulation goes deeper. Then the n children are evaluated
    in one batched ``recurrent_fn`` call and the tree mctx.search would build is written directly
    (:func:`root_children_tree`; equal field by field, tested -- mctx ranks the unvisited children
    by ``g + prior - max(prior)``, so two candidates whose ``prior + g`` agree to float rounding may
    be taken in the other order), instead of n sequential
    simulations of small gathers, scatters and ``while`` loops. Any other batch runs mctx.search
    (a ``lax.cond`` on one flag for the whole batch; under ``vmap``, pass the vmapped axis's
    ``axis_name`` so that the flag is reduced over it and only one branch runs).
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
    tree_search = functools.partial(
        mctx.search, rng_key=rng_key, root=sub_root,
        root_action_selection_fn=functools.partial(
            mctx.gumbel_muzero_root_action_selection, num_simulations=num_simulations,
            max_num_considered_actions=max_num_considered_actions, qtransform=qtransform),
        interior_action_selection_fn=functools.partial(mctx.gumbel_muzero_interior_action_selection,
                                                       qtransform=qtransform),
        num_simulations=num_simulations, invalid_actions=cand_invalid,
        extra_data=mctx.GumbelMuZeroExtraData(root_gumbel=take(gumbel)))
    n = num_simulations

    def deep():
        return tree_search(params=(cand, net_params), recurrent_fn=sub_recurrent_fn)

    def shallow():
        # every simulation expands a new root child, the i-th best candidate (see the docstring):
        # evaluate the first n candidates in one batched call and write the tree mctx would build
        # (one key per child, so that a stochastic recurrent_fn draws independently for each; the
        # keys are not mctx's per-simulation keys, which only matters to such a recurrent_fn)
        out, nxt = jax.vmap(sub_recurrent_fn, in_axes=(None, 0, 1, None), out_axes=1)(
            (cand, net_params), jax.random.split(rng_key, n), jnp.broadcast_to(jnp.arange(n), (cand.shape[0], n)),
            root.embedding)
        return root_children_tree(sub_root, out, nxt, cand_invalid, take(gumbel))

    if n > min(max_num_considered_actions, num_candidates) or not batched_root_expansion:
        tree = deep()
    else:
        ok = jnp.all((~cand_invalid).sum(-1) >= n)
        if axis_name is not None:
            ok = jax.lax.pmin(ok.astype(jnp.int32), axis_name) > 0
        tree = jax.lax.cond(ok, shallow, deep)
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


def root_children_tree(root: mctx.RootFnOutput, children: mctx.RecurrentFnOutput, embeddings, invalid_actions,
                       root_gumbel) -> mctx.Tree:
    """The Gumbel MuZero search tree after ``n`` simulations that each expanded a new child of the root.

    ``children`` ([B, n] fields, prior logits [B, n, A]) and ``embeddings`` ([B, n, ...]) are the
    ``recurrent_fn`` outputs of root actions ``0..n-1``, expanded in this order (node ``i + 1`` is
    action ``i``); ``invalid_actions`` bool[B, A]. The fields are those ``mctx.search`` writes
    (``expand`` + ``backward`` at depth one); the root's value is the mean of its value and the
    children's ``reward + discount * value`` (mctx's running mean, up to rounding; tested).
    """
    B, n = children.reward.shape
    A = root.prior_logits.shape[-1]
    pad = lambda x, fill=0: jnp.concatenate(  # noqa: E731  [B, n] -> [B, A]
        [x, jnp.full((B, A - n), fill, x.dtype)], axis=1)
    on_root = lambda row, fill=0: jnp.concatenate(  # noqa: E731  root row [B, A] -> [B, n + 1, A]
        [row[:, None], jnp.full((B, n, A), fill, row.dtype)], axis=1)
    below_root = lambda x, first: jnp.concatenate([jnp.full((B, 1), first, x.dtype), x], axis=1)  # noqa: E731
    q = children.reward + children.discount * children.value
    root_value = (root.value + q.sum(-1)) / (n + 1.0)
    actions = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32), (B, n))
    return mctx.Tree(
        node_visits=below_root(jnp.ones((B, n), jnp.int32), n + 1),
        raw_values=jnp.concatenate([root.value[:, None], children.value], axis=1),
        node_values=jnp.concatenate([root_value[:, None], children.value], axis=1),
        parents=below_root(jnp.zeros((B, n), jnp.int32), mctx.Tree.NO_PARENT),
        action_from_parent=below_root(actions, mctx.Tree.NO_PARENT),
        children_index=on_root(pad(actions + 1, mctx.Tree.UNVISITED), mctx.Tree.UNVISITED),
        children_prior_logits=jnp.concatenate([root.prior_logits[:, None], children.prior_logits], axis=1),
        children_values=on_root(pad(children.value)),
        children_visits=on_root(pad(jnp.ones((B, n), jnp.int32))),
        children_rewards=on_root(pad(children.reward)),
        children_discounts=on_root(pad(children.discount)),
        embeddings=jax.tree.map(lambda r, e: jnp.concatenate([r[:, None], e], axis=1), root.embedding, embeddings),
        root_invalid_actions=invalid_actions,
        extra_data=mctx.GumbelMuZeroExtraData(root_gumbel=root_gumbel))


def actor_policy(networks: AgentNetworks):
    """The distilled actor alone (deployment mode): ``act(params, obs, valid, key, greedy)``."""

    def act(params, obs, valid, key, greedy: bool = True):
        _, logits, value = root_outputs(networks, params, obs, valid)
        action = jnp.argmax(logits, -1) if greedy else jax.random.categorical(key, logits, -1)
        return action.astype(jnp.int32), logits, value

    return act
