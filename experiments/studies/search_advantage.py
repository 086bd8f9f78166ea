"""Ground-truth advantage of acting with the search over acting with the actor alone.

    python -m experiments.studies.search_advantage --checkpoint RUN --episodes 16 --starts 100 200 300 400 \
        --horizons 20 100 --seed 777 --out results/diagnostics/search_advantage.json

The simulator's state is a pytree, so it can be copied. ``--episodes`` validation episodes are
played by the actor from ``--seed``; at each step of ``--starts`` the state is copied and
continued twice for ``max(--horizons)`` steps (and to the episode's end): once with the search
acting (deterministic evaluation mode, or ``--search-explore``) and once with the actor acting,
with common random numbers (the same environment and policy keys). For each horizon H the paired
difference of the summed rewards over the next H steps is reported (mean, standard error, 95 %
confidence interval over the episodes x starts); ``to_end`` uses the rest of the episode and, like
the official score, only its first 498 rewards. The evaluation seed 12345 is refused.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

EVAL_SEED = 12345


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", required=True, help="an ACDZero run folder (trained with search)")
    p.add_argument("--episodes", type=int, default=16)
    p.add_argument("--starts", type=int, nargs="+", default=[100, 200, 300, 400])
    p.add_argument("--horizons", type=int, nargs="+", default=[20, 100])
    p.add_argument("--seed", type=int, default=777)
    p.add_argument("--search-explore", action="store_true", help="the search as in training (Gumbel noise)")
    p.add_argument("--search-set", action="append", default=[], metavar="KEY=VALUE",
                   help="a search setting for the search side (SearchConfig field; repeatable), as in cc4_eval")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    if a.seed == EVAL_SEED:
        p.error(f"--seed {EVAL_SEED} is the evaluation seed of the reported tables; use a validation seed")
    if a.episodes < 2 or min(a.horizons) < 1:
        p.error("--episodes must be >= 2 and every horizon >= 1")
    starts = sorted(set(a.starts))
    if starts[0] < 0 or starts[-1] >= 498:
        p.error("--starts must lie in [0, 498)")
    a.starts = starts
    return a


def main(argv=None):
    args = parse_args(argv)
    from acdzero_jax.runtime import enable_compilation_cache

    enable_compilation_cache()
    import jax

    from acdzero_jax.checkpoint import CheckpointError
    from acdzero_jax.envs.cc4 import CC4Env
    from acdzero_jax.envs.cc4 import constants as C
    from acdzero_jax.envs.cc4.rollout import play
    from acdzero_jax.evaluation.stats import mean_ci as paired
    from acdzero_jax.loading import load_policy_fn

    try:
        actor, params, info = load_policy_fn(args.checkpoint)
        search, _, _ = load_policy_fn(args.checkpoint, search=True, search_explore=args.search_explore,
                                      search_set=tuple(args.search_set))
    except (CheckpointError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    env = CC4Env()
    T = env.config.episode_length
    L = T - args.starts[0]  # branch length: to the end of the episode from the first start
    t0 = time.time()

    def advance(params, state, ts, keys):
        return jax.vmap(lambda s, t, k: play(env, lambda o, kk: actor(params, o, kk), s, t, k))(state, ts, keys)

    def branch(policy):
        def f(params, state, ts, keys):
            return jax.vmap(lambda s, t, k: play(env, lambda o, kk: policy(params, o, kk), s, t, k)[2])(state, ts, keys)
        return jax.jit(f)

    advance_j = jax.jit(advance)
    arms = {"search": branch(search), "actor": branch(actor)}
    k_reset, k_run, k_branch = jax.random.split(jax.random.key(args.seed), 3)
    state, ts = jax.vmap(env.reset)(jax.random.split(k_reset, args.episodes))
    t_now, rows = 0, []
    for start in args.starts:
        n = start - t_now
        if n > 0:
            keys = jax.random.split(jax.random.fold_in(k_run, start), (args.episodes, n))
            state, ts, _ = advance_j(params, state, ts, keys)
            t_now = start
        rest = T - start  # steps left in the episode (the branches run L steps: one compilation)
        keys = jax.random.split(jax.random.fold_in(k_branch, start), (args.episodes, L))
        ret = {arm: np.asarray(f(params, state, ts, keys)) for arm, f in arms.items()}  # [N, rest]
        scored = max(0, C.SCORED_STEPS - start)
        for h in args.horizons + ["to_end"]:
            hh = min(rest, scored) if h == "to_end" else min(h, rest)
            d = ret["search"][:, :hh].sum(1) - ret["actor"][:, :hh].sum(1)
            rows.append({"start": start, "horizon": h, "steps": hh, "search": float(ret["search"][:, :hh].sum(1).mean()),
                         "actor": float(ret["actor"][:, :hh].sum(1).mean()), "diff": d.tolist()})
        print(f"start {start}: " + ", ".join(f"H={r['horizon']}: {np.mean(r['diff']):+.1f}" for r in rows[-len(args.horizons) - 1:]),
              flush=True)
    summary = {}
    for h in args.horizons + ["to_end"]:
        d = np.concatenate([r["diff"] for r in rows if r["horizon"] == h])
        summary[str(h)] = paired(d)
    report = {"checkpoint": args.checkpoint, "algo": info.get("algo"), "seed": args.seed, "episodes": args.episodes,
              "starts": args.starts, "horizons": args.horizons, "search_explore": args.search_explore,
              "search_set": list(args.search_set),
              "summary": summary, "rows": rows, "wall_seconds": time.time() - t0,
              "command": "python -m experiments.studies.search_advantage " + " ".join(sys.argv[1:] if argv is None else argv)}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1))
    for h, s in summary.items():
        print(f"horizon {h:>6}: search - actor = {s['mean']:+.1f} +- {s['se']:.1f} (95 % CI [{s['ci95'][0]:.1f}, "
              f"{s['ci95'][1]:.1f}], n = {s['n']})")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
