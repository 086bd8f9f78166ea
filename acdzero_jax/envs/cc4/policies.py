"""Reference blue policies as pure functions ``policy(obs, mask, key) -> int32[5]``.

* ``sleep``: every agent Sleeps (its own Sleep index: 49 for agents 0-3, 145 for agent 4).
* ``random``: every agent draws uniformly among its *unmasked* indices every step, also while busy
  (such submissions are discarded, but a discarded Restore still costs -1), as spec §11's masked
  reference did.
* ``blind_recover``: the observation-blind floor. Every *idle* agent picks a uniformly random
  existing host of its own subnets and Removes it or Restores it (probability 0.5 each, i.e.
  uniform over its valid Remove and Restore indices); a busy agent Sleeps (a Restore submitted
  while busy would be discarded yet still cost -1). It reads only ``obs.busy`` (what the agent
  submitted itself) and the episode's action mask, never an alert: any trained defender must
  clear it.
* ``alert_restore``: a sighted hand-written reference. An idle agent Restores a uniformly random
  one of its hosts with a process-creation alert in the last ``ALERT_WINDOW`` steps
  (``obs.last_proc``: the agent's memory of its own flat observations); with none, it behaves as ``blind_recover`` with probability ``BLIND_RATE`` and Sleeps
  otherwise. It shows what reading the alerts is worth on this simulator.
* ``analyse_restore``: the leaderboard's level (CC4's third official entry, "Analyse Restore v1",
  is a loop of this kind), written from its description. Deterministic: an idle agent Restores
  its first host whose last Analyse listed ``cmd.sh`` or ``escalate.sh`` (``obs.found_cmd`` /
  ``obs.found_esc``, what its own Analyses returned); otherwise it Analyses the next existing host
  of its subnets in turn, in its action layout's order, after the host of its last action
  (``obs.action``: what it submitted itself), so the turn needs no memory beyond the observation.
  No Remove, decoys, blocks or messages; a busy agent Sleeps. It reads no alert. The floor a
  learned defender must clear.
* ``analyse_oldest_restore``: ``analyse_restore`` in a permutation-invariant form (the turn read
  from when each host was last analysed, not from the hosts' order), sampled from
  ``analyse_restore_target``.
* ``analyse_alerted_restore``: ``analyse_oldest_restore`` Analysing first the hosts with an alert
  (process creation or connection) that their last Analyse has not seen.
* ``alert_triage``: the best public CC4 heuristic's triage, written from its description
  (``alert_triage_target``): Restore where root was found, Remove where only a user shell was,
  Analyse alerted hosts first, a decoy on every host without one, else the round-robin Analyse.
  ``TRIAGE_VARIANTS`` switch one rule off each (``alert_triage-no_decoys`` ...).
* ``tuned_triage``: the rule set ``experiments.policy_search`` found (a point of the family
  ``envs.cc4.rules``, whose point ``triage_params()`` is ``alert_triage``; its vector in
  ``data/tuned_triage.json``, chosen on validation seed 777). Blue's view only, like the rest.
* ``random_unmasked``: uniform over all ``[0, n_actions)`` indices of the agent, absent-slot ones
  included (they execute Sleep): the policy behind ``reference.json``'s "random" figures.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import numpy as np
import jax.numpy as jnp
from flax import struct

from acdzero_jax.envs.cc4 import actions as A
from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4 import rules
from acdzero_jax.envs.cc4.sampling import choose_uniform, sample_target

_SLEEP = jnp.asarray(A.SLEEP_INDEX)
_N = jnp.asarray(A.N_ACTIONS)
_RESTORE, _REMOVE, _ANALYSE, _DECOY = (jnp.asarray(A.verb_mask(v)) for v in (C.B_RESTORE, C.B_REMOVE, C.B_ANALYSE,
                                                                            C.B_DECOY))
_RECOVER = _REMOVE | _RESTORE
_HOST = jnp.asarray(A.ACTION_HOST_OR_0)
_ON_SERVER = jnp.asarray(A.ACTION_ON_SERVER)
_HARAKA = 2  # BlueObservation.decoys columns: Apache, Tomcat, Haraka, Vsftpd


def _analyse_position() -> np.ndarray:
    """int32[5, H]: the flat index of agent i's Analyse of host slot h (-1: not the agent's host)."""
    pos = np.full((C.N_BLUE, C.N_HOSTS), -1, np.int32)
    for i in range(C.N_BLUE):
        for idx in np.nonzero((A.ACTION_VERB[i] == C.B_ANALYSE) & ~A.ACTION_IS_PADDING[i])[0]:
            pos[i, A.ACTION_HOST[i, idx]] = idx
    return pos


_ANALYSE_AT = jnp.asarray(_analyse_position())
ALERT_WINDOW = 4  # steps an alert stays actionable for alert_restore
BLIND_RATE = 0.25  # alert_restore's chance of a blind Remove/Restore when no alert is pending


def sleep(obs, mask, key):
    del obs, mask, key
    return _SLEEP


def random(obs, mask, key):
    del obs
    idx, _ = choose_uniform(mask, jax.random.uniform(key, mask.shape[:-1]))
    return idx


def random_unmasked(obs, mask, key):
    del obs, mask
    u = jax.random.uniform(key, (A.N_ACTIONS.shape[0],))
    return jnp.minimum((u * _N).astype(jnp.int32), _N - 1)


def blind_recover(obs, mask, key):
    idx, _ = choose_uniform(mask & _RECOVER, jax.random.uniform(key, mask.shape[:-1]))
    return jnp.where(obs.busy, _SLEEP, idx)


def alert_restore(obs, mask, key):
    k_alert, k_blind, k_coin = jax.random.split(key, 3)
    # a Restore takes 5 > ALERT_WINDOW steps, so a Restored host's alert has expired when it ends
    recent = (obs.last_proc >= 0) & (obs.t - 1 - obs.last_proc < ALERT_WINDOW)
    pending = mask & _RESTORE & recent[_HOST]  # [5, 242]
    alert_idx, has_alert = choose_uniform(pending, jax.random.uniform(k_alert, mask.shape[:-1]))
    blind_idx, _ = choose_uniform(mask & _RECOVER, jax.random.uniform(k_blind, mask.shape[:-1]))
    fallback = jnp.where(jax.random.uniform(k_coin, mask.shape[:-1]) < BLIND_RATE, blind_idx, _SLEEP)
    return jnp.where(obs.busy, _SLEEP, jnp.where(has_alert, alert_idx, fallback))


def analyse_restore(obs, mask, key):
    del key
    agents = jnp.arange(C.N_BLUE)
    found = (obs.found_cmd | obs.found_esc)[_HOST]  # [5, 242]: the index's host showed malware
    restore = mask & _RESTORE & found
    analyse = mask & _ANALYSE
    last_host = jnp.asarray(A.ACTION_HOST)[agents, obs.action]  # -1 for Sleep and the like
    after = jnp.where(last_host >= 0, _ANALYSE_AT[agents, jnp.maximum(last_host, 0)], -1)  # [5]
    later = analyse & (jnp.arange(A.MAX_ACTIONS)[None] > after[:, None])
    nxt = jnp.where(later.any(-1), jnp.argmax(later, -1), jnp.argmax(analyse, -1))
    nxt = jnp.where(analyse.any(-1), nxt, _SLEEP)
    act = jnp.where(restore.any(-1), jnp.argmax(restore, -1), nxt)
    return jnp.where(obs.busy, _SLEEP, act).astype(jnp.int32)


def analyse_restore_target(obs, mask):
    """f32[5, A]: the permutation-invariant form of ``analyse_restore``, as a distribution.

    Uniform over the Restores of the agent's hosts whose last Analyse found ``cmd.sh`` /
    ``escalate.sh``; with none, uniform over the Analyses of its hosts analysed longest ago
    (``obs.last_analysed``; never since their Restore counts as longest). ``analyse_restore``'s
    turn follows the hosts' order in the action layout; this one reads no host identity, only what
    the agent's own Analyses returned and when they ran, so a permutation-invariant network can
    represent it exactly (it is the teacher of ``TrainConfig.teacher_coef``). A busy agent's
    target is its Sleep.
    """
    found = (obs.found_cmd | obs.found_esc)[_HOST]  # [5, A]
    restore = mask & _RESTORE & found
    analyse = mask & _ANALYSE
    last = jnp.where(analyse, obs.last_analysed[_HOST], jnp.iinfo(jnp.int32).max)
    oldest = analyse & (last == last.min(-1, keepdims=True))
    pick = jnp.where(restore.any(-1, keepdims=True), restore, oldest)
    sleep_1h = jnp.arange(A.MAX_ACTIONS)[None] == _SLEEP[:, None]
    pick = jnp.where(pick.any(-1, keepdims=True) & ~obs.busy[:, None], pick, sleep_1h)
    return pick / pick.sum(-1, keepdims=True)


def analyse_alerted_restore_target(obs, mask):
    """f32[5, A]: ``analyse_restore_target`` with the Analyse aimed by the alerts.

    Uniform over the Restores where the last Analyse found malware; with none, uniform over the
    Analyses of the agent's hosts with an alert (process creation or connection, ``obs.last_proc``
    / ``obs.last_net``) since their last Analyse; with none, the host analysed longest ago, as
    ``analyse_restore_target``. Reads only what blue sees (its own Analyses' results and times,
    and the alerts it was shown); no host identity, so permutation-invariant.
    """
    base = analyse_restore_target(obs, mask)
    found = (obs.found_cmd | obs.found_esc)[_HOST]
    alert = jnp.maximum(obs.last_proc, obs.last_net)
    fresh = (alert >= 0) & (alert >= obs.last_analysed)  # an alert the host's last Analyse did not see
    aimed = mask & _ANALYSE & fresh[_HOST]
    use = ~(mask & _RESTORE & found).any(-1, keepdims=True) & aimed.any(-1, keepdims=True) & ~obs.busy[:, None]
    return jnp.where(use, aimed / jnp.maximum(aimed.sum(-1, keepdims=True), 1), base)


@dataclasses.dataclass(frozen=True)
class TriageOptions:
    """The rules of ``alert_triage`` (each can be switched off to measure what it adds).

    * ``remove``: a host whose last Analyse found ``cmd.sh`` only (a user-level shell) is Removed,
      once per such Analyse; False: it is Restored, like a host where ``escalate.sh`` was found.
    * ``decoys``: with nothing to recover or analyse first, an agent deploys one decoy on each of its
      hosts that has none (the host it analysed last first; again after a Restore took them away).
    * ``alert_priority``: hosts with an alert since their last Analyse are Analysed before the
      round-robin (servers before user hosts); False: the round-robin alone.
    * ``decoy_alarm``: a network event on a host carrying a Haraka decoy (port 25) since its last
      Analyse is treated as an exploit of the decoy and the host is Restored. The entry reads the
      connection's port; blue's view here has the event without its port, so a scan that lists
      the decoy raises it too. Off by default (``alert_triage-decoy_alarm`` measures it).
    """

    remove: bool = True
    decoys: bool = True
    alert_priority: bool = True
    decoy_alarm: bool = False


def _first_nonempty(*tiers):
    """bool[5, A]: per agent, the first tier with a candidate (all False if none has one)."""
    pick = tiers[-1]
    for tier in reversed(tiers[:-1]):
        pick = jnp.where(tier.any(-1, keepdims=True), tier, pick)
    return pick


@struct.dataclass
class TriageTiers:
    """The candidate sets of ``alert_triage``'s tiers, bool[5, A] each (masked, not yet busy-gated):
    what blue's view says could be done now, tier by tier. ``alert_triage_target`` takes the first
    non-empty one; other rule sets (e.g. the ceilings of ``envs.cc4.ceilings``) reuse the tiers that
    gather information (``aimed``, ``oldest``) and the decoys."""

    restore: jax.Array  # hosts whose last Analyse found escalate.sh (root)
    remove: jax.Array  # hosts whose last Analyse found cmd.sh alone, not Removed since
    aimed: jax.Array  # Analyse of hosts with an alert since their last Analyse
    decoy: jax.Array  # DeployDecoy on a host without one, the most recently analysed first
    oldest: jax.Array  # Analyse of the host analysed longest ago


def triage_tiers(obs, mask, options: TriageOptions = TriageOptions()) -> TriageTiers:
    """The tiers of :func:`alert_triage_target` under ``options`` (a rule switched off leaves its
    tier empty)."""
    found_cmd, found_esc = obs.found_cmd[_HOST], obs.found_esc[_HOST]  # [5, A]
    last_analysed, last_removed = obs.last_analysed[_HOST], obs.last_removed[_HOST]
    restore_due = found_esc | (found_cmd & (not options.remove))
    if options.decoy_alarm:
        hit = (obs.last_net >= 0) & (obs.last_net > obs.last_analysed) & obs.decoys[:, _HARAKA]
        restore_due = restore_due | hit[_HOST]
    restore = mask & _RESTORE & restore_due
    remove = mask & _REMOVE & found_cmd & ~found_esc & (last_removed < last_analysed)
    if not options.remove:
        remove = jnp.zeros_like(remove)
    alert = jnp.maximum(obs.last_proc, obs.last_net)
    fresh = ((alert >= 0) & (alert >= obs.last_analysed))[_HOST]
    aimed = mask & _ANALYSE & fresh
    if not options.alert_priority:
        aimed = jnp.zeros_like(aimed)
    analyse = mask & _ANALYSE
    last = jnp.where(analyse, last_analysed, jnp.iinfo(jnp.int32).max)
    oldest = analyse & (last == last.min(-1, keepdims=True))
    decoy = mask & _DECOY & ~obs.decoys.any(-1)[_HOST]
    if not options.decoys:
        decoy = jnp.zeros_like(decoy)
    recent = jnp.where(decoy, last_analysed, -2)
    decoy = decoy & (recent == recent.max(-1, keepdims=True))
    return TriageTiers(restore=restore, remove=remove, aimed=aimed, decoy=decoy, oldest=oldest)


def first_tier(obs, *tiers):
    """f32[5, A]: per idle agent, uniform over the first non-empty tier (bool[5, A] each); a busy
    agent, or one with every tier empty, Sleeps."""
    pick = _first_nonempty(*tiers)
    sleep_1h = jnp.arange(A.MAX_ACTIONS)[None] == _SLEEP[:, None]
    pick = jnp.where(pick.any(-1, keepdims=True) & ~obs.busy[:, None], pick, sleep_1h)
    return pick / pick.sum(-1, keepdims=True)


def alert_triage_target(obs, mask, options: TriageOptions = TriageOptions()):
    """f32[5, A]: the triage loop of the best public CC4 heuristic, written from its description.

    Per idle agent, the first non-empty tier, uniform within it (:func:`triage_tiers`):

    1. **Restore** the hosts whose last Analyse found ``escalate.sh`` (root; a Remove cannot kill
       it), and with ``options.decoy_alarm`` those where a Haraka decoy saw a connection;
    2. **Remove** the hosts whose last Analyse found ``cmd.sh`` alone and that were not Removed
       since (``obs.last_removed`` < ``obs.last_analysed``): Remove kills the shell but leaves the
       file, so a later Analyse that finds it again queues another Remove;
    3. **Analyse** the hosts with an alert (process creation or connection) since their last
       Analyse, servers first;
    4. **DeployDecoy** on a host without a decoy, the most recently analysed first;
    5. **Analyse** the host analysed longest ago (the round-robin of ``analyse_restore_target``).

    A busy agent's target is its Sleep. Everything it reads is blue's own view: what its Analyses
    returned and when, when it Removed, the decoys it placed and the alerts it was shown. No host
    identity beyond server / user, so the order within a tier is uniform.
    """
    t = triage_tiers(obs, mask, options)
    return first_tier(obs, t.restore, t.remove, t.aimed & _ON_SERVER, t.aimed, t.decoy, t.oldest)


def analyse_alerted_restore(obs, mask, key):
    """Samples ``analyse_alerted_restore_target``: the loop, Analysing alerted hosts first."""
    return sample_target(analyse_alerted_restore_target(obs, mask), key)


def analyse_oldest_restore(obs, mask, key):
    """Samples ``analyse_restore_target``: ``analyse_restore`` without the hosts' order."""
    return sample_target(analyse_restore_target(obs, mask), key)


def alert_triage_policy(options: TriageOptions = TriageOptions()):
    """The reference policy sampling ``alert_triage_target`` under ``options``."""
    def policy(obs, mask, key):
        return sample_target(alert_triage_target(obs, mask, options), key)
    return policy


# alert_triage's measured variants (RESULTS.md, "The triage reference"): each switches one rule off
TRIAGE_VARIANTS = {"alert_triage": TriageOptions(),
                   "alert_triage-no_decoys": TriageOptions(decoys=False),
                   "alert_triage-restore_only": TriageOptions(remove=False),
                   "alert_triage-no_alert_priority": TriageOptions(alert_priority=False),
                   "alert_triage-decoy_alarm": TriageOptions(decoy_alarm=True)}
alert_triage = alert_triage_policy()

TUNED_TRIAGE_FILE = Path(__file__).parent / "data" / "tuned_triage.json"
TUNED_TRIAGE = jnp.asarray(rules.load_params(TUNED_TRIAGE_FILE))


def tuned_triage_target(obs, mask):
    """``policy_search``'s rule set (``data/tuned_triage.json``) as a distribution f32[5, A]."""
    return rules.rule_target(TUNED_TRIAGE, obs, mask)


def tuned_triage(obs, mask, key):
    return sample_target(tuned_triage_target(obs, mask), key)

POLICIES = {"sleep": sleep, "random": random, "random_unmasked": random_unmasked,
            "blind_recover": blind_recover, "alert_restore": alert_restore,
            "analyse_restore": analyse_restore, "analyse_oldest_restore": analyse_oldest_restore,
            "analyse_alerted_restore": analyse_alerted_restore, "alert_triage": alert_triage,
            "tuned_triage": tuned_triage,
            **{name: alert_triage_policy(o) for name, o in TRIAGE_VARIANTS.items() if name != "alert_triage"}}
# the teachers of ``AuxConfig.teacher`` (config.TEACHERS): name -> target distribution f32[5, A]
TEACHER_TARGETS = {"analyse_oldest_restore": analyse_restore_target,
                   "analyse_alerted_restore": analyse_alerted_restore_target,
                   "alert_triage": alert_triage_target, "tuned_triage": tuned_triage_target}


def get_policy(name: str):
    if name not in POLICIES:
        raise ValueError(f"unknown reference policy {name!r}; choose one of {sorted(POLICIES)}")
    return POLICIES[name]
