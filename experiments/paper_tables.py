"""The paper's result tables and learning curves, from finished run folders.

    python -m experiments.paper_tables [--runs results/runs] [--reference results/reference] [--out results]

Reads every ``RUNS/<name>-s<seed>/`` that has an ``eval.json`` (written by ``experiments.cc4_eval``
through ``experiments.run_suite``), and the reference policies' evaluations
``REFERENCE/<policy>.json`` (``cc4_eval --policy NAME --seed 12345 --episodes 100``: Sleep, the
observation-blind floor every trained defender must clear, the alert heuristic), and writes

* ``OUT/table_main.md``     -- reward (mean over seeds of each seed's 100-episode mean, +- the std
  over seeds; with one seed, +- the std over its episodes) and the interpretable metrics for
  DQN-flat, PPO-flat, GCN (graph PPO) and ACDZero, next to the paper's reported reward;
* ``OUT/table_ablation.md`` -- the same for the ablations (no MCTS, no distillation, no Dirichlet
  noise, fixed c1) on MuZero-search runs, and the Gumbel-search runs at the full budget;
* ``OUT/table_levers.md`` -- the strong-defender levers (``LEVERS/<name>-s<seed>/``: one run per
  changed setting, evaluated on the validation eval seed 777 by ``cc4_eval --out
  eval_val777.json``; each row names the exact command that trained it);
* ``OUT/learning_curves.png`` and ``OUT/tables.json`` (every number in the tables).

Nothing here is typed in by hand except the paper's own figures (``PAPER``), labelled as such.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
import sys
from pathlib import Path

from acdzero_jax.checkpoint import metrics_path, read_metrics

# Reported in the paper (CC4, 100 episodes x 500 steps vs FiniteStateRedAgent); not measured here.
PAPER = {"dqn_flat": (-606.20, None), "ppo_flat": (-597.28, None), "gcn_ppo": (-193.68, None),
         "acdzero": (-150.03, 19.85)}
MAIN_ROWS = [("dqn_flat", "eval.json", "DQN (flat)"), ("ppo_flat", "eval.json", "PPO (flat)"),
             ("gcn_ppo", "eval.json", "GCN (graph PPO)"), ("acdzero", "eval.json", "ACDZero (distilled actor)"),
             ("acdzero", "eval_search.json", "ACDZero (+ Gumbel MCTS at deployment, no root noise: argmax)"),
             ("acdzero", "eval_search_explore.json", "ACDZero (+ MCTS at deployment, exploring)"),
             ("acdzero_fast", "eval.json", "ACDZero, `cpu-fast` preset (distilled actor)"),
             ("acdzero_fast", "eval_search.json", "ACDZero, `cpu-fast` (+ Gumbel MCTS, no root noise: argmax)"),
             ("acdzero_fast", "eval_search_explore.json", "ACDZero, `cpu-fast` (+ MCTS, exploring)")]
ABLATION_ROWS = [
    ("acdzero_muzero", "eval.json", "ACDZero, MuZero search (full)"),
    ("acdzero_muzero-no_mcts", "eval.json", "w/o MCTS"),
    ("acdzero_muzero-no_distill", "eval.json", "w/o distillation"),
    ("acdzero_muzero-no_dirichlet", "eval.json", "w/o Dirichlet noise"),
    ("acdzero_muzero-fixed_c1", "eval.json", "fixed c1 = 1.25"),
    ("acdzero", "eval.json", "ACDZero, Gumbel search (full)"),
    ("acdzero-no_mcts", "eval.json", "w/o MCTS (Gumbel budget)"),
    ("acdzero-no_distill", "eval.json", "w/o distillation (Gumbel budget)"),
]
METRICS = [("clean_hosts", "clean hosts", ".3f"), ("non_escalated", "non-escalated", ".3f"),
           ("recovery_precision", "recovery precision", ".3f"), ("mean_ttr", "mean TTR", ".1f"),
           ("impact_count", "impacts/ep", ".2f"), ("recovery_error", "recovery error %", ".1f")]
REFERENCE_ROWS = [("sleep", "Sleep (reference policy)"),
                  ("blind_recover", "Blind Remove/Restore (reference floor: reads no alert)"),
                  ("alert_restore", "Alert -> Restore heuristic (reference policy)"),
                  ("analyse_restore", "Analyse -> Restore loop (reference policy: the leaderboard's level)")]
_RUN = re.compile(r"^(?P<group>.+)-s(?P<seed>\d+)$")


def collect(runs: Path) -> dict:
    """``{(group, eval_file): [(seed, eval_dict, run_dir), ...]}`` for every evaluated run."""
    found: dict = {}
    for d in sorted(p for p in runs.iterdir() if p.is_dir()):
        m = _RUN.match(d.name)
        if not m:
            continue
        for f in ("eval.json", "eval_search.json", "eval_search_explore.json"):
            if (d / f).exists():
                found.setdefault((m["group"], f), []).append((int(m["seed"]), json.loads((d / f).read_text()), d))
    return found


def summarise(entries) -> dict:
    means = [e["score_mean"] for _, e, _ in entries]
    n = len(means)
    mean = sum(means) / n
    if n > 1:
        spread, spread_kind = math.sqrt(sum((x - mean) ** 2 for x in means) / (n - 1)), "std over seeds"
    else:
        spread, spread_kind = entries[0][1]["score_std"], "std over episodes"
    metrics = {k: sum(e["metrics"][k] for _, e, _ in entries) / n for k, _, _ in METRICS}
    steps = [json.loads((d / "policy.json").read_text()).get("env_steps") if (d / "policy.json").exists() else None
             for _, _, d in entries]
    return {"score": mean, "spread": spread, "spread_kind": spread_kind, "seeds": sorted(s for s, _, _ in entries),
            "seed_means": means, "episodes": sum(e["episodes"] for _, e, _ in entries), "metrics": metrics,
            "train_env_steps": steps}


def collect_reference(folder: Path) -> dict:
    """``{policy: eval_dict}`` of the reference policies evaluated into ``folder``."""
    if not folder.is_dir():
        return {}
    return {name: json.loads((folder / f"{name}.json").read_text()) for name, _ in REFERENCE_ROWS
            if (folder / f"{name}.json").exists()}


def reference_lines(reference: dict, n_cols: int, paper: bool) -> tuple[list[str], list]:
    lines, out = [], []
    for name, label in REFERENCE_ROWS:
        if name not in reference:
            continue
        e = reference[name]
        cells = [label, f"{e['score_mean']:.1f} +- {e['score_std']:.1f}", "-", "0"] + ([""] if paper else [])
        cells += [format(e["metrics"][k], fmt) for k, _, fmt in METRICS]
        assert len(cells) == n_cols
        lines.append("| " + " | ".join(cells) + " |")
        out.append({"group": f"reference:{name}", "label": label, "score": e["score_mean"], "spread": e["score_std"],
                    "spread_kind": "std over episodes", "episodes": e["episodes"], "eval_seed": e.get("seed"),
                    "metrics": {k: e["metrics"][k] for k, _, _ in METRICS}})
    return lines, out


def table(rows, found, paper: bool, reference: dict | None = None) -> tuple[str, list]:
    head = (["agent", "reward (ours)", "seeds", "env-steps"] + (["reward (paper)"] if paper else [])
            + [h for _, h, _ in METRICS])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    ref_lines, out = reference_lines(reference or {}, len(head), paper)
    lines += ref_lines
    for group, f, label in rows:
        if (group, f) not in found:
            lines.append("| " + " | ".join([label, "not run"] + [""] * (len(head) - 2)) + " |")
            continue
        s = summarise(found[(group, f)])
        p = PAPER.get(group) if f == "eval.json" else None
        steps = sorted({x for x in s["train_env_steps"] if x})
        cells = [label, f"{s['score']:.1f} +- {s['spread']:.1f}", str(len(s["seeds"])),
                 "/".join(f"{x:,}" for x in steps) or "?"]
        if paper:
            cells.append("" if p is None else (f"{p[0]:.2f}" + (f" +- {p[1]:.2f}" if p[1] else "")))
        cells += [format(s["metrics"][k], fmt) for k, _, fmt in METRICS]
        lines.append("| " + " | ".join(cells) + " |")
        out.append({"group": group, "eval": f, "label": label, **s})
    return "\n".join(lines), out


LEVER_EVAL = "eval_val777.json"


def retyped(cmd: str, saved_train: dict) -> str:
    """A lever's training command as it must be typed today: where the preset's name has moved
    since the run (``config.PRESET_RENAMES``) and the command as typed no longer trains the
    configuration the run saved, the preset is written under its new name when that, with the
    command's ``--ablate`` and ``--set`` flags, gives exactly that configuration."""
    from acdzero_jax.config import PRESET_RENAMES, TRAIN_PRESETS, apply_overrides, from_dict, to_dict

    words = cmd.split()
    if "--preset" not in words or not saved_train:
        return cmd
    i = words.index("--preset") + 1
    if i >= len(words) or words[i] not in PRESET_RENAMES:
        return cmd
    sets = [words[j + 1] for j, w in enumerate(words[:-1]) if w == "--set"]

    def makes_the_run(preset):
        cfg = TRAIN_PRESETS[preset]
        if "--ablate" in words:
            cfg = dataclasses.replace(cfg, ablate=words[words.index("--ablate") + 1])
        return to_dict(apply_overrides(cfg, sets).resolved()) == to_dict(from_dict(saved_train))

    try:
        if makes_the_run(words[i]):  # typed today, it still trains this run
            return cmd
        new = PRESET_RENAMES[words[i]][0]
        return " ".join(words[:i] + [new] + words[i + 1:]) if makes_the_run(new) else cmd
    except (ValueError, KeyError, IndexError):
        return cmd


def lever_table(folder: Path) -> tuple[str, list]:
    """One row per run folder under ``folder`` with a validation evaluation (``LEVER_EVAL``)."""
    head = ["run", "trained with", "obs version", "env-steps", "score (val seed 777)", "clean hosts",
            "restore cost", "ASF", "LWF", "RIA"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out = []
    for d in sorted(p for p in folder.iterdir() if (p / LEVER_EVAL).exists()) if folder.is_dir() else []:
        e = json.loads((d / LEVER_EVAL).read_text())
        cfg = json.loads((d / "config.json").read_text())
        pol = json.loads((d / "policy.json").read_text()) if (d / "policy.json").exists() else {}
        cmd = cfg.get("command", "").replace("python -m experiments.cc4_train ", "")
        words = cmd.split()
        cmd = " ".join(w for i, w in enumerate(words)  # the run folder says nothing about the lever
                       if w not in ("--out", "--no-progress") and not (i and words[i - 1] == "--out"))
        cmd = retyped(cmd, cfg.get("train", {}))
        b = e["breakdown"]["by_type"]
        row = {"run": d.name, "command": cmd, "obs_version": pol.get("obs_version", 1), "env_steps": pol.get("env_steps"),
               "score": e["score_mean"], "score_se": e["score_se"], "episodes": e["episodes"], "eval_seed": e["seed"],
               "clean_hosts": e["metrics"]["clean_hosts"], "restore_cost": e["breakdown"]["restore_cost"], **b}
        lines.append("| " + " | ".join([d.name, f"`{cmd}`", str(row["obs_version"]), f"{row['env_steps']:,}",
                                        f"{row['score']:.1f} +- {row['score_se']:.1f} (se, {row['episodes']} ep.)",
                                        f"{row['clean_hosts']:.3f}", f"{row['restore_cost']:.0f}", f"{b['ASF']:.0f}",
                                        f"{b['LWF']:.0f}", f"{b['RIA']:.0f}"]) + " |")
        out.append(row)
    return "\n".join(lines), out


def plot_curves(runs: Path, path: Path, groups: list[str]):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for g in groups:
        for d in sorted(runs.glob(f"{g}-s*")):
            if not _RUN.match(d.name) or _RUN.match(d.name)["group"] != g or metrics_path(d) is None:
                continue
            rows = read_metrics(d)
            pts = [(r["env_steps"], r["score"]) for r in rows if r.get("score") == r.get("score")]
            if not pts:
                continue
            xs, ys = zip(*pts)
            k = 5  # running mean over 5 logged updates with finished episodes
            ys = [sum(ys[max(0, i - k + 1):i + 1]) / len(ys[max(0, i - k + 1):i + 1]) for i in range(len(ys))]
            ax.plot(xs, ys, label=d.name, lw=1.2)
    ax.set_xlabel("env steps")
    ax.set_ylabel("training episode score (500 steps)")
    ax.set_title("Learning curves (JAX CC4, FiniteStateRedAgent)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", default="results/runs")
    p.add_argument("--reference", default="results/reference",
                   help="folder of reference-policy evaluations (<policy>.json)")
    p.add_argument("--levers", default="results/levers", help="folder of lever runs (eval_val777.json each)")
    p.add_argument("--out", default="results")
    a = p.parse_args(argv)
    runs, out = Path(a.runs), Path(a.out)
    if not runs.is_dir():
        print(f"error: --runs {runs} is not a directory (run `python -m experiments.run_suite` first)",
              file=sys.stderr)
        return 2
    found = collect(runs)
    if not found:
        print(f"error: no evaluated runs (NAME-sSEED/eval.json) under {runs}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    note = ("Rewards: mean over seeds of each seed's 100-episode mean (official protocol, eval seed 12345), "
            "+- std over seeds (over episodes when there is one seed, and for the reference policies, which "
            "are not trained). Metrics: mean over seeds. "
            f"Made by `python -m experiments.paper_tables --runs {runs}`.")
    reference = collect_reference(Path(a.reference))
    main_md, main_rows = table(MAIN_ROWS, found, paper=True, reference=reference)
    abl_md, abl_rows = table(ABLATION_ROWS, found, paper=False, reference=reference)
    (out / "table_main.md").write_text("# Main table\n\n" + note + " Paper figures are as reported in the paper, "
                                       "not measured here.\n\n" + main_md + "\n")
    (out / "table_ablation.md").write_text("# Ablations\n\n" + note + "\n\n" + abl_md + "\n")
    lev_md, lev_rows = lever_table(Path(a.levers))
    if lev_rows:
        (out / "table_levers.md").write_text(
            "# Strong-defender levers\n\nOne seed (0) per row, `cpu` preset plus the row's settings; score: mean +- "
            "standard error over 100 episodes of the validation eval seed 777 (never the reported 12345). "
            f"Made by `python -m experiments.paper_tables --levers {a.levers}`.\n\n" + lev_md + "\n")
    (out / "tables.json").write_text(json.dumps({"main": main_rows, "ablation": abl_rows, "levers": lev_rows,
                                                 "paper": PAPER}, indent=1))
    groups = sorted({g for g, _ in found})
    plot_curves(runs, out / "learning_curves.png", groups)
    print(main_md, "\n\n" + abl_md)
    print(f"\nwrote {out / 'table_main.md'}, {out / 'table_ablation.md'}, {out / 'tables.json'}, "
          f"{out / 'learning_curves.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
