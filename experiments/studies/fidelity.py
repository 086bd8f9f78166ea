"""Fidelity report: the same policies on the JAX simulator and on the original CybORG.

    python -m experiments.studies.fidelity --episodes 20 [--checkpoint RUN_DIR] [--margin 0.1] [--out results/fidelity.md]
    python -m experiments.studies.fidelity --red discovery_fsm --policies sleep random --episodes 30 --out results/red_teams/fidelity_discovery_fsm.md

For each policy (sleep, random over unmasked indices, random over all indices, and the given
checkpoint's actor), runs ``--episodes`` episodes of the official protocol on both engines (JAX:
``--jax-episodes``, default 200, cheap), and reports both means, the gap with its 95 % confidence
interval (Welch) and a TOST equivalence verdict at ``--margin`` times the CybORG mean's magnitude.
``--red`` picks the red agent class on both engines (``fsm``, the official FiniteStateRedAgent, by
default). Each finished CybORG episode is appended to ``OUT.episodes.jsonl``; ``--resume`` continues
from there, with exactly the episodes an uninterrupted run would play. Writes a Markdown report and a JSON file next to it. Needs CybORG installed (see the README).
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

from acdzero_jax.envs.cc4.constants import RED_TEAMS


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=20, help="CybORG episodes per policy")
    p.add_argument("--jax-episodes", type=int, default=200)
    p.add_argument("--checkpoint", default=None)
    p.add_argument("--policies", nargs="*", default=["sleep", "random", "random_unmasked"])
    p.add_argument("--margin", type=float, default=0.10)
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--red", choices=list(RED_TEAMS), default="fsm", help="red agent class on both engines")
    p.add_argument("--out", default="results/fidelity.md")
    p.add_argument("--resume", action="store_true",
                   help="continue the CybORG episodes recorded in OUT's .episodes.jsonl (exactly as uninterrupted)")
    a = p.parse_args(argv)

    from acdzero_jax.envs.cyborg_bridge import CybORGUnavailable, import_cyborg
    from acdzero_jax.evaluation.cyborg import run_cyborg_episodes
    from acdzero_jax.runtime import enable_compilation_cache

    try:
        import_cyborg()
    except CybORGUnavailable as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    enable_compilation_cache()
    from acdzero_jax.envs.cc4 import CC4Config, CC4Env
    from acdzero_jax.envs.cc4.policies import get_policy
    from acdzero_jax.envs.cc4.rollout import policy_from_reference, run_episodes_chunked
    from acdzero_jax.evaluation.stats import summary, welch_tost

    acts = {name: policy_from_reference(get_policy(name)) for name in a.policies}
    if a.checkpoint:
        from acdzero_jax.loading import load_act

        acts[f"checkpoint:{a.checkpoint}"], _ = load_act(a.checkpoint)
    log_path = Path(a.out).with_suffix(".episodes.jsonl")  # one line per finished CybORG episode
    log_path.parent.mkdir(parents=True, exist_ok=True)
    if not a.resume:
        log_path.write_text("")
    done_before = [json.loads(line) for line in log_path.read_text().splitlines() if line.strip()] \
        if log_path.exists() else []
    rows = []
    for name, act in acts.items():
        print(f"[{name}] JAX simulator, {a.jax_episodes} episodes", flush=True)
        t0 = time.time()
        chunks = run_episodes_chunked(CC4Env(CC4Config(red_team=a.red)), act, a.seed, a.jax_episodes, 100, log=None)
        jax_scores = np.concatenate([c.score for c in chunks])
        t_jax = time.time() - t0
        mine = sorted((r for r in done_before if (r["policy"], r["red"], r["seed"]) == (name, a.red, a.seed)),
                      key=lambda r: r["episode"])[: a.episodes]
        print(f"[{name}] CybORG, {a.episodes} episodes ({len(mine)} done earlier)", flush=True)
        t0 = time.time()

        def save(r, name=name):
            line = {"policy": name, "red": a.red, "seed": a.seed, "episode": r["episode"], "score": r["score"],
                    "key_splits": r["key_splits"], "seconds": r["seconds"]}
            with log_path.open("a") as f:
                f.write(json.dumps(line) + "\n")

        res = mine + run_cyborg_episodes(act, a.episodes, a.seed, log=lambda m: print(m, flush=True), red=a.red,
                                         first=len(mine), skip_key_splits=sum(r["key_splits"] for r in mine),
                                         on_episode=save)
        cy_scores = np.array([r["score"] for r in res])
        t_cy = sum(r["seconds"] for r in res)
        sj, sc = summary(jax_scores), summary(cy_scores)
        cmp = welch_tost(sj["mean"], sj["std"], sj["n"], sc["mean"], sc["std"], sc["n"], a.margin * abs(sc["mean"]))
        rows.append({"policy": name, "red": a.red, "jax": sj, "cyborg": sc, "comparison": cmp.as_dict(),
                     "scores": {"jax": jax_scores.tolist(), "cyborg": cy_scores.tolist()},
                     "seconds": {"jax": t_jax, "cyborg": t_cy}})
        print(f"  JAX {sj['mean']:.0f} +- {sj['se']:.0f}   CybORG {sc['mean']:.0f} +- {sc['se']:.0f}   "
              f"gap {cmp.diff:+.0f} [{cmp.ci95[0]:.0f}, {cmp.ci95[1]:.0f}]  "
              f"TOST(+-{cmp.margin:.0f}): {'equivalent' if cmp.equivalent else 'not shown'}", flush=True)
    write_report(Path(a.out), rows, a, argv)
    return 0


def write_report(path: Path, rows, a, argv):
    path.parent.mkdir(parents=True, exist_ok=True)
    cmd = "python -m experiments.studies.fidelity " + " ".join(sys.argv[1:] if argv is None else argv)
    lines = [
        "# Fidelity: JAX simulator vs. the original CybORG CC4", "",
        f"Command: `{cmd}`  ",
        f"Machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}.  ",
        f"Protocol: official scoring (sum of the first 498 step rewards), red `{a.red}`, fresh topology per "
        f"episode. CybORG episodes: seeds {a.seed}..{a.seed + a.episodes - 1} (`env.reset(seed=...)`); JAX: "
        f"{a.jax_episodes} episodes from seed {a.seed}. Gap = JAX - CybORG with a Welch 95 % CI; TOST equivalence at "
        f"+-{100 * a.margin:.0f} % of the CybORG mean (alpha 0.05).", "",
        "| policy | JAX mean (se, n) | CybORG mean (se, n) | gap [95 % CI] | TOST margin | verdict |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        j, c, m = r["jax"], r["cyborg"], r["comparison"]
        lines.append(f"| {r['policy']} | {j['mean']:.0f} ({j['se']:.0f}, {j['n']}) | {c['mean']:.0f} ({c['se']:.0f}, "
                     f"{c['n']}) | {m['diff']:+.0f} [{m['ci95'][0]:.0f}, {m['ci95'][1]:.0f}] | +-{m['margin']:.0f} | "
                     f"{'equivalent' if m['equivalent'] else 'not shown equivalent'} |")
    lines += ["", "CybORG wall time per policy: " + ", ".join(
        f"{r['policy']} {r['seconds']['cyborg']:.0f}s" for r in rows) + "."]
    path.write_text("\n".join(lines) + "\n")
    path.with_suffix(".json").write_text(json.dumps(rows, indent=1))
    print(f"wrote {path}")


if __name__ == "__main__":
    sys.exit(main())
