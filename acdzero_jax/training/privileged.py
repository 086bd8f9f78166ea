"""Training-only signals that read the simulator's true state (``AuxConfig``; spec §8.3b).

Training may know what blue cannot: where red really is (:class:`~acdzero_jax.envs.cc4.state.RedTruth`,
from each step's ``StepInfo``). What lives here shapes the *targets* of learning only; none of it is
an input of the actor, of the search's networks or of a deployed policy, and no module on a
defender's path imports this one (``tests/cc4/test_ceilings.py``).

* :func:`truth_teacher_target` -- the teacher told the truth (``AuxConfig.teacher_truth``): a
  ceiling's choice (``envs.cc4.ceilings``) where it Restores or Removes, the blue-view teacher's
  (``AuxConfig.teacher``) elsewhere, so the actor keeps gathering information where there is
  nothing to recover and learns, from blue's view alone, where a recovery pays.
* :func:`truth_features` -- what the asymmetric critic reads beside the latent
  (``AuxConfig.truth_critic``, ``AgentNetworks.truth_value``): per host node of each agent, red
  there, red root there, a service degraded. PPO's advantages and every value target then come from
  a critic that knows where red is; the actor and ``f`` stay blue-view.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from acdzero_jax.agent.networks import N_TRUTH_FEATURES

from acdzero_jax.envs.cc4 import actions as A
from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4 import obs_graph as G
from acdzero_jax.envs.cc4.ceilings import CEILINGS, ceiling_target
from acdzero_jax.envs.cc4.state import RedTruth

_SLOTS = jnp.asarray(np.maximum(G.AGENT_SLOTS, 0))  # [5, 48]: each agent's host node -> host slot
_SLOT_VALID = jnp.asarray(G.AGENT_SLOTS >= 0)
_RECOVER = jnp.asarray(A.verb_mask(C.B_RESTORE) | A.verb_mask(C.B_REMOVE))  # [5, A]


def truth_teacher_target(obs, truth: RedTruth, mask, blue_target, ceiling: str = "perfect_detection"):
    """f32[5, A] (flat layout): per agent, ``ceiling``'s target where its first tier is a Restore or a
    Remove (red is on one of the agent's hosts), else ``blue_target`` f32[5, A] (the blue-view
    teacher's). ``obs``, ``truth`` and ``mask`` are one step's (no leading axes)."""
    if ceiling not in CEILINGS:
        raise ValueError(f"AuxConfig.teacher_truth: unknown ceiling {ceiling!r}; choose one of {sorted(CEILINGS)}")
    told = ceiling_target(obs, truth, mask, CEILINGS[ceiling])
    recovers = (told * _RECOVER).sum(-1, keepdims=True) > 0
    return jnp.where(recovers, told, blue_target)


def truth_features(info) -> jnp.ndarray:
    """f32[..., 5, N_TRUTH_FEATURES] from a ``StepInfo`` with leading dims: for each agent's 48 host
    nodes (``obs_graph.AGENT_SLOTS``; padding 0), red holds a session there, red holds root there, a
    service there is degraded -- the true state at the end of the step."""
    red_any = info.host_red_user | info.host_red_root
    per_host = jnp.stack([red_any, info.host_red_root, info.host_degraded], -1)  # [..., H, 3]
    nodes = per_host[..., _SLOTS, :] & _SLOT_VALID[..., None]  # [..., 5, 48, 3]
    out = nodes.astype(jnp.float32).reshape(nodes.shape[:-2] + (-1,))
    assert out.shape[-1] == N_TRUTH_FEATURES
    return out
