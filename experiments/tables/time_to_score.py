"""Time to score: evaluate the policy snapshots of training runs on validation seeds.

    python -m experiments.cc4_train --preset cpu-long --seed 0 --out runs/long-s0 --snapshot-every 150
    python -m experiments.tables.time_to_score --runs runs/long-s0 runs/gcn-s0 --out results/time_to_score.json

For every run folder given, each ``snapshots/uNNNNNN`` policy (written by ``cc4_train
--snapshot-every``) is evaluated with the official protocol (actor, sampling) on ``--episodes``
episodes of each ``--seeds`` validation seed; the evaluation seed of the reported tables (12345)
is refused, so no choice made from these curves touches it. Writes a JSON with every snapshot's
score (and the run's label, env-steps and training wall-clock seconds at the snapshot), the first
wall-clock / env-steps at which each run reaches each ``--thresholds`` score, and a figure of
score against wall-clock and against env-steps with all runs on it. Evaluations already in
``--out`` are reused, so the command can be re-run as snapshots arrive. Each run's ``chosen`` is
the selection rule of the reported checkpoints: the snapshot with the best validation score (the
earliest of equal ones), among those made within ``--within-minutes`` of training where that is
given (runs compared at equal wall-clock).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

EVAL_SEED = 12345  # the reported tables' evaluation seed: never used here


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", nargs="+", required=True, help="run folders with snapshots/")
    p.add_argument("--labels", nargs="*", default=None, help="one label per run (default: the folder name)")
    p.add_argument("--episodes", type=int, default=50, help="episodes per snapshot and seed")
    p.add_argument("--seeds", type=int, nargs="+", default=[777], help="validation evaluation seeds")
    p.add_argument("--thresholds", type=float, nargs="+", default=[-1000, -750, -500, -400])
    p.add_argument("--stride", type=int, default=1, help="evaluate every N-th snapshot (the last one always)")
    p.add_argument("--batch", type=int, default=50)
    p.add_argument("--out", required=True, help="JSON report (reused and extended if it exists)")
    p.add_argument("--png", default=None, help="figure (default: the --out path with .png)")
    p.add_argument("--within-minutes", type=float, default=None, metavar="M",
                   help="only the snapshots made within M minutes of training (equal wall-clock budgets)")
    a = p.parse_args(argv)
    if EVAL_SEED in a.seeds:
        p.error(f"--seeds must be validation seeds; {EVAL_SEED} is the evaluation seed of the reported tables")
    if a.labels and len(a.labels) != len(a.runs):
        p.error("--labels needs one label per run")
    if a.episodes < 1 or a.stride < 1:
        p.error("--episodes and --stride must be >= 1")
    if a.within_minutes is not None and a.within_minutes <= 0:
        p.error(f"--within-minutes must be > 0, got {a.within_minutes}")
    return a


def snapshots(run: Path, stride: int = 1) -> list[Path]:
    found = sorted((run / "snapshots").glob("u[0-9]*"))
    if not found:
        raise ValueError(f"{run}: no snapshots/ (train with --snapshot-every N)")
    keep = found[stride - 1::stride]
    return keep if keep and keep[-1] == found[-1] else keep + [found[-1]]


def first_reaching(points: list[dict], threshold: float) -> dict | None:
    """The earliest snapshot (by env-steps) whose score is at least ``threshold``."""
    for p in sorted(points, key=lambda p: p["env_steps"]):
        if p["score"] >= threshold:
            return {"env_steps": p["env_steps"], "train_seconds": p["train_seconds"], "snapshot": p["snapshot"]}
    return None


def chosen(points: list[dict]) -> dict | None:
    """The selection rule of every reported checkpoint: the snapshot with the best validation
    score (the earliest of equal ones)."""
    return max(sorted(points, key=lambda p: p["env_steps"]), key=lambda p: p["score"], default=None)


def plot(report: dict, png: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    for label, run in report["runs"].items():
        pts = sorted(run["points"], key=lambda p: p["env_steps"])
        if not pts:
            continue
        for ax, key, scale in ((axes[0], "train_seconds", 1 / 60), (axes[1], "env_steps", 1e-6)):
            ax.errorbar([p[key] * scale for p in pts], [p["score"] for p in pts], yerr=[p["score_se"] for p in pts],
                        marker="o", ms=3, capsize=2, label=label)
    for ax, xlabel in ((axes[0], "training wall-clock (minutes, 2-core CPU)"), (axes[1], "env-steps (millions)")):
        for th in report["thresholds"]:
            ax.axhline(th, color="grey", lw=0.6, ls=":")
        ax.set(xlabel=xlabel, ylabel=f"score ({report['episodes']} episodes x seeds {report['seeds']})")
        ax.legend(fontsize=8)
    fig.suptitle("time to score (actor, validation seeds)")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def main(argv=None):
    args = parse_args(argv)
    from acdzero_jax.runtime import enable_compilation_cache

    enable_compilation_cache()
    from acdzero_jax.checkpoint import CheckpointError
    from acdzero_jax.envs.cc4 import CC4Env
    from acdzero_jax.envs.cc4.rollout import episode_runner
    from acdzero_jax.evaluation.protocol import collect_for_metrics, evaluate_jax
    from acdzero_jax.loading import load_policy_fn

    out = Path(args.out)
    old = json.loads(out.read_text()) if out.exists() else {}
    same = old.get("episodes") == args.episodes and old.get("seeds") == args.seeds
    report = {"episodes": args.episodes, "seeds": args.seeds, "thresholds": args.thresholds,
              "within_minutes": args.within_minutes, "runs": {},
              "command": "python -m experiments.tables.time_to_score " + " ".join(sys.argv[1:] if argv is None else argv)}
    labels = args.labels or [Path(r).name for r in args.runs]
    try:
        for label, run in zip(labels, map(Path, args.runs)):
            done = {p["snapshot"]: p for p in old.get("runs", {}).get(label, {}).get("points", [])} if same else {}
            points, runner = [], None
            for snap in snapshots(run, args.stride):
                info = json.loads((snap / "policy.json").read_text())
                if args.within_minutes is not None and info["train_seconds"] > 60 * args.within_minutes:
                    continue
                if snap.name in done:
                    points.append(done[snap.name])
                    continue
                act, params, _ = load_policy_fn(snap)
                if runner is None:  # one compilation per run: the parameters are an argument
                    runner = episode_runner(CC4Env(), act, collect_for_metrics, with_params=True)
                scores = np.concatenate([np.asarray(evaluate_jax(act, args.episodes, s, args.batch, params=params,
                                                                 runner=runner)["scores"]) for s in args.seeds])
                points.append({"snapshot": snap.name, "update": info["update"], "env_steps": info["env_steps"],
                               "train_seconds": info["train_seconds"], "score": float(scores.mean()),
                               "score_se": float(scores.std(ddof=1) / np.sqrt(len(scores))) if len(scores) > 1 else 0.0})
                print(f"{label} {snap.name}: {info['env_steps']:,} env-steps, {info['train_seconds'] / 60:.1f} min "
                      f"-> {points[-1]['score']:.1f} +- {points[-1]['score_se']:.1f}", flush=True)
                report["runs"][label] = {"run": str(run), "points": points}
                out.parent.mkdir(parents=True, exist_ok=True)
                out.write_text(json.dumps(report, indent=1))  # progress is never lost
            report["runs"][label] = {"run": str(run), "points": points,
                                     "first_reaching": {str(t): first_reaching(points, t) for t in args.thresholds},
                                     "chosen": chosen(points)}
    except (CheckpointError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1))
    png = Path(args.png) if args.png else out.with_suffix(".png")
    plot(report, png)
    for label, run in report["runs"].items():
        reach = ", ".join(f"{t}: " + (f"{r['train_seconds'] / 60:.0f} min / {r['env_steps']:,} steps" if r else "not reached")
                          for t, r in run["first_reaching"].items())
        best = run["chosen"]
        print(f"{label}: {reach}; chosen " + (f"{best['snapshot']} ({best['train_seconds'] / 60:.1f} min): "
                                            f"{best['score']:.1f} +- {best['score_se']:.1f}" if best else "none"))
    print(f"wrote {out} and {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
