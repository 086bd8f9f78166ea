"""Robustness to the original's red teams: every blue policy against every red team, one table.

    python -m experiments.studies.red_teams --blue sleep random blind_recover results/checkpoints/cpu_long-seed0-u002100 \
        --episodes 100 --seed 12345 --out results/red_teams
    python -m experiments.studies.red_teams --engine cyborg --blue results/checkpoints/cpu_long-seed0-u002100 \
        --episodes 10 --seed 12345 --out results/red_teams        # the same on the original CybORG

For each blue (a reference policy name of ``cc4_eval --policy`` or a run folder for
``cc4_eval --checkpoint``) and each red team of ``--reds`` (default: all of
``constants.RED_TEAMS``), evaluates with ``cc4_eval`` (official protocol) and keeps the report as
``OUT/ours/BLUE--RED.json`` (``OUT/original/`` for CybORG); a combination whose report exists is not run again (the command
resumes). Then writes ``OUT/robustness.md`` (and ``.json``) from every report under ``OUT``: one
row per blue, one column per (engine, red team), mean +- standard error (n).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from acdzero_jax.envs.cc4.constants import RED_TEAMS
from acdzero_jax.envs.cc4.policies import POLICIES

ENGINES = ("jax", "cyborg")
FOLDER = {"jax": "ours", "cyborg": "original"}  # OUT/<folder>/: reports of each engine


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--blue", nargs="*", default=[], help="reference policy names or run folders (none: table only)")
    p.add_argument("--reds", nargs="+", choices=list(RED_TEAMS), default=list(RED_TEAMS))
    p.add_argument("--engine", choices=ENGINES, default="jax")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=12345)
    p.add_argument("--out", default="results/red_teams")
    a = p.parse_args(argv)
    for b in a.blue:
        if b not in POLICIES and not (Path(b) / "policy.msgpack").exists():
            p.error(f"--blue {b!r} is neither a reference policy ({sorted(POLICIES)}) nor a run folder with policy.msgpack")
    return a


def label(blue: str) -> str:
    return blue if blue in POLICIES else Path(blue).name


def run(a) -> int:
    from acdzero_jax.loading import check_eval_args, eval_parser, evaluate_and_write

    parser = eval_parser()
    for blue in a.blue:
        for red in a.reds:
            out = Path(a.out) / FOLDER[a.engine] / f"{label(blue)}--{red}.json"
            if out.exists():
                print(f"[{label(blue)} vs {red}, {a.engine}] done earlier: {out}", flush=True)
                continue
            src = ["--policy", blue] if blue in POLICIES else ["--checkpoint", blue]
            argv = [*src, "--red", red, "--env", a.engine, "--episodes", str(a.episodes), "--seed", str(a.seed),
                    "--out", str(out)]
            if evaluate_and_write(check_eval_args(parser, parser.parse_args(argv)),
                                  "python -m experiments.cc4_eval " + " ".join(argv)) != 0:
                return 2
    return 0


def table(out: Path) -> dict:
    """The robustness table from every report under ``out`` (written as ``robustness.md/.json``)."""
    cells: dict[str, dict[str, dict]] = {}
    for engine in ENGINES:
        for f in sorted((out / FOLDER[engine]).glob("*--*.json")):
            blue, red = f.stem.rsplit("--", 1)
            rep = json.loads(f.read_text())
            cells.setdefault(blue, {})[f"{engine}:{red}"] = {
                "mean": rep["score_mean"], "se": rep["score_se"], "n": rep["episodes"], "seed": rep["seed"],
                "command": rep.get("command", "")}
    cols = [f"{e}:{r}" for e in ENGINES for r in RED_TEAMS if any(f"{e}:{r}" in c for c in cells.values())]
    lines = ["| blue | " + " | ".join(f"{c.split(':')[1]} ({'ours' if c.startswith('jax') else 'CybORG'})" for c in cols)
             + " |", "|---|" + "---|" * len(cols)]
    for blue, row in cells.items():
        lines.append(f"| {blue} | " + " | ".join(
            f"{row[c]['mean']:.1f} +- {row[c]['se']:.1f} ({row[c]['n']})" if c in row else "" for c in cols) + " |")
    seeds = sorted({v["seed"] for row in cells.values() for v in row.values()})
    lines += ["", f"(mean official score +- standard error (episodes); evaluation seeds {seeds}; reports: "
              f"`{out}/{{ours,original}}/BLUE--RED.json`, each with its `cc4_eval` command.)"]
    (out / "robustness.md").write_text("\n".join(lines) + "\n")
    (out / "robustness.json").write_text(json.dumps(cells, indent=1))
    print("\n".join(lines))
    return cells


def main(argv=None):
    a = parse_args(argv)
    if run(a) != 0:
        return 2
    table(Path(a.out))
    print(f"wrote {Path(a.out) / 'robustness.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
