"""What each knob of a tuned rule set is worth: one at a time back to ``alert_triage``'s value, paired.

    python -m experiments.studies.rule_ablation --params acdzero_jax/envs/cc4/data/tuned_triage.json --out results/policy_search/ablation_12345

For a parameter vector of the rule family (``envs.cc4.rules``; ``policy_search``'s ``best.json``
or the file behind ``tuned_triage``), every parameter that differs from ``alert_triage``'s point
is set back to that point's value alone, and each such defender plays the same ``--episodes``
episodes of ``--seed`` as ``cc4_eval`` would (the same keys, chunks of ``--batch``), beside the
tuned vector and ``alert_triage``'s point. The table gives each one's score and its paired
difference from the tuned vector (what that move is worth: a negative number means putting the
knob back costs points) and from ``alert_triage``. It is a report: nothing is chosen from it.
Writes ``DIR.md`` and ``DIR.json``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from acdzero_jax.envs.cc4 import rules
from acdzero_jax.envs.cc4.env import CC4Config, CC4Env
from acdzero_jax.envs.cc4.rollout import episode_runner
from acdzero_jax.evaluation.protocol import collect_for_metrics, evaluate_jax
from acdzero_jax.evaluation.stats import mean_ci


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--params", required=True, help='a rule-parameter file ({"params": {name: value}})')
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=12345)
    p.add_argument("--batch", type=int, default=50, help="episodes in parallel per chunk (as cc4_eval)")
    p.add_argument("--tolerance", type=float, default=1e-3, help="a parameter within this of alert_triage's is unmoved")
    p.add_argument("--out", required=True, help="output stem: writes OUT.md and OUT.json")
    a = p.parse_args(argv)
    if a.episodes < 2 or a.batch < 1:
        p.error("--episodes must be >= 2 and --batch >= 1")
    return a


def ablations(tuned: np.ndarray, tolerance: float) -> dict[str, np.ndarray]:
    """{knob: the tuned vector with that knob back at alert_triage's value} for every moved knob."""
    base = rules.triage_params()
    out = {}
    for i, name in enumerate(rules.NAMES):
        if abs(float(tuned[i]) - float(base[i])) > tolerance:
            v = tuned.copy()
            v[i] = base[i]
            out[name] = v
    return out


def main(argv=None):
    a = parse_args(argv)
    try:
        tuned = rules.load_params(a.params)
    except ValueError as e:
        print(f"error: --params: {e}", file=sys.stderr)
        return 2
    base = rules.triage_params()
    variants = {"tuned": tuned, "alert_triage": base, **{f"{k} back": v for k, v in ablations(tuned, a.tolerance).items()}}
    env = CC4Env(CC4Config())
    act = lambda p, obs, key: (rules.rule_policy(p, obs, obs.action_mask, key), jnp.zeros((5, 8), bool))  # noqa: E731
    runner = episode_runner(env, act, collect=collect_for_metrics, with_params=True)  # one compilation for all
    scores = {}
    for name, p in variants.items():
        rep = evaluate_jax(act, a.episodes, a.seed, a.batch, params=jnp.asarray(p), runner=runner, progress=False)
        scores[name] = np.asarray(rep["scores"], np.float64)
        print(f"  {name:28s} {scores[name].mean():8.1f}", flush=True)
    rows = []
    for name, s in scores.items():
        knob = name[:-5] if name.endswith(" back") else None
        rows.append({"variant": name, "knob": knob,
                     "value": None if knob is None else float(tuned[rules.INDEX[knob]]),
                     "alert_triage_value": None if knob is None else float(base[rules.INDEX[knob]]),
                     "score": mean_ci(s)["mean"], "se": mean_ci(s)["se"],
                     "minus_tuned": mean_ci(s - scores["tuned"]) if name != "tuned" else None,
                     "minus_alert_triage": mean_ci(s - scores["alert_triage"]) if name != "alert_triage" else None,
                     "scores": s.tolist()})
    knobs = sorted((r for r in rows if r["knob"]), key=lambda r: r["minus_tuned"]["mean"])
    rows = [r for r in rows if not r["knob"]] + knobs
    result = {"params": str(a.params), "seed": a.seed, "episodes": a.episodes, "rows": rows,
              "command": "python -m experiments.studies.rule_ablation " + " ".join(sys.argv[1:] if argv is None else argv)}
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(result, indent=1))
    fmt = lambda d: "" if d is None else f"{d['mean']:+.1f} +- {d['se']:.1f}"  # noqa: E731
    lines = [f"# One knob at a time back to `alert_triage`'s value ({a.params}, seed {a.seed}, {a.episodes} episodes)", "",
             "| variant | knob: tuned -> alert_triage | score | - tuned, paired | - alert_triage, paired |",
             "|---|---|---:|---:|---:|"]
    for r in rows:
        knob = "" if r["knob"] is None else f"{r['value']:.2f} -> {r['alert_triage_value']:.2f}"
        lines.append(f"| {r['variant']} | {knob} | {r['score']:.1f} +- {r['se']:.1f} | {fmt(r['minus_tuned'])} | "
                     f"{fmt(r['minus_alert_triage'])} |")
    lines += ["", "```bash", result["command"], "```", ""]
    out.with_suffix(".md").write_text("\n".join(lines))
    print(f"wrote {out.with_suffix('.md')} and {out.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
