"""Paired comparison of evaluation reports on the same episodes: what one rule or one defender is worth.

    python -m experiments.compare_policies --base results/triage/val777/alert_triage.json \
        results/triage/val777/alert_triage-*.json --out results/triage/variants_val777.md

Each ``cc4_eval`` report of the same ``--seed`` and episode count scored the same episodes (the
same topologies and environment keys at the start; the trajectories part where the policies
do). For every other report, the table gives its score and its difference from ``--base``
episode by episode (mean +- standard error over the episodes, and the normal 95 % interval), then
the same paired difference per part of the score: local work failed (LWF), red impacts (RIA,
with the contractor network, which no blue agent defends, apart), the Restores' cost, and per
phase. Then, where both reports count the executed actions (``cc4_eval`` reports since
2026-12-24), where the other acts differently: per blue agent, its mean Analyses, Removes,
Restores, decoys, blocks and allows per episode with the paired difference, beside the paired
difference of its own zones' score (what acting so is worth there), and the hosts whose counts
differ most. Writes Markdown and a JSON beside it.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.evaluation.protocol import ACTION_VERB_NAMES as VERBS
from acdzero_jax.evaluation.protocol import action_key
from acdzero_jax.evaluation.stats import mean_ci

PARTS = [("LWF", "LWF"), ("RIA", "RIA"), ("zone CN", "CN zone"), ("restore cost", "Restores"),
         ("phase 0", "phase 0"), ("phase 1", "phase 1"), ("phase 2", "phase 2")]


AGENT_ZONES = [[C.SUBNET_SHORT[z] for z in zones] for zones in C.BLUE_SUBNETS]  # blue_agent_i's subnets
TOP_HOSTS = 8


def _load(path: str) -> dict:
    try:
        rep = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not a readable cc4_eval report ({e})") from None
    if "scores" not in rep:
        raise ValueError(f"{path}: no per-episode scores (a cc4_eval report has 'scores')")
    return rep


def _name(path: str, rep: dict) -> str:
    return rep.get("source") if isinstance(rep.get("source"), str) else Path(path).stem


def compare(base: dict, other: dict) -> dict:
    """``other - base`` paired over the episodes, for the score and each part."""
    if (base.get("seed"), len(base["scores"])) != (other.get("seed"), len(other["scores"])):
        raise ValueError(f"the reports did not score the same episodes: seed {base.get('seed')} x "
                         f"{len(base['scores'])} against seed {other.get('seed')} x {len(other['scores'])}")
    out = {"score": other["score_mean"], "diff": mean_ci(np.subtract(other["scores"], base["scores"]))}
    pb, po = base["breakdown"].get("per_episode", {}), other["breakdown"].get("per_episode", {})
    for key, _ in PARTS:
        if key in pb and key in po:
            out[key] = mean_ci(np.subtract(po[key], pb[key]))
    if "actions" in base and "actions" in other:
        out["agents"] = compare_actions(base, other)
        out["hosts"] = host_differences(base["actions"]["by_host"], other["actions"]["by_host"])
    return out


def compare_actions(base: dict, other: dict) -> list[dict]:
    """Per blue agent: the paired difference of its zones' score, and for each verb both reports'
    mean count per episode and the paired difference."""
    pb, po = base["breakdown"]["per_episode"], other["breakdown"]["per_episode"]
    ab, ao = base["actions"]["per_episode"], other["actions"]["per_episode"]
    rows = []
    for a, zones in enumerate(AGENT_ZONES):
        zone = lambda per: np.sum([per[f"zone {z}"] for z in zones], axis=0)  # noqa: E731
        row = {"agent": C.BLUE_AGENT_NAMES[a], "zones": zones, "zone_score": mean_ci(zone(po) - zone(pb)), "verbs": {}}
        for v in VERBS:
            b, o = np.asarray(ab[action_key(v, a)]), np.asarray(ao[action_key(v, a)])
            row["verbs"][v] = {"base": float(b.mean()), "other": float(o.mean()), "diff": mean_ci(o - b)}
        rows.append(row)
    return rows


def host_differences(base: dict, other: dict, top: int = TOP_HOSTS) -> list[dict]:
    """The ``top`` (verb, host) pairs whose mean count per episode differs most between the reports."""
    diffs = [{"verb": v, "host": h, "base": base.get(v, {}).get(h, 0.0), "other": other.get(v, {}).get(h, 0.0)}
             for v in sorted(set(base) | set(other))
             for h in sorted(set(base.get(v, {})) | set(other.get(v, {})))]
    diffs.sort(key=lambda d: -abs(d["other"] - d["base"]))
    return diffs[:top]


def markdown(base_name: str, base: dict, rows: list[tuple[str, dict]], command: str) -> str:
    head = ["report", "score", f"minus {base_name} (paired)", "95 % CI"] + [label for _, label in PARTS]
    lines = [f"Paired over the {len(base['scores'])} episodes of seed {base.get('seed')}; `{base_name}` scores "
             f"{base['score_mean']:.1f} +- {base['score_se']:.1f}.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, c in rows:
        d = c["diff"]
        parts = [f"{c[k]['mean']:+.1f} +- {c[k]['se']:.1f}" if k in c else "" for k, _ in PARTS]
        lines.append(f"| {name} | {c['score']:.1f} | {d['mean']:+.1f} +- {d['se']:.1f} | "
                     f"[{d['ci95'][0]:+.1f}, {d['ci95'][1]:+.1f}] | " + " | ".join(parts) + " |")
    for name, c in rows:
        if "agents" in c:
            lines += ["", *actions_markdown(name, base_name, c)]
    lines += ["", f"(mean +- standard error over the episodes; made by `{command}`)", ""]
    return "\n".join(lines)


def actions_markdown(name: str, base_name: str, c: dict) -> list[str]:
    """Where ``name`` acts differently from ``base_name``: the agents' table, then the hosts."""
    head = ["agent (zones)", "its zones' score, paired"] + list(VERBS)
    lines = [f"Where `{name}` acts differently from `{base_name}`: executed actions per episode, "
             f"`{name}`'s mean (paired difference +- SE).", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in c["agents"]:
        z = r["zone_score"]
        cells = [f"{r['verbs'][v]['other']:.1f} ({r['verbs'][v]['diff']['mean']:+.1f} +- {r['verbs'][v]['diff']['se']:.1f})"
                 for v in VERBS]
        lines.append(f"| {r['agent']} ({'/'.join(r['zones'])}) | {z['mean']:+.1f} +- {z['se']:.1f} | " + " | ".join(cells) + " |")
    if c["hosts"]:
        lines += ["", "Hosts whose counts differ most (mean per episode, " + f"`{base_name}` -> `{name}`): " + "; ".join(
            f"{d['verb']} {d['host']} {d['base']:.1f} -> {d['other']:.1f}" for d in c["hosts"]) + "."]
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--base", required=True, help="the cc4_eval report the others are compared with")
    p.add_argument("reports", nargs="+", help="cc4_eval reports of the same seed and episode count")
    p.add_argument("--out", default=None, help="Markdown table (a .json is written beside it)")
    a = p.parse_args(argv)
    try:
        base = _load(a.base)
        others = [(path, _load(path)) for path in a.reports if Path(path).resolve() != Path(a.base).resolve()]
        rows = [(_name(path, rep), compare(base, rep)) for path, rep in others]
    except ValueError as e:
        p.error(str(e))
    command = "python -m experiments.compare_policies " + " ".join(sys.argv[1:] if argv is None else argv)
    text = markdown(_name(a.base, base), base, rows, command)
    print(text)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(text)
        Path(a.out).with_suffix(".json").write_text(json.dumps(
            {"base": a.base, "base_score": base["score_mean"], "rows": dict(rows), "command": command}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
