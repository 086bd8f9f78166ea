"""Turn a run folder (or a reference policy name) into an acting function for evaluation."""
from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path

import jax

from acdzero_jax import checkpoint as ckpt


def load_run_config(run_dir: str | Path):
    from acdzero_jax.config import from_dict

    p = Path(run_dir) / "config.json"
    if not p.exists():
        raise ckpt.CheckpointError(f"{run_dir} is not a run folder (no config.json)")
    try:
        meta = json.loads(p.read_text())
        return from_dict(meta["train"]), meta
    except (KeyError, TypeError, ValueError) as e:
        raise ckpt.CheckpointError(f"{p}: not a valid run config ({e})") from e


def with_search_settings(cfg, items) -> "TrainConfig":
    """``cfg`` with its ``SearchConfig`` fields changed by ``key=value`` strings (validated)."""
    from acdzero_jax.config import apply_overrides
    from acdzero_jax.search import SearchConfig

    keys = [f.name for f in dataclasses.fields(SearchConfig)]
    for item in items:
        key = item.split("=", 1)[0].strip()
        if "=" not in item or key not in keys:
            raise ValueError(f"search setting {item!r}: expected key=value with key one of {', '.join(keys)}")
    return apply_overrides(cfg, [f"search.{x.strip()}" for x in items])  # SearchConfig checks the result


def load_act(run_dir: str | Path, search: bool = False, expect_algo: str | None = None, greedy: bool = False,
             search_explore: bool = False, search_set: tuple[str, ...] = ()):
    """``(act(obs, key) -> (flat actions int32[5], messages bool[5, 8]), info)`` for one environment.

    ``search=True`` runs the MCTS at evaluation temperature (ACDZero only; with ``search_explore``
    with its training-time exploration instead); otherwise the
    distilled actor acts alone (the paper's deployment mode), sampling from its policy unless
    ``greedy``. DQN policies are always greedy. ``search_set`` changes the search's settings for
    this evaluation (``SearchConfig`` fields as ``key=value``, e.g. ``num_simulations=64``); the
    networks are the checkpoint's.
    """
    act, params, info = load_policy_fn(run_dir, search, expect_algo, greedy, search_explore, search_set)
    return functools.partial(act, params), info


def load_policy_fn(run_dir: str | Path, search: bool = False, expect_algo: str | None = None, greedy: bool = False,
                   search_explore: bool = False, search_set: tuple[str, ...] = ()):
    """``(act(params, obs, key), params, info)``: :func:`load_act` with the parameters as an argument,
    so one compiled evaluation serves every checkpoint of a configuration (e.g. a run's snapshots)."""
    cfg, meta = load_run_config(run_dir)
    if search_set:
        if not search:
            raise ValueError("search settings (--search-set) need --search")
        cfg = with_search_settings(cfg, search_set)
    if expect_algo and cfg.algo != expect_algo:
        raise ckpt.CheckpointError(f"{run_dir}: checkpoint is algo {cfg.algo!r}, expected {expect_algo!r}")
    if cfg.algo == "dqn_flat":
        from acdzero_jax.dqn import QNet, dqn_policy
        import jax.numpy as jnp
        from acdzero_jax.envs.cc4.obs_flat import FLAT_SIZE

        net = QNet(cfg.dqn.hidden)
        tmpl = jax.vmap(lambda k: net.init(k, jnp.zeros(FLAT_SIZE)))(jax.random.split(jax.random.key(0), 5))
        params, info = ckpt.load_policy(run_dir, tmpl, expect={"algo": cfg.algo}, obs=ckpt.obs_version("mlp"))
        if search:
            raise ValueError("--search needs an ACDZero checkpoint (this one is dqn_flat)")
        return (lambda p, obs, key: dqn_policy(cfg, p)(obs, key)), params, {**info, "config": meta}
    from acdzero_jax.agent import ACDZeroAgents
    from acdzero_jax.networks import make_networks

    nets = make_networks(cfg.net)
    tmpl = jax.vmap(nets.init)(jax.random.split(jax.random.key(0), 5))
    params, info = ckpt.load_policy(run_dir, tmpl, expect={"algo": cfg.algo}, obs=ckpt.obs_version(cfg.net.representation))
    if search and not cfg.uses_search:
        raise ValueError(f"--search needs an ACDZero checkpoint trained with search (this one: {cfg.algo} "
                         f"{cfg.ablate}); its dynamics model is not trained for planning")
    agents = ACDZeroAgents(nets, cfg.search, messages=cfg.messages)

    def act(p, obs, key):
        return agents.act(p, obs, key, search=search, greedy=greedy, search_explore=search_explore)

    return act, params, {**info, "config": meta}
