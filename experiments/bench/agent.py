"""jit benchmarks of the agent: graph encoder, search, actor latency, train step, end-to-end training.

    python -m experiments.bench.agent [--parts encoder search actor train interleaved] [--quick] [--out FILE]

Every configuration runs in its own fresh process with the persistent compilation cache off, so
its compile time (first call minus the steady-state median) and peak resident memory are its
own; steady-state times are the median of repeated calls after the warm-up call, each blocked
on with ``block_until_ready``. Parts:

* ``encoder``  -- representation ``h`` + prediction ``f`` forward over a batch of one agent's
  observations (decisions/s), per representation (hierarchical GNN, plain GCN, flat MLP);
* ``search``   -- one 16-simulation search for every agent of a batch of environments
  (5 agents x batch, observations prebuilt), ``mctx.muzero_policy`` vs ``gumbel_muzero_policy``:
  agent-decisions/s;
* ``actor``    -- deployment latency at batch 1: one agent's distilled actor from its graph, and
  ``ACDZeroAgents.act`` for a whole environment (graph building for 5 agents included);
* ``train``    -- the ``cpu`` preset's collection (rollout + targets) and optimisation (the fused
  PPO + distillation + value optax steps under ``vmap`` over agents), per algorithm; an update is
  exactly the two, so end-to-end env-steps/s = env-steps per update / (collect + optimise);
* ``interleaved`` -- whole updates of several ``--set`` variants of a preset in one process,
  alternating (this shared VM's speed drifts within minutes; alternating keeps a comparison
  fair): the exact capacities of ``cpu`` against its full computation, and what the search costs
  the ``strong`` recipe (without it, and with 4 simulations instead of 16).
"""
from __future__ import annotations

import argparse
import json
import sys

from experiments.bench.common import machine_info, peak_rss_mb, print_table, run_isolated, time_fn, write_json

DEFAULTS = {
    "encoder": [{"representation": r, "batch": b} for r in ("gnn", "gcn", "mlp") for b in (1, 80, 512)],
    "search": [{"policy": p, "batch": b} for p in ("muzero", "gumbel") for b in (1, 16, 80)]
    + [{"policy": "gumbel", "batch": b, "candidates": 24} for b in (1, 16, 80)]
    + [{"policy": "gumbel", "batch": b, "candidates": 24, "batched_root_expansion": False} for b in (16, 80)],
    "actor": [{"what": "agent"}, {"what": "env"}],
    "train": [{"algo": "acdzero", "preset": "cpu", "set": ["search.num_candidates=0"]},  # full search tree
              {"algo": "acdzero", "preset": "cpu", "set": ["capacity.search=1", "capacity.update=1"]},  # no capacities
              {"algo": "acdzero", "preset": "cpu"},
              {"algo": "acdzero", "preset": "cpu", "set": ["search.batched_root_expansion=false"]},
              {"algo": "acdzero", "preset": "cpu", "set": ["capacity.search_overflow=defer", "capacity.update_overflow=drop"]},
              {"algo": "acdzero", "preset": "cpu-fast"},
              {"algo": "acdzero", "preset": "cpu", "search": "muzero"}, {"algo": "gcn_ppo"}, {"algo": "ppo_flat"}],
    # the exact capacities of the cpu preset against its full computation, and against mctx.search
    # for every search (no batched root expansion), in one process
    "interleaved": [{"variants": [[], ["capacity.search=1", "capacity.update=1"],
                                  ["search.batched_root_expansion=false"]]},
                    # what the search costs the recipe: without it, and with a quarter of its simulations
                    {"variants": [[], ["ablate=no_mcts"], ["search.num_simulations=4"]], "preset": "cpu-long-teacher"}],
}
QUICK = {  # ``--quick`` (what ``make bench`` runs): the headline configurations only
    "encoder": [{"representation": "gnn", "batch": 1}, {"representation": "gnn", "batch": 512}],
    "search": [{"policy": p, "batch": 16} for p in ("muzero", "gumbel")] + [{"policy": "gumbel", "batch": 16, "candidates": 24}],
    "actor": [{"what": "agent"}],
    "train": [{"algo": "acdzero", "preset": "cpu"}, {"algo": "acdzero", "preset": "cpu-fast"}],
    "interleaved": [],
}
TARGETS = {"search_decisions_per_s": 2000, "train_env_steps_per_s": 1000, "actor_ms": 1.0}


def _setup(net_preset="cpu", representation="gnn"):
    import dataclasses

    import jax

    from acdzero_jax.agent.networks import NETWORK_PRESETS, make_networks

    cfg = dataclasses.replace(NETWORK_PRESETS[net_preset], representation=representation)
    nets = make_networks(cfg)
    params = jax.vmap(nets.init)(jax.random.split(jax.random.key(0), 5))
    return nets, params


def _views(batch: int, kind: str):
    """Per-agent observations ``[5, batch, ...]`` and valid masks ``[5, batch, A]`` of real states."""
    import jax

    from acdzero_jax.envs.cc4 import CC4Env, obs_graph as G
    from acdzero_jax.envs.cc4.wrappers import VecCC4
    from acdzero_jax.agent.networks import agent_observations

    _, ts = jax.jit(VecCC4(CC4Env(), batch).reset)(jax.random.key(1))
    views = jax.vmap(lambda o: agent_observations(o, kind))(ts.observation)
    valid = jax.vmap(G.graph_action_mask)(ts.observation)
    swap = lambda x: x.swapaxes(0, 1)  # noqa: E731
    return jax.tree.map(swap, views), swap(valid), ts.observation


def encoder(representation: str, batch: int):
    import jax

    nets, params = _setup(representation=representation)
    views, _, _ = _views(batch, nets.observation)
    p0, v0 = jax.tree.map(lambda x: x[0], params), jax.tree.map(lambda x: x[0], views)

    @jax.jit
    def forward(p, v):
        root = jax.vmap(nets.represent, in_axes=(None, 0))(p, v)
        return jax.vmap(nets.predict, in_axes=(None, 0, 0))(p, root.latent, root.keys)

    first, med, _ = time_fn(forward, p0, v0, repeats=20)
    return {"representation": representation, "batch": batch, "compile_s": first - med, "median_call_s": med,
            "decisions_per_s": batch / med, "us_per_decision": 1e6 * med / batch}


def search(policy: str, batch: int, candidates: int = 0, batched_root_expansion: bool = True):
    import dataclasses

    import jax

    from acdzero_jax.agent.agents import search_agents
    from acdzero_jax.agent.search import SearchConfig, make_search

    nets, params = _setup()
    views, valid, _ = _views(batch, "graph")
    run = make_search(nets, dataclasses.replace(SearchConfig(), policy=policy, num_candidates=candidates,
                                                batched_root_expansion=batched_root_expansion))
    keys = jax.random.split(jax.random.key(2), 5)

    @jax.jit
    def all_agents(params, views, valid, keys):  # as in training: compact graphs for agents 0..3
        out = search_agents(nets, run, params, views, valid, keys, True)
        return out.action, out.action_weights

    first, med, _ = time_fn(all_agents, params, views, valid, keys, repeats=10)
    _, weights = all_agents(params, views, valid, keys)
    support = float((weights > 0).sum(-1).mean())  # root actions the search policy gives weight to
    label = policy + (f" ({candidates} candidates)" if candidates else "")
    if candidates and not batched_root_expansion:
        label += ", mctx.search only"
    return {"policy": label, "batch": batch, "agents": 5,
            "simulations": 16, "compile_s": first - med,
            "median_call_s": med, "decisions_per_s": 5 * batch / med, "policy_support": support}


def actor(what: str):
    import jax

    from acdzero_jax.agent.agents import ACDZeroAgents
    from acdzero_jax.agent.search import actor_policy

    nets, params = _setup()
    if what == "agent":
        views, valid, _ = _views(1, "graph")
        p0, v0, m0 = (jax.tree.map(lambda x: x[0], t) for t in (params, views, valid))
        act = jax.jit(lambda p, o, v, k: actor_policy(nets)(p, o, v, k, greedy=False)[0])
        first, med, _ = time_fn(act, p0, v0, m0, jax.random.key(3), repeats=200)
        return {"what": "one agent's decision from its graph (batch 1)", "compile_s": first - med,
                "median_call_s": med, "ms_per_decision": 1e3 * med}
    _, _, obs = _views(1, "graph")
    obs = jax.tree.map(lambda x: x[0], obs)
    act = jax.jit(ACDZeroAgents(nets).act)
    first, med, _ = time_fn(act, params, obs, jax.random.key(3), repeats=200)
    return {"what": "ACDZeroAgents.act: 5 agents of one env, graphs built (batch 1)", "compile_s": first - med,
            "median_call_s": med, "ms_per_decision": 1e3 * med / 5}


def train(algo: str, search: str | None = None, preset: str = "cpu", set: list[str] = ()):  # noqa: A002
    import dataclasses

    import jax

    from acdzero_jax.config import TRAIN_PRESETS, apply_overrides
    from acdzero_jax.training.ppo import make_train

    cfg = apply_overrides(dataclasses.replace(TRAIN_PRESETS[preset], algo=algo), list(set))
    if search:
        cfg = dataclasses.replace(cfg, search=dataclasses.replace(cfg.search, policy=search, num_candidates=0))
    tr = make_train(cfg)
    runner = jax.jit(tr.init)(jax.random.key(0))
    collect, optimise = jax.jit(tr.collect), jax.jit(tr.optimise)
    c_first, c_med, _ = time_fn(lambda r: collect(r)[1], runner, repeats=3)
    _, batch, stats = collect(runner)
    o_first, o_med, _ = time_fn(optimise, runner.params, runner.opt_state, batch, jax.random.key(4), repeats=3)
    info = optimise(runner.params, runner.opt_state, batch, jax.random.key(4))[2]
    # ``update`` is exactly ``collect`` then ``optimise``; timing the two jitted halves (one compile
    # each) gives its breakdown without compiling it a third time
    steps = cfg.steps_per_update
    uses_search = cfg.resolved().uses_search
    label = " ".join([preset] + list(set))
    return {"algo": algo, "config": label, "search": cfg.search.policy if uses_search else "-",
            "env_steps_per_update": steps, "collect_s": c_med, "optimise_s": o_med, "update_s": c_med + o_med,
            "compile_s": (c_first - c_med) + (o_first - o_med), "env_steps_per_s": steps / (c_med + o_med),
            "deferred_frac": float(stats["deferred_frac"]), "decision_frac": float(stats["decision_frac"]),
            "search_full_frac": float(stats.get("search_full_frac", 0.0)),
            "update_full_frac": float(info.get("update_full_frac", 0.0))}


def interleaved(variants: list, preset: str = "cpu", updates: int = 12):
    """Update time of several ``--set`` variants of a preset in one process, alternating their
    successive updates (after each one's compiling first update), so that a drift of the
    machine's speed hits all of them alike. One row per variant."""
    import statistics
    import time

    import jax

    from acdzero_jax.config import TRAIN_PRESETS, apply_overrides
    from acdzero_jax.training.ppo import make_train

    state = []
    for sets in variants:
        cfg = apply_overrides(TRAIN_PRESETS[preset], list(sets))
        tr = make_train(cfg)
        update = jax.jit(tr.update)
        runner = jax.jit(tr.init)(jax.random.key(0))
        t0 = time.perf_counter()
        runner, m = update(runner)
        jax.block_until_ready(m)
        state.append([update, runner, time.perf_counter() - t0, [], cfg.steps_per_update])
    for _ in range(updates):
        for s in state:
            t0 = time.perf_counter()
            s[1], m = s[0](s[1])
            jax.block_until_ready(m)
            s[3].append(time.perf_counter() - t0)
    return [{"config": " ".join([preset] + list(sets)), "first_update_s": s[2], "median_update_s": statistics.median(s[3]),
             "env_steps_per_s": s[4] / statistics.median(s[3]), "updates_s": s[3]} for sets, s in zip(variants, state)]


PARTS = {"encoder": encoder, "search": search, "actor": actor, "train": train, "interleaved": interleaved}
COLUMNS = {
    "encoder": [("representation", "net", ""), ("batch", "batch", "d"), ("decisions_per_s", "decisions/s", ".0f"),
                ("us_per_decision", "us/decision", ".1f"), ("compile_s", "compile s", ".1f"),
                ("peak_rss_mb", "peak MB", ".0f")],
    "search": [("policy", "policy", ""), ("batch", "envs", "d"), ("decisions_per_s", "agent-decisions/s", ".0f"),
               ("median_call_s", "call s", ".4f"), ("policy_support", "actions w>0", ".1f"),
               ("compile_s", "compile s", ".1f"), ("peak_rss_mb", "peak MB", ".0f")],
    "actor": [("what", "what", ""), ("ms_per_decision", "ms/decision", ".3f"), ("compile_s", "compile s", ".1f"),
              ("peak_rss_mb", "peak MB", ".0f")],
    "train": [("algo", "algo", ""), ("config", "config", ""), ("search", "search", ""),
              ("collect_s", "collect s", ".2f"),
              ("optimise_s", "optimise s", ".2f"), ("update_s", "update s", ".2f"),
              ("env_steps_per_s", "env-steps/s", ".0f"), ("deferred_frac", "deferred", ".3f"),
              ("search_full_frac", "full search", ".2f"), ("update_full_frac", "full update", ".2f"),
              ("compile_s", "compile s", ".1f"), ("peak_rss_mb", "peak MB", ".0f")],
    "interleaved": [("config", "config", ""), ("median_update_s", "update s", ".3f"),
                    ("env_steps_per_s", "env-steps/s", ".0f"), ("first_update_s", "first update s", ".1f")],
}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--parts", nargs="+", default=list(PARTS), choices=list(PARTS))
    p.add_argument("--quick", action="store_true", help="a reduced set of configurations (make bench)")
    p.add_argument("--out", default=None)
    p.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--spec", default=None, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.one:
        part, kwargs = json.loads(a.spec)
        if part == "train":
            kwargs.setdefault("search", None)
        row = PARTS[part](**kwargs)
        if isinstance(row, list):  # interleaved: one row per variant, one process
            print(json.dumps(row))
            return
        row["peak_rss_mb"] = peak_rss_mb()
        print(json.dumps(row))
        return
    results = {}
    for part in a.parts:
        rows = []
        specs = (QUICK if a.quick else DEFAULTS)[part]
        if not specs:
            continue
        for spec in specs:
            out = run_isolated("experiments.bench.agent", ["--spec", json.dumps([part, spec])])
            rows += out if isinstance(out, list) else [out]
            print(f"  {part} {spec}: done", flush=True)
        results[part] = rows
        print(f"\n[{part}]")
        print_table(rows, COLUMNS[part])
        print(flush=True)
    summary = {}
    if "search" in results:
        summary["best_search_decisions_per_s"] = {
            pol: max(r["decisions_per_s"] for r in results["search"] if r["policy"] == pol)
            for pol in sorted({r["policy"] for r in results["search"]})}
    if "train" in results:
        summary["train_env_steps_per_s"] = {f"{r['algo']}/{r['search']}/{r['config']}": r["env_steps_per_s"]
                                            for r in results["train"]}
    if "actor" in results:
        summary["actor_ms_per_decision"] = results["actor"][0]["ms_per_decision"]
    print("summary:", json.dumps(summary, indent=1), "\ntargets:", json.dumps(TARGETS))
    write_json(a.out, {"results": results, "summary": summary, "targets": TARGETS, "machine": machine_info(),
                       "command": "python -m experiments.bench.agent " + " ".join(sys.argv[1:])})


if __name__ == "__main__":
    main()
