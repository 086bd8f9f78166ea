"""Ceilings: blue rule sets told where red really is. **They read the true state; none is a defender.**

A ceiling answers "how much better could a defender do, and where would its points come from?"
by playing the episode as a defender would, with one thing no defender has: the true red sessions
of every host at the end of the last step (:class:`~acdzero_jax.envs.cc4.state.RedTruth`). Its
score bounds what perfect knowledge is worth for its rules; it is never a policy to deploy, a
teacher, or a submission. Only their own runner (``acdzero_jax.evaluation.ceiling_runner``,
``cc4_eval --ceiling NAME``) imports this module, and it hands them the truth: on the simulator
from ``StepInfo``, on the original CybORG from the metrics path that reads CybORG's sessions, never
from what the defenders go through (``tests/cc4/test_ceilings.py`` checks both).

A ceiling is ``policy(obs, truth, mask, key) -> int32[5]``; like the reference policies it is pure
and jittable, acts only through each agent's own action layout and mask (existing hosts of its own
zones), and a busy agent Sleeps. Per idle agent, the first non-empty tier, uniform within it:

1. **Restore** a host where red holds root (with ``remove=False``: wherever red holds a session),
   or, with ``restore_survivors``, where red's user session outlived the agents' Remove of the last steps;
2. **Remove** a host where red holds only user-level sessions;
3. **DeployDecoy** on a host with fewer than ``decoys`` decoys, those with the fewest first;
4. Sleep (there is nothing to find out).

With ``blue_timing`` the truth is used only on hosts blue's view points at -- an alert since the
host's last Analyse, or a ``cmd.sh`` / ``escalate.sh`` its last Analyse found -- and between the
decoys and Sleep the agent gathers information as ``alert_triage`` does (Analyse alerted hosts,
servers first; the round-robin Analyse last). So it *reacts* when blue would, but *knows* at once
what the signal means: the gap between it and ``perfect_detection`` is what detecting red faster
than blue's signals is worth, the gap between it and ``alert_triage`` what reading them perfectly is.

The named ceilings (:data:`CEILINGS`) vary one rule each: how many decoys, Remove or Restore, and
blue's timing.
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from acdzero_jax.envs.cc4 import actions as A
from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4.policies import first_tier, triage_tiers
from acdzero_jax.envs.cc4.sampling import sample_target
from acdzero_jax.envs.cc4.state import RedTruth

_HOST = jnp.asarray(A.ACTION_HOST_OR_0)
_REMOVE, _RESTORE, _DECOY = (jnp.asarray(A.verb_mask(v)) for v in (C.B_REMOVE, C.B_RESTORE, C.B_DECOY))
_ON_SERVER = jnp.asarray(A.ACTION_ON_SERVER)
MAX_DECOYS = 4  # decoy kinds a host can carry (Apache, Tomcat, Haraka, Vsftpd)
SURVIVOR_WINDOW = 2  # steps after a Remove in which red still there means the Remove missed it


@dataclasses.dataclass(frozen=True)
class CeilingOptions:
    """The rules of a ceiling (module docstring).

    * ``decoys``: decoys per host it deploys when nothing needs recovering (0: none, at most 4).
    * ``remove``: Remove user-level sessions and Restore only root; False: Restore wherever red is.
    * ``blue_timing``: use the truth only on hosts blue's view points at, and gather information
      as ``alert_triage`` does in between (its timing, perfect reading).
    * ``restore_survivors``: Restore a host whose red user session outlived a Remove of the last
      ``SURVIVOR_WINDOW`` steps (a Remove kills only processes the agent's Monitor saw created, spec
      §4, so a silent session survives it); False (default): Remove it again.
    """

    decoys: int = 1
    remove: bool = True
    blue_timing: bool = False
    restore_survivors: bool = False

    def __post_init__(self):
        if not 0 <= self.decoys <= MAX_DECOYS:
            raise ValueError(f"CeilingOptions.decoys must be in [0, {MAX_DECOYS}], got {self.decoys}")


def ceiling_target(obs, truth: RedTruth, mask, options: CeilingOptions = CeilingOptions()):
    """f32[5, A]: the ceiling's choice as a distribution (uniform within its first non-empty tier)."""
    red_any, red_root = truth.red_any[_HOST], truth.red_root[_HOST]  # [5, A]
    if options.blue_timing:
        alert = jnp.maximum(obs.last_proc, obs.last_net)
        signalled = ((alert >= 0) & (alert >= obs.last_analysed)) | obs.found_cmd | obs.found_esc
        red_any, red_root = red_any & signalled[_HOST], red_root & signalled[_HOST]
    if options.remove:
        survived = (obs.last_removed >= 0) & (obs.t - obs.last_removed <= SURVIVOR_WINDOW)
        survived = survived[_HOST] & options.restore_survivors
        restore = mask & _RESTORE & (red_root | (red_any & survived))
        remove = mask & _REMOVE & red_any & ~red_root & ~survived
    else:
        restore = mask & _RESTORE & red_any
        remove = jnp.zeros_like(restore)
    count = obs.decoys.sum(-1)[_HOST]  # [5, A]: decoys on each action's host
    short = mask & _DECOY & (count < options.decoys)
    fewest = jnp.where(short, count, MAX_DECOYS + 1)
    decoy = short & (fewest == fewest.min(-1, keepdims=True))
    if not options.blue_timing:
        return first_tier(obs, restore, remove, decoy)
    t = triage_tiers(obs, mask)
    return first_tier(obs, restore, remove, t.aimed & _ON_SERVER, t.aimed, decoy, t.oldest)


def ceiling_policy(options: CeilingOptions = CeilingOptions()):
    """``policy(obs, truth, mask, key) -> int32[5]`` sampling :func:`ceiling_target` under ``options``."""
    def policy(obs, truth, mask, key):
        return sample_target(ceiling_target(obs, truth, mask, options), key)
    return policy


CEILINGS = {
    "perfect_detection": CeilingOptions(),
    "perfect_detection-no_decoys": CeilingOptions(decoys=0),
    "perfect_detection-decoys2": CeilingOptions(decoys=2),
    "perfect_detection-decoys4": CeilingOptions(decoys=4),
    "perfect_detection-blue_timing": CeilingOptions(blue_timing=True),
    "perfect_detection-restore_survivors": CeilingOptions(restore_survivors=True),
    "restore_everywhere": CeilingOptions(remove=False),
}


def get_ceiling(name: str):
    """The named ceiling's policy, or a ValueError listing the names."""
    if name not in CEILINGS:
        raise ValueError(f"unknown ceiling {name!r}; choose one of {sorted(CEILINGS)}")
    return ceiling_policy(CEILINGS[name])


def told_the_truth(obs, truth: RedTruth):
    """Blue's view with its Analyse results replaced by the truth, as if every host had just been
    analysed: ``cmd.sh`` found wherever red holds a session, ``escalate.sh`` wherever it holds root,
    nothing elsewhere. A blue-view rule set (``envs.cc4.rules``) fed this is a ceiling of its rules
    (``policy_search --detection perfect``)."""
    red = truth.red_any
    return obs.replace(found_cmd=red, found_esc=truth.red_root, analysed=obs.analysed | red,
                       last_analysed=jnp.where(red, obs.t, obs.last_analysed))
