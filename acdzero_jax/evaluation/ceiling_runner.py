"""The ceilings' own runner: the only path that hands a rule set the true red sessions.

``cc4_eval --ceiling NAME`` comes here (``acdzero_jax.loading`` imports this module only for that
flag). :func:`load_ceiling` wraps a ceiling of ``acdzero_jax.envs.cc4.ceilings`` as
``act(obs, truth, key)``; the engines then call it with ``sees_truth=True``, so the truth comes
from the simulator's ``StepInfo`` (``state.red_truth``) or CybORG's sessions
(``evaluation.cyborg.red_presence``, the metrics path), never from a defender's observation.
``told_the_truth`` serves ``experiments.policy_search --detection perfect`` (a rule set told the
truth is a ceiling too). No defender, teacher, training path or submission imports this module or the ceilings.
"""
from __future__ import annotations

import jax.numpy as jnp

from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4.ceilings import CEILINGS, get_ceiling, told_the_truth

CEILING_NAMES = tuple(CEILINGS)
__all__ = ["CEILING_NAMES", "load_ceiling", "told_the_truth"]


def load_ceiling(name: str):
    """``(act(obs, truth, key) -> (actions int32[5], messages bool[5, 8]), info, title)`` for the
    named ceiling, or a ValueError listing the names."""
    policy = get_ceiling(name)

    def act(obs, truth, key):
        return policy(obs, truth, obs.action_mask, key), jnp.zeros((C.N_BLUE, C.MESSAGE_BITS), bool)

    options = CEILINGS[name]
    info = {"ceiling": name, "algo": f"ceiling:{name}", "options": {
        "decoys": options.decoys, "remove": options.remove, "blue_timing": options.blue_timing}}
    return act, info, f"ceiling {name} (told the true red sessions; not a defender)"
