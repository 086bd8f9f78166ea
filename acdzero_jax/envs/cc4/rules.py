"""A parametrised family of blue rule sets: one parameter vector is one defender.

Every candidate action of an idle agent gets a score, a weighted sum of named features of blue's
view (:data:`FEATURES`); the agent takes the highest-scoring one, ties broken uniformly. A feature
is an indicator (this is a Restore of a host whose last Analyse found ``escalate.sh``, an Analyse
of a host with an alert since its last Analyse, a decoy on a server...) or a small number (how long
ago a host was analysed), so the weights express

* the order of the tiers (Restore root, Remove user shells, Analyse alerted hosts, decoys, the
  round-robin Analyse) and whether a rule is used at all (a weight below ``sleep``'s);
* the Analyse priority by host kind and zone, and by the alert's kind and age (first come, first
  served, or uniform);
* Remove versus Restore by the file found, Remove again, and re-analysis after a Remove;
* decoys: how many per host (``max_decoys``), on which hosts, in which order;
* phase-aware blocks and allows of zone pairs (the pairs green does or does not use this phase).

``alert_triage`` is one point of the family (:func:`triage_params`; ``tests/cc4/test_rules.py``
checks that the two choose the same action sets). Only blue's view is read: what the agents'
Analyses returned and when, when they Removed, their decoys, the block table, the alerts and the
phase. Pure and jittable; the parameters are an array argument, so one compilation serves a whole
population (``experiments.policy_search`` evaluates one under ``vmap``).
"""
from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from acdzero_jax.envs.cc4 import actions as A
from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4.sampling import choose_uniform

# name: what the feature is, for the candidate action (agent, index); all 0 where it does not apply
FEATURES = {
    "restore_esc": "Restore of a host whose last Analyse found escalate.sh (root)",
    "restore_cmd": "Restore of a host whose last Analyse found cmd.sh alone (a user shell)",
    "remove_cmd": "Remove of a host whose last Analyse found cmd.sh alone, not Removed since",
    "remove_again": "Remove of such a host already Removed since its last Analyse",
    "recover_server": "Remove / Restore of a server with a file found",
    "recover_oz": "Remove / Restore of an operational-zone host with a file found",
    "analyse": "any Analyse (the base of the Analyse tiers)",
    "analyse_fresh": "Analyse of a host with an alert (process or connection) since its last Analyse",
    "analyse_fresh_proc": "... whose alert is a process creation",
    "analyse_fresh_server": "... on a server",
    "analyse_fresh_oz": "... in an operational zone",
    "analyse_alert_age": "... times the alert's age in tens of steps (> 0: first come, first served)",
    "analyse_age": "Analyse of a host without a fresh alert, times the steps since its last Analyse / 100",
    "analyse_after_remove": "Analyse of a host Removed since its last Analyse (did the Remove work?)",
    "decoy": "DeployDecoy on a host with fewer than max_decoys decoys",
    "decoy_more": "... that already carries one or more",
    "decoy_server": "... on a server",
    "decoy_oz": "... in an operational zone",
    "decoy_recent": "... times the step of its last Analyse / 500 (> 0: the most recently analysed first)",
    "block_unused": "Block of a pair green does not use this phase, not blocked yet (from a zone other than CN)",
    "block_cn_unused": "the same from the contractor network",
    "allow_used": "Allow of a blocked pair that green uses this phase",
    "sleep": "Sleep",
}
NAMES = (*FEATURES, "max_decoys")  # the parameter vector's entries, in order
N_PARAMS = len(NAMES)
INDEX = {n: i for i, n in enumerate(NAMES)}

_VALID = ~np.asarray(A.ACTION_IS_PADDING)
_V = np.asarray(A.ACTION_VERB)
_is = lambda verb: jnp.asarray((_V == verb) & _VALID)  # noqa: E731
_RESTORE, _REMOVE, _ANALYSE, _DECOY = _is(C.B_RESTORE), _is(C.B_REMOVE), _is(C.B_ANALYSE), _is(C.B_DECOY)
_BLOCK, _ALLOW, _SLEEP_V = _is(C.B_BLOCK), _is(C.B_ALLOW), _is(C.B_SLEEP)
_HOST = jnp.asarray(np.maximum(A.ACTION_HOST, 0))
_SERVER = jnp.asarray(C.HOST_IS_SERVER[np.maximum(A.ACTION_HOST, 0)] & (A.ACTION_HOST >= 0))
_OZ = jnp.asarray(np.isin(C.HOST_SUBNET[np.maximum(A.ACTION_HOST, 0)], (C.OZA, C.OZB)) & (A.ACTION_HOST >= 0))
_TO = jnp.asarray(np.maximum(A.ACTION_PAIR_TO, 0))
_FROM = jnp.asarray(np.maximum(A.ACTION_PAIR_FROM, 0))
_FROM_CN = jnp.asarray(A.ACTION_PAIR_FROM == C.CN)
_GREEN_USES = jnp.asarray(C.GREEN_DEST | C.GREEN_DEST.transpose(0, 2, 1))  # [phase, a, b]: green talks a <-> b


@struct.dataclass
class RuleDefender:
    """One defender of the family: its parameter vector, ``params`` f32[N_PARAMS] (see :data:`NAMES`)."""

    params: jax.Array

    def __call__(self, obs, mask, key):
        return rule_policy(self.params, obs, mask, key)


def features(obs, mask) -> jax.Array:
    """f32[5, A, F]: :data:`FEATURES` of every action of every agent (0 where masked)."""
    found_cmd, found_esc = obs.found_cmd[_HOST], obs.found_esc[_HOST]
    la, lr = obs.last_analysed[_HOST], obs.last_removed[_HOST]
    t = obs.t.astype(jnp.float32)
    proc_fresh = ((obs.last_proc >= 0) & (obs.last_proc >= obs.last_analysed))[_HOST]
    net_fresh = ((obs.last_net >= 0) & (obs.last_net >= obs.last_analysed))[_HOST]
    fresh = proc_fresh | net_fresh
    alert = jnp.maximum(obs.last_proc, obs.last_net)[_HOST].astype(jnp.float32)
    cmd_only = found_cmd & ~found_esc
    removed_since = lr >= la
    n_decoys = obs.decoys.sum(-1)[_HOST]
    blocked = obs.blocks[_FROM, _TO]
    used = _GREEN_USES[obs.phase][_FROM, _TO]
    recover = (_RESTORE | _REMOVE) & (found_cmd | found_esc)
    analyse, decoy = mask & _ANALYSE, mask & _DECOY
    f = {
        "restore_esc": _RESTORE & found_esc, "restore_cmd": _RESTORE & cmd_only,
        "remove_cmd": _REMOVE & cmd_only & ~removed_since, "remove_again": _REMOVE & cmd_only & removed_since,
        "recover_server": recover & _SERVER, "recover_oz": recover & _OZ,
        "analyse": analyse, "analyse_fresh": analyse & fresh, "analyse_fresh_proc": analyse & proc_fresh,
        "analyse_fresh_server": analyse & fresh & _SERVER, "analyse_fresh_oz": analyse & fresh & _OZ,
        "analyse_alert_age": jnp.where(analyse & fresh, (t - alert) / 10.0, 0.0),
        "analyse_age": jnp.where(analyse & ~fresh, (t - la.astype(jnp.float32)) / 100.0, 0.0),
        "analyse_after_remove": analyse & removed_since & (lr >= 0),
        "decoy": decoy, "decoy_more": decoy & (n_decoys > 0), "decoy_server": decoy & _SERVER,
        "decoy_oz": decoy & _OZ, "decoy_recent": jnp.where(decoy, la.astype(jnp.float32) / 500.0, 0.0),
        "block_unused": _BLOCK & ~used & ~blocked & ~_FROM_CN, "block_cn_unused": _BLOCK & ~used & ~blocked & _FROM_CN,
        "allow_used": _ALLOW & used & blocked, "sleep": _SLEEP_V,
    }
    return jnp.stack([jnp.asarray(f[n], jnp.float32) * mask for n in FEATURES], -1)


def candidates(obs, mask, params) -> jax.Array:
    """bool[5, A]: the actions a rule considers at all (an action of one of its rules; decoys only
    on hosts with fewer than ``max_decoys``)."""
    max_decoys = jnp.round(jnp.clip(params[INDEX["max_decoys"]], 0.0, 4.0))
    n_decoys = obs.decoys.sum(-1)[_HOST]
    f = features(obs, mask)
    rules = sum(f[..., INDEX[n]] for n in ("restore_esc", "restore_cmd", "remove_cmd", "remove_again", "analyse",
                                           "block_unused", "block_cn_unused", "allow_used", "sleep"))
    return mask & ((rules > 0) | (_DECOY & (n_decoys < max_decoys)))


def rule_target(params, obs, mask) -> jax.Array:
    """f32[5, A]: the defender's choice as a distribution: uniform over its highest-scoring
    candidates; a busy agent Sleeps."""
    scores = features(obs, mask) @ params[:len(FEATURES)]
    cand = candidates(obs, mask, params)
    scores = jnp.where(cand, scores, -jnp.inf)
    best = cand & (scores >= scores.max(-1, keepdims=True))
    sleep_1h = jnp.arange(A.MAX_ACTIONS)[None] == jnp.asarray(A.SLEEP_INDEX)[:, None]
    pick = jnp.where(obs.busy[:, None] | ~best.any(-1, keepdims=True), sleep_1h, best)
    return pick / pick.sum(-1, keepdims=True)


def rule_policy(params, obs, mask, key) -> jax.Array:
    """int32[5]: a draw of :func:`rule_target` (the reference-policy signature, params first)."""
    idx, _ = choose_uniform(rule_target(params, obs, mask) > 0, jax.random.uniform(key, mask.shape[:-1]))
    return idx.astype(jnp.int32)


TRIAGE_WEIGHTS = {"restore_esc": 100.0, "restore_cmd": -50.0, "remove_cmd": 90.0, "remove_again": -50.0,
                  "analyse": 10.0, "analyse_fresh": 60.0, "analyse_fresh_server": 10.0, "analyse_age": 0.01,
                  "decoy": 40.0, "decoy_recent": 0.01, "block_unused": -50.0, "block_cn_unused": -50.0,
                  "allow_used": -50.0, "sleep": 0.0, "max_decoys": 1.0}


def params_from(weights: dict) -> np.ndarray:
    """f32[N_PARAMS] from ``{name: value}`` (names of :data:`NAMES`; the others 0), or a ValueError."""
    unknown = sorted(set(weights) - set(NAMES))
    if unknown:
        raise ValueError(f"unknown rule parameters {unknown}; the family's are {list(NAMES)}")
    return np.array([float(weights.get(n, 0.0)) for n in NAMES], np.float32)


def triage_params() -> np.ndarray:
    """``alert_triage`` as a point of the family."""
    return params_from(TRIAGE_WEIGHTS)


def as_dict(params) -> dict:
    return {n: float(v) for n, v in zip(NAMES, np.asarray(params, np.float64))}


def load_params(path: str | Path) -> np.ndarray:
    """A parameter vector from a JSON file ``{"params": {name: value}}`` (``policy_search``'s best)."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"rule parameters {p} not found")
    try:
        data = json.loads(p.read_text())
        return params_from(data["params"])
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise ValueError(f"{p}: not a rule-parameter file ({e})") from e
