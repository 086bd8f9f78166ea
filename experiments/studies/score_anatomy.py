"""Where the points go: each policy's score split into the parts that make it, on both engines.

    python -m experiments.studies.score_anatomy --out results/anatomy

Reads the committed ``cc4_eval`` / ``run_submission`` reports of the reference policies, the
public entry's code, ``tuned_triage`` (``policy_search``'s rule set), the submission
(``strong-seed0``) and every ceiling (``cc4_eval --ceiling``:
rule sets told the true red sessions) on evaluation seed 12345, and splits each mean score into:

* **CN floor**: every penalty charged to the contractor network (red's impacts there; blue cannot
  defend it, so no defender passes it);
* **Restore**: the action cost, -1 per submitted Restore;
* **red impact** (RIA) in each defended zone: HQ (PAZ + ADM + OFF), RZA, OZA, RZB, OZB;
* **LWF / ASF**: green's failed local work and failed service access, all zones;

with the official score (the first 498 steps; the parts cover all 499 executed steps, so they sum
to it within a point) and its standard error. Writes ``anatomy.md`` (the tables and the reports
they came from), ``anatomy.json`` and ``anatomy.png`` (the parts as stacked bars; Sleep, two
orders of magnitude lower, is left out of the figure) to ``--out``. A row whose report is not
committed is left out with a note; ``--strict`` makes that an error.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.evaluation.stats import mean_ci

ROOT = Path(__file__).resolve().parents[2]  # experiments/studies/score_anatomy.py
HQ = ("PAZ", "ADM", "OFF")
BASELINES = ("`alert_triage`", "ceiling `perfect_detection`")  # the paired columns
DEFENDED_ZONES = ("HQ", "RZA", "OZA", "RZB", "OZB")
PARTS = ("CN floor", "Restore", *(f"RIA {z}" for z in DEFENDED_ZONES), "LWF", "ASF")
CEILING_NAMES = ("perfect_detection", "perfect_detection-decoys2", "perfect_detection-decoys4",
                 "perfect_detection-no_decoys", "perfect_detection-blue_timing",
                 "perfect_detection-restore_survivors", "restore_everywhere")

# (label, kind, ours report, CybORG report or None); paths relative to the repository root
ROWS = (
    ("Sleep", "reference", "results/reference/sleep.json", None),
    ("`analyse_restore`", "reference", "results/reference/analyse_restore.json", "results/analyse_restore/cyborg_12345.json"),
    ("`alert_triage`", "reference", "results/reference/alert_triage.json", "results/triage/cyborg_runs/alert_triage_12345.json"),
    ("public entry (`Heuristic_Agent_v0_3`, its own code)", "reference", "results/triage/entry/heuristic_v0_3-ours_12345.json",
     None),
    ("`tuned_triage` (policy search)", "reference", "results/policy_search/tuned_triage_12345.json",
     "results/policy_search/cyborg_tuned_triage_12345.json"),
    ("`strong-seed0` (our submission)", "defender", "results/checkpoints/strong-seed0/eval.json",
     "results/checkpoints/strong-seed0/cyborg_12345.json"),
    *((f"ceiling `{c}`", "ceiling", f"results/ceilings/{c}.json",
       f"results/ceilings/cyborg_runs/{c}_12345.json") for c in CEILING_NAMES),
)


def anatomy(report: dict) -> dict:
    """The parts of one report's mean score (``breakdown.by_type_zone`` and its restore cost)."""
    b = report.get("breakdown", {})
    if "by_type_zone" not in b:
        raise ValueError("report has no reward breakdown (breakdown.by_type_zone)")
    z = lambda ty, zone: float(b["by_type_zone"].get(f"{ty}|{C.SUBNET_NAMES[C.SUBNET_SHORT.index(zone)]}", 0.0))  # noqa: E731
    parts = {"CN floor": sum(z(ty, "CN") for ty in C.REWARD_TYPES), "Restore": float(b.get("restore_cost", 0.0))}
    for zone in DEFENDED_ZONES:
        parts[f"RIA {zone}"] = sum(z("RIA", q) for q in (HQ if zone == "HQ" else (zone,)))
    for ty in ("LWF", "ASF"):
        parts[ty] = sum(z(ty, q) for q in C.SUBNET_SHORT if q != "CN")
    parts["other"] = z("RIA", "INET")
    return {"score": float(report["score_mean"]), "se": float(report.get("score_se", 0.0)),
            "scores": [float(x) for x in report.get("scores", [])],
            "episodes": int(report.get("episodes", len(report.get("scores", [])))),
            "seed": report.get("seed"), "parts": parts, "sum_of_parts": sum(parts.values())}


def _load(path: str | None) -> dict | None:
    if path is None:
        return None
    p = ROOT / path
    if not p.is_file():
        return None
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not JSON ({e})") from e


def build(rows=ROWS, strict: bool = False) -> dict:
    """``{"rows": [...], "missing": [...]}``: each row's anatomy on ours and (where measured) CybORG."""
    out, missing = [], []
    for label, kind, ours_path, cyborg_path in rows:
        ours = _load(ours_path)
        if ours is None:
            if strict:
                raise ValueError(f"{label}: report {ours_path} is not committed")
            missing.append(ours_path)
            continue
        cy = _load(cyborg_path)
        row = {"label": label, "kind": kind, "ours": anatomy(ours), "ours_report": ours_path,
               "cyborg": anatomy(cy) if cy is not None and "by_type_zone" in cy.get("breakdown", {}) else None,
               "cyborg_report": cyborg_path if cy is not None else None}
        out.append(row)
    bases = {b: next((r for r in out if r["label"] == b), None) for b in BASELINES}
    for r in out:  # paired over the same episodes of the same seed (ours: one topology and red per episode)
        r["paired"] = {b: paired(r["ours"], base["ours"]) if base is not None and base is not r else None
                       for b, base in bases.items()}
    return {"rows": out, "missing": missing, "baselines": list(BASELINES)}


def paired(a: dict, b: dict) -> dict | None:
    """``a - b`` over the same episodes (mean, standard error), or None if they are not the same episodes."""
    if a["seed"] != b["seed"] or len(a["scores"]) != len(b["scores"]) or not a["scores"]:
        return None
    return mean_ci(np.asarray(a["scores"]) - np.asarray(b["scores"]))


def _cell(a: dict | None, part: str) -> str:
    return "" if a is None else f"{a['parts'][part]:.1f}"


def markdown(result: dict) -> str:
    head = "| policy | engine (episodes) | score | " + "".join(f"- {b}, paired | " for b in BASELINES) + " | ".join(PARTS) + " |"
    lines = [head, "|" + "---|" * (3 + len(BASELINES) + len(PARTS))]
    for r in result["rows"]:
        for engine in ("ours", "cyborg"):
            a = r[engine]
            if a is None:
                continue
            name = r["label"] if engine == "ours" else ""
            vs = [r["paired"][b] if engine == "ours" else None for b in BASELINES]
            vs = "".join("| " if d is None else f"{d['mean']:+.1f} +- {d['se']:.1f} | " for d in vs)
            lines.append(f"| {name} | {'ours' if engine == 'ours' else 'CybORG'} ({a['episodes']}) | "
                         f"{a['score']:.1f} +- {a['se']:.1f} | {vs}" + " | ".join(_cell(a, p) for p in PARTS) + " |")
    text = ["Seed 12345. Parts are means per episode over the 499 executed steps; the score is the official one",
            "(first 498 steps), +- its standard error over episodes; the paired columns are the differences from",
            "alert_triage and from the perfect_detection ceiling over the same 100 episodes (ours: the same topology",
            "and keys per episode). RIA: red impacts charged to the zone; HQ = PAZ + ADM",
            "+ OFF; LWF / ASF: green's failed local work / service access over every defended zone (none is",
            "charged to CN after phase 0). Ceilings are told the true red sessions and are never defenders.", "",
            *lines, "", "Reports:", ""]
    for r in result["rows"]:
        text.append(f"- {r['label']}: `{r['ours_report']}`" + (f", CybORG `{r['cyborg_report']}`" if r["cyborg_report"] else ""))
    if result["missing"]:
        text += ["", "Not committed, left out: " + ", ".join(f"`{m}`" for m in result["missing"])]
    return "\n".join(text) + "\n"


def figure(result: dict, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in result["rows"] if r["label"] != "Sleep"]
    fig, ax = plt.subplots(figsize=(10, 0.45 * len(rows) + 1.5))
    colors = plt.get_cmap("tab10").colors
    for i, r in enumerate(rows):
        left = 0.0
        for j, part in enumerate(PARTS):
            v = r["ours"]["parts"][part]
            ax.barh(i, v, left=left, color=colors[j % len(colors)], label=part if i == 0 else None)
            left += v
        ax.text(left - 1.5, i, f"{r['ours']['score']:.0f}", va="center", ha="right", fontsize=8)
    ax.set_xlim(min(r["ours"]["sum_of_parts"] for r in rows) - 15, 0)
    ax.set_yticks(range(len(rows)), [r["label"].replace("`", "") for r in rows], fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("points per episode (ours, seed 12345, 100 episodes)")
    ax.set_title("Where the points go")
    ax.legend(fontsize=7, ncol=len(PARTS), loc="upper center", bbox_to_anchor=(0.4, -0.12), frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="results/anatomy", help="folder for anatomy.md, anatomy.json and anatomy.png")
    p.add_argument("--strict", action="store_true", help="fail when a row's report is not committed")
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    try:
        result = build(strict=args.strict)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "anatomy.json").write_text(json.dumps(result, indent=1))
    md = markdown(result)
    (out / "anatomy.md").write_text(md)
    figure(result, out / "anatomy.png")
    print(md)
    print(f"wrote {out}/anatomy.md, anatomy.json, anatomy.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
