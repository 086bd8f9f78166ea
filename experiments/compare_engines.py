"""One policy on both engines, part by part: the score and its breakdown by reward type, zone and
phase, the restore cost and the interpretable metrics, each with the gap (ours - CybORG).

    python -m experiments.compare_engines --ours results/analyse_restore/ours_12345.json \
        --cyborg results/analyse_restore/cyborg_12345.json --out results/analyse_restore/engines.md

Takes two ``cc4_eval`` reports of the same policy (``--env jax`` and ``--env cyborg``). The score
agrees when the gap is within ``--tolerance`` (10 %) of the CybORG mean or within 2 standard errors
of the difference; each part gets its gap and the gap's standard error (Welch, per-episode totals).
Writes Markdown and a JSON file beside it.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np


def _stats(xs) -> tuple[float, float, int]:
    x = np.asarray(xs, np.float64)
    return float(x.mean()), float(x.std(ddof=1) / math.sqrt(len(x))) if len(x) > 1 else 0.0, len(x)


def compare(ours: dict, cyborg: dict, tolerance: float = 0.10) -> dict:
    """The comparison of two reports (``cc4_eval`` JSON) as a dict: ``score`` and ``parts``."""
    if ours.get("env") != "jax" or cyborg.get("env") != "cyborg":
        raise ValueError(f"expected a report of --env jax and one of --env cyborg, got {ours.get('env')!r} and "
                         f"{cyborg.get('env')!r}")
    if ours.get("source") != cyborg.get("source"):
        raise ValueError(f"the reports are of different policies: {ours.get('source')!r} vs {cyborg.get('source')!r}")

    def gap(a, b):
        (ma, sa, na), (mb, sb, nb) = _stats(a), _stats(b)
        se = math.hypot(sa, sb)
        return {"ours": ma, "ours_se": sa, "cyborg": mb, "cyborg_se": sb, "gap": ma - mb, "gap_se": se,
                "n": [na, nb]}

    score = gap(ours["scores"], cyborg["scores"])
    score["within_tolerance"] = abs(score["gap"]) <= tolerance * abs(score["cyborg"])
    score["within_2se"] = abs(score["gap"]) <= 2 * score["gap_se"]
    score["agree"] = score["within_tolerance"] or score["within_2se"]
    po, pc = ours["breakdown"].get("per_episode", {}), cyborg["breakdown"].get("per_episode", {})
    parts = {k: gap(po[k], pc[k]) for k in po if k in pc}
    fine = {k: {"ours": v, "cyborg": cyborg["breakdown"]["by_type_zone_phase"].get(k, 0.0),
                "gap": v - cyborg["breakdown"]["by_type_zone_phase"].get(k, 0.0)}
            for k, v in ours["breakdown"].get("by_type_zone_phase", {}).items()}
    metrics = {k: {"ours": v, "cyborg": cyborg["metrics"].get(k), "gap": v - cyborg["metrics"][k]}
               for k, v in ours["metrics"].items() if isinstance(cyborg["metrics"].get(k), (int, float))}
    return {"source": ours["source"], "seeds": [ours.get("seed"), cyborg.get("seed")], "tolerance": tolerance,
            "score": score, "parts": parts, "by_type_zone_phase": fine, "metrics": metrics}


def markdown(c: dict, ours_path: str, cyborg_path: str) -> str:
    s = c["score"]
    verdict = "agree" if s["agree"] else "differ"
    lines = [f"# `{c['source']}` on both engines", "",
             f"Reports: `{ours_path}` (ours, seed {c['seeds'][0]}, n={s['n'][0]}) and `{cyborg_path}` (CybORG, "
             f"seed {c['seeds'][1]}, n={s['n'][1]}).", "",
             f"**Score: ours {s['ours']:.1f} +- {s['ours_se']:.1f}, CybORG {s['cyborg']:.1f} +- {s['cyborg_se']:.1f}; "
             f"gap {s['gap']:+.1f} +- {s['gap_se']:.1f} (se) = {100 * s['gap'] / abs(s['cyborg']):+.1f} % -> the engines "
             f"{verdict}** (criterion: within {100 * c['tolerance']:.0f} % or within 2 se of the difference).", "",
             "| part (per episode) | ours | CybORG | gap (ours - CybORG) | gap / se |", "|---|---|---|---|---|"]
    for k, p in c["parts"].items():
        z = p["gap"] / p["gap_se"] if p["gap_se"] > 0 else 0.0
        lines.append(f"| {k} | {p['ours']:.2f} +- {p['ours_se']:.2f} | {p['cyborg']:.2f} +- {p['cyborg_se']:.2f} | "
                     f"{p['gap']:+.2f} | {z:+.1f} |")
    lines += ["", "Largest gaps by (type, zone, phase), per episode:", "", "| type / zone / phase | ours | CybORG | gap |",
              "|---|---|---|---|"]
    for k, p in sorted(c["by_type_zone_phase"].items(), key=lambda kv: -abs(kv[1]["gap"]))[:8]:
        t, z, ph = k.split("|")
        lines.append(f"| {t} / {z} / {ph} | {p['ours']:.2f} | {p['cyborg']:.2f} | {p['gap']:+.2f} |")
    lines += ["", "| metric | ours | CybORG | gap |", "|---|---|---|---|"]
    for k, m in c["metrics"].items():
        lines.append(f"| {k} | {m['ours']:.3f} | {m['cyborg']:.3f} | {m['gap']:+.3f} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ours", required=True, help="cc4_eval report of --env jax")
    p.add_argument("--cyborg", required=True, help="cc4_eval report of --env cyborg (the same policy)")
    p.add_argument("--tolerance", type=float, default=0.10)
    p.add_argument("--out", required=True, help="Markdown report (a .json is written beside it)")
    a = p.parse_args(argv)
    try:
        reports = [json.loads(Path(f).read_text()) for f in (a.ours, a.cyborg)]
        c = compare(*reports, tolerance=a.tolerance)
    except (OSError, ValueError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(markdown(c, a.ours, a.cyborg))
    out.with_suffix(".json").write_text(json.dumps(c, indent=1))
    print(out.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
