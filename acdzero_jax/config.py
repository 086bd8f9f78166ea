"""Training presets and ``--set key=value`` overrides (one place for the run configurations)."""
from __future__ import annotations

import dataclasses
import json
from typing import Any

from acdzero_jax.agent.networks import NETWORK_PRESETS, NetworkConfig
from acdzero_jax.agent.search import SearchConfig
from acdzero_jax.training.ppo import TrainConfig

# Presets. "smoke": a minute (mostly compilation); "demo": about 5 minutes on 2 CPU cores, the
# README's `make train`; "cpu": hours on 2 cores; "paper": the paper's network sizes.
#
# The CPU presets search with mctx.gumbel_muzero_policy (16 simulations) rather than the paper's
# muzero_policy, warm up with PPO for the first 30 % of updates (acting with the actor while the
# distillation weight ramps from 0 to 0.5) and soften the Gumbel policy target
# (gumbel_value_scale 0.02): measured on this machine, MuZero's pUCT with 16 simulations over
# ~100-240 actions puts ~0.9 of the visits on one action and runs 4x slower, and distilling a
# search over a still-untrained model from the first update collapsed the actor (see the issue
# notes). `--search muzero` restores the paper's search (``with_search_policy``: pUCT, Dirichlet, no warm-up).
#
# The Gumbel search's tree spans 24 root candidates (``num_candidates``): with 16 simulations and
# 16 considered actions this gives exactly the full search's action and policy, 1.9x faster
# (search.candidate_gumbel_policy). Busy agents are no decision points (~55 % of agent-steps), so
# "cpu" searches and optimises each agent's decisions only, in batches of 5/8 of the environments
# / minibatch samples, falling back to the whole batch at a step or minibatch where some agent
# has more decisions than that (``*_overflow="full"``: the same algorithm as capacity 1.0, tested;
# BENCHMARKS.md). "cpu-fast" trades fidelity for speed: one epoch instead of two, and at most half
# of each agent's batch with no fallback (~5 % of decisions wait a step and some are left out of
# an epoch: ``search_overflow="defer"``, ``update_overflow="drop"``; agent.py, TrainConfig).
_CPU_SEARCH = SearchConfig(policy="gumbel", gumbel_value_scale=0.02, num_candidates=24)
_EXACT_CAPACITY = dict(search_capacity=0.625, search_overflow="full", update_capacity=0.625, update_overflow="full")
TRAIN_PRESETS: dict[str, TrainConfig] = {
    "smoke": TrainConfig(net=NETWORK_PRESETS["smoke"], n_envs=4, rollout_steps=8, total_env_steps=96,
                         n_epochs=1, n_minibatches=2, unroll_steps=2),
    "demo": TrainConfig(net=NETWORK_PRESETS["cpu"], search=_CPU_SEARCH, warmup=0.3, n_envs=8, rollout_steps=32,
                        total_env_steps=65_536, n_epochs=2, n_minibatches=2, unroll_steps=3),
    "cpu": TrainConfig(net=NETWORK_PRESETS["cpu"], search=_CPU_SEARCH, warmup=0.3, n_envs=16, rollout_steps=32,
                       total_env_steps=300_032, n_epochs=2, n_minibatches=4, unroll_steps=3, **_EXACT_CAPACITY),
    "paper": TrainConfig(net=NETWORK_PRESETS["paper"], n_envs=32, rollout_steps=64, total_env_steps=10_000_000,
                         n_epochs=4, n_minibatches=4, unroll_steps=5),
}
TRAIN_PRESETS["cpu-fast"] = dataclasses.replace(TRAIN_PRESETS["cpu"], n_epochs=1, search_capacity=0.5,
                                                search_overflow="defer", update_capacity=0.5, update_overflow="drop")
# "cpu-long": the strong-defender issue's current best recipe (RESULTS.md, "Levers"): `cpu` with
# the red-presence shaping potential (training only) for 10x the env-steps (~1 h on 2 cores alone;
# the 30 % PPO warm-up is then 900k env-steps). Not yet at the issue's -400 target.
TRAIN_PRESETS["cpu-long"] = dataclasses.replace(TRAIN_PRESETS["cpu"], red_shaping=1.0, total_env_steps=3_000_192)
# "strong": the recipe (`make train`; called "cpu-strong" until 2026-12-20, its checkpoints
# `results/checkpoints/cpu_long_probe-*`): `cpu-long` with the auxiliary red-presence loss
# (``red_probe_coef`` 1.0, training only). -247, -276 and -283 on eval seed 12345 for seeds 0, 1
# and 2, the snapshot chosen on validation seeds within 2 h of training (RESULTS.md).
TRAIN_PRESETS["strong"] = dataclasses.replace(TRAIN_PRESETS["cpu-long"], red_probe_coef=1.0)


def with_search_policy(cfg: TrainConfig, policy: str) -> TrainConfig:
    """``cfg`` with its search switched to ``policy`` (``cc4_train --search``), valid on every preset.

    "muzero" is the paper's search: mctx's pUCT MuZero policy with the paper's settings
    (``SearchConfig`` defaults: Dirichlet 0.3 / 0.25, dynamic c1) and no PPO warm-up
    (``warmup=0``); "gumbel" is the CPU presets' Gumbel search (``_CPU_SEARCH``) with the preset's
    warm-up. Both keep the preset's number of simulations. A preset already on ``policy`` is
    returned unchanged; ``--set`` overrides are applied afterwards and may change anything.
    """
    if policy not in ("muzero", "gumbel"):
        raise ValueError(f"search policy must be 'muzero' or 'gumbel', got {policy!r}")
    if cfg.search.policy == policy:
        return cfg
    n = cfg.search.num_simulations
    if policy == "muzero":
        return dataclasses.replace(cfg, search=SearchConfig(policy="muzero", num_simulations=n), warmup=0.0)
    return dataclasses.replace(cfg, search=dataclasses.replace(_CPU_SEARCH, num_simulations=n))


def _fields(obj) -> dict[str, Any]:
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}


def flat_keys(cfg=TrainConfig()) -> list[str]:
    out = []
    for name, value in _fields(cfg).items():
        if dataclasses.is_dataclass(value):
            out += [f"{name}.{k}" for k in _fields(value)]
        else:
            out.append(name)
    return out


def _parse(value: str, current: Any, key: str):
    if isinstance(current, bool):
        if value.lower() in ("1", "true", "yes", "on"):
            return True
        if value.lower() in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"--set {key}: expected a boolean, got {value!r}")
    if current is None:  # optional float (SearchConfig.pb_c_base)
        return None if value.lower() in ("none", "null") else float(value)
    try:
        return type(current)(value)
    except ValueError as e:
        raise ValueError(f"--set {key}: cannot parse {value!r} as {type(current).__name__}") from e


def apply_overrides(cfg: TrainConfig, overrides: list[str]) -> TrainConfig:
    """Apply ``key=value`` strings (nested keys like ``net.hidden=64``, ``search.policy=gumbel``)."""
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"--set expects key=value, got {item!r}")
        key, value = item.split("=", 1)
        key = key.strip()
        if key not in flat_keys(cfg):
            raise ValueError(f"unknown config key {key!r}; valid keys: {', '.join(flat_keys(cfg))}")
        if "." in key:
            outer, inner = key.split(".", 1)
            sub = getattr(cfg, outer)
            cfg = dataclasses.replace(cfg, **{outer: dataclasses.replace(sub, **{inner: _parse(value, getattr(sub, inner), key)})})
        else:
            cfg = dataclasses.replace(cfg, **{key: _parse(value, getattr(cfg, key), key)})
    return cfg


def to_dict(cfg: TrainConfig) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def from_dict(d: dict) -> TrainConfig:
    d = dict(d)
    unknown = set(d) - {f.name for f in dataclasses.fields(TrainConfig)}
    if unknown:
        raise ValueError(f"config has unknown keys {sorted(unknown)}")
    from acdzero_jax.training.dqn import DQNConfig

    net = NetworkConfig(**{"obs_version": 2, **d.pop("net", {})})  # saved before the field: version 2
    search = SearchConfig(**d.pop("search", {}))
    dqn = DQNConfig(**d.pop("dqn", {}))
    return TrainConfig(net=net, search=search, dqn=dqn, **d)
