"""Run the training + evaluation jobs behind RESULTS.md, resumably, one or more workers at a time.

    python -m experiments.tables.run_suite [--suite tables|small] [--root DIR] [--only NAME ...] [--list] [--smoke]

Two suites. ``tables`` (the default; plan ``results/tables/PLAN.md``) re-makes the paper's tables
at the recipe's budget: each job trains with ``experiments.cc4_train`` for 60 minutes of training
wall-clock (``--max-minutes 60``) into ``ROOT/NAME``, keeping policy snapshots; then the run's
checkpoint is *chosen* on the validation seed 777 (``experiments.tables.time_to_score --within-minutes
60``: the best 50-episode score of the snapshots made within the hour), copied into the run folder
(the final policy moves to ``ROOT/NAME/final/``), evaluated once with ``experiments.cc4_eval``
(100 episodes, seed 12345: ``eval.json``; ACDZero also with the search, ``eval_search.json``), and
the run is archived (``experiments.tables.archive_run --keep-state``: compacted metrics; checkpoint/,
snapshots/ and final/ stay on disk, outside git). A run whose training stops at a non-finite value
(``cc4_train``'s exit status 3 and ``diverged.json``) ends there: it is selected among the snapshots
it made and reported with the time it trained, and not resumed (the plan's rule, PLAN.md). The ACDZero rows are the recipe's own three seeds
(``results/levers/teacher_alerted_floor25-sN``, trained before the plan), re-selected within the
hour the same way. ``small`` is the 300,032-env-step study of ``results/runs`` (each job's final
policy evaluated; ACDZero also with the search, ``eval_search.json`` at temperature 0.1, and
``eval_search_explore.json`` with its training-time exploration).

Finished steps are skipped, so the command can be re-run after an interruption, and several
copies can run side by side (the plan's two runs at a time on two cores: start the command
twice): each takes the first job in order that no other holds (``ROOT/NAME/.suite.pid``). To end
a session's workers cleanly, ``touch ROOT/.suite.stop``: each finishes the job it holds (training,
selection, evaluation) and takes no other; remove the file to let the next ones run on. ``--smoke`` checks
the pipeline in a minute: each job's preset becomes ``smoke``, training stops at 32 env-steps and
each evaluation plays 2 episodes (into ROOT, which must then not be a results folder).
``experiments.tables.paper_tables`` turns the results into tables.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from acdzero_jax.checkpoint import DIVERGED_FILE, read_diverged

EVAL_EPISODES, EVAL_SEED = 100, 12345
DIVERGED_EXIT = 3  # experiments.cc4_train's exit status at a non-finite value (it writes DIVERGED_FILE)
STOP_FILE = ".suite.stop"  # in ROOT: the workers take no new job


@dataclasses.dataclass(frozen=True)
class Job:
    """One row's run: ``train`` the ``cc4_train`` arguments (without ``--out``); ``search`` also
    evaluate with the search at deployment; ``source`` a run folder trained elsewhere whose
    snapshots are selected instead of training (its ``train`` is how it was trained)."""
    train: tuple[str, ...]
    search: bool = False
    source: str | None = None


# The small-budget study (results/runs). The headline row first, then the cheap baselines (3 seeds
# each), then the ablations. The ablation table is run on the paper's MuZero (pUCT) search, since
# Gumbel search has no Dirichlet noise or c1; MuZero search trains ~3x slower here (74 vs 246
# env-steps/s), so the five ablation runs (full, no MCTS, no distillation, no Dirichlet, fixed c1)
# share a small budget of 25,088 env-steps and are evaluated with the actor only (100 episodes of
# MuZero search at evaluation take ~10 min each on 2 cores). They ran with the `cpu` preset's 30 %
# PPO warm-up (``--search muzero`` alone now gives the paper's schedule, warm-up 0), kept here so
# that the suite re-makes the committed rows.
_MZ = ("--preset", "cpu", "--search", "muzero", "--set", "warmup=0.3", "--total-steps", "25088", "--seed", "0")


def _cpu(seed, *extra, search=False):
    return Job(("--preset", "cpu", *extra, "--seed", str(seed)), search)


SMALL = {
    "acdzero-s0": _cpu(0, search=True),
    "gcn_ppo-s0": _cpu(0, "--algo", "gcn_ppo"),
    **{f"ppo_flat-s{s}": _cpu(s, "--algo", "ppo_flat") for s in (0, 1, 2)},
    **{f"dqn_flat-s{s}": _cpu(s, "--algo", "dqn_flat") for s in (0, 1, 2)},
    **{f"acdzero_muzero{'-' + a if a else ''}-s0": Job(_MZ + (("--ablate", a) if a else ()))
       for a in ("", "no_mcts", "no_distill", "no_dirichlet", "fixed_c1")},
    **{f"gcn_ppo-s{s}": _cpu(s, "--algo", "gcn_ppo") for s in (1, 2)},
    "acdzero-no_mcts-s0": _cpu(0, "--ablate", "no_mcts"),
    "acdzero-no_distill-s0": _cpu(0, "--ablate", "no_distill", search=True),
    # seed 2 and no_mcts seeds 1, 2: plan results/levers/PLAN_2026-12-18b.md (3 seeds of each)
    **{f"acdzero-s{s}": _cpu(s, search=True) for s in (1, 2)},
    **{f"acdzero-no_mcts-s{s}": _cpu(s, "--ablate", "no_mcts") for s in (1, 2)},
    # the speed-oriented preset (one epoch, half-batch search and optimisation; BENCHMARKS.md)
    "acdzero_fast-s0": Job(("--preset", "cpu-fast", "--seed", "0"), True),
    **{f"acdzero_fast-s{s}": Job(("--preset", "cpu-fast", "--seed", str(s))) for s in (1, 2)},
}

# The re-made tables (results/tables/PLAN.md, fixed before the first run): 60 minutes of training
# per run, the recipe's signals wherever they apply, seed 0 of every job in table order, then
# seeds 1, then 2. The checkpoint of every row is chosen within the hour on the validation seed.
WITHIN_MINUTES, SELECT_EPISODES, SELECT_SEED, THRESHOLDS = 60, 50, 777, ("-250", "-200", "-150")
_TABLE_JOBS = {
    "dqn_flat": ("--algo", "dqn_flat", "--set", "aux.red_probe_coef=0", "--set", "aux.teacher_coef=0"),
    "ppo_flat": ("--algo", "ppo_flat", "--set", "aux.red_probe_coef=0"),
    "gcn_ppo": ("--algo", "gcn_ppo"),
    "acdzero-no_mcts": ("--ablate", "no_mcts"),
    "acdzero-no_distill": ("--ablate", "no_distill"),
    "acdzero_muzero": ("--search", "muzero"),
    "acdzero_muzero-no_dirichlet": ("--search", "muzero", "--ablate", "no_dirichlet"),
    "acdzero_muzero-fixed_c1": ("--search", "muzero", "--ablate", "fixed_c1"),
}


# the tables' runs read graph observation version 3 (obs_graph; version 4 came after them): pinned, so
# that the suite's commands still train the configurations its tables report
TABLE_OBS = ("--set", "net.obs_version=3")
# ... and the recipe of their day, lever e (called `strong` until 2026-12-25: ``config.PRESET_RENAMES``)
TABLE_PRESET = "alerted-teacher"


def _table_job(name, seed):
    every = "50" if "muzero" in name else "150"  # pUCT updates are ~3x slower: as many snapshots in the hour
    return Job(("--preset", TABLE_PRESET, *_TABLE_JOBS[name], *TABLE_OBS, "--seed", str(seed), "--snapshot-every", every,
                "--validate", "20", "--max-minutes", str(WITHIN_MINUTES)))


def _recipe_seed(s):
    """The recipe's seed ``s``, trained before the plan (lever e, results/levers): selected within the hour."""
    return Job(("--preset", TABLE_PRESET, *TABLE_OBS, "--seed", str(s), "--snapshot-every", "150", "--validate", "20"),
               search=True, source=f"results/levers/teacher_alerted_floor25-s{s}")


# the recipe's seeds (selection and evaluation only: no training), then seed 0 of every job, then 1, then 2
TABLES = {**{f"acdzero-s{s}": _recipe_seed(s) for s in (0, 1, 2)},
          **{f"{name}-s{seed}": _table_job(name, seed) for seed in (0, 1, 2) for name in _TABLE_JOBS}}
SUITES = {"tables": ("results/tables", TABLES), "small": ("results/runs", SMALL)}


def _smoke(args) -> list[str]:
    """A job's training arguments with the smoke preset, 32 env-steps and a snapshot every update."""
    out, skip = [], False
    for x in args:
        if skip:
            skip = False
            continue
        if x in ("--preset", "--total-steps", "--snapshot-every", "--validate", "--max-minutes"):
            skip = True
            continue
        out.append(x)
    return ["--preset", "smoke", "--total-steps", "32", *out]


def run(cmd: list[str], log: Path) -> int:
    with log.open("a") as f:
        f.write("$ " + " ".join(cmd) + "\n")
        f.flush()
        return subprocess.call(cmd, stdout=f, stderr=subprocess.STDOUT)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def take(out: Path) -> bool:
    """Hold ``out`` for this process (``.suite.pid``), unless a living process holds it."""
    out.mkdir(parents=True, exist_ok=True)
    lock = out / ".suite.pid"
    if lock.exists():
        try:
            pid = int(lock.read_text().strip() or 0)
        except ValueError:
            pid = 0
        if pid and pid != os.getpid() and _alive(pid):
            return False
        lock.unlink(missing_ok=True)
    try:
        fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:  # another worker took it a moment ago
        return False
    os.write(fd, str(os.getpid()).encode())
    os.close(fd)
    return True


def release(out: Path):
    lock = out / ".suite.pid"
    if lock.exists() and lock.read_text().strip() == str(os.getpid()):
        lock.unlink()


def evals_of(job: Job, tables: bool) -> list[tuple[str, list[str]]]:
    if not job.search:
        return [("eval.json", [])]
    extra = [] if tables else [("eval_search_explore.json", ["--search", "--search-explore"])]
    return [("eval.json", []), ("eval_search.json", ["--search"])] + extra


def finished(out: Path, job: Job, tables: bool) -> bool:
    done = all((out / f).exists() for f, _ in evals_of(job, tables))
    if tables and not job.source:  # archived too
        done = done and not (out / "metrics.jsonl").exists()
    return done


def selected(out: Path) -> dict | None:
    """The chosen snapshot, once it is the run folder's policy."""
    tts = out / "time_to_score.json"
    if not tts.exists() or not (out / "policy.json").exists():
        return None
    chosen = json.loads(tts.read_text())["runs"].get(out.name, {}).get("chosen")
    policy = json.loads((out / "policy.json").read_text())
    return chosen if chosen and policy.get("update") == chosen["update"] else None


def select(py, out: Path, job: Job, log: Path, smoke: bool) -> int:
    """Choose the run's checkpoint on the validation seed within the hour and make it the run
    folder's policy (the final policy moves to ``final/``)."""
    trained = Path(job.source) if job.source and not smoke else out
    if not (trained / "snapshots").is_dir():
        cmd = " ".join(["python -m experiments.cc4_train", *job.train, "--out", str(trained)])
        print(f"  {trained} has no snapshots/: train it first with `{cmd}`", flush=True)
        return 1
    tts = out / "time_to_score.json"
    if job.source and not tts.exists() and (trained / "time_to_score.json").exists():
        # the source's own evaluations of the same snapshots (same episodes and seed) are reused
        old = json.loads((trained / "time_to_score.json").read_text())
        if old.get("episodes") == SELECT_EPISODES and old.get("seeds") == [SELECT_SEED]:
            old["runs"] = {out.name: r for r in old["runs"].values()}
            tts.write_text(json.dumps(old, indent=1))
    cmd = [py, "-m", "experiments.tables.time_to_score", "--runs", str(trained), "--labels", out.name,
           "--episodes", "2" if smoke else str(SELECT_EPISODES), "--seeds", str(SELECT_SEED),
           "--thresholds", *THRESHOLDS, "--within-minutes", str(WITHIN_MINUTES), "--out", str(tts)]
    if smoke:
        cmd += ["--batch", "2"]
    if run(cmd, log):
        return 1
    chosen = json.loads(tts.read_text())["runs"][out.name]["chosen"]
    if chosen is None:
        print(f"  {out.name}: no snapshot within {WITHIN_MINUTES} minutes", flush=True)
        return 1
    if job.source and not smoke:
        shutil.copy(trained / "config.json", out / "config.json")
    elif (out / "policy.msgpack").exists():
        (out / "final").mkdir(exist_ok=True)
        for f in ("policy.json", "policy.msgpack"):
            shutil.move(out / f, out / "final" / f)
    for f in ("policy.json", "policy.msgpack"):
        shutil.copy(trained / "snapshots" / chosen["snapshot"] / f, out / f)
    print(f"  chosen {chosen['snapshot']} ({chosen['train_seconds'] / 60:.1f} min of training): "
          f"{chosen['score']:.1f} on seed {SELECT_SEED}", flush=True)
    return 0


def run_job(py, name: str, job: Job, out: Path, tables: bool, smoke: bool) -> list[str]:
    """Every step of one job not yet done; the names of the failed steps."""
    log = out / "suite.log"
    train = _smoke(job.train) if smoke else list(job.train)
    if not (job.source and not smoke) and (not tables and not (out / "policy.msgpack").exists()
                                           or tables and selected(out) is None):
        cmd = [py, "-m", "experiments.cc4_train", *train, "--out", str(out), "--no-progress"]
        if smoke and tables:
            cmd += ["--snapshot-every", "1"]
        if (out / "checkpoint").exists():
            cmd.append("--resume")
        diverged = read_diverged(out)
        if diverged is None:
            print(f"[train] {name}", flush=True)
            rc = run(cmd, log)
            diverged = read_diverged(out) if rc == DIVERGED_EXIT else None
            if rc and diverged is None:
                return [name]
        if diverged is not None:  # the tables' rule (PLAN.md): its training ends there
            if not tables:
                return [f"{name} (training diverged: {out / DIVERGED_FILE})"]
            print(f"  {name}: training diverged at update {diverged['update']} ({diverged['train_seconds'] / 60:.1f} "
                  f"min of training; {out / DIVERGED_FILE}): the run ends there", flush=True)
    if tables and selected(out) is None:
        print(f"[select] {name}", flush=True)
        if select(py, out, job, log, smoke):
            return [f"{name} (selection)"]
    failed = []
    for fname, extra in evals_of(job, tables):
        if (out / fname).exists():
            continue
        print(f"[eval] {name} {' '.join(extra)}", flush=True)
        if run([py, "-m", "experiments.cc4_eval", "--checkpoint", str(out), "--episodes",
                str(2 if smoke else EVAL_EPISODES), "--seed", str(EVAL_SEED), "--out", str(out / fname), *extra], log):
            failed.append(f"{name} ({fname})")
    if tables and (not job.source or smoke) and not failed and (out / "metrics.jsonl").exists():
        if run([py, "-m", "experiments.tables.archive_run", "--keep-state", str(out)], log):
            failed.append(f"{name} (archive)")
    return failed


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--suite", choices=sorted(SUITES), default="tables")
    p.add_argument("--root", default=None, help="where the run folders go (default: the suite's results folder)")
    p.add_argument("--only", nargs="*", default=None)
    p.add_argument("--list", action="store_true")
    p.add_argument("--smoke", action="store_true", help="tiny version of every job (a pipeline check)")
    a = p.parse_args(argv)
    default_root, jobs = SUITES[a.suite]
    tables = a.suite == "tables"
    if a.list:
        for name, job in jobs.items():
            how = f"selected from {job.source}, trained with" if job.source else "cc4_train"
            print(f"{name:34s} {how} {' '.join(job.train)}{'  (+ search eval)' if job.search else ''}")
        return 0
    root = Path(a.root or default_root)
    if a.only and set(a.only) - set(jobs):
        print(f"error: unknown job(s) {sorted(set(a.only) - set(jobs))} in suite {a.suite}; see --list",
              file=sys.stderr)
        return 2
    if a.smoke and root.resolve() in {Path(r).resolve() for r, _ in SUITES.values()}:
        print(f"error: --smoke would write tiny runs into {root}; pick another --root", file=sys.stderr)
        return 2
    order = [n for n in jobs if not a.only or n in a.only]
    failed, tried = [], set()
    while True:  # the first job in order not finished, not tried here, and not held by another worker
        if (root / STOP_FILE).exists():
            print(f"{root / STOP_FILE} exists: no new job taken (remove it to go on)", flush=True)
            break
        name = next((n for n in order if n not in tried and not finished(root / n, jobs[n], tables)
                     and take(root / n)), None)
        if name is None:
            break
        tried.add(name)
        try:
            failed += run_job(sys.executable, name, jobs[name], root / name, tables, a.smoke)
        finally:
            release(root / name)
    for f in failed:
        print(f"  failed: {f} (see {root / f.split()[0] / 'suite.log'})", flush=True)
    if failed:
        print(f"{len(failed)} step(s) failed", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
