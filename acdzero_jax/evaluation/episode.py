"""Episode records: one played episode, step by step, as plain JSON (viewers, later analysis).

A record holds what blue saw and did and what really happened, kept apart:

* ``blue``: each agent's action in progress or last executed (flat index, with its label in
  ``labels``), its remaining ticks, and the verb / host it executed at each step; the decoys it
  knows of, the block table, this step's process / network events -- all from the blue
  observation;
* ``truth`` (never seen by blue; the simulator's true state, or CybORG's through the metrics
  path): hosts holding an unprivileged / privileged red session after each step, OTService
  stopped (``impacted``), and the true topology;
* ``score``: the team reward of each step, by type and subnet (LWF / ASF: green failures, RIA:
  red impacts) with the events behind it, and the Restore costs.

Per-host fields are stored sparsely: for each step, the list of host slots where they hold.
``step`` t is the state after the t-th executed step (``T`` = 500 for an official episode; the
official score sums the first 498 rewards). Schema: :data:`RECORD_SCHEMA`; :func:`check_record`
says what is missing or malformed.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from acdzero_jax.envs.cc4 import actions as A
from acdzero_jax.envs.cc4 import constants as C

RECORD_SCHEMA = 1
REWARD_TYPES = ("LWF", "ASF", "RIA")  # local work failed, access service failed, red impact
_KEYS = ("schema", "engine", "source", "seed", "episode", "score", "T", "subnets", "subnet_links", "agents",
         "hosts", "labels", "blue", "truth", "reward")


def collect_for_record(ts) -> dict:
    """Per-step extractor for ``rollout.run_episodes(collect=...)`` (see the module docstring)."""
    o, i = ts.observation, ts.extras
    return {"reward": ts.reward, "phase": i.phase, "reward_by_type": i.reward_by_type,
            "events_by_type": i.events_by_type, "restore_cost": i.restore_cost,
            "red_user": i.host_red_user, "red_root": i.host_red_root, "impacted": i.host_impacted,
            "topology": i.host_exists, "decoys": o.decoys, "blocks": o.blocks, "proc_event": o.proc_event,
            "net_event": o.net_event, "action": o.action, "remaining": o.remaining,
            "exec_verb": i.blue_exec_verb, "exec_host": i.blue_exec_host}


def _sparse(x: np.ndarray) -> list[list[int]]:
    """[T, H] bools -> per step, the slots where True."""
    return [np.nonzero(row)[0].tolist() for row in np.asarray(x, bool)]


def _host_kind(slot: int) -> str:
    if slot == C.INTERNET_SLOT:
        return "internet"
    if C.HOST_IS_ROUTER[slot]:
        return "router"
    return "server" if C.HOST_IS_SERVER[slot] else "user"


def make_record(c: dict, episode: int, score: float, *, engine: str, source: str, seed: int) -> dict:
    """One episode's record from the stacked per-step data ``c`` ([T, ...] numpy, the fields of
    :func:`collect_for_record`)."""
    T = int(np.asarray(c["reward"]).shape[0])
    exists = np.asarray(c["topology"][0], bool)
    action = np.asarray(c["action"], np.int64)
    used = sorted({(a, int(i)) for a in range(C.N_BLUE) for i in np.unique(action[:, a])})
    decoys = np.asarray(c["decoys"], bool)
    blocks = np.asarray(c["blocks"], bool)
    return {
        "schema": RECORD_SCHEMA, "engine": engine, "source": source, "seed": int(seed), "episode": int(episode),
        "score": float(score), "T": T,
        "subnets": list(C.SUBNET_NAMES), "subnet_links": [list(map(int, p)) for p in C.SUBNET_LINKS],
        "agents": [[int(s) for s in subs] for subs in C.BLUE_SUBNETS],
        "hosts": [{"slot": int(s), "name": C.host_name(int(s)), "subnet": int(C.HOST_SUBNET[s]),
                   "kind": _host_kind(int(s))} for s in np.nonzero(exists)[0]],
        "labels": {f"{a}:{i}": A.action_label(a, i) for a, i in used},
        "blue": {
            "action": action.tolist(), "remaining": np.asarray(c["remaining"], np.int64).tolist(),
            "exec_verb": np.asarray(c["exec_verb"], np.int64).tolist(),
            "exec_host": np.asarray(c["exec_host"], np.int64).tolist(),
            "decoys": [[[int(h), int(k)] for h, k in zip(*np.nonzero(d))] for d in decoys],
            "blocks": [[[int(f), int(t)] for f, t in zip(*np.nonzero(b))] for b in blocks],  # [from, to]
            "proc_event": _sparse(c["proc_event"]), "net_event": _sparse(c["net_event"]),
        },
        "truth": {"red_user": _sparse(c["red_user"]), "red_root": _sparse(c["red_root"]),
                  "impacted": _sparse(c["impacted"])},
        "reward": {"team": np.round(np.asarray(c["reward"], np.float64), 4).tolist(),
                   "phase": np.asarray(c["phase"], np.int64).tolist(),
                   "by_type": np.round(np.asarray(c["reward_by_type"], np.float64), 4).tolist(),  # [T, 3, 9]
                   "events_by_type": np.asarray(c["events_by_type"], np.int64).tolist(),
                   "restore_cost": np.round(np.asarray(c["restore_cost"], np.float64), 4).tolist()},
    }


def records_from(collected: dict, scores, *, engine: str, source: str, seed: int) -> list[dict]:
    """Records of every episode of stacked ``[N, T, ...]`` data (``run_episodes`` with
    :func:`collect_for_record`)."""
    return [make_record({k: v[n] for k, v in collected.items()}, n, float(scores[n]), engine=engine, source=source,
                        seed=seed) for n in range(len(scores))]


def check_record(rec: dict) -> dict:
    """``rec`` if it is a complete record of this schema, else a ValueError naming the problem."""
    if not isinstance(rec, dict):
        raise ValueError(f"an episode record is a JSON object, got {type(rec).__name__}")
    if rec.get("schema") != RECORD_SCHEMA:
        raise ValueError(f"episode record schema {rec.get('schema')!r}, this version reads {RECORD_SCHEMA}")
    missing = [k for k in _KEYS if k not in rec]
    if missing:
        raise ValueError(f"episode record lacks {missing}")
    T = rec["T"]
    for group, keys in (("blue", ("action", "remaining", "exec_verb", "exec_host", "decoys", "blocks")),
                        ("truth", ("red_user", "red_root", "impacted")), ("reward", ("team", "by_type"))):
        for k in keys:
            if len(rec[group].get(k, ())) != T:
                raise ValueError(f"episode record: {group}.{k} must have T = {T} steps")
    return rec


def write_records(folder: str | Path, records: list[dict]) -> list[Path]:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for rec in records:
        path = folder / f"episode_{rec['episode']:04d}.json"
        path.write_text(json.dumps(rec, separators=(",", ":")))
        paths.append(path)
    return paths


def load_record(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"episode record {path} not found")
    try:
        rec = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"episode record {path} is not JSON: {e}") from e
    return check_record(rec)
