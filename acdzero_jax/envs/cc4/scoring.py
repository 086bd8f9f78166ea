"""The official CC4 scoring protocol (spec §3.1).

An episode of the scenario's 500 steps executes 499 env steps; CybORG's ``evaluation.py`` breaks
on ``done`` *before* recording that step's reward, so the score of an episode is the sum of the
first 498 per-step team rewards (the team reward is identical for all 5 blue agents, and the
evaluation records its mean over them, i.e. the same value).
"""
from __future__ import annotations

import jax.numpy as jnp

from acdzero_jax.envs.cc4 import constants as C


def episode_score(rewards: jnp.ndarray, scored_steps: int = C.SCORED_STEPS) -> jnp.ndarray:
    """Score of episodes from per-step team rewards ``[..., T]`` with ``T >= scored_steps``."""
    if rewards.shape[-1] < scored_steps:
        raise ValueError(f"episode_score needs >= {scored_steps} step rewards, got {rewards.shape[-1]}")
    return rewards[..., :scored_steps].sum(-1)


def scored_mask(n_steps: int, scored_steps: int = C.SCORED_STEPS) -> jnp.ndarray:
    """bool[n_steps]: which step indices of an episode count towards the score."""
    return jnp.arange(n_steps) < scored_steps
