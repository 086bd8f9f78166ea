"""The paper's result tables and learning curves, from finished run folders.

    python -m experiments.tables.paper_tables [--tables results/tables] [--runs results/runs] [--out results]

Two studies. The paper's tables at the recipe's budget (``TABLES/<name>-s<seed>/``, made by
``experiments.tables.run_suite``: 60 minutes of training per run, each run's checkpoint chosen on the
validation seed within the hour, its ``eval.json`` / ``eval_search.json`` on 12345) go to
``OUT/tables/``: ``table_main.md`` (Table I), ``table_ablation.md`` (Table II), each with the
paper's claims tested with their standard errors, ``time_to_score.png`` (every method's validation
score against training wall-clock: each seed, and the mean over seeds with the range shaded) and
``tables.json``. The small-budget study (300,032 env-steps per run) reads every
``RUNS/<name>-s<seed>/`` that has an ``eval.json`` (written by ``experiments.cc4_eval``
through ``experiments.tables.run_suite --suite small``), and the reference policies' evaluations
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

In the recipe's tables the reward is +- the standard error over seeds (the plan's comparison);
in the small-budget study +- the standard deviation over seeds.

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

from acdzero_jax.checkpoint import metrics_path, read_diverged, read_metrics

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
# The paper's tables at the recipe's budget (results/tables/PLAN.md; experiments.tables.run_suite --suite tables)
RECIPE_MAIN_ROWS = [("dqn_flat", "eval.json", "DQN (flat)"), ("ppo_flat", "eval.json", "PPO (flat)"),
                    ("gcn_ppo", "eval.json", "GCN (graph PPO)"), ("acdzero", "eval.json", "ACDZero (distilled actor)"),
                    ("acdzero", "eval_search.json", "ACDZero (+ Gumbel search at deployment)"),
                    ("jaxmarl_ippo", "eval.json", "IPPO (JaxMARL): its own `ippo_rnn.py`, unmodified, flat observations"),
                    ("jaxmarl_mappo", "eval.json", "MAPPO (JaxMARL): its own `mappo_rnn.py`, unmodified, flat observations")]
# JaxMARL's baselines (experiments.studies.jaxmarl_baseline; results/jaxmarl/PLAN.md): JAXMARL/<file>-s<seed>/
_JAXMARL_RUN = re.compile(r"^(?P<file>ippo|mappo)-s(?P<seed>\d+)$")
KEEP_LABEL = "KEEP, published weights: its own code on the original CybORG (official loop, 100 ep.)"
RECIPE_ABLATION_ROWS = [("acdzero", "eval.json", "full agent (Gumbel search, the recipe)"),
                        ("acdzero-no_mcts", "eval.json", "w/o MCTS"),
                        ("acdzero-no_distill", "eval.json", "w/o distillation"),
                        ("acdzero_muzero", "eval.json", "full agent, the paper's pUCT search"),
                        ("acdzero_muzero-no_dirichlet", "eval.json", "w/o Dirichlet (pUCT)"),
                        ("acdzero_muzero-fixed_c1", "eval.json", "w/o dynamic c1 (pUCT)")]
RECIPE_SEEDS = 3  # the plan's seeds per row; a row with fewer says so
METRICS = [("clean_hosts", "clean hosts", ".3f"), ("non_escalated", "non-escalated", ".3f"),
           ("recovery_precision", "recovery precision", ".3f"), ("mean_ttr", "mean TTR", ".1f"),
           ("impact_count", "impacts/ep", ".2f"), ("recovery_error", "recovery error %", ".1f")]
REFERENCE_ROWS = [("sleep", "Sleep (reference policy)"),
                  ("blind_recover", "Blind Remove/Restore (reference floor: reads no alert)"),
                  ("alert_restore", "Alert -> Restore heuristic (reference policy)"),
                  ("analyse_restore", "Analyse -> Restore loop (reference policy: the leaderboard's level)")]
# the recipe's tables also show the policy its learners distil (aux.teacher)
RECIPE_REFERENCE_ROWS = REFERENCE_ROWS + [
    ("analyse_alerted_restore", "Analyse -> Restore, alerted hosts first (reference policy: the recipe's teacher)"),
    ("alert_triage", "Triage: Restore root, Remove user shells, decoys (reference policy: the best public heuristic's rules)"),
    ("tuned_triage", "Tuned triage: the rule set policy_search found (reference policy)")]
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


def collect_jaxmarl(folder: Path) -> dict:
    """``{("jaxmarl_<file>", "eval.json"): [(seed, eval_dict, run_dir), ...]}`` of JaxMARL's baseline runs
    (their calibration runs, ``calib-*``, are not rows)."""
    found: dict = {}
    for d in sorted(p for p in folder.iterdir() if p.is_dir()) if folder.is_dir() else []:
        m = _JAXMARL_RUN.match(d.name)
        if m and (d / "eval.json").exists():
            found.setdefault((f"jaxmarl_{m['file']}", "eval.json"), []).append(
                (int(m["seed"]), json.loads((d / "eval.json").read_text()), d))
    return found


def _trained(run_dir: Path) -> dict:
    """What a run folder says of its chosen policy's training: our runs' ``policy.json``; a JaxMARL
    baseline's ``config.json`` (its final parameters: all of its env-steps and wall-clock)."""
    if (run_dir / "policy.json").exists():
        return json.loads((run_dir / "policy.json").read_text())
    cfg = json.loads((run_dir / "config.json").read_text()) if (run_dir / "config.json").exists() else {}
    if "train_wall_seconds" in cfg:
        return {"env_steps": cfg.get("env_steps"), "train_seconds": cfg["train_wall_seconds"]}
    return {}


def summarise(entries, se: bool = False) -> dict:
    """One row: the mean over seeds of each seed's mean, +- the std over seeds (``se``: the standard
    error over seeds; with one seed, the std or standard error over its episodes)."""
    means = [e["score_mean"] for _, e, _ in entries]
    n = len(means)
    mean = sum(means) / n
    if n > 1:
        spread = math.sqrt(sum((x - mean) ** 2 for x in means) / (n - 1)) / (math.sqrt(n) if se else 1)
        spread_kind = "se over seeds" if se else "std over seeds"
    elif se:
        spread, spread_kind = entries[0][1]["score_se"], "se over episodes"
    else:
        spread, spread_kind = entries[0][1]["score_std"], "std over episodes"
    metrics = {k: sum(e["metrics"][k] for _, e, _ in entries) / n if all("metrics" in e for _, e, _ in entries)
               else None for k, _, _ in METRICS}
    policies = [_trained(d) for _, _, d in entries]
    return {"score": mean, "spread": spread, "spread_kind": spread_kind, "seeds": [s for s, _, _ in entries],
            "seed_means": means, "episodes": sum(e["episodes"] for _, e, _ in entries), "metrics": metrics,
            "train_env_steps": [q.get("env_steps") for q in policies],
            "train_minutes": [q["train_seconds"] / 60 if "train_seconds" in q else None for q in policies],
            "diverged_minutes": [d["train_seconds"] / 60 if (d := read_diverged(r)) else None for _, _, r in entries]}


def collect_reference(folder: Path) -> dict:
    """``{policy: eval_dict}`` of the reference policies evaluated into ``folder``."""
    if not folder.is_dir():
        return {}
    return {name: json.loads((folder / f"{name}.json").read_text()) for name, _ in RECIPE_REFERENCE_ROWS
            if (folder / f"{name}.json").exists()}


def reference_lines(reference: dict, n_cols: int, paper: bool, recipe: bool = False) -> tuple[list[str], list]:
    """The reference policies' rows (not trained): +- the std over episodes (``recipe``: the standard
    error over episodes, "-" for the training columns)."""
    lines, out = [], []
    spread, kind = ("score_se", "se over episodes") if recipe else ("score_std", "std over episodes")
    for name, label in RECIPE_REFERENCE_ROWS if recipe else REFERENCE_ROWS:
        if name not in reference:
            continue
        e = reference[name]
        cells = ([label, f"{e['score_mean']:.1f} +- {e[spread]:.1f}", "-"] + (["-", "-"] if recipe else ["0"])
                 + ([""] if paper else []) + [format(e["metrics"][k], fmt) for k, _, fmt in METRICS])
        assert len(cells) == n_cols
        lines.append("| " + " | ".join(cells) + " |")
        out.append({"group": f"reference:{name}", "label": label, "score": e["score_mean"], "spread": e[spread],
                    "spread_kind": kind, "episodes": e["episodes"], "eval_seed": e.get("seed"),
                    "metrics": {k: e["metrics"][k] for k, _, _ in METRICS}})
    return lines, out


def table(rows, found, paper: bool, reference: dict | None = None, recipe: bool = False) -> tuple[str, list]:
    """One of the tables: a row per ``(group, eval_file, label)``, a row not run saying so.
    ``recipe``: the recipe's study, +- the standard error over seeds, and each seed's training
    minutes and env-steps at its chosen checkpoint (otherwise +- the std, and the env-steps)."""
    cols = ["chosen at (min of training)", "env-steps (chosen)"] if recipe else ["env-steps"]
    head = (["agent", "reward (ours)", "seeds", *cols] + (["reward (paper)"] if paper else [])
            + [h for _, h, _ in METRICS])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    ref_lines, out = reference_lines(reference or {}, len(head), paper, recipe)
    lines += ref_lines
    for group, f, label in rows:
        if (group, f) not in found:
            short = [f"0 of {RECIPE_SEEDS}"] if recipe else []
            lines.append("| " + " | ".join([label, "not run yet" if recipe else "not run", *short]
                                          + [""] * (len(head) - 2 - len(short))) + " |")
            continue
        s = summarise(found[(group, f)], se=recipe)
        n = len(s["seeds"])
        p = PAPER.get(group) if f == "eval.json" else None
        if recipe:
            cells = [label, f"{s['score']:.1f} +- {s['spread']:.1f}" + ("" if n > 1 else " (se over episodes)"),
                     str(n) if n >= RECIPE_SEEDS else f"{n} of {RECIPE_SEEDS}",
                     " / ".join(("?" if m is None else f"{m:.0f}")
                                + ("" if dv is None else f" (training diverged at {dv:.0f})")
                                for m, dv in zip(s["train_minutes"], s["diverged_minutes"])),
                     " / ".join("?" if x is None else f"{x / 1e6:.2f}M" for x in s["train_env_steps"])]
        else:
            steps = sorted({x for x in s["train_env_steps"] if x})
            cells = [label, f"{s['score']:.1f} +- {s['spread']:.1f}", str(n), "/".join(f"{x:,}" for x in steps) or "?"]
        if paper:
            cells.append("" if p is None else (f"{p[0]:.2f}" + (f" +- {p[1]:.2f}" if p[1] else "")))
        cells += ["-" if s["metrics"][k] is None else format(s["metrics"][k], fmt) for k, _, fmt in METRICS]
        lines.append("| " + " | ".join(cells) + " |")
        out.append({"group": group, "eval": f, "label": label, **s})
    return "\n".join(lines), out


def read_keep(path: Path) -> dict | None:
    """KEEP's published weights on CybORG (``experiments.cyborg_official``'s summary.json), or None."""
    if not path.exists():
        return None
    d = json.loads(path.read_text())
    scores = d["scores"]
    n = len(scores)
    se = var(scores) ** 0.5 / n ** 0.5
    return {"score": d["reward"]["mean"], "std": d["reward"]["stdev"], "se": se, "episodes": n,
            "seed": d["parameters"]["seed"], "engine": "cyborg", "source": str(path), "command": d.get("command")}


def keep_line(keep: dict, n_cols: int) -> str:
    """KEEP's row of Table I: its CybORG score (+- the standard error over episodes) beside the paper's."""
    cells = [KEEP_LABEL, f"{keep['score']:.1f} +- {keep['se']:.1f} (se over episodes; CybORG)", "published", "-", "-",
             f"{PAPER['gcn_ppo'][0]:.2f} (the paper's GCN row)"] + ["-"] * len(METRICS)
    assert len(cells) == n_cols
    return "| " + " | ".join(cells) + " |"


def keep_claims(keep: dict, ours: Path) -> tuple[str, list]:
    """What KEEP's measured score does to the paper's ACDZero > GCN: the paper's GCN figure against
    KEEP's own measurement, and our ACDZero against KEEP on the same engine (CybORG, seed 12345)."""
    rows = [("KEEP measured = the paper's GCN row (-193.68)", keep["score"], PAPER["gcn_ppo"][0], keep["se"], "equal",
             f"{keep['episodes']}, -")]
    if ours.exists():
        o = json.loads(ours.read_text())
        rows.append((f"ACDZero (actor, `{ours.parent.name}`, CybORG) > KEEP (CybORG)", o["score_mean"], keep["score"],
                     (o["score_se"] ** 2 + keep["se"] ** 2) ** 0.5, "greater", f"{o['episodes']}, {keep['episodes']}"))
    lines = ["| claim | A | B | A - B | SE | A - B in SE | episodes (A, B) | holds here |", "|---|---|---|---|---|---|---|---|"]
    out = []
    for name, a, b, se, kind, eps in rows:
        z = (a - b) / se
        holds = (("yes: within 2 SE" if abs(z) < 2 else "no") if kind == "equal" else
                 ("yes" if z >= 2 else ("no: reversed" if z <= -2 else "no: within 2 SE")))
        rel = f" (KEEP's loss / ACDZero's - 1: {b / a - 1:+.0%}; the paper: +29%)" if kind == "greater" and a < 0 else ""
        lines.append(f"| {name}{rel} | {a:.1f} | {b:.1f} | {a - b:+.1f} | {se:.1f} | {z:+.1f} | {eps} | {holds} |")
        out.append({"claim": name, "a": a, "b": b, "diff": a - b, "se": se, "z": z, "holds": holds})
    return "\n".join(lines), out


LEVER_EVAL = "eval_val777.json"


def var(xs) -> float:
    """The sample variance of ``xs`` (nan for fewer than 2)."""
    m = sum(xs) / len(xs)
    return sum((x - m) ** 2 for x in xs) / (len(xs) - 1) if len(xs) > 1 else float("nan")


def difference(found, a, b, paired: bool = False) -> dict | None:
    """Row ``a`` minus row ``b`` (each ``(group, eval_file)``): the difference of the means over
    seeds, with its standard error (``paired``: over the seeds' differences, the rows sharing
    seeds; otherwise sqrt(var_a / n_a + var_b / n_b), the variances over the seeds' means)."""
    if a not in found or b not in found:
        return None
    xa = {s: e["score_mean"] for s, e, _ in found[a]}
    xb = {s: e["score_mean"] for s, e, _ in found[b]}
    ma, mb = sum(xa.values()) / len(xa), sum(xb.values()) / len(xb)
    if paired:
        common = sorted(set(xa) & set(xb))
        d = [xa[s] - xb[s] for s in common]
        diff, se, n = sum(d) / len(d), math.sqrt(var(d) / len(d)), (len(common), len(common))
    else:
        diff, se, n = ma - mb, math.sqrt(var(list(xa.values())) / len(xa) + var(list(xb.values())) / len(xb)), \
            (len(xa), len(xb))
    return {"a": ma, "b": mb, "diff": diff, "se": se, "z": diff / se if se > 0 else float("nan"), "seeds": n,
            **over_episodes(found[a], found[b])}


def over_episodes(runs_a, runs_b) -> dict:
    """Row a minus row b paired over the evaluation's episodes: each episode's score averaged over
    a row's seeds, the two rows' averages differenced episode by episode, +- the standard error over
    episodes. Every run of both rows must have scored the same episodes (one eval seed, as many
    episodes); otherwise (or with fewer than 2 episodes) empty. It counts the episodes' noise, which
    the SE over seeds does not (every run meets the same episodes), but not the training's; the
    plan's test stays the one over seeds."""
    evals = [e for _, e, _ in list(runs_a) + list(runs_b)]
    if any("scores" not in e for e in evals) or len({(e.get("seed"), len(e["scores"])) for e in evals}) != 1:
        return {}
    n = len(evals[0]["scores"])
    if n < 2:
        return {}

    def mean_per_episode(runs):
        return [sum(e["scores"][i] for _, e, _ in runs) / len(runs) for i in range(n)]

    d = [x - y for x, y in zip(mean_per_episode(runs_a), mean_per_episode(runs_b))]
    return {"episode_diff": sum(d) / n, "episode_se": math.sqrt(var(d) / n), "episodes": n}


# (claim, row a, row b, paired, what holds: "greater" a > b by 2 SE, "equal" |a - b| < 2 SE, "not_below" a >= b - 2 SE)
CLAIMS = [
    ("ACDZero (actor) > GCN", ("acdzero", "eval.json"), ("gcn_ppo", "eval.json"), False, "greater"),
    ("w/o MCTS = GCN", ("acdzero-no_mcts", "eval.json"), ("gcn_ppo", "eval.json"), False, "equal"),
    ("GCN > PPO (flat)", ("gcn_ppo", "eval.json"), ("ppo_flat", "eval.json"), False, "greater"),
    ("PPO (flat) > DQN (flat)", ("ppo_flat", "eval.json"), ("dqn_flat", "eval.json"), False, "greater"),
    ("search at deployment >= the actor", ("acdzero", "eval_search.json"), ("acdzero", "eval.json"), True, "not_below"),
    ("full agent > w/o MCTS", ("acdzero", "eval.json"), ("acdzero-no_mcts", "eval.json"), False, "greater"),
    ("full agent > w/o distillation", ("acdzero", "eval.json"), ("acdzero-no_distill", "eval.json"), False, "greater"),
    ("full pUCT agent > w/o Dirichlet", ("acdzero_muzero", "eval.json"), ("acdzero_muzero-no_dirichlet", "eval.json"),
     False, "greater"),
    ("full pUCT agent > w/o dynamic c1", ("acdzero_muzero", "eval.json"), ("acdzero_muzero-fixed_c1", "eval.json"),
     False, "greater"),
]


def claims(found) -> tuple[str, list]:
    """The paper's orderings, each tested with its standard error (a claim holds at 2 SE)."""
    lines = ["| the paper's claim | A | B | A - B | SE | A - B in SE | seeds (A, B) | holds here "
             "| A - B paired over episodes +- SE (not the test) |",
             "|---|---|---|---|---|---|---|---|---|"]
    out = []
    for name, a, b, paired, kind in CLAIMS:
        d = difference(found, a, b, paired)
        if d is None:
            lines.append(f"| {name} | | | | | | | not measured (a row is not run) | |")
            out.append({"claim": name, "holds": None})
            continue
        z = d["z"]
        if z != z:  # nan: a row with one seed has no SE over seeds
            holds = "not testable (one seed)"
        elif kind == "greater":
            holds = "yes" if z >= 2 else ("no: reversed" if z <= -2 else "no: within 2 SE")
        elif kind == "equal":
            holds = "yes: within 2 SE" if abs(z) < 2 else "no"
        else:
            holds = "yes" if z > -2 else "no: below"
        rel = f" (GCN's loss / ACDZero's - 1: {d['b'] / d['a'] - 1:+.0%}; the paper: +29%)" \
            if name.startswith("ACDZero (actor) > GCN") and d["a"] < 0 else ""
        se_cells = f"{d['se']:.1f} | {z:+.1f}" if z == z else "- | -"
        episodes = f"{d['episode_diff']:+.1f} +- {d['episode_se']:.1f} ({d['episodes']} ep.)" if d.get("episodes") else "-"
        lines.append(f"| {name}{rel} | {d['a']:.1f} | {d['b']:.1f} | {d['diff']:+.1f} | {se_cells} | "
                     f"{d['seeds'][0]}, {d['seeds'][1]}{' (paired)' if paired else ''} | {holds} | {episodes} |")
        out.append({"claim": name, **d, "paired": paired, "holds": holds})
    return "\n".join(lines), out


def plot_time_to_score(runs: Path, path: Path, groups: list[tuple[str, str]], references: dict | None = None,
                       thresholds=(-250, -200, -150)) -> tuple[float, float]:
    """Every method's validation score against training wall-clock (each run's ``time_to_score.json``):
    thin lines each seed, a thick line the mean over seeds where all have a snapshot, shaded their
    range; ``references`` (label: score on the same validation seed) as dashed lines. The left
    panel shows every method's mean curve whole; returns its score range (bottom, top)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    curves = {}  # group: [(minutes, scores) per seed]
    for g, _ in groups:
        for d in sorted(runs.glob(f"{g}-s*")):
            m = _RUN.match(d.name)
            if not m or m["group"] != g or not (d / "time_to_score.json").exists():
                continue
            run = json.loads((d / "time_to_score.json").read_text())["runs"].get(d.name)
            pts = sorted(run["points"], key=lambda q: q["train_seconds"]) if run else []
            if pts:
                curves.setdefault(g, []).append((np.array([q["train_seconds"] / 60 for q in pts]),
                                                 np.array([q["score"] for q in pts])))
    means = {}  # group: (grid, scores per seed on it), the mean and range drawn on both panels
    for g, seeds in curves.items():
        lo, hi = max(x[0] for x, _ in seeds), min(x[-1] for x, _ in seeds)
        grid = np.linspace(lo, hi, 100) if hi > lo else np.array([lo])
        means[g] = grid, np.stack([np.interp(grid, x, y) for x, y in seeds])
    lowest_mean = min([0.0] + [float(ys.mean(0).min()) for _, ys in means.values()])
    fig, axes = plt.subplots(1, 2, figsize=(15, 5.2))
    for ax in axes:  # the whole range, and the strong methods near the loops
        for i, (g, label) in enumerate(groups):
            if g not in curves:
                continue
            colour, seeds = f"C{i % 10}", curves[g]
            for x, y in seeds:
                ax.plot(x, y, color=colour, lw=0.6, alpha=0.5)
            grid, ys = means[g]
            ax.plot(grid, ys.mean(0), color=colour, lw=2, label=f"{label} ({len(seeds)} seed{'s' * (len(seeds) > 1)})")
            if len(seeds) > 1:
                ax.fill_between(grid, ys.min(0), ys.max(0), color=colour, alpha=0.15)
        for th in thresholds:
            ax.axhline(th, color="grey", lw=0.6, ls=":")
        for j, (label, score) in enumerate((references or {}).items()):
            ax.axhline(score, color="black", lw=0.9, ls=("--", "-.")[j % 2], label=label)
        ax.set(xlabel="training wall-clock (minutes; two runs sharing a 2-core CPU)",
               ylabel="validation score (50 episodes, seed 777)")
        ax.grid(alpha=0.3)
    # a single seed's dip may leave the left panel, no method's mean does
    axes[0].set_ylim(bottom=max(axes[0].get_ylim()[0], 1.1 * lowest_mean - 100))
    axes[0].set_title("every method (mean over seeds, range shaded; thin: each seed)")
    axes[1].set_ylim(-350, -100)
    axes[1].set_title("near the reference loops")
    axes[1].legend(fontsize=8, loc="lower right")
    fig.suptitle("Time to score: the actor's validation score against training wall-clock")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    shown = axes[0].get_ylim()
    plt.close(fig)
    return shown


def retyped(cmd: str, saved_train: dict) -> str:
    """A lever's training command as it must be typed today: where the preset's name has moved
    since the run (``config.PRESET_RENAMES``) and the command as typed no longer trains the
    configuration the run saved, the preset is written under its new name when that, with the
    command's ``--ablate`` and ``--set`` flags, gives exactly that configuration (at the observation
    version the run read, which the table's own column gives)."""
    from acdzero_jax.config import PRESET_RENAMES, TRAIN_PRESETS, apply_overrides, from_dict, to_dict

    words = cmd.split()
    if "--preset" not in words or not saved_train:
        return cmd
    i = words.index("--preset") + 1
    if i >= len(words) or words[i] not in PRESET_RENAMES:
        return cmd
    sets = [words[j + 1] for j, w in enumerate(words[:-1]) if w == "--set"]
    saved_obs = (saved_train.get("net") or {}).get("obs_version")
    if saved_obs is not None:  # the table's "obs version" column says which one the run read
        sets = sets + [f"net.obs_version={saved_obs}"]

    def makes_the_run(preset):
        cfg = TRAIN_PRESETS[preset]
        if "--ablate" in words:
            cfg = dataclasses.replace(cfg, ablate=words[words.index("--ablate") + 1])
        return to_dict(apply_overrides(cfg, sets).resolved()) == to_dict(from_dict(saved_train))

    try:
        if makes_the_run(words[i]):  # typed today, it still trains this run
            return cmd
        for new, _ in reversed(PRESET_RENAMES[words[i]]):  # the name it had last first
            if makes_the_run(new):
                return " ".join(words[:i] + [new] + words[i + 1:])
        return cmd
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


def recipe_study(tables: Path, out: Path, reference: dict, reference_dir: Path, jaxmarl: Path | None = None,
                 keep: Path | None = None, keep_ours: Path | None = None) -> dict | None:
    """Tables I and II at the recipe's budget, their claims and the time-to-score figure, into ``out``;
    Table I also shows JaxMARL's baselines (``jaxmarl``) and KEEP's published weights on CybORG
    (``keep``: its summary.json, against our actor's CybORG evaluation ``keep_ours``)."""
    found = collect(tables) if tables.is_dir() else {}
    if not found:
        return None
    found.update(collect_jaxmarl(jaxmarl) if jaxmarl else {})
    keep_result = read_keep(keep) if keep else None
    out.mkdir(parents=True, exist_ok=True)
    note = ("Rewards: mean over seeds of each seed's 100-episode mean (official protocol, eval seed 12345), +- the "
            "standard error over seeds (over episodes for a row with one seed, and for the reference policies, which "
            "are not trained). Every run trained for the recipe's 3,000,192 env-steps or 60 minutes, whichever came "
            "first (two runs sharing a 2-core CPU; the recipe's own seeds, trained before the plan, ran on to 3M), "
            "and its checkpoint is the snapshot with the best score on 50 episodes of the validation seed 777 "
            "among those made within the hour (`results/tables/PLAN.md`); 'chosen at' gives each seed's. A run whose "
            "training diverged (a non-finite loss) ends there and is chosen among the snapshots it made; 'chosen at' "
            "says when it diverged. "
            "Metrics: mean over seeds. Made by `python -m experiments.tables.run_suite` (two workers) then "
            f"`python -m experiments.tables.paper_tables --tables {tables}`.")
    main_md, main_rows = table(RECIPE_MAIN_ROWS, found, paper=True, reference=reference, recipe=True)
    abl_md, abl_rows = table(RECIPE_ABLATION_ROWS, found, paper=False, reference=reference, recipe=True)
    claims_md, claim_rows = claims(found)
    if keep_result:
        main_md += "\n" + keep_line(keep_result, main_md.split("\n")[0].count("|") - 1)
        main_rows.append({"group": "keep", "label": KEEP_LABEL, **keep_result})
        k_md, k_rows = keep_claims(keep_result, keep_ours) if keep_ours else keep_claims(keep_result, Path("-"))
        claims_md += ("\n\nKEEP's published weights (Cybermonic's GNN-PPO, the paper's GCN row), measured by its own "
                      "code on the original CybORG; A - B over episodes, SE sqrt(se_A^2 + se_B^2) (the paper's figure "
                      "has none: its SE is KEEP's over episodes).\n\n" + k_md)
        claim_rows += k_rows
    jm = ("IPPO and MAPPO (JaxMARL) are JaxMARL's own baseline files on `envs.cc4.jaxmarl_env` (commit and budget: "
          "`results/jaxmarl/PLAN.md`; their final parameters, 'chosen at' is their whole training incl. compilation). "
          if any(g.startswith("jaxmarl_") for g, _ in found) else "")
    kp = (f"KEEP's row is its own code and published weights on the original CybORG (`{keep}`), the paper's GCN "
          "figure beside it; CybORG's loop gives no metrics. " if keep_result else "")
    (out / "table_main.md").write_text("# Table I at the recipe's budget\n\n" + note + " " + jm + kp + "Paper "
                                       "figures are as reported in the paper, not measured here.\n\n" + main_md + "\n")
    (out / "table_ablation.md").write_text("# Table II at the recipe's budget\n\n" + note + "\n\n" + abl_md + "\n")
    (out / "claims.md").write_text(
        "# The paper's claims at the recipe's budget\n\nA - B: the difference of the rows' means over seeds, SE "
        "sqrt(var_A / n_A + var_B / n_B) over the seeds' means (paired: over the seeds' differences); a claim holds "
        "at 2 SE. The last column, not the plan's test, pairs the rows over the evaluation's episodes (each "
        "episode's score averaged over a row's seeds): every run meets the same episodes of the eval seed, so the "
        "SE over seeds leaves out the episodes' noise, which this one counts (and the training's spread it leaves "
        "out). Made by `python -m experiments.tables.paper_tables`.\n\n" + claims_md + "\n")
    labels = {}  # one curve per job, under its first row's label
    for g, f, label in RECIPE_MAIN_ROWS + RECIPE_ABLATION_ROWS:
        labels.setdefault(g, label)
    groups = list(labels.items())
    val = {}  # the reference loops on the validation seed (100 episodes), for scale
    for name, label in (("analyse_restore", "Analyse -> Restore loop"), ("analyse_alerted_restore", "the teacher")):
        f = reference_dir / "val777" / f"{name}.json"
        if f.exists():
            val[f"{label} (100 ep. of 777)"] = json.loads(f.read_text())["score_mean"]
    plot_time_to_score(tables, out / "time_to_score.png", groups, val)
    (out / "tables.json").write_text(json.dumps({"main": main_rows, "ablation": abl_rows, "claims": claim_rows,
                                                 "paper": PAPER}, indent=1))
    print(main_md, "\n\n" + abl_md, "\n\n" + claims_md)
    return {"files": [out / f for f in ("table_main.md", "table_ablation.md", "claims.md", "time_to_score.png",
                                        "tables.json")]}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tables", default="results/tables",
                   help="the recipe's study (run folders of run_suite --suite tables)")
    p.add_argument("--runs", default="results/runs", help="the small-budget study (run_suite --suite small)")
    p.add_argument("--reference", default="results/reference",
                   help="folder of reference-policy evaluations (<policy>.json)")
    p.add_argument("--levers", default="results/levers", help="folder of lever runs (eval_val777.json each)")
    p.add_argument("--jaxmarl", default="results/jaxmarl", help="JaxMARL's baselines (ippo-sN/, mappo-sN/: eval.json)")
    p.add_argument("--keep", default="results/keep/cyborg_official_12345/summary.json",
                   help="KEEP's published weights on CybORG (experiments.cyborg_official's summary.json)")
    p.add_argument("--keep-ours", default="results/levers/v3-teacher_alerted_floor25-s1-u000900/cyborg_12345.json",
                   help="our actor on CybORG (cc4_eval --env cyborg) for the claim against KEEP")
    p.add_argument("--out", default="results", help="the small-budget tables go here, the recipe's to OUT/tables")
    a = p.parse_args(argv)
    runs, out = Path(a.runs), Path(a.out)
    if not runs.is_dir():
        print(f"error: --runs {runs} is not a directory (run `python -m experiments.tables.run_suite --suite small` first)",
              file=sys.stderr)
        return 2
    found = collect(runs)
    if not found:
        print(f"error: no evaluated runs (NAME-sSEED/eval.json) under {runs}", file=sys.stderr)
        return 2
    reference = collect_reference(Path(a.reference))
    recipe = recipe_study(Path(a.tables), out / "tables", reference, Path(a.reference), Path(a.jaxmarl),
                          Path(a.keep), Path(a.keep_ours))
    if recipe is None:
        print(f"note: no evaluated runs under --tables {a.tables}; the recipe's tables are not made", file=sys.stderr)
    out.mkdir(parents=True, exist_ok=True)
    note = ("Rewards: mean over seeds of each seed's 100-episode mean (official protocol, eval seed 12345), "
            "+- std over seeds (over episodes when there is one seed, and for the reference policies, which "
            "are not trained). Metrics: mean over seeds. "
            f"Made by `python -m experiments.tables.paper_tables --runs {runs}`.")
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
            f"Made by `python -m experiments.tables.paper_tables --levers {a.levers}`.\n\n" + lev_md + "\n")
    (out / "tables.json").write_text(json.dumps({"main": main_rows, "ablation": abl_rows, "levers": lev_rows,
                                                 "paper": PAPER}, indent=1))
    groups = sorted({g for g, _ in found})
    plot_curves(runs, out / "learning_curves.png", groups)
    print("\n" + main_md, "\n\n" + abl_md)
    written = [out / f for f in ("table_main.md", "table_ablation.md", "tables.json", "learning_curves.png")]
    print("\nwrote " + ", ".join(map(str, written + (recipe["files"] if recipe else []))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
