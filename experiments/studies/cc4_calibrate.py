"""Calibrate the JAX CC4 simulator against figures measured on the original CybORG.

    python -m experiments.studies.cc4_calibrate --policy sleep --episodes 200 --seed 0 --out results/calibrate_sleep.json

Runs ``--episodes`` episodes of a reference blue policy (vectorised, official protocol: score =
sum of the first 498 per-step team rewards, a fresh topology per episode), prints mean, std and
standard error of the score and its breakdown by type x zone x phase, compares each with the
original's figures (``acdzero_jax/envs/cc4/data/reference_summary.json``, from
``../shared/cc4/reference.json``) and writes everything as JSON.

The equivalence test is TOST (two one-sided Welch t-tests, alpha 0.05) with margin
``--margin`` (default 5 %) of the reference mean's magnitude: "equivalent" means the 90 % CI of
the difference lies inside +-margin.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from acdzero_jax.runtime import enable_compilation_cache


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", choices=["sleep", "random", "random_unmasked"], default="sleep")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch", type=int, default=100, help="episodes simulated in parallel per chunk")
    p.add_argument("--margin", type=float, default=0.05, help="TOST margin as a fraction of |reference mean|")
    p.add_argument("--reference", default=None, help="reference JSON (default: the packaged summary)")
    p.add_argument("--out", default=None, help="write the report here (JSON)")
    a = p.parse_args(argv)
    if a.episodes < 2:
        p.error("--episodes must be >= 2")
    if a.batch < 1:
        p.error("--batch must be >= 1")
    return a


def run(policy: str, episodes: int, seed: int, batch: int):
    from acdzero_jax.envs.cc4 import CC4Env
    from acdzero_jax.envs.cc4.policies import get_policy
    from acdzero_jax.envs.cc4.rollout import policy_from_reference, run_episodes_chunked

    env = CC4Env()
    act = policy_from_reference(get_policy(policy))
    t0 = time.time()
    chunks = run_episodes_chunked(env, act, seed, episodes, batch, log=lambda m: print(m, flush=True))
    cat = lambda f: np.concatenate([f(c) for c in chunks])  # noqa: E731
    return {"score": cat(lambda c: c.score), "rewards": cat(lambda c: c.rewards),
            "reward_breakdown": cat(lambda c: c.reward_breakdown), "event_breakdown": cat(lambda c: c.event_breakdown),
            "restore_cost": cat(lambda c: c.restore_cost), "seconds": time.time() - t0}


def compare(report: dict, policy: str, margin_frac: float, reference: str | None) -> dict:
    from acdzero_jax.envs.cc4 import reference as ref_mod
    from acdzero_jax.evaluation.stats import welch_tost

    ref = ref_mod.policy_reference(policy, reference)
    r = ref["eval_total"]
    margin = margin_frac * abs(r["mean"])
    cmp_score = welch_tost(report["score_mean"], report["score_std"], report["episodes"],
                           r["mean"], r["std_sample"], r["n"], margin).as_dict()
    rows = {}
    for key, ours in report["breakdown"]["by_type_zone"].items():
        theirs = ref["reward_by_type_zone_mean"].get(key)
        if theirs is None and abs(ours) < 1e-9:
            continue
        theirs = theirs or 0.0
        rows[key] = {"ours": ours, "reference": theirs, "diff": ours - theirs,
                     "same_sign": bool(np.sign(round(ours, 6)) == np.sign(round(theirs, 6)))}
    phases = {p: {"ours": report["breakdown"]["by_phase"][p], "reference": ref["phase_totals_full"][p]["mean"]}
              for p in ("0", "1", "2")}
    restore = {"ours": report["breakdown"]["restore_cost"], "reference": ref["action_cost_total"]["mean"]}
    rel = (report["score_mean"] - r["mean"]) / abs(r["mean"])
    return {"reference_policy": ref_mod.REFERENCE_OF[policy], "reference_n": r["n"], "reference_mean": r["mean"],
            "reference_std": r["std_sample"], "relative_difference": rel, "within_5_percent": bool(abs(rel) <= 0.05),
            "tost": cmp_score, "margin": margin, "breakdown_by_type_zone": rows, "phase_totals_full": phases,
            "restore_cost": restore,
            "note": ("reference 'random' is uniform over ALL indices (unmasked); compare random_unmasked like "
                     "for like" if policy == "random" else "")}


def main(argv=None):
    args = parse_args(argv)
    enable_compilation_cache()
    print(f"CC4 calibration: policy={args.policy} episodes={args.episodes} seed={args.seed}", flush=True)
    res = run(args.policy, args.episodes, args.seed, args.batch)
    s = res["score"]
    from acdzero_jax.evaluation.protocol import breakdown_dict

    report = {
        "policy": args.policy, "episodes": int(len(s)), "seed": args.seed,
        "score_mean": float(s.mean()), "score_std": float(s.std(ddof=1)), "score_se": float(s.std(ddof=1) / np.sqrt(len(s))),
        "score_min": float(s.min()), "score_max": float(s.max()), "scores": [float(x) for x in s],
        "full_total_mean": float(res["rewards"].sum(1).mean()),
        "breakdown": breakdown_dict(res["reward_breakdown"], res["event_breakdown"], res["restore_cost"]),
        "wall_seconds": res["seconds"],
    }
    report["reference"] = compare(report, args.policy, args.margin, args.reference)
    print_report(report)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(report, indent=1))
        print(f"wrote {args.out}")
    return report


def print_report(rep: dict):
    ref = rep["reference"]
    t = ref["tost"]
    print(f"\nscore: mean {rep['score_mean']:.1f}  std {rep['score_std']:.1f}  se {rep['score_se']:.1f}  "
          f"(n={rep['episodes']}, min {rep['score_min']:.0f}, max {rep['score_max']:.0f})")
    print(f"original ({ref['reference_policy']}): mean {ref['reference_mean']:.1f}  std {ref['reference_std']:.1f}  "
          f"n={ref['reference_n']}")
    print(f"difference {t['diff']:+.1f} ({100 * ref['relative_difference']:+.2f} %), 95% CI "
          f"[{t['ci95'][0]:.1f}, {t['ci95'][1]:.1f}]; TOST margin +-{ref['margin']:.1f}: "
          f"{'EQUIVALENT' if t['equivalent'] else 'not shown equivalent'} (p = {max(t['p_lower'], t['p_upper']):.3g})")
    print(f"\n{'type|zone (full episode)':44s} {'ours':>9s} {'original':>9s} {'diff':>8s}")
    for k, row in ref["breakdown_by_type_zone"].items():
        print(f"{k:44s} {row['ours']:9.1f} {row['reference']:9.1f} {row['diff']:+8.1f}{'' if row['same_sign'] else '  SIGN'}")
    for p, row in ref["phase_totals_full"].items():
        print(f"{'phase ' + p + ' total':44s} {row['ours']:9.1f} {row['reference']:9.1f} {row['ours'] - row['reference']:+8.1f}")
    rc = ref["restore_cost"]
    print(f"{'restore cost':44s} {rc['ours']:9.1f} {rc['reference']:9.1f} {rc['ours'] - rc['reference']:+8.1f}")
    if ref["note"]:
        print(f"note: {ref['note']}")


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
