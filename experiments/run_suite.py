"""Run the training + evaluation jobs behind RESULTS.md, sequentially and resumably.

    python -m experiments.run_suite --root results/runs [--only NAME ...] [--list] [--smoke]

Each job trains with ``experiments.cc4_train`` into ``ROOT/NAME`` (resuming an unfinished run)
and evaluates the final policy with ``experiments.cc4_eval`` (100 episodes, seed 12345) into
``ROOT/NAME/eval.json`` (for ACDZero runs also ``eval_search.json``, MCTS at evaluation
temperature 0.1, and ``eval_search_explore.json``, MCTS with its training-time exploration).
Finished steps are skipped, so the command can be re-run after an interruption. ``--smoke`` checks
the pipeline in a minute: each job's preset becomes ``smoke``, training stops at 32 env-steps and
each evaluation plays 2 episodes (into ROOT, which must then not be the results folder).
``experiments.paper_tables --runs ROOT/*`` turns the results into tables.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

EVAL_EPISODES, EVAL_SEED = 100, 12345

# name: (cc4_train arguments, evaluate with search too); the headline row first, then the cheap
# baselines (3 seeds each), then the ablations.
# The ablation table is run on the paper's MuZero (pUCT) search, since Gumbel search has no
# Dirichlet noise or c1; MuZero search trains ~3x slower here (74 vs 246 env-steps/s), so the five
# ablation runs (full, no MCTS, no distillation, no Dirichlet, fixed c1) share a small budget of
# 25,088 env-steps and are evaluated with the actor only (100 episodes of MuZero search at
# evaluation take ~10 min each on 2 cores).
# They ran with the `cpu` preset's 30 % PPO warm-up (``--search muzero`` alone now gives the
# paper's schedule, warm-up 0), kept here so that the suite re-makes the committed rows.
_MZ = ["--preset", "cpu", "--search", "muzero", "--set", "warmup=0.3", "--total-steps", "25088", "--seed", "0"]


def _baseline(algo, seed):
    return ["--preset", "cpu", "--algo", algo, "--seed", str(seed)], False


JOBS = {
    "acdzero-s0": (["--preset", "cpu", "--seed", "0"], True),
    "gcn_ppo-s0": _baseline("gcn_ppo", 0),
    **{f"ppo_flat-s{s}": _baseline("ppo_flat", s) for s in (0, 1, 2)},
    **{f"dqn_flat-s{s}": _baseline("dqn_flat", s) for s in (0, 1, 2)},
    **{f"acdzero_muzero{'-' + a if a else ''}-s0": (_MZ + (["--ablate", a] if a else []), False)
       for a in ("", "no_mcts", "no_distill", "no_dirichlet", "fixed_c1")},
    **{f"gcn_ppo-s{s}": _baseline("gcn_ppo", s) for s in (1, 2)},
    "acdzero-no_mcts-s0": (["--preset", "cpu", "--ablate", "no_mcts", "--seed", "0"], False),
    "acdzero-no_distill-s0": (["--preset", "cpu", "--ablate", "no_distill", "--seed", "0"], True),
    # seed 2 and no_mcts seeds 1, 2: plan results/levers/PLAN_2026-12-18b.md (3 seeds of each)
    **{f"acdzero-s{s}": (["--preset", "cpu", "--seed", str(s)], True) for s in (1, 2)},
    **{f"acdzero-no_mcts-s{s}": (["--preset", "cpu", "--ablate", "no_mcts", "--seed", str(s)], False) for s in (1, 2)},
    # the speed-oriented preset (one epoch, half-batch search and optimisation; BENCHMARKS.md)
    "acdzero_fast-s0": (["--preset", "cpu-fast", "--seed", "0"], True),
    **{f"acdzero_fast-s{s}": (["--preset", "cpu-fast", "--seed", str(s)], False) for s in (1, 2)},
}


def _smoke(args: list[str]) -> list[str]:
    """A job's training arguments with the smoke preset and 32 env-steps."""
    out, skip = [], False
    for i, x in enumerate(args):
        if skip:
            skip = False
            continue
        if x in ("--preset", "--total-steps"):
            skip = True
            continue
        out.append(x)
    return ["--preset", "smoke", "--total-steps", "32", *out]


def run(cmd: list[str], log: Path) -> int:
    with log.open("a") as f:
        f.write("$ " + " ".join(cmd) + "\n")
        f.flush()
        return subprocess.call(cmd, stdout=f, stderr=subprocess.STDOUT)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--root", default="results/runs")
    p.add_argument("--only", nargs="*", default=None)
    p.add_argument("--list", action="store_true")
    p.add_argument("--smoke", action="store_true", help="tiny version of every job (a pipeline check)")
    a = p.parse_args(argv)
    if a.list:
        for name, (args, search) in JOBS.items():
            print(f"{name:34s} cc4_train {' '.join(args)}{'  (+ search eval)' if search else ''}")
        return 0
    root = Path(a.root)
    if a.only and set(a.only) - set(JOBS):
        print(f"error: unknown job(s) {sorted(set(a.only) - set(JOBS))}; see --list", file=sys.stderr)
        return 2
    if a.smoke and root.resolve() == Path("results/runs").resolve():
        print("error: --smoke would write tiny runs into results/runs; pick another --root", file=sys.stderr)
        return 2
    py = sys.executable
    episodes = 2 if a.smoke else EVAL_EPISODES
    failed = []
    for name, (args, search) in JOBS.items():
        if a.only and name not in a.only:
            continue
        if a.smoke:
            args = _smoke(args)
        out = root / name
        out.mkdir(parents=True, exist_ok=True)
        log = out / "suite.log"
        if not (out / "policy.msgpack").exists():
            cmd = [py, "-m", "experiments.cc4_train", *args, "--out", str(out), "--no-progress"]
            if (out / "checkpoint").exists():
                cmd.append("--resume")
            print(f"[train] {name}", flush=True)
            if run(cmd, log):
                print(f"  failed (see {log})", flush=True)
                failed.append(name)
                continue
        evals = [("eval.json", [])] + ([("eval_search.json", ["--search"]),
                                        ("eval_search_explore.json", ["--search", "--search-explore"])]
                                       if search else [])
        for fname, extra in evals:
            if (out / fname).exists():
                continue
            print(f"[eval] {name} {' '.join(extra)}", flush=True)
            if run([py, "-m", "experiments.cc4_eval", "--checkpoint", str(out), "--episodes", str(episodes),
                    "--seed", str(EVAL_SEED), "--out", str(out / fname), *extra], log):
                print(f"  failed (see {log})", flush=True)
                failed.append(f"{name} ({fname})")
    if failed:
        print(f"{len(failed)} job(s) failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
