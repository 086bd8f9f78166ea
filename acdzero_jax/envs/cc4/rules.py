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
from acdzero_jax.envs.cc4.sampling import sample_target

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

_HOST = jnp.asarray(A.ACTION_HOST_OR_0)
_TO = jnp.asarray(np.maximum(A.ACTION_PAIR_TO, 0))
_FROM = jnp.asarray(np.maximum(A.ACTION_PAIR_FROM, 0))
_GREEN_USES = jnp.asarray(C.GREEN_DEST | C.GREEN_DEST.transpose(0, 2, 1))  # [phase, a, b]: green talks a <-> b


@struct.dataclass
class RuleDefender:
    """One defender of the family: its parameter vector, ``params`` f32[N_PARAMS] (see :data:`NAMES`)."""

    params: jax.Array

    def __call__(self, obs, mask, key):
        return rule_policy(self.params, obs, mask, key)


# Each feature belongs to one verb and is a value per host (Restore, Remove, Analyse, DeployDecoy)
# or per zone pair (Block, Allow); the score of an action is then one gather from a small table
# (verb x host, verb x pair) of weighted sums -- the same value as ``features(obs, mask) @ weights``
# at a fraction of its cost (``policy_search`` plays populations of these).
_VERBS = (C.B_RESTORE, C.B_REMOVE, C.B_ANALYSE, C.B_DECOY, C.B_BLOCK, C.B_ALLOW, C.B_SLEEP)
FEATURE_VERB = {n: v for v, names in {
    C.B_RESTORE: ("restore_esc", "restore_cmd"), C.B_REMOVE: ("remove_cmd", "remove_again"),
    C.B_ANALYSE: ("analyse", "analyse_fresh", "analyse_fresh_proc", "analyse_fresh_server", "analyse_fresh_oz",
                  "analyse_alert_age", "analyse_age", "analyse_after_remove"),
    C.B_DECOY: ("decoy", "decoy_more", "decoy_server", "decoy_oz", "decoy_recent"),
    C.B_BLOCK: ("block_unused", "block_cn_unused"), C.B_ALLOW: ("allow_used",), C.B_SLEEP: ("sleep",)}.items()
    for n in names}
_SERVER_H = jnp.asarray(C.HOST_IS_SERVER)
_OZ_H = jnp.asarray(np.isin(C.HOST_SUBNET, (C.OZA, C.OZB)))
_CN_FROM = jnp.asarray(np.arange(C.N_SUBNETS)[:, None] == C.CN)  # [from, to]


def _tables(obs, max_decoys) -> tuple[dict, dict, dict]:
    """Blue's view as per-host and per-pair values: (features {name: f32[H] or f32[S, S]},
    candidates {verb: bool[H] or bool[S, S]}, shared {name: f32[H]} for the two recover features)."""
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    t = obs.t.astype(jnp.float32)
    la, lr = obs.last_analysed, obs.last_removed
    found = obs.found_cmd | obs.found_esc
    cmd_only = obs.found_cmd & ~obs.found_esc
    removed_since = lr >= la
    proc_fresh = (obs.last_proc >= 0) & (obs.last_proc >= la)
    fresh = proc_fresh | ((obs.last_net >= 0) & (obs.last_net >= la))
    alert = jnp.maximum(obs.last_proc, obs.last_net).astype(jnp.float32)
    n_decoys = obs.decoys.sum(-1)
    used = _GREEN_USES[obs.phase]
    unused_open = ~used & ~obs.blocks
    f = {
        "restore_esc": obs.found_esc, "restore_cmd": cmd_only,
        "remove_cmd": cmd_only & ~removed_since, "remove_again": cmd_only & removed_since,
        "analyse": jnp.ones_like(found), "analyse_fresh": fresh, "analyse_fresh_proc": proc_fresh,
        "analyse_fresh_server": fresh & _SERVER_H, "analyse_fresh_oz": fresh & _OZ_H,
        "analyse_alert_age": jnp.where(fresh, (t - alert) / 10.0, 0.0),
        "analyse_age": jnp.where(~fresh, (t - la.astype(jnp.float32)) / 100.0, 0.0),
        "analyse_after_remove": removed_since & (lr >= 0),
        "decoy": jnp.ones_like(found), "decoy_more": n_decoys > 0, "decoy_server": _SERVER_H, "decoy_oz": _OZ_H,
        "decoy_recent": la.astype(jnp.float32) / 500.0,
        "block_unused": unused_open & ~_CN_FROM, "block_cn_unused": unused_open & _CN_FROM,
        "allow_used": used & obs.blocks, "sleep": jnp.ones(()),
    }
    cand = {C.B_RESTORE: found, C.B_REMOVE: cmd_only, C.B_ANALYSE: jnp.ones_like(found),
            C.B_DECOY: n_decoys < max_decoys, C.B_BLOCK: unused_open, C.B_ALLOW: used & obs.blocks,
            C.B_SLEEP: jnp.ones((), bool)}
    shared = {"recover_server": f32(found & _SERVER_H), "recover_oz": f32(found & _OZ_H)}
    return {n: f32(v) for n, v in f.items()}, cand, shared


def _gather(per_verb: dict, dtype, fill) -> jax.Array:
    """[5, A]: each action's entry of ``per_verb`` {verb: [H] (host verbs) | [S, S] (pairs) | []}."""
    out = jnp.full(A.ACTION_VERB.shape, fill, dtype)
    for verb, table in per_verb.items():
        table = jnp.asarray(table, dtype)
        value = (table[_FROM, _TO] if table.ndim == 2 else table[_HOST] if table.ndim == 1
                 else jnp.broadcast_to(table, A.ACTION_VERB.shape))
        out = jnp.where(jnp.asarray(A.verb_mask(verb)), value, out)
    return out


def features(obs, mask) -> jax.Array:
    """f32[5, A, F]: :data:`FEATURES` of every action of every agent (0 where masked) -- the
    definition the scores of :func:`rule_target` are the weighted sum of."""
    f, _, shared = _tables(obs, 0.0)
    cols = [_gather({C.B_RESTORE: shared[n], C.B_REMOVE: shared[n]} if n in shared else {FEATURE_VERB[n]: f[n]},
                    jnp.float32, 0.0) for n in FEATURES]
    return jnp.stack(cols, -1) * mask[..., None]


def candidates(obs, mask, params) -> jax.Array:
    """bool[5, A]: the actions a rule considers at all (an action of one of its rules; decoys only
    on hosts with fewer than ``max_decoys``)."""
    _, cand, _ = _tables(obs, jnp.round(jnp.clip(params[INDEX["max_decoys"]], 0.0, 4.0)))
    return mask & _gather(cand, bool, False)


def rule_scores(params, obs, mask) -> jax.Array:
    """f32[5, A]: each candidate's score (``features(obs, mask) @ params[:F]``), -inf elsewhere."""
    f, cand, shared = _tables(obs, jnp.round(jnp.clip(params[INDEX["max_decoys"]], 0.0, 4.0)))
    w = {n: params[INDEX[n]] for n in FEATURES}
    recover = sum(w[n] * shared[n] for n in shared)
    per_verb = {v: sum(w[n] * f[n] for n in FEATURES if FEATURE_VERB.get(n) == v) for v in _VERBS}
    per_verb[C.B_RESTORE] = per_verb[C.B_RESTORE] + recover
    per_verb[C.B_REMOVE] = per_verb[C.B_REMOVE] + recover
    ok = mask & _gather(cand, bool, False)
    return jnp.where(ok, _gather(per_verb, jnp.float32, 0.0), -jnp.inf)


def rule_target(params, obs, mask) -> jax.Array:
    """f32[5, A]: the defender's choice as a distribution: uniform over its highest-scoring
    candidates; a busy agent Sleeps."""
    scores = rule_scores(params, obs, mask)
    best = jnp.isfinite(scores) & (scores >= scores.max(-1, keepdims=True))
    sleep_1h = jnp.arange(A.MAX_ACTIONS)[None] == jnp.asarray(A.SLEEP_INDEX)[:, None]
    pick = jnp.where(obs.busy[:, None] | ~best.any(-1, keepdims=True), sleep_1h, best)
    return pick / pick.sum(-1, keepdims=True)


def rule_policy(params, obs, mask, key) -> jax.Array:
    """int32[5]: a draw of :func:`rule_target` (the reference-policy signature, params first)."""
    return sample_target(rule_target(params, obs, mask), key)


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
