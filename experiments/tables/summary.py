"""The README's one results table: the ceiling and the floor, the best heuristics, our defenders and the paper's rows, on both engines.

    python -m experiments.tables.summary --out results/tables/summary.md

Every figure is read from a committed result file (``cc4_eval`` reports on ours and on CybORG,
CybORG's official loop's ``summary.json``, the tables' Table I in ``results/tables/tables.json``, a
recipe's per-seed reports (mean and standard error over the seeds),
the anatomy's contractor-network parts); the paper's figures are the paper's (``paper_tables.PAPER``).
``tests/test_results_tables.py`` checks that the committed file is what this makes and that
README.md shows its rows verbatim. A row whose file is missing is an error (``--out`` is not written).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from experiments.tables.paper_tables import PAPER

ROOT = Path(__file__).resolve().parents[2]

# label, ours (cc4_eval report; "table:GROUP" of the tables' Table I; "seeds:" a recipe's per-seed reports),
# CybORG cc4_eval report (30 ep.), CybORG official loop (summary.json, 100 ep.), the paper's group
_J = "results/levers/v4-teacher_tuned_zone50_tcritic-{}/{}"
_J_SEEDS = ("s0-u003900", "s1-u003600", "s2-u001650")  # the recipe's 3 seeds, each snapshot chosen on 777
ROWS = (
    ("ceiling: perfect detection (told the true red sessions; a bound, not a defender)",
     "results/ceilings/perfect_detection.json", "results/ceilings/cyborg_runs/perfect_detection_12345.json", None, None),
    ("`tuned_triage` (rule set found by `policy_search`; blue's view)",
     "results/policy_search/tuned_triage_12345.json", "results/policy_search/cyborg_tuned_triage_12345.json",
     "results/policy_search/cyborg_official_12345/summary.json", None),
    ("the best public heuristic (`Heuristic_Agent_v0_3`, its own code)",
     "results/triage/entry/heuristic_v0_3-ours_12345.json", None,
     "results/triage/entry/cyborg_official_v0_3_12345/summary.json", None),
    ("`alert_triage` (that heuristic's rules, our code)",
     "results/reference/alert_triage.json", "results/triage/cyborg_runs/alert_triage_12345.json", None, None),
    ("ACDZero with its search, our submission (`strong-seed0`)",
     "results/checkpoints/strong-seed0/eval_search.json", None,
     "results/submission_eval/cyborg_official_12345_2026-12-25/summary.json", None),
    ("ACDZero with its search, recipe `strong`, 3 seeds",
     "seeds:" + ",".join(_J.format(s, "eval_search.json") for s in _J_SEEDS), None, None, None),
    ("ACDZero actor alone, the same 3 seeds",
     "seeds:" + ",".join(_J.format(s, "eval.json") for s in _J_SEEDS), None, None, None),
    ("ACDZero actor, the previous recipe and submission (lever e, seed 1)",
     "results/levers/v3-teacher_alerted_floor25-s1-u000900/eval.json",
     "results/levers/v3-teacher_alerted_floor25-s1-u000900/cyborg_12345.json",
     "results/submission_eval/cyborg_official_12345/summary.json", None),
    ("ACDZero, the tables' recipe (lever e), 3 seeds", "table:acdzero", None, None, "acdzero"),
    ("GCN PPO, the tables' recipe, 3 seeds (paper: KEEP's GCN; its published weights on CybORG)", "table:gcn_ppo", None,
     "results/keep/cyborg_official_12345/summary.json", "gcn_ppo"),
    ("PPO flat, 3 seeds", "table:ppo_flat", None, None, "ppo_flat"),
)
FLOOR = "floor: red in the contractor network, which blue cannot defend (every policy pays it)"
HEAD = ("| policy (evaluation seed 12345) | ours (100 ep.) | CybORG (30 ep.) | CybORG official loop (100 ep.) | paper |\n"
        "|---|---:|---:|---:|---:|")


def _read(path: str) -> dict:
    p = ROOT / path
    if not p.is_file():
        raise FileNotFoundError(f"{path}: not found (the row's result file; see RESULTS.md for its command)")
    return json.loads(p.read_text())


def _report(path: str | None) -> str:
    if path is None:
        return ""
    r = _read(path)
    return f"{r['score_mean']:.1f} +- {r['score_se']:.1f}"


def _official(path: str | None) -> str:
    if path is None:
        return ""
    r = _read(path)
    n = len(r.get("scores", [])) or r["parameters"]["max_episodes"]
    return f"{r['reward']['mean']:.2f} (std {r['reward']['stdev']:.1f}, {n} ep.)"


def _table_row(group: str) -> str:
    rows = [r for r in _read("results/tables/tables.json")["main"] if r["group"] == group]
    if not rows:
        raise KeyError(f"results/tables/tables.json has no Table I row {group!r}")
    r = rows[0]  # the distilled actor's row (its search row follows)
    return f"{r['score']:.1f} +- {r['spread']:.1f} (seeds)"


def _seeds(paths: str) -> str:
    """Mean over seeds of each seed's mean, +- the standard error over the seeds."""
    means = [_read(p)["score_mean"] for p in paths.split(",")]
    n = len(means)
    mean = sum(means) / n
    se = (sum((m - mean) ** 2 for m in means) / (n - 1) / n) ** 0.5 if n > 1 else 0.0
    return f"{mean:.1f} +- {se:.1f} (seeds)"


def _paper(group: str | None) -> str:
    if group is None:
        return ""
    mean, sd = PAPER[group]
    return f"{mean:.2f}" + (f" +- {sd:.2f}" if sd is not None else "")


def _floor() -> list[str]:
    rows = _read("results/anatomy/anatomy.json")["rows"]
    cells = []
    for engine in ("ours", "cyborg"):
        cn = [r[engine]["parts"]["CN floor"] for r in rows if r.get(engine) and r["label"] != "Sleep"]
        cells.append(f"{max(cn):.1f} to {min(cn):.1f}")
    return cells


def build() -> str:
    lines = [HEAD]
    for label, ours, cyborg, official, paper in ROWS:
        o = (_table_row(ours[6:]) if ours.startswith("table:") else _seeds(ours[6:]) if ours.startswith("seeds:")
             else _report(ours))
        lines.append(f"| {label} | {o} | {_report(cyborg)} | {_official(official)} | {_paper(paper)} |")
    ours_cn, cy_cn = _floor()
    lines.insert(2, f"| {FLOOR} | {ours_cn} | {cy_cn} | | |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="results/tables/summary.md")
    a = p.parse_args(argv)
    try:
        text = build()
    except (FileNotFoundError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(text)
    print(text + f"\nwrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
