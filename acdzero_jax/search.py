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

    def __post_init__(self):
        if self.policy not in ("muzero", "gumbel"):
            raise ValueError(f"SearchConfig.policy must be 'muzero' or 'gumbel', got {self.policy!r}")
        if self.num_simulations < 1:
            raise ValueError("SearchConfig.num_simulations must be >= 1")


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


def make_search(networks: AgentNetworks, cfg: SearchConfig):
    """Returns ``search(params, obs, valid, key, train) -> SearchOutput`` for batched observations.

    ``obs``: a batch ``[B, ...]`` of one agent's observations (graph or flat, as the networks say);
    ``valid``: bool[B, A]; ``train``: Python bool (training adds exploration noise and uses the
    training temperature).
    """
    c_base = 1e12 if cfg.pb_c_base is None else cfg.pb_c_base  # log((N + c_base + 1)/c_base) -> 0

    def root_and_table(params, obs, valid):
        root = jax.vmap(networks.represent, in_axes=(None, 0))(params, obs)
        logits, value = jax.vmap(networks.predict, in_axes=(None, 0, 0))(params, root.latent, root.keys)
        return root, masked_logits(logits, valid), value

    def recurrent_fn(rparams, rng, action, embedding):
        del rng
        params, keys, valid = rparams
        nxt, reward = jax.vmap(networks.dynamics, in_axes=(None, 0, 0, 0))(params, embedding, keys, action)
        logits, value = jax.vmap(networks.predict, in_axes=(None, 0, 0))(params, nxt, keys)
        discount = cfg.gamma ** _ACTION_DURATION[action].astype(jnp.float32)
        return mctx.RecurrentFnOutput(reward=reward, discount=discount, prior_logits=masked_logits(logits, valid),
                                      value=value), nxt

    def search(params, obs, valid, key, train: bool) -> SearchOutput:
        root, logits, value = root_and_table(params, obs, valid)
        root_out = mctx.RootFnOutput(prior_logits=logits, value=value, embedding=root.latent)
        k_search, k_act = jax.random.split(key)
        temperature = cfg.train_temperature if train else cfg.eval_temperature
        if cfg.policy == "muzero":
            out = mctx.muzero_policy(
                params=(params, root.keys, valid), rng_key=k_search, root=root_out, recurrent_fn=recurrent_fn,
                num_simulations=cfg.num_simulations, invalid_actions=~valid,
                dirichlet_fraction=cfg.dirichlet_fraction if train else 0.0, dirichlet_alpha=cfg.dirichlet_alpha,
                pb_c_init=cfg.pb_c_init, pb_c_base=c_base, temperature=temperature)
            weights = out.action_weights
            # the action mctx sampled ~ weights ** (1 / temperature)
            tempered = jnp.where(weights > 0, jnp.log(jnp.maximum(weights, 1e-30)) / temperature, -jnp.inf)
            logp = jax.nn.log_softmax(tempered)[jnp.arange(weights.shape[0]), out.action]
        else:
            out = mctx.gumbel_muzero_policy(
                params=(params, root.keys, valid), rng_key=k_search, root=root_out, recurrent_fn=recurrent_fn,
                num_simulations=cfg.num_simulations, invalid_actions=~valid,
                max_num_considered_actions=cfg.max_num_considered_actions, gumbel_scale=1.0 if train else 0.0,
                qtransform=functools.partial(mctx.qtransform_completed_by_mix_value,
                                             value_scale=cfg.gumbel_value_scale))
            weights = out.action_weights
            logp = jnp.log(jnp.maximum(weights[jnp.arange(weights.shape[0]), out.action], 1e-8))
        del k_act
        return SearchOutput(action=out.action.astype(jnp.int32), action_weights=weights,
                            root_value=out.search_tree.node_values[:, 0], prior_value=value, prior_logits=logits,
                            behaviour_logp=logp, tree=out.search_tree)

    return search


def actor_policy(networks: AgentNetworks):
    """The distilled actor alone (deployment mode): ``act(params, obs, valid, key, greedy)``."""

    def act(params, obs, valid, key, greedy: bool = True):
        root = jax.vmap(networks.represent, in_axes=(None, 0))(params, obs)
        logits, value = jax.vmap(networks.predict, in_axes=(None, 0, 0))(params, root.latent, root.keys)
        logits = masked_logits(logits, valid)
        action = jnp.argmax(logits, -1) if greedy else jax.random.categorical(key, logits, -1)
        return action.astype(jnp.int32), logits, value

    return act
