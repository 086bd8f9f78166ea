"""Regression guard for the simulator's speed: two versions of the code, interleaved on one machine.

    python -m experiments.bench.guard                                  # the working tree against the committed baseline revision
    python -m experiments.bench.guard --against REV                    # the working tree against revision REV
    python -m experiments.bench.guard --candidate REV2 --against REV   # two revisions
    python -m experiments.bench.guard --update                         # make HEAD the committed baseline (measures nothing)
    python -m experiments.bench.guard --against HEAD --batch 8 --steps 4 --rounds 2 --max-rounds 2 --out FILE   # in miniature

Absolute env-steps/s move by +-10 % between runs and by far more between machines, and a ratio to
some fixed workload does not cancel the machine either (a reference workload sped up 70 % from one
"AMD EPYC" to another while the simulator sped up 22 %). So the guard compares code with code: each
round times the candidate (by default the working tree, uncommitted changes included) and the
baseline revision (``--against``; by default the one named in ``results/bench_guard.json``), each
in a fresh process of its own that imports the package from its own checkout (``git archive`` of
the revision into a cache folder outside the work tree), one after the other on the same machine,
pinned the same way (the processes inherit the guard's CPU affinity; ``make bench-guard`` runs
unpinned on every core, ``GUARD_PIN="taskset -c 1"`` pins both sides to one). The order alternates
between rounds. The workload is the ``bench_env`` rollout: ``VecCC4`` with auto-reset and random
masked blue actions, ``--steps`` per call at ``--batch`` environments, timed in wall-clock time
after a compile-and-warm-up call (the rate users see; the CPU-time ratio is reported beside it); a
process's rate is the median of its ``--calls`` timed calls. Unpinned is the default because it is
what users run: the 2026-12-20 regression (``f7c34eb`` against ``55d294f``) is 0.81x on two cores
but only ~0.89x pinned to one, inside the tolerance.

Each round gives one paired ratio, candidate rate / baseline rate. The guard reports their median
and a distribution-free confidence interval for it (order statistics of the sorted ratios, at the
smallest coverage >= ``--level``; it is [min, max] up to 8 rounds), and takes rounds until that
interval lies on one side of the line ``1 - --tolerance`` (0.85): from ``--rounds`` rounds on, it
stops as soon as the interval's upper end is below the line (REGRESSION, exit status 1) or its
lower end at or above it (ok, 0). A ratio near the line takes more rounds, not a coin flip: a true
0.81 against the 0.85 line (the 2026-12-20 regression) is decided once the interval has narrowed
to exclude 0.85, run after run. If ``--max-rounds`` pass undecided, the verdict is the old rule,
said to be undecided: REGRESSION when the median is below the line and the interval's upper end
below 1, passed otherwise. The JSON written to ``--out`` holds both rates, the ratio, its interval,
whether it was decided, both commits, every round and the machine.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # experiments/bench/guard.py
DEFAULT_BASELINE = "results/bench_guard.json"
CHECKOUTS = os.path.join(os.path.expanduser("~"), ".cache", "acdzero_jax", "bench_guard")
WORKTREE = "worktree"  # the candidate's default: the working tree as it is


def median_ci(values: list[float], level: float = 0.95) -> tuple[float, float, float]:
    """(low, high, coverage): the order-statistic interval ``[x_(k), x_(n+1-k)]`` for the median
    with the largest ``k`` whose exact coverage under the binomial(n, 1/2) is still >= ``level``
    (``k = 1``, [min, max], when no other reaches it; its coverage may then be below ``level``)."""
    x = sorted(values)
    n = len(x)
    if n == 0:
        raise ValueError("median_ci needs at least one value")
    cdf = [sum(math.comb(n, j) for j in range(i + 1)) / 2.0 ** n for i in range(n)]  # P(B <= i)

    def coverage(k):  # of [x_(k), x_(n+1-k)]
        return 1.0 - 2.0 * cdf[k - 1]

    k = 1
    while k + 1 <= (n + 1) // 2 and coverage(k + 1) >= level:
        k += 1
    return x[k - 1], x[n - k], coverage(k)


def judge(ratios: list[float], tolerance: float = 0.15, level: float = 0.95,
          final: bool = True) -> tuple[bool | None, str, dict]:
    """(passed, message, summary) for paired candidate/baseline ratios. Decided when the median's
    interval lies on one side of ``1 - tolerance``: below it a regression, at or above it ok.
    Otherwise ``passed`` is None (take another round) unless ``final``: then it fails only when the
    median is below the line and the interval's upper end below 1."""
    med = statistics.median(ratios)
    low, high, coverage = median_ci(ratios, level)
    line = 1.0 - tolerance
    decided = high < line or low >= line
    summary = {"ratio": med, "ci_low": low, "ci_high": high, "ci_coverage": coverage, "tolerance": tolerance,
               "decided": decided, "n_rounds": len(ratios)}
    what = f"candidate / baseline {med:.3f} (median of {len(ratios)} paired rounds, {coverage:.1%} CI [{low:.3f}, {high:.3f}])"
    if high < line:
        return False, f"REGRESSION: {what}: more than {tolerance:.0%} slower", summary
    if low >= line:
        return True, f"ok: {what}", summary
    if not final:
        return None, f"undecided: {what}", summary
    if med < line and high < 1.0:
        return False, f"REGRESSION (undecided at the last round): {what}: the median is more than {tolerance:.0%} slower", summary
    return True, f"inconclusive, passed: {what}: the interval straddles {line:.2f}", summary


# --- the timed process ---------------------------------------------------------------------------


def _worker(batch: int, steps: int, calls: int) -> dict:
    """Runs in a checkout's own process: times its ``VecCC4`` rollout; prints one JSON line."""
    import jax
    import jax.numpy as jnp

    import acdzero_jax
    from acdzero_jax.envs.cc4 import CC4Env
    from acdzero_jax.envs.cc4.policies import random as random_policy
    from acdzero_jax.envs.cc4.wrappers import VecCC4
    from acdzero_jax.runtime import enable_compilation_cache

    enable_compilation_cache()  # compile time is not what this guards
    vec = VecCC4(CC4Env(), batch)
    state, ts = jax.jit(vec.reset)(jax.random.key(0))

    @jax.jit
    def rollout(state, ts, key):
        def body(carry, k):
            state, ts = carry
            ka, ks = jax.random.split(k)
            obs = ts.observation
            actions = jax.vmap(random_policy)(obs, obs.action_mask, jax.random.split(ka, batch))
            return vec.step(state, actions, jnp.zeros((batch, 5, 8), bool), ks), None

        return jax.lax.scan(body, (state, ts), jax.random.split(key, steps))[0]

    t0 = time.perf_counter()
    jax.block_until_ready(rollout(state, ts, jax.random.key(1)))
    first = time.perf_counter() - t0
    rates, cpu_rates = [], []
    for c in range(calls):
        w0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(rollout(state, ts, jax.random.key(2 + c)))
        rates.append(batch * steps / max(time.perf_counter() - w0, 1e-9))
        cpu_rates.append(batch * steps / max(time.process_time() - c0, 1e-9))
    return {"rate": statistics.median(rates), "rates": rates, "cpu_rate": statistics.median(cpu_rates),
            "compile_and_first_call_s": first, "package": os.path.dirname(os.path.abspath(acdzero_jax.__file__))}


def _run_worker(tree: str, batch: int, steps: int, calls: int, timeout: int) -> dict:
    """A fresh process that imports ``acdzero_jax`` from ``tree`` (and only from there)."""
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", "--batch", str(batch), "--steps", str(steps),
           "--calls", str(calls)]
    env = dict(os.environ, PYTHONPATH=tree)
    out = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, timeout=timeout)
    if out.returncode != 0:
        raise RuntimeError(f"the timed process in {tree} failed:\n{out.stderr[-3000:]}")
    res = json.loads(out.stdout.strip().splitlines()[-1])
    if os.path.realpath(res["package"]) != os.path.realpath(os.path.join(tree, "acdzero_jax")):
        raise RuntimeError(f"the timed process in {tree} imported acdzero_jax from {res['package']}")
    return res


# --- revisions -----------------------------------------------------------------------------------


def _git(*args: str) -> str:
    out = subprocess.run(["git", "-C", ROOT, *args], capture_output=True, text=True, timeout=120)
    if out.returncode != 0:
        raise ValueError(f"git {' '.join(args)}: {out.stderr.strip() or out.stdout.strip()}")
    return out.stdout.strip()


def resolve(rev: str) -> str:
    """The full commit of ``rev``, with a clear error when this clone does not have it."""
    try:
        return _git("rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}")
    except ValueError:
        raise ValueError(f"revision {rev!r} is not a commit of this clone ({ROOT}); "
                         "fetch it or name another (`git log --oneline`)") from None


def checkout(commit: str) -> str:
    """The tracked files of ``commit`` in a folder of their own outside the work tree (reused)."""
    folder = os.path.join(CHECKOUTS, commit)
    if not os.path.exists(os.path.join(folder, ".complete")):
        os.makedirs(folder, exist_ok=True)
        archive = subprocess.run(["git", "-C", ROOT, "archive", commit], capture_output=True, timeout=300, check=True)
        subprocess.run(["tar", "-x", "-C", folder], input=archive.stdout, check=True, timeout=300)
        open(os.path.join(folder, ".complete"), "w").close()
    return folder


def _describe(spec: str) -> dict:
    """``{"label", "commit", "dirty", "tree"}`` for a revision or the working tree."""
    if spec == WORKTREE:
        dirty = bool(_git("status", "--porcelain", "--untracked-files=no", "--", "acdzero_jax"))
        return {"label": "working tree", "commit": resolve("HEAD"), "dirty": dirty, "tree": ROOT}
    commit = resolve(spec)
    return {"label": spec[:10] if commit.startswith(spec) else spec, "commit": commit, "dirty": False,
            "tree": checkout(commit)}


def baseline_commit(path: str) -> str:
    if not os.path.exists(path):
        raise ValueError(f"no baseline file {path}: name a revision with --against REV, or write one with --update")
    with open(path) as f:
        base = json.load(f)
    if "baseline_commit" not in base:
        raise ValueError(f"{path} names no baseline_commit (an old ratio file?): rewrite it with --update")
    return base["baseline_commit"]


def measure(candidate: dict, baseline: dict, batch: int, steps: int, rounds: int, calls: int,
            max_rounds: int | None = None, tolerance: float = 0.15, level: float = 0.95,
            timeout: int = 900, progress=print) -> list[dict]:
    """Paired rounds, the order alternating, each side a fresh process per round: ``rounds`` of
    them, then more until :func:`judge` decides or ``max_rounds`` (default ``rounds``) are done."""
    out = []
    for r in range(max(rounds, max_rounds or rounds)):
        sides = (("candidate", candidate), ("baseline", baseline))
        res = {name: _run_worker(side["tree"], batch, steps, calls, timeout)
               for name, side in (sides if r % 2 == 0 else sides[::-1])}
        ratio = res["candidate"]["rate"] / res["baseline"]["rate"]
        out.append({"candidate": res["candidate"]["rate"], "baseline": res["baseline"]["rate"], "ratio": ratio,
                    "cpu_ratio": res["candidate"]["cpu_rate"] / res["baseline"]["cpu_rate"], "first": sides[r % 2][0]})
        progress(f"  round {r + 1}: candidate {res['candidate']['rate']:,.0f}, baseline "
                 f"{res['baseline']['rate']:,.0f} env-steps/s, ratio {ratio:.3f} (per CPU-s: "
                 f"{out[-1]['cpu_ratio']:.3f})", flush=True)
        if r + 1 >= rounds and judge([o["ratio"] for o in out], tolerance, level, final=False)[0] is not None:
            break
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--against", default=None, help="baseline revision (default: baseline_commit of --baseline)")
    p.add_argument("--candidate", default=WORKTREE, help="candidate revision (default: the working tree)")
    p.add_argument("--baseline", default=DEFAULT_BASELINE, help="JSON naming the committed baseline revision")
    p.add_argument("--batch", type=int, default=512)
    p.add_argument("--steps", type=int, default=50, help="steps per timed call")
    p.add_argument("--calls", type=int, default=3, help="timed calls per process (their median is its rate)")
    p.add_argument("--rounds", type=int, default=6, help="paired rounds before a verdict may be drawn (two processes each)")
    p.add_argument("--max-rounds", type=int, default=30, help="rounds at most while the interval straddles the line")
    p.add_argument("--tolerance", type=float, default=0.15, help="allowed slowdown of the candidate (fraction)")
    p.add_argument("--level", type=float, default=0.95, help="confidence level of the ratio's interval")
    p.add_argument("--out", default="results/bench_guard_last.json", help="where this run's JSON goes")
    p.add_argument("--update", action="store_true", help="name HEAD (or --candidate) the committed baseline; no timing")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.worker:
        print(json.dumps(_worker(a.batch, a.steps, a.calls)))
        return 0
    for name in ("batch", "steps", "calls", "rounds", "max_rounds"):
        if getattr(a, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(a, name)}")
    if a.max_rounds < a.rounds:
        p.error(f"--max-rounds ({a.max_rounds}) must be >= --rounds ({a.rounds})")
    if not 0.0 < a.tolerance < 1.0 or not 0.0 < a.level < 1.0:
        p.error("--tolerance and --level must lie in (0, 1)")

    from experiments.bench.common import machine_info, write_json

    try:
        if a.update:
            commit = resolve("HEAD" if a.candidate == WORKTREE else a.candidate)
            write_json(a.baseline, {"baseline_commit": commit, "subject": _git("log", "-1", "--format=%s", commit),
                                    "date": time.strftime("%Y-%m-%d"),
                                    "how": "python -m experiments.bench.guard compares the working tree with this commit"})
            print(f"baseline revision is now {commit[:10]} ({a.baseline})")
            return 0
        candidate = _describe(a.candidate)
        baseline = _describe(a.against or baseline_commit(a.baseline))
    except ValueError as e:
        p.error(str(e))
    print(f"candidate: {candidate['label']} ({candidate['commit'][:10]}{', with uncommitted changes' if candidate['dirty'] else ''}); "
          f"baseline: {baseline['label']} ({baseline['commit'][:10]}); {a.rounds} to {a.max_rounds} rounds of batch {a.batch} x "
          f"{a.steps} steps x {a.calls} calls", flush=True)
    rounds = measure(candidate, baseline, a.batch, a.steps, a.rounds, a.calls, a.max_rounds, a.tolerance, a.level)
    passed, message, summary = judge([r["ratio"] for r in rounds], a.tolerance, a.level)
    cand_rate = statistics.median(r["candidate"] for r in rounds)
    base_rate = statistics.median(r["baseline"] for r in rounds)
    print(f"candidate {cand_rate:,.0f}, baseline {base_rate:,.0f} env-steps/s (medians)")
    print(message)
    affinity = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    write_json(a.out, {
        **summary, "passed": passed, "message": message,
        "candidate": {k: candidate[k] for k in ("label", "commit", "dirty")}, "baseline": {k: baseline[k] for k in ("label", "commit")},
        "candidate_env_steps_per_s": cand_rate, "baseline_env_steps_per_s": base_rate,
        "cpu_time_ratio": statistics.median(r["cpu_ratio"] for r in rounds), "rounds": rounds,
        "batch": a.batch, "steps": a.steps, "calls": a.calls, "cpu_affinity": affinity,
        "date": time.strftime("%Y-%m-%d %H:%M"), "machine": machine_info(),
        "command": "python -m experiments.bench.guard " + " ".join(sys.argv[1:] if argv is None else argv)})
    return 0 if passed else 1


if __name__ == "__main__":
    sys.exit(main())
