"""The critics' explained variance over training: the actor's own value ``f`` against the
asymmetric critic that reads the true state (``AuxConfig.truth_critic``).

    python -m experiments.tables.critic_ev --runs results/levers/teacher_tuned_zone50-s0 results/levers/teacher_tuned_zone50_tcritic-s0 --out results/levers/critic_ev.md

Reads each run's per-update metrics (``metrics.jsonl`` or an archived ``metrics.jsonl.gz``) and
averages, over equal windows of its updates, the explained variance of the λ-returns that PPO
trains on (every decision point of the update's rollout):

* ``value_ev`` -- ``f``'s value (the actor's critic; the one that makes the advantages without the
  asymmetric critic);
* ``truth_value_ev`` -- the asymmetric critic's (runs with ``aux.truth_critic`` only; with it the
  λ-returns are bootstrapped from this critic, so both columns are read against the same targets);
* ``root_value_ev`` -- the search's root value.

Without the asymmetric critic the targets are bootstrapped from ``f`` itself, so a run's
``value_ev`` is the figure to set beside another's ``truth_value_ev``: each is the explained variance
of the critic that made that run's advantages. Writes ``--out`` (Markdown) and a ``.json`` beside it.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

COLUMNS = ("value_ev", "truth_value_ev", "root_value_ev")


def summarise(rows: list[dict], windows: int) -> list[dict]:
    """Mean (and standard deviation) of each column over ``windows`` equal spans of the updates."""
    if not rows:
        raise ValueError("no metrics rows")
    out = []
    for span in np.array_split(np.arange(len(rows)), windows):
        if not len(span):
            continue
        part = [rows[i] for i in span]
        row = {"updates": [int(part[0]["update"]), int(part[-1]["update"])]}
        for c in COLUMNS:
            vals = np.array([r[c] for r in part if c in r and r[c] is not None], float)
            vals = vals[np.isfinite(vals)]
            if len(vals):
                row[c] = {"mean": float(vals.mean()), "sd": float(vals.std())}
        out.append(row)
    return out


def markdown(report: dict) -> str:
    lines = ["| run | updates | f's value EV | asymmetric critic EV | root value EV |", "|---|---|---|---|---|"]
    for name, windows in report["runs"].items():
        for w in windows:
            cell = lambda c: f"{w[c]['mean']:.3f} +- {w[c]['sd']:.3f}" if c in w else ""  # noqa: E731
            lines.append(f"| `{name}` | {w['updates'][0]}-{w['updates'][1]} | {cell('value_ev')} | "
                         f"{cell('truth_value_ev')} | {cell('root_value_ev')} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    from acdzero_jax.checkpoint import read_metrics

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", nargs="+", required=True, help="run folders (with metrics.jsonl or metrics.jsonl.gz)")
    p.add_argument("--windows", type=int, default=4, help="equal spans of each run's updates")
    p.add_argument("--out", required=True, help="Markdown table (a .json is written beside it)")
    a = p.parse_args(argv)
    if a.windows < 1:
        p.error("--windows must be >= 1")
    report = {"windows": a.windows, "runs": {}}
    for run in a.runs:
        if not Path(run).is_dir():
            p.error(f"--runs {run}: no such run folder")
        rows = read_metrics(run)
        if not rows:
            sys.exit(f"critic_ev: {run} has no metrics (metrics.jsonl or metrics.jsonl.gz)")
        report["runs"][Path(run).name] = summarise(rows, a.windows)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(report, indent=1))
    out.write_text(markdown(report))
    print(markdown(report), end="")
    print(f"wrote {out} and {out.with_suffix('.json')}")


if __name__ == "__main__":
    main()
