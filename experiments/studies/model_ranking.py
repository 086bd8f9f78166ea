"""Does a learned model rank actions as the truth does? Its one-step values against rollouts of the simulator.

    python -m experiments.studies.model_ranking --checkpoints results/checkpoints/strong-seed0 \
        results/offline_model/strong-offline-s0 --base alert_triage --episodes 16 --starts 100 250 400 \
        --rollouts 4 --seed 777 --out results/model_ranking/alert_triage.json

``--episodes`` episodes of the reference policy ``--base`` are played from ``--seed`` (sending the
deployed agents' summary messages, which the base does not read); at each step of ``--starts`` the
simulator's state is copied and, for every idle agent, the candidates are its base action and one
valid action of each class (Analyse, Remove, Restore, DeployDecoy, BlockTrafficZone,
AllowTrafficZone; the oracle bound's ``class_candidates``). **The truth**: each candidate's mean
scored return to the episode's end, the other agents acting as the base at that step and every
agent following the base afterwards (``oracle_bound.rollout_to_end``), over ``--rollouts`` paired
rollouts (common random numbers across candidates) in each of two independent sets. **A model**:
each checkpoint's one-step value ``R(s, a) + gamma^duration(a) V(g(s, a))`` from the agent's own
graph observation (``search.one_step_values``: how its search scores a root child).

Per decision with at least two distinct candidates: Spearman's rank correlation between the
model's values and the truth (the mean of both sets), whether the model's best candidate is the
truth's best (top-1), and what acting on the model's choice would gain over the base's action in
true value. The truth's own noise bounds what any model can reach: the same statistics between the
two rollout sets (the split-half ceiling; top-1 by chance: the share of candidates tied at the truth's best). Means with
95 % CIs over episodes (decisions within an episode are not independent). Reports the cost. The
evaluation seed 12345 is refused.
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
    p.add_argument("--checkpoints", nargs="+", required=True, help="ACDZero run folders (graph networks) to rank with")
    p.add_argument("--base", default="alert_triage", help="the reference policy that plays and rolls out")
    p.add_argument("--episodes", type=int, default=16)
    p.add_argument("--starts", type=int, nargs="+", default=[100, 250, 400])
    p.add_argument("--rollouts", type=int, default=4, help="paired rollouts per candidate in each of the two sets")
    p.add_argument("--seed", type=int, default=777)
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    from acdzero_jax.envs.cc4.policies import POLICIES

    if a.seed == EVAL_SEED:
        p.error(f"--seed {EVAL_SEED} is the evaluation seed of the reported tables; use a validation seed")
    if a.base not in POLICIES:
        p.error(f"--base {a.base!r} is not a reference policy; choose one of {sorted(POLICIES)}")
    if a.episodes < 2 or a.rollouts < 1:
        p.error("--episodes must be >= 2 and --rollouts >= 1")
    a.starts = sorted(set(a.starts))
    if a.starts[0] < 0 or a.starts[-1] >= 497:
        p.error("--starts must lie in [0, 497)")
    return a


def rank_stats(model: np.ndarray, truth: np.ndarray, own: int = 0) -> dict | None:
    """Statistics of one decision's distinct candidates: ``model`` and ``truth`` f[n] (n >= 2);
    candidate ``own`` is the base's action. None when the truth or the model is constant (no ranking)."""
    from scipy.stats import spearmanr

    if len(model) < 2 or np.ptp(truth) == 0 or np.ptp(model) == 0:
        return None
    best_m = int(np.argmax(model))
    return {"spearman": float(spearmanr(model, truth)[0]), "top1": float(truth[best_m] == truth.max()),
            "gain": float(truth[best_m] - truth[own]), "n": len(model)}


def summarise(rows: list[dict], key: str) -> dict:
    """Mean of ``row[key]`` per episode, then the mean and 95 % CI over episodes."""
    from acdzero_jax.evaluation.stats import mean_ci

    per_ep = {}
    for r in rows:
        if r.get(key) is not None:
            per_ep.setdefault(r["episode"], []).append(r[key])
    means = [float(np.mean(v)) for v in per_ep.values()]
    out = mean_ci(means) if len(means) > 1 else {"mean": float(np.mean(means)) if means else float("nan")}
    out["decisions"] = sum(len(v) for v in per_ep.values())
    return out


def main(argv=None):
    args = parse_args(argv)
    from acdzero_jax.runtime import enable_compilation_cache

    enable_compilation_cache()
    import jax
    import jax.numpy as jnp

    from acdzero_jax.agent.agents import summary_messages
    from acdzero_jax.agent.search import one_step_values
    from acdzero_jax.checkpoint import CheckpointError
    from acdzero_jax.envs.cc4 import CC4Env
    from acdzero_jax.envs.cc4 import constants as C
    from acdzero_jax.envs.cc4 import obs_graph as G
    from acdzero_jax.envs.cc4.policies import get_policy
    from acdzero_jax.envs.cc4.rollout import play
    from acdzero_jax.loading import load_agents
    from experiments.studies.oracle_bound import CANDIDATE_CLASSES, class_candidates, rollout_to_end

    models = []
    for run in args.checkpoints:
        try:
            agents, params, info = load_agents(run)
        except (CheckpointError, ValueError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        if agents.networks.observation != "graph":
            print(f"error: {run}: not a graph-network checkpoint (its model reads the graph)", file=sys.stderr)
            return 2
        models.append((run, agents, params))

    env = CC4Env()
    T, E, M = env.config.episode_length, args.episodes, args.rollouts
    policy = get_policy(args.base)

    def base(obs, key):
        return policy(obs, obs.action_mask, key), summary_messages(obs)

    to_end = rollout_to_end(env, base)
    to_graph = jnp.asarray(G.FLAT_TO_GRAPH)

    @jax.jit
    def truth(state, ts, agent, t, key):
        """[E, 2, 7] true values of each episode's candidates (and the candidates, int32[E, 7], and busy)."""
        def one(state, ts, key):
            k_act, k_cand, k_roll = jax.random.split(key, 3)
            actions, messages = base(ts.observation, k_act)
            cands = class_candidates(ts.observation.action_mask, actions, k_cand)[agent]  # [7]
            keys = jax.random.split(k_roll, (2, M))
            q = jax.vmap(lambda ks: jax.vmap(lambda c: jax.vmap(
                lambda k: to_end(state, ts, actions, messages, agent, c, t, k))(ks).mean())(cands))(keys)
            return q, cands, ts.observation.busy[agent]
        return jax.vmap(one)(state, ts, jax.random.split(key, E))

    def model_values(agents, params):
        nets, gamma = agents.networks, agents.search_cfg.gamma

        @jax.jit
        def values(params, obs, agent, cands):  # obs [E], cands int32[E, 7] flat -> f32[E, 7]
            p = jax.tree.map(lambda x: x[agent], params)
            views = jax.vmap(lambda o: G.agent_graph(o, agent, nets.obs_version))(obs)
            g = to_graph[agent][cands]
            return one_step_values(nets, gamma, p, views, jnp.where(g >= 0, g, G.SLEEP_ACTION))
        return values

    valuers = [model_values(a, p) for _, a, p in models]
    advance = jax.jit(jax.vmap(lambda s, t, k: play(env, base, s, t, k)))
    k_reset, k_run, k_branch = jax.random.split(jax.random.key(args.seed), 3)
    state, ts = jax.vmap(env.reset)(jax.random.split(k_reset, E))
    t_now, rows, env_steps, t0 = 0, [], 0, time.time()
    for start in args.starts:
        if start > t_now:
            keys = jax.random.split(jax.random.fold_in(k_run, start), (E, start - t_now))
            state, ts, _ = advance(state, ts, keys)
            env_steps += E * (start - t_now)
            t_now = start
        for agent in range(C.N_BLUE):
            t1 = time.time()
            key = jax.random.fold_in(jax.random.fold_in(k_branch, start), agent)
            q, cands, busy = jax.device_get(truth(state, ts, jnp.int32(agent), jnp.int32(start), key))
            env_steps += E * 2 * cands.shape[1] * M * (T - start)
            mq = [np.asarray(v(p, ts.observation, agent, jnp.asarray(cands))) for v, (_, _, p) in zip(valuers, models)]
            for e in range(E):
                if busy[e]:
                    continue
                _, first = np.unique(cands[e], return_index=True)
                keep = np.sort(first)  # distinct candidates, the base's own first
                if len(keep) < 2:
                    continue
                t_mean = q[e].mean(0)[keep]
                row = {"episode": e, "start": start, "agent": agent, "candidates": cands[e][keep].tolist(),
                       "truth": q[e][:, keep].tolist(),
                       # top-1 by chance: the share of candidates tied at the truth's best
                       "chance_top1": float(np.mean(t_mean == t_mean.max())) if np.ptp(t_mean) else None,
                       "split_half": rank_stats(q[e, 0, keep], q[e, 1, keep])}
                # the oracle's own pick, cross-fitted: chosen on one set, scored on the other
                row["oracle_gain"] = float(np.mean([q[e, 1 - s_, keep][np.argmax(q[e, s_, keep])] - q[e, 1 - s_, keep][0]
                                                    for s_ in (0, 1)]))
                for (run, _, _), v in zip(models, mq):
                    row[run] = {"values": v[e][keep].tolist(), **(rank_stats(v[e][keep], t_mean) or {})}
                rows.append(row)
            print(f"start {start} agent {agent}: {sum(r['start'] == start and r['agent'] == agent for r in rows)} "
                  f"decisions ({time.time() - t1:.0f}s)", flush=True)
    seconds = time.time() - t0

    def pick(name, key):  # [{episode, key}] of each row's statistics ``name`` (None where it had none)
        return [{"episode": r["episode"], key: (r[name] or {}).get(key)} for r in rows]

    report = {"base": args.base, "seed": args.seed, "episodes": E, "starts": args.starts, "rollouts": M,
              "candidate_classes": list(CANDIDATE_CLASSES), "decisions": len(rows),
              "truth_split_half": {k: summarise(pick("split_half", k), k) for k in ("spearman", "top1")},
              "chance_top1": summarise(rows, "chance_top1"), "oracle_gain": summarise(rows, "oracle_gain"),
              "models": {run: {k: summarise(pick(run, k), k) for k in ("spearman", "top1", "gain")}
                         for run, _, _ in models},
              "cost": {"env_steps": int(env_steps), "seconds": seconds}, "rows": rows,
              "command": "python -m experiments.studies.model_ranking " + " ".join(sys.argv[1:] if argv is None else argv)}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1))

    def fmt(s):
        return f"{s['mean']:+.3f}" + (f" [{s['ci95'][0]:+.3f}, {s['ci95'][1]:+.3f}]" if "ci95" in s else "")

    sh = report["truth_split_half"]
    print(f"{len(rows)} decisions; truth's split-half: spearman {fmt(sh['spearman'])}, top-1 {fmt(sh['top1'])} "
          f"(chance {report['chance_top1']['mean']:.3f}); oracle gain {fmt(report['oracle_gain'])}")
    for run, s in report["models"].items():
        print(f"{run}: spearman {fmt(s['spearman'])}, top-1 {fmt(s['top1'])}, gain of its pick {fmt(s['gain'])}")
    print(f"cost: {env_steps:,} env-steps in {seconds:.0f}s; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
