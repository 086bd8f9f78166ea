"""Regression guard for the simulator's speed that survives a noisy, shared machine.

    python -m experiments.bench_guard                      # measure, compare with results/bench_guard.json
    python -m experiments.bench_guard --update             # measure and make this the committed baseline
    python -m experiments.bench_guard --batch 8 --steps 4 --rounds 2 --baseline FILE --out FILE   # in miniature

Absolute env-steps/s move by +-10 % between runs and more between days on this VM (BENCHMARKS.md),
so a timed threshold would either flake or miss regressions. Instead one process times, in
alternation, the simulator (the ``bench_env`` rollout: ``VecCC4`` with auto-reset and random
masked blue actions, no observations) and a fixed pure-JAX reference workload defined here
(threefry draws, gathers, scatters, selects and small reductions on arrays of the simulator's
shapes; it never changes with the simulator's code), and reports the median over rounds of the
paired ratio ``simulator env-steps/s / reference steps/s``. Whatever slows the machine slows both.

The ratio is compared with the committed one (``--baseline``, default
``results/bench_guard.json``): the exit status is 1 if it is more than ``--tolerance`` (15 %)
below it, 0 otherwise (also when there is no baseline yet; ``--update`` writes one). The JSON
written to ``--out`` holds both figures, the ratio, the baseline's and the verdict. Timings use the
process's CPU time (``time.process_time``), which a busy neighbour on another core disturbs less
than wall-clock time; pin the process to one core (``taskset -c 1``) on a shared machine.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

DEFAULT_BASELINE = "results/bench_guard.json"


def judge(ratio: float, committed: float | None, tolerance: float) -> tuple[bool, str]:
    """(passed, message): ``ratio`` may be at most ``tolerance`` (a fraction) below ``committed``."""
    if committed is None:
        return True, "no committed ratio to compare with (run with --update to write one)"
    floor = committed * (1.0 - tolerance)
    change = ratio / committed - 1.0
    if ratio < floor:
        return False, f"REGRESSION: ratio {ratio:.4f} is {-change:.1%} below the committed {committed:.4f} (floor {floor:.4f})"
    return True, f"ok: ratio {ratio:.4f} vs committed {committed:.4f} ({change:+.1%}; floor {floor:.4f})"


def _simulator(batch: int, steps: int):
    import jax
    import jax.numpy as jnp

    from acdzero_jax.envs.cc4 import CC4Env
    from acdzero_jax.envs.cc4.policies import random as random_policy
    from acdzero_jax.envs.cc4.wrappers import VecCC4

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

    return lambda: jax.block_until_ready(rollout(state, ts, jax.random.key(1)))


def _reference(batch: int, steps: int):
    """A fixed workload shaped like a simulator step (137 hosts x 32 words, 6 x 48 records, 193
    random words per environment): keep it unchanged, or the committed ratio means nothing."""
    import jax
    import jax.numpy as jnp

    H, W, S = 137, 32, 288

    def one(carry, key):
        words, recs, svc = carry  # uint32[H, W], int32[S], int8[H, 9]
        bits = jax.random.bits(key, (193,), jnp.uint32)
        u = (bits & 0xFFFF).astype(jnp.float32) / 65536.0
        per_rec = jnp.concatenate([bits, bits[: S - 193] >> 11])  # [S]
        host = (per_rec % H).astype(jnp.int32)
        word = (recs >> 5) & (W - 1)
        listed = ((words[host, word] >> (recs & 31).astype(jnp.uint32)) & 1) == 1
        recs = jnp.where(listed & (per_rec & 0x100 != 0), recs + 1, recs ^ (per_rec & 7).astype(jnp.int32))
        top = jnp.zeros(H, jnp.int32).at[host].max(recs & 1023)
        words = words.at[host[:6], word[:6]].add(jnp.uint32(1) << (recs[:6] & 31).astype(jnp.uint32))
        on = (jnp.arange(H)[None, :] == host[:5, None]).any(0)
        svc = jnp.where(on[:, None], jnp.int8(100), jnp.maximum(svc - (u[:9] > 0.5).astype(jnp.int8), -1))
        count = jax.lax.population_count(words).astype(jnp.int32).sum(1)
        return (words, recs, svc), (top.max() + count.max()).astype(jnp.float32) + u.sum()

    def batched(carry, key):
        carry, out = jax.vmap(one)(carry, jax.random.split(key, batch))
        return carry, out.sum()

    carry = (jnp.zeros((batch, H, W), jnp.uint32), jnp.zeros((batch, S), jnp.int32),
             jnp.full((batch, H, 9), 100, jnp.int8))

    @jax.jit
    def rollout(carry, key):
        return jax.lax.scan(batched, carry, jax.random.split(key, steps))

    return lambda: jax.block_until_ready(rollout(carry, jax.random.key(1)))


def measure(batch: int, steps: int, rounds: int) -> dict:
    """Alternate timed calls of both workloads; per-round rates and the median paired ratio."""
    from acdzero_jax.runtime import enable_compilation_cache

    enable_compilation_cache()  # compile time is not what this guards
    sim, ref = _simulator(batch, steps), _reference(batch, steps)
    t0 = time.perf_counter()
    sim(), ref()  # compile + first call
    compile_s = time.perf_counter() - t0
    sim_rates, ref_rates = [], []
    for r in range(rounds):
        for name, fn in ((("sim", sim), ("ref", ref)) if r % 2 == 0 else (("ref", ref), ("sim", sim))):
            c0 = time.process_time()
            fn()
            rate = batch * steps / max(time.process_time() - c0, 1e-9)
            (sim_rates if name == "sim" else ref_rates).append(rate)
    ratios = [s / f for s, f in zip(sim_rates, ref_rates)]
    return {"ratio": statistics.median(ratios), "ratios": ratios,
            "simulator_steps_per_cpu_s": statistics.median(sim_rates),
            "reference_steps_per_cpu_s": statistics.median(ref_rates),
            "compile_and_first_call_s": compile_s}


def _commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--batch", type=int, default=512)
    p.add_argument("--steps", type=int, default=50, help="steps per timed call")
    p.add_argument("--rounds", type=int, default=6, help="timed calls of each workload, alternating")
    p.add_argument("--tolerance", type=float, default=0.15, help="allowed fall of the ratio (fraction)")
    p.add_argument("--baseline", default=DEFAULT_BASELINE, help="JSON with the committed ratio")
    p.add_argument("--out", default="results/bench_guard_last.json", help="where this run's JSON goes")
    p.add_argument("--update", action="store_true", help="write this run as the committed baseline")
    a = p.parse_args(argv)

    from experiments._bench import machine_info, write_json

    res = measure(a.batch, a.steps, a.rounds)
    committed = None
    if os.path.exists(a.baseline):
        with open(a.baseline) as f:
            base = json.load(f)
        if (base.get("batch"), base.get("steps")) == (a.batch, a.steps):
            committed = base["ratio"]
        else:
            print(f"baseline {a.baseline} was measured at batch {base.get('batch')} x {base.get('steps')} steps; "
                  f"not comparable with {a.batch} x {a.steps}")
    passed, message = judge(res["ratio"], committed, a.tolerance)
    payload = {**res, "batch": a.batch, "steps": a.steps, "rounds": a.rounds, "tolerance": a.tolerance,
               "committed_ratio": committed, "baseline": a.baseline, "passed": passed, "message": message,
               "commit": _commit(), "date": time.strftime("%Y-%m-%d"), "machine": machine_info(),
               "command": "python -m experiments.bench_guard " + " ".join(sys.argv[1:] if argv is None else argv)}
    print(f"simulator {res['simulator_steps_per_cpu_s']:.0f} env-steps per CPU-s, reference "
          f"{res['reference_steps_per_cpu_s']:.0f} per CPU-s, ratio {res['ratio']:.4f} "
          f"(rounds: {' '.join(f'{r:.3f}' for r in res['ratios'])})")
    print(message)
    write_json(a.out, payload)
    if a.update:
        write_json(a.baseline, {k: v for k, v in payload.items() if k not in ("committed_ratio", "passed", "message")})
        return 0
    return 0 if passed else 1


if __name__ == "__main__":
    sys.exit(main())
