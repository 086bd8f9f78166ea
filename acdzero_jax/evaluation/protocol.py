"""Official-protocol evaluation and the paper's interpretable metrics (from the simulator's true state).

Protocol: 500-step scenario episodes (499 executed steps), score = sum of the first 498 per-step
team rewards, a fresh topology per episode, episodes vectorised. Metric definitions (fixed;
"defended hosts" = existing hosts of the 7 subnets with a blue defender, routers excluded):

* ``clean_hosts``: mean over steps and episodes of the fraction of defended hosts with no red
  session (any agent, any privilege) after the step.
* ``non_escalated``: same with "no privileged (root) red session".
* ``recovery_precision``: among executed Remove and Restore actions, the fraction whose target
  had a red session at execution time (1.0 when none were executed).
* ``mean_ttr``: mean time-to-recover in steps over all compromise intervals of defended hosts (an
  interval starts at the first step after which the host holds a red session and ends at the
  first step after which it holds none). Intervals still open at the end of the episode count
  with their length so far (censored), so the figure is a lower bound when
  ``unrecovered_fraction`` > 0; ``mean_ttr_recovered`` averages only closed intervals.
* ``impact_count``: successful red Impacts (OTService actually stopped) per episode; every
  *executed* Impact is scored by the reward, ``impacts_executed`` counts those.
* ``recovery_error``: percentage of executed Remove/Restore actions that were unnecessary (no red
  session on the target) or left red in place (a red session on the target right after it).

Beside the metrics, a report counts what the defenders did (:func:`actions_from`, from blue's own
executed actions): each verb per agent and episode, and each host verb per host.
"""
from __future__ import annotations

import time

import numpy as np

from acdzero_jax.envs.cc4 import constants as C

DEFENDED = (C.HOST_BLUE >= 0)  # [H] slots of defended subnets (routers excluded)
RECOVERY_VERBS = (C.B_REMOVE, C.B_RESTORE)
METRIC_KEYS = ("clean_hosts", "non_escalated", "recovery_precision", "mean_ttr", "impact_count", "recovery_error")


def collect_for_metrics(ts):
    """Per-step extractor for ``rollout.run_episodes(collect=...)``."""
    info = ts.extras
    return {"red_any": info.host_red_user | info.host_red_root, "red_root": info.host_red_root,
            "exists": ts.observation.host_exists, "verb": info.blue_exec_verb, "host": info.blue_exec_host,
            "had_red": info.blue_exec_had_red,
            "red_left": info.blue_exec_red_left, "impacts": info.impacts_success, "impacts_exec": info.impacts_executed}


def compromise_intervals(red_any: np.ndarray, hosts: np.ndarray):
    """Durations of compromise intervals per host ([T, H] bools) -> (closed, open) duration lists."""
    closed, still_open = [], []
    T = red_any.shape[0]
    for h in np.nonzero(hosts)[0]:
        x = red_any[:, h].astype(np.int8)
        edges = np.diff(np.concatenate([[0], x, [0]]))
        starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
        for s, e in zip(starts, ends):
            (still_open if e == T else closed).append(int(e - s))
    return closed, still_open


def metrics_from(collected: dict) -> dict:
    """Compute the metrics from stacked per-step data ``[N, T, ...]`` (numpy)."""
    red_any, red_root = np.asarray(collected["red_any"]), np.asarray(collected["red_root"])
    hosts = np.asarray(collected["exists"]) & DEFENDED[None, None, :]
    n_hosts = np.maximum(hosts.sum(-1), 1)
    clean = ((~red_any & hosts).sum(-1) / n_hosts).mean()
    non_esc = ((~red_root & hosts).sum(-1) / n_hosts).mean()
    verb = np.asarray(collected["verb"])
    rec = np.isin(verb, RECOVERY_VERBS)
    had, left = np.asarray(collected["had_red"]), np.asarray(collected["red_left"])
    n_rec = int(rec.sum())
    precision = float((rec & had).sum() / n_rec) if n_rec else 1.0
    error = float(100.0 * (rec & (~had | left)).sum() / n_rec) if n_rec else 0.0
    closed, still_open = [], []
    for i in range(red_any.shape[0]):
        c, o = compromise_intervals(red_any[i], hosts[i, 0])
        closed += c
        still_open += o
    allint = closed + still_open
    return {
        "clean_hosts": float(clean), "non_escalated": float(non_esc), "recovery_precision": precision,
        "mean_ttr": float(np.mean(allint)) if allint else 0.0,
        "mean_ttr_recovered": float(np.mean(closed)) if closed else 0.0,
        "unrecovered_fraction": float(len(still_open) / len(allint)) if allint else 0.0,
        "impact_count": float(np.asarray(collected["impacts"]).sum(-1).mean()),
        "impacts_executed": float(np.asarray(collected["impacts_exec"]).sum(-1).mean()),
        "recovery_error": error, "recoveries_per_episode": float(rec.sum((1, 2)).mean()),
    }


ACTION_VERBS = (C.B_ANALYSE, C.B_REMOVE, C.B_RESTORE, C.B_DECOY, C.B_BLOCK, C.B_ALLOW)
ACTION_VERB_NAMES = tuple(C.BLUE_VERB_NAMES[v] for v in ACTION_VERBS)


def action_key(verb_name: str, agent: int) -> str:
    """The key of a verb's per-episode counts for one agent in a report's ``actions.per_episode``."""
    return f"{verb_name}|{C.BLUE_AGENT_NAMES[agent]}"


def actions_from(collected: dict) -> dict:
    """What the defenders did, from the executed actions ``verb`` / ``host`` ``[N, T, 5]``:
    ``per_episode`` counts of each verb per agent (``"Remove|blue_agent_2"``: a list over the
    episodes, for paired comparisons), and ``by_host`` the mean count per episode of each host verb
    on each host (``{"Restore": {hostname: mean}}``, hosts never targeted left out)."""
    verb, host = np.asarray(collected["verb"]), np.asarray(collected["host"])
    n = verb.shape[0]
    per, by_host = {}, {}
    for v in ACTION_VERBS:
        name = C.BLUE_VERB_NAMES[v]
        hit = verb == v  # [N, T, 5]
        for a in range(C.N_BLUE):
            per[action_key(name, a)] = hit[..., a].sum(1).astype(float).tolist()
        slots = host[hit]
        if v in (C.B_BLOCK, C.B_ALLOW) or not slots.size:  # zone pairs: no host
            continue
        counts = np.bincount(slots[slots >= 0], minlength=C.N_HOSTS)
        by_host[name] = {C.host_name(int(h)): float(counts[h] / n) for h in np.nonzero(counts)[0]}
    return {"per_episode": per, "by_host": by_host}


def score_stats(scores) -> dict:
    s = np.asarray(scores, dtype=np.float64)
    sd = float(s.std(ddof=1)) if len(s) > 1 else 0.0
    return {"score_mean": float(s.mean()), "score_std": sd, "score_se": sd / np.sqrt(len(s)),
            "score_min": float(s.min()), "score_max": float(s.max()), "scores": [float(x) for x in s],
            "episodes": int(len(s))}


def breakdown_dict(rb: np.ndarray, eb: np.ndarray, rc: np.ndarray) -> dict:
    """Means over episodes, keyed like reference.json (full 499 executed steps)."""
    out = {"by_type_zone_phase": {}, "by_type_zone": {}, "events_by_type_zone": {}, "by_type": {}, "by_phase": {},
           "restore_cost_by_phase": {str(p): float(rc[:, p].mean()) for p in range(3)},
           "restore_cost": float(rc.sum(1).mean())}
    for ty in range(3):
        tname = C.REWARD_TYPES[ty]
        out["by_type"][tname] = float(rb[:, :, ty].sum((1, 2)).mean())
        for z in range(C.N_SUBNETS):
            key = f"{tname}|{C.SUBNET_NAMES[z]}"
            out["by_type_zone"][key] = float(rb[:, :, ty, z].sum(1).mean())
            out["events_by_type_zone"][key] = float(eb[:, :, ty, z].sum(1).mean())
            for p in range(3):
                out["by_type_zone_phase"][f"{key}|{p}"] = float(rb[:, p, ty, z].mean())
    for p in range(3):
        out["by_phase"][str(p)] = float(rb[:, p].sum((1, 2)).mean() + rc[:, p].mean())
    # per-episode totals of the coarse parts (their standard errors, gaps between engines)
    per = {t: rb[:, :, ty].sum((1, 2)) for ty, t in enumerate(C.REWARD_TYPES)}
    per.update({f"phase {p}": rb[:, p].sum((1, 2)) + rc[:, p] for p in range(3)})
    per.update({f"zone {C.SUBNET_SHORT[z]}": rb[:, :, :, z].sum((1, 2)) for z in range(C.N_SUBNETS)})
    per["restore cost"] = rc.sum(1)
    out["per_episode"] = {k: [float(x) for x in v] for k, v in per.items()}
    return out


def evaluate_jax(act, episodes: int, seed: int, batch: int, params=None, runner=None, record: str = "",
                 red: str = "fsm", progress: bool = True, sees_truth: bool = False) -> dict:
    """Official-protocol report of ``act(obs, key)`` (or ``act(params, obs, key)`` with ``params``;
    ``runner``: a compiled ``rollout.episode_runner`` to reuse). ``record``: also keep each
    episode's record (``acdzero_jax.evaluation.episode``) under ``report["records"]``, labelled with it.
    ``red``: the red team (``CC4Config.red_team``). ``progress``: print a line per chunk.
    ``sees_truth``: ``act(obs, truth, key)`` is a ceiling, told the true red sessions (the
    ceilings' runner only)."""
    from acdzero_jax.envs.cc4 import CC4Config, CC4Env
    from acdzero_jax.envs.cc4.rollout import run_episodes_chunked
    from acdzero_jax.evaluation.episode import collect_for_record, records_from

    collect = (lambda ts: {**collect_for_metrics(ts), **collect_for_record(ts)}) if record else collect_for_metrics
    t0 = time.time()
    chunks = run_episodes_chunked(CC4Env(CC4Config(red_team=red)), act, seed, episodes, batch, collect=collect,
                                  log=(lambda m: print(m, flush=True)) if progress else None, params=params,
                                  runner=runner, sees_truth=sees_truth)
    cat = lambda f: np.concatenate([f(c) for c in chunks])  # noqa: E731
    collected = {key: cat(lambda c: c.collected[key]) for key in chunks[0].collected}
    report = score_stats(cat(lambda c: c.score))
    report["breakdown"] = breakdown_dict(cat(lambda c: c.reward_breakdown), cat(lambda c: c.event_breakdown),
                                         cat(lambda c: c.restore_cost))
    report["metrics"] = metrics_from(collected)
    report["actions"] = actions_from(collected)
    report["wall_seconds"] = time.time() - t0
    if record:
        report["records"] = records_from(collected, cat(lambda c: c.score), engine="jax", source=record, seed=seed)
    return report
