"""Throughput of the JAX CC4 simulator on this machine.

    python -m experiments.bench.env [--batches 1 64 512 2048] [--out results/bench_env.json]
    python -m experiments.bench.env --host --batches 1 64 1024 --out results/bench_host.json

For each batch size: env-steps/s of ``VecCC4`` (random masked blue actions, auto-reset) with and
without building the agents' observations (flat vectors and graphs for all 5 agents) every step;
compile time and peak resident memory, each configuration in its own process. Steady-state time
is the median of repeated timed rollouts after a warm-up call. ``--host`` times the numpy
interface instead (``pettingzoo.HostVecEnv``: one jitted call per step from a Python loop,
random masked actions drawn with numpy, flat observations and masks copied back every step).
"""
from __future__ import annotations

import argparse
import json
import sys

from experiments.bench.common import machine_info, peak_rss_mb, print_table, run_isolated, time_fn, write_json

ORIGINAL_STEPS_PER_S = 34.0  # reference.json speed_clean_sleep (one process, this kind of machine)


def one(batch: int, with_obs: bool, steps: int):
    import jax
    import jax.numpy as jnp

    from acdzero_jax.envs.cc4 import CC4Env, obs_graph
    from acdzero_jax.envs.cc4.obs_flat import flat_observation
    from acdzero_jax.envs.cc4.policies import random as random_policy
    from acdzero_jax.envs.cc4.wrappers import VecCC4
    from acdzero_jax.runtime import enable_compilation_cache

    enable_compilation_cache()
    vec = VecCC4(CC4Env(), batch)
    state, ts = jax.jit(vec.reset)(jax.random.key(0))

    @jax.jit
    def rollout(state, ts, key):
        def body(carry, k):
            state, ts, acc = carry
            ka, ks = jax.random.split(k)
            obs = ts.observation
            actions = jax.vmap(random_policy)(obs, obs.action_mask, jax.random.split(ka, batch))
            if with_obs:  # consume the observations so the builders are not dead code
                flat = jax.vmap(flat_observation)(obs)
                graph = jax.vmap(obs_graph.graph_observation)(obs)
                acc = acc + flat.sum() + graph.nodes["x"].sum() + graph.edges["x"].sum()
            state, ts = vec.step(state, actions, jnp.zeros((batch, 5, 8), bool), ks)
            return (state, ts, acc), None

        (state, ts, acc), _ = jax.lax.scan(body, (state, ts, jnp.float32(0)), jax.random.split(key, steps))
        return state, ts, acc

    first, med, _ = time_fn(lambda: rollout(state, ts, jax.random.key(1)))
    return {"batch": batch, "with_obs": with_obs, "steps_per_call": steps, "compile_s": first - med,
            "median_call_s": med, "steps_per_s": batch * steps / med, "peak_rss_mb": peak_rss_mb()}


def one_host(batch: int, steps: int):
    import time

    import numpy as np

    from acdzero_jax.envs.cc4.pettingzoo import HostVecEnv
    from acdzero_jax.runtime import enable_compilation_cache

    enable_compilation_cache()
    env = HostVecEnv(batch, seed=0)
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    obs, mask = env.reset()
    obs, *_, mask, _ = env.step((rng.random(mask.shape) * mask).argmax(-1))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(steps):
        obs, reward, done, mask, info = env.step((rng.random(mask.shape) * mask).argmax(-1))
    dt = time.perf_counter() - t0
    return {"batch": batch, "with_obs": True, "interface": "host numpy", "steps_per_call": 1,
            "compile_s": compile_s, "median_call_s": dt / steps, "steps_per_s": batch * steps / dt,
            "peak_rss_mb": peak_rss_mb()}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--batches", type=int, nargs="+", default=[1, 64, 512, 2048, 4096])
    p.add_argument("--env-steps", type=int, default=200_000,
                   help="env-steps per timed call, split over the batch (8..500 steps per call)")
    p.add_argument("--no-obs", action="store_true", help="skip the with-observation configurations")
    p.add_argument("--host", action="store_true", help="time the numpy interface (HostVecEnv) instead")
    p.add_argument("--out", default=None)
    p.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--with-obs", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.one:
        steps = max(8, min(500, a.env_steps // a.batches[0]))
        print(json.dumps(one_host(a.batches[0], steps) if a.host else one(a.batches[0], a.with_obs, steps)))
        return
    if a.host:
        return host_main(a)
    rows = []
    for b in a.batches:
        for w in ([False] if a.no_obs else [False, True]):
            r = run_isolated("experiments.bench.env", ["--batches", str(b), "--env-steps", str(a.env_steps)]
                             + (["--with-obs"] if w else []))
            rows.append(r)
            print(f"  batch {b:5d} obs={'yes' if w else 'no ':3s}: {r['steps_per_s']:10.0f} env-steps/s "
                  f"(compile {r['compile_s']:.1f}s, peak {r['peak_rss_mb']:.0f} MB)", flush=True)
    best = max(r["steps_per_s"] for r in rows if not r["with_obs"])
    best_obs = max((r["steps_per_s"] for r in rows if r["with_obs"]), default=None)
    print()
    print_table(rows, [("batch", "batch", "d"), ("with_obs", "obs", ""), ("steps_per_s", "env-steps/s", ".0f"),
                       ("compile_s", "compile s", ".1f"), ("median_call_s", "call s", ".3f"),
                       ("peak_rss_mb", "peak MB", ".0f")])
    print(f"\nbest: {best:.0f} env-steps/s without observations"
          + (f", {best_obs:.0f} with flat+graph observations for all 5 agents" if best_obs else "")
          + f"; original CybORG ~{ORIGINAL_STEPS_PER_S:.0f}/s in one process -> x{best / ORIGINAL_STEPS_PER_S:.0f}")
    write_json(a.out, {"best_steps_per_s": best, "best_steps_per_s_with_obs": best_obs, "rows": rows,
                       "original_cyborg_steps_per_s": ORIGINAL_STEPS_PER_S, "machine": machine_info(),
                       "command": "python -m experiments.bench.env " + " ".join(sys.argv[1:])})


def host_main(a):
    rows = []
    for b in a.batches:
        r = run_isolated("experiments.bench.env", ["--host", "--batches", str(b), "--env-steps", str(a.env_steps)])
        rows.append(r)
        print(f"  batch {b:5d} (numpy interface): {r['steps_per_s']:10.0f} env-steps/s "
              f"({1e3 * r['median_call_s']:.2f} ms per step call, peak {r['peak_rss_mb']:.0f} MB)", flush=True)
    write_json(a.out, {"rows": rows, "original_cyborg_steps_per_s": ORIGINAL_STEPS_PER_S, "machine": machine_info(),
                       "command": "python -m experiments.bench.env " + " ".join(sys.argv[1:])})


if __name__ == "__main__":
    main()
