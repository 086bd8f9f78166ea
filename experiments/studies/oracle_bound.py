"""The oracle bound: how much could any look-ahead over the actor's own candidate actions gain?

    python -m experiments.studies.oracle_bound --checkpoint results/checkpoints/cpu_long_probe-seed0-u005100 \
        --episodes 4 --starts 100 250 400 --candidates 8 --rollouts 8 --seed 777 \
        --out results/oracle_bound/cpu_long_probe-seed0-u005100.json

The simulator's state is a pytree, so it can be copied. ``--episodes`` validation episodes are
played by the actor (sampling, the deployment mode) from ``--seed``. At each step of ``--starts``
the state is copied, and for every agent that is idle there (a decision point; a busy agent's
submission would be discarded) each of the actor's ``--candidates`` most likely actions is taken
once, the other agents acting as the actor does, and the actor plays on to the episode's end
(``--rollouts`` paired rollouts with common random numbers: the same environment and policy keys
for every candidate). The baseline is the actor's own choice (its sample, in the same rollouts).

An action picked as the best of several noisy estimates looks better than it is, so the rollouts
come in two independent sets: the best candidate of one set is scored on the other (and vice
versa, averaged). That gain, per decision, in points of the official score (the first 498
rewards), is the bound's estimate: what choosing this one decision by a perfect look-ahead over the
top candidates adds, the rest played by the actor. Mean, standard error and 95 % CI over the
decisions; also the in-sample best (optimistic) and how often the best is the actor's most likely
action. Reports the cost (env-steps, seconds). The evaluation seed 12345 is refused.

Whole episodes decided that way (``--play N``)::

    python -m experiments.studies.oracle_bound --checkpoint results/checkpoints/strong-seed0 --play 4 \
        --candidates 3 --rollouts 3 --horizon 15 --seed 777 --out results/oracle_bound/play-strong-seed0.json

``N`` episodes in which, at every step, every idle agent's action is chosen by the look-ahead: its
own sample and its ``--candidates`` most likely actions are each tried in ``--rollouts`` paired
rollouts (the other agents acting as the actor, then all of them for ``--horizon`` steps), scored
by their discounted return plus the critic's discounted value at the horizon (the checkpoint's
gamma and reward scale), and the best mean is taken. The same episodes (the same reset and step
keys) are also played by the actor alone; the report gives both scores and their paired
difference, with the cost. Each agent looks ahead assuming the others follow the actor.
``--candidates 0`` leaves only the actor's own sample, so both plays must agree exactly (a check).

Whole episodes of a reference policy improved by perfect rollouts (``--play N --base POLICY``)::

    python -m experiments.studies.oracle_bound --checkpoint results/checkpoints/strong-seed0 --play 8 \
        --base analyse_alerted_restore --candidates 2 --rollouts 2 --seed 777 \
        --out results/oracle_bound/play-base-analyse_alerted_restore.json

The classic rollout algorithm, with the true simulator as its model: ``N`` episodes of the
reference policy ``POLICY`` (``envs.cc4.policies``; the recipe's teacher, say) in which, from
``--from-step`` on, every idle agent's every decision is made by look-ahead: the base's own sample
and the actor's ``--candidates`` most likely actions are each tried in ``--rollouts`` paired
rollouts (common random numbers across candidates and agents), every agent then following
``POLICY`` **to the episode's end**, scored by the official score's remaining rewards, and the best
mean is taken (ties keep the base's own). The same episodes are played by ``POLICY`` alone (same
keys). With exact rollouts this can only gain on the base, so the paired gain says how much a
one-step search over these candidates could add on top of a policy at the recipe's level, with a
perfect model: no learned model, no critic at the leaves. ``--candidates 0`` replays the base's
episodes exactly (the pairing is the actor mode's loop, whose replay is tested). Before
``--from-step`` both plays are the base's (a cheaper study of the late episode). The look-ahead reads the true state: a bound for reports, never a defender.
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
    p.add_argument("--checkpoint", default=None, help="an actor-critic run folder (ACDZero, GCN/MLP PPO)")
    p.add_argument("--episodes", type=int, default=4)
    p.add_argument("--starts", type=int, nargs="+", default=[100, 250, 400])
    p.add_argument("--agents", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="whose decisions (0-4)")
    p.add_argument("--candidates", type=int, default=8, help="the actor's top-C actions tried at each decision")
    p.add_argument("--rollouts", type=int, default=8, help="paired rollouts per candidate in each of the two sets")
    p.add_argument("--play", type=int, default=0, metavar="N",
                   help="play N whole episodes deciding every step by look-ahead (instead of --episodes/--starts)")
    p.add_argument("--horizon", type=int, default=15, help="with --play: steps of each look-ahead rollout")
    p.add_argument("--base", default=None, metavar="POLICY",
                   help="with --play: a reference policy (envs.cc4.policies) plays the episodes and every rollout, "
                        "to the episode's end (--horizon unused)")
    p.add_argument("--from-step", type=int, default=0, help="with --base: the look-ahead decides from this step on")
    p.add_argument("--candidates-from", choices=["actor", "classes"], default="actor",
                   help="with --base: the candidates are the actor's top --candidates (actor), or one action of each "
                        "class (Analyse, Remove, Restore, DeployDecoy, Block, Allow) drawn uniformly among the agent's "
                        "valid ones at each decision (classes; no checkpoint needed)")
    p.add_argument("--episode-range", type=int, nargs=2, default=None, metavar=("FROM", "TO"),
                   help="with --play N: play only episodes FROM..TO-1 of the N (their keys as in the whole run), so "
                        "that a long study runs in parts; --merge combines the parts")
    p.add_argument("--merge", nargs="+", default=None, metavar="PART",
                   help="combine the reports of --episode-range parts of one --play study into --out (nothing is run)")
    p.add_argument("--seed", type=int, default=777)
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    if a.merge:
        return a  # nothing is run: the parts' own arguments were checked when they ran
    if a.episode_range is not None and not (a.play and 0 <= a.episode_range[0] < a.episode_range[1] <= a.play):
        p.error("--episode-range FROM TO needs --play N with 0 <= FROM < TO <= N")
    if a.seed == EVAL_SEED:
        p.error(f"--seed {EVAL_SEED} is the evaluation seed of the reported tables; use a validation seed")
    if a.episodes < 1 or a.rollouts < 1 or a.candidates < (0 if a.play else 1):
        p.error("--episodes, --candidates and --rollouts must be >= 1 (--candidates 0 only with --play)")
    if a.play < 0 or a.horizon < 1:
        p.error("--play must be >= 0 and --horizon >= 1")
    if not set(a.agents) <= set(range(5)):
        p.error("--agents must lie in 0..4")
    if a.base is not None:
        from acdzero_jax.envs.cc4.policies import POLICIES

        if not a.play:
            p.error("--base needs --play N (it improves whole episodes of the base policy)")
        if a.base not in POLICIES:
            p.error(f"--base {a.base!r} is not a reference policy; choose one of {sorted(POLICIES)}")
    if a.candidates_from == "classes" and a.base is None:
        p.error("--candidates-from classes goes with --play N --base POLICY")
    if a.checkpoint is None and a.candidates_from != "classes":
        p.error("--checkpoint is required (the actor), except with --base and --candidates-from classes")
    if not 0 <= a.from_step < 499 or (a.from_step and a.base is None):
        p.error("--from-step must lie in [0, 499), and goes with --base")
    a.starts = sorted(set(a.starts))
    if a.starts[0] < 0 or a.starts[-1] >= 497:
        p.error("--starts must lie in [0, 497)")
    return a


def cross_fit_gain(q: np.ndarray) -> tuple[float, float, int]:
    """``q[set, c]``: mean return of candidate c (0 = the actor's own choice) in two independent
    rollout sets. Returns (the cross-fitted gain of the best candidate over the actor's own choice,
    the in-sample gain of the best over both sets, the index of the candidate picked on both sets)."""
    gains = []
    for sel, ev in ((0, 1), (1, 0)):
        best = 1 + int(np.argmax(q[sel, 1:]))
        gains.append(q[ev, best] - q[ev, 0])
    both = q.mean(0)
    best = 1 + int(np.argmax(both[1:]))
    return float(np.mean(gains)), float(both[best] - both[0]), best


def merge_parts(paths: list[str], out: str, argv=None) -> int:
    """``--merge``: the parts' scores concatenated (in episode order) and summarised as one report."""
    from acdzero_jax.evaluation.stats import mean_ci

    parts = [json.loads(Path(p).read_text()) for p in paths]
    same = ("mode", "base", "seed", "candidates", "rollouts", "candidates_from", "from_step")
    # with the classes' candidates --candidates is unused (parts before 2026-12-24 08:00 recorded its default)
    compared = [k for k in same if not (k == "candidates" and parts[0].get("candidates_from") == "classes")]
    for p in parts[1:]:
        diff = [k for k in compared if p.get(k) != parts[0].get(k)]
        if diff:
            print(f"error: the parts differ in {diff}; merge the parts of one study only", file=sys.stderr)
            return 2
    parts.sort(key=lambda p: p["episode_range"][0])
    for prev, nxt in zip(parts, parts[1:]):
        if nxt["episode_range"][0] < prev["episode_range"][1]:
            print(f"error: episode ranges {prev['episode_range']} and {nxt['episode_range']} overlap; "
                  "each episode may come from one part only", file=sys.stderr)
            return 2
    key = "base_scores" if parts[0].get("mode") == "play_over_base" else "actor_scores"
    scores = np.concatenate([p["scores"] for p in parts])
    own = np.concatenate([p[key] for p in parts])
    decisions = sum(p["decisions"] for p in parts)
    report = {k: parts[0].get(k) for k in same + ("algo", "checkpoint", "candidate_classes")}
    if report["candidates_from"] == "classes":
        report["candidates"] = None
    report.update({"parts": paths, "episodes": len(scores), "lookahead": mean_ci(scores),
                   ("base_score" if key == "base_scores" else "actor"): mean_ci(own), "gain": mean_ci(scores - own),
                   "changed_frac": sum(p["changed_frac"] * p["decisions"] for p in parts) / max(decisions, 1),
                   "decisions": decisions, "scores": scores.tolist(), key: own.tolist(),
                   "cost": {"env_steps": sum(p["cost"]["env_steps"] for p in parts),
                            "seconds": sum(p["cost"]["seconds"] for p in parts)},
                   "command": "python -m experiments.studies.oracle_bound " + " ".join(sys.argv[1:] if argv is None else argv)})
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(out).write_text(json.dumps(report, indent=1))
    g = report["gain"]
    print(f"{len(scores)} episodes from {len(parts)} parts: gain {g['mean']:+.1f} +- {g['se']:.1f} "
          f"(95 % CI [{g['ci95'][0]:+.1f}, {g['ci95'][1]:+.1f}]); wrote {out}")
    return 0


def main(argv=None):
    args = parse_args(argv)
    if args.merge:
        return merge_parts(args.merge, args.out, argv)
    from acdzero_jax.runtime import enable_compilation_cache

    enable_compilation_cache()
    import jax
    import jax.numpy as jnp

    from acdzero_jax.checkpoint import CheckpointError
    from acdzero_jax.envs.cc4 import CC4Env
    from acdzero_jax.envs.cc4 import constants as C
    from acdzero_jax.envs.cc4 import obs_graph as G
    from acdzero_jax.envs.cc4.actions import SLEEP_INDEX
    from acdzero_jax.envs.cc4.rollout import play
    from acdzero_jax.evaluation.stats import mean_ci as summary
    from acdzero_jax.loading import load_agents

    if args.checkpoint is None:  # --base with --candidates-from classes: no actor involved
        return play_over_base(args, None, None, {}, argv)
    try:
        agents, params, info = load_agents(args.checkpoint)
    except (CheckpointError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.play and args.base:
        return play_over_base(args, agents, params, info, argv)
    if args.play:
        return play_by_lookahead(args, agents, params, info, argv)
    env = CC4Env()
    T = env.config.episode_length
    C_, M = args.candidates, args.rollouts
    to_flat = jnp.asarray(G.GRAPH_TO_FLAT)
    sleep = jnp.asarray(SLEEP_INDEX)

    def actor(p, obs, key):
        return agents.act(p, obs, key)

    def candidates(p, obs, agent):
        """The agent's top-C actions (flat indices) by the actor's probabilities, and those probabilities."""
        d = agents.decide(p, jax.tree.map(lambda x: x[None], obs), jax.random.key(0), search=False, train=True)
        w = d.search_policy[0, agent]
        top = jnp.argsort(-w)[:C_]
        flat = to_flat[agent, top]
        return jnp.where(flat >= 0, flat, sleep[agent]), w[top], top == jnp.argmax(w)

    def rollout(p, state, ts, agent, forced, keys):
        """Rewards of one rollout: the first step with the agent's action ``forced`` (-1: the actor's
        own), then the actor to the end (``len(keys)`` steps in all)."""
        k_act, k_env = jax.random.split(keys[0])
        actions, messages = actor(p, ts.observation, k_act)
        actions = jnp.where(forced >= 0, actions.at[agent].set(forced), actions)
        state, ts = env.step(state, actions, messages, k_env)
        _, _, rest = play(env, lambda o, k: actor(p, o, k), state, ts, keys[1:])
        return jnp.concatenate([ts.reward[None], rest])

    @jax.jit
    def decision_returns(p, state, ts, agent, keys):
        """[E, 2 sets, C + 1, M] scored returns from each episode's state (candidate 0: the actor's own)."""
        def per_episode(state, ts, keys):
            flat, prob, is_top = candidates(p, ts.observation, agent)
            forced = jnp.concatenate([jnp.array([-1], jnp.int32), flat.astype(jnp.int32)])
            per_rollout = jax.vmap(lambda f, k: rollout(p, state, ts, agent, f, k), in_axes=(None, 0))
            r = jax.vmap(lambda k_set: jax.vmap(lambda f: per_rollout(f, k_set))(forced))(keys)  # [2, C+1, M, L]
            scored = jnp.arange(r.shape[-1]) < C.SCORED_STEPS - ts.observation.t
            return (r * scored).sum(-1), flat, prob, ts.observation.busy[agent]
        return jax.vmap(per_episode)(state, ts, keys)

    @jax.jit
    def advance(p, state, ts, keys):
        return jax.vmap(lambda s, t, k: play(env, lambda o, kk: actor(p, o, kk), s, t, k))(state, ts, keys)

    k_reset, k_run, k_branch = jax.random.split(jax.random.key(args.seed), 3)
    state, ts = jax.vmap(env.reset)(jax.random.split(k_reset, args.episodes))
    t_now, rows, env_steps, t0 = 0, [], 0, time.time()
    for start in args.starts:
        if start > t_now:
            keys = jax.random.split(jax.random.fold_in(k_run, start), (args.episodes, start - t_now))
            state, ts, _ = advance(params, state, ts, keys)
            env_steps += args.episodes * (start - t_now)
            t_now = start
        L = T - args.starts[0]  # one branch length for every start (one compilation; the rest adds 0)
        for agent in args.agents:
            t1 = time.time()
            keys = jax.random.split(jax.random.fold_in(jax.random.fold_in(k_branch, start), agent),
                                    (args.episodes, 2, M, L))
            ret, flat, prob, busy = jax.device_get(decision_returns(params, state, ts, jnp.int32(agent), keys))
            env_steps += args.episodes * 2 * (C_ + 1) * M * (T - start)
            for e in range(args.episodes):
                if busy[e]:
                    continue
                q = ret[e].mean(-1)  # [2, C+1]
                gain, in_sample, best = cross_fit_gain(q)
                rows.append({"episode": e, "start": start, "agent": agent, "gain": gain, "in_sample_gain": in_sample,
                             "best": int(flat[e, best - 1]), "best_rank": best - 1, "actor_top": int(flat[e, 0]),
                             "candidates": flat[e].tolist(), "probs": prob[e].tolist(), "q": q.tolist()})
            done = [r for r in rows if r["start"] == start and r["agent"] == agent]
            print(f"start {start} agent {agent}: {len(done)} decisions, gain "
                  f"{np.mean([r['gain'] for r in done]) if done else float('nan'):+.1f} "
                  f"({time.time() - t1:.0f}s)", flush=True)
    seconds = time.time() - t0
    gains = [r["gain"] for r in rows]
    report = {
        "checkpoint": args.checkpoint, "algo": info.get("algo"), "seed": args.seed, "episodes": args.episodes,
        "starts": args.starts, "agents": args.agents, "candidates": C_, "rollouts": M,
        "gain": summary(gains) if len(gains) > 1 else None,
        "in_sample_gain": summary([r["in_sample_gain"] for r in rows]) if len(rows) > 1 else None,
        "best_is_actor_top": float(np.mean([r["best_rank"] == 0 for r in rows])) if rows else None,
        "by_start": {str(s): summary([r["gain"] for r in rows if r["start"] == s])
                     for s in args.starts if sum(r["start"] == s for r in rows) > 1},
        "by_agent": {str(g): summary([r["gain"] for r in rows if r["agent"] == g])
                     for g in args.agents if sum(r["agent"] == g for r in rows) > 1},
        "decisions": len(rows), "cost": {"env_steps": env_steps, "seconds": seconds,
                                         "env_steps_per_decision": env_steps / max(len(rows), 1),
                                         "seconds_per_decision": seconds / max(len(rows), 1)},
        "rows": rows,
        "command": "python -m experiments.studies.oracle_bound " + " ".join(sys.argv[1:] if argv is None else argv)}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1))
    if report["gain"]:
        g, s = report["gain"], report["in_sample_gain"]
        print(f"oracle gain per decision (cross-fitted): {g['mean']:+.2f} +- {g['se']:.2f} (95 % CI [{g['ci95'][0]:.2f}, "
              f"{g['ci95'][1]:.2f}], n = {g['n']}); in-sample {s['mean']:+.2f}; the best is the actor's top action in "
              f"{100 * report['best_is_actor_top']:.0f} % of decisions")
    print(f"cost: {env_steps:,} env-steps in {seconds:.0f}s; wrote {args.out}")
    return 0


CANDIDATE_CLASSES = ("Analyse", "Remove", "Restore", "DeployDecoy", "BlockTrafficZone", "AllowTrafficZone")


def rollout_to_end(env, base):
    """``to_end(state, ts, actions, messages, agent, forced, t, key)``: the scored return (the
    official score's rewards from step ``t`` on) of step ``t`` played with ``agent``'s action
    ``forced`` (the other agents' ``actions``), then ``base(obs, key) -> (actions, messages)`` for
    every agent to the episode's end: the true value of a candidate action, for one rollout key."""
    import jax
    import jax.numpy as jnp

    from acdzero_jax.envs.cc4 import constants as C

    T = env.config.episode_length

    def to_end(state, ts, actions, messages, agent, forced, t, key):
        k_first, k_rest = jax.random.split(key)
        state, ts = env.step(state, actions.at[agent].set(forced), messages, k_first)
        total = jnp.where(t < C.SCORED_STEPS, ts.reward, 0.0)

        def body(i, carry):
            state, ts, total, done = carry
            k_act, k_env = jax.random.split(jax.random.fold_in(k_rest, i))
            a, m = base(ts.observation, k_act)
            state, ts = env.step(state, a, m, k_env)
            total = total + jnp.where(done | (i >= C.SCORED_STEPS), 0.0, ts.reward)
            return state, ts, total, done | ts.last()

        return jax.lax.fori_loop(t + 1, T, body, (state, ts, total, ts.last()))[2]

    return to_end


def class_candidates(mask, actions, key):
    """int32[5, 1 + 6]: each agent's own action, then one action of each class of ``CANDIDATE_CLASSES``
    drawn uniformly among its valid ones (``mask``: bool[5, 242]); its own action where it has none."""
    import jax.numpy as jnp

    from acdzero_jax.envs.cc4 import actions as A
    from acdzero_jax.envs.cc4 import constants as C

    pick, has = A.one_of_each_verb(mask, [C.BLUE_VERB_NAMES.index(v) for v in CANDIDATE_CLASSES], key)
    drawn = jnp.where(has, pick.astype(actions.dtype), actions[:, None])
    return jnp.concatenate([actions[:, None], drawn], axis=1)


def _play(args, agents, params, argv, env, own, value, look_from: int, env_steps: int, keys: tuple[str, str],
          labels: tuple[str, str], report: dict) -> int:
    """Whole episodes in which, from step ``look_from`` on, every idle agent takes the candidate
    with the best mean ``value(p, state, ts, actions, messages, agent, candidate, t, key)`` over
    ``--rollouts`` keys shared by every agent and candidate (common random numbers; ties keep the
    first): its own action under ``own(p, obs, key) -> (actions, messages)``, then the actor's
    ``--candidates`` most likely actions. The same episodes (the same reset and step keys) are
    played by ``own`` alone; the report (``report`` plus both scores, their paired difference,
    the changed decisions and the cost) goes to ``--out``, its two scores under ``keys``."""
    import jax
    import jax.numpy as jnp

    from acdzero_jax.envs.cc4 import constants as C
    from acdzero_jax.envs.cc4 import obs_graph as G
    from acdzero_jax.envs.cc4.actions import SLEEP_INDEX
    from acdzero_jax.envs.cc4.rollout import play
    from acdzero_jax.evaluation.stats import mean_ci as summary

    T, N, C_, M = env.config.episode_length, args.play, args.candidates, args.rollouts
    to_flat, sleep = jnp.asarray(G.GRAPH_TO_FLAT), jnp.asarray(SLEEP_INDEX)

    def candidates(p, obs, actions, key):
        """int32[5, C + 1]: each agent's own action, then the actor's top C (flat indices), or with
        ``--candidates-from classes`` one valid action of each class drawn uniformly (``key``)."""
        if getattr(args, "candidates_from", "actor") == "classes":
            return class_candidates(obs.action_mask, actions, key)
        if not C_:
            return actions[:, None]
        d = agents.decide(p, jax.tree.map(lambda x: x[None], obs), jax.random.key(0), search=False, train=True)
        flat = jnp.take_along_axis(to_flat, jnp.argsort(-d.search_policy[0], axis=-1)[:, :C_], axis=1)
        return jnp.concatenate([actions[:, None], jnp.where(flat >= 0, flat, sleep[:, None]).astype(actions.dtype)], 1)

    @jax.jit
    def step(p, state, ts, key, t):
        """One real step of one episode: from ``look_from`` on every idle agent takes its best candidate."""
        # split(key, 3)'s first two keys are split(key)'s, which ``play`` uses: the plays of ``own``
        # alone see the same action and environment keys (the --candidates 0 tests check it)
        k_act, k_env, k_look = jax.random.split(key, 3)
        actions, messages = own(p, ts.observation, k_act)

        def look_ahead():
            # the class draws' own key (fold_in): the rollouts' keys stay those of earlier reports
            cands = candidates(p, ts.observation, actions, jax.random.fold_in(k_look, 1 << 20))
            rollout_keys = jax.random.split(k_look, M)
            q = jax.vmap(lambda g, cs: jax.vmap(lambda c: jax.vmap(
                lambda k: value(p, state, ts, actions, messages, g, c, t, k))(rollout_keys))(cs))(
                jnp.arange(C.N_BLUE), cands)
            return jnp.take_along_axis(cands, q.mean(-1).argmax(-1)[:, None], axis=1)[:, 0]

        # t is shared by the episodes, so before ``look_from`` no look-ahead runs at all
        best = jax.lax.cond(t >= look_from, look_ahead, lambda: actions)
        idle = ~ts.observation.busy & (t >= look_from)
        chosen = jnp.where(idle, best, actions)
        state, ts = env.step(state, chosen, messages, k_env)
        return state, ts, ts.reward, (idle & (chosen != actions)).sum(), idle.sum()

    k_reset, k_run = jax.random.split(jax.random.key(args.seed))
    resets, runs = jax.random.split(k_reset, N), jax.random.split(k_run, (N, T))
    lo, hi = args.episode_range or (0, N)  # a part of the N episodes (the same keys as in one run of all N)
    resets, runs, N = resets[lo:hi], runs[lo:hi], hi - lo
    t0 = time.time()
    state, ts = jax.vmap(env.reset)(resets)
    _, _, own_rewards = jax.jit(jax.vmap(lambda s, t, k: play(env, lambda o, kk: own(params, o, kk), s, t, k)))(
        state, ts, runs)
    own_rewards = np.asarray(own_rewards)
    vstep = jax.vmap(step, in_axes=(None, 0, 0, 0, None))
    rewards, changed, decisions = np.zeros((N, T), np.float32), 0, 0
    for t in range(T):
        state, ts, r, ch, dec = vstep(params, state, ts, runs[:, t], jnp.int32(t))
        rewards[:, t] = np.asarray(r)
        changed, decisions = changed + int(ch.sum()), decisions + int(dec.sum())
        if (t + 1) % 50 == 0:
            print(f"step {t + 1}/{T}: look-ahead {rewards[:, :t + 1].sum(1).mean():+.1f} so far, "
                  f"{labels[1]} {own_rewards[:, :t + 1].sum(1).mean():+.1f} ({time.time() - t0:.0f}s)", flush=True)
    seconds = time.time() - t0
    scores, own_scores = rewards[:, :C.SCORED_STEPS].sum(1), own_rewards[:, :C.SCORED_STEPS].sum(1)

    def stat(x):
        return summary(x) if N > 1 else {"mean": float(np.mean(x))}

    report = {
        **report, "checkpoint": args.checkpoint, "seed": args.seed, "episodes": N,
        "candidates": None if args.candidates_from == "classes" else C_, "rollouts": M,
        "episode_range": [lo, hi],
        "lookahead": stat(scores), keys[0]: stat(own_scores), "gain": stat(scores - own_scores),
        "changed_frac": changed / max(decisions, 1), "decisions": decisions,
        "scores": scores.tolist(), keys[1]: own_scores.tolist(),
        "cost": {"env_steps": int(env_steps), "seconds": seconds, "seconds_per_episode": seconds / N},
        "command": "python -m experiments.studies.oracle_bound " + " ".join(sys.argv[1:] if argv is None else argv)}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1))
    g = report["gain"]
    print(f"{labels[0]}: {report['lookahead']['mean']:+.1f} against {labels[1]}'s {report[keys[0]]['mean']:+.1f} "
          f"on the same {N} episodes: gain {g['mean']:+.1f}" + (f" +- {g['se']:.1f}" if "se" in g else "")
          + f"; {100 * report['changed_frac']:.0f} % of decisions changed")
    print(f"cost: {env_steps:,} env-steps in {seconds:.0f}s; wrote {args.out}")
    return 0


def play_by_lookahead(args, agents, params, info, argv) -> int:
    """``--play``: whole episodes with every idle agent's every decision made by look-ahead (the
    actor's rollouts of ``--horizon`` steps and the critic at the horizon), against the actor
    alone on the same episodes (same keys)."""
    import jax
    import jax.numpy as jnp

    from acdzero_jax.config import from_dict
    from acdzero_jax.envs.cc4 import CC4Env
    from acdzero_jax.envs.cc4 import constants as C
    from acdzero_jax.envs.cc4.rollout import play

    cfg = from_dict(info["config"]["train"])
    gamma, scale = cfg.gamma, cfg.reward_scale
    env = CC4Env()
    T, N, C_, M, H = env.config.episode_length, args.play, args.candidates, args.rollouts, args.horizon
    discount = gamma ** jnp.arange(H, dtype=jnp.float32)

    def actor(p, obs, key):
        return agents.act(p, obs, key)

    def branch(p, state, ts, actions, messages, agent, forced, t, key):
        """Discounted return of one look-ahead: this step with ``agent``'s action ``forced``, then
        the actor for ``H - 1`` steps, plus the critic's discounted value at the horizon."""
        del t
        k_env, k_rest = jax.random.split(key)
        scored = jnp.arange(H) < C.SCORED_STEPS - ts.observation.t  # the official score's steps only
        state, ts = env.step(state, actions.at[agent].set(forced), messages, k_env)
        state, ts2, rest = play(env, lambda o, k: actor(p, o, k), state, ts, jax.random.split(k_rest, H - 1))
        rewards = jnp.where(scored, jnp.concatenate([ts.reward[None], rest]), 0.0)
        critic = agents.decide(p, jax.tree.map(lambda x: x[None], ts2.observation), jax.random.key(0),
                               search=False, train=True).value[0, agent]
        return (rewards * discount).sum() + gamma ** H * jnp.where(ts2.last(), 0.0, critic / scale)

    if args.episode_range:
        N = args.episode_range[1] - args.episode_range[0]
    env_steps = N * T * (1 + C.N_BLUE * (C_ + 1) * M * H) + N * T
    return _play(args, agents, params, argv, env, actor, branch, 0, env_steps, ("actor", "actor_scores"),
                 ("look-ahead play", "the actor"),
                 {"algo": info.get("algo"), "mode": "play", "horizon": H, "gamma": gamma})


def play_over_base(args, agents, params, info, argv) -> int:
    """``--play N --base POLICY``: the reference policy's episodes, every idle agent's decision from
    ``--from-step`` on chosen by paired rollouts of the policy to the episode's end, against the
    policy alone on the same episodes (same keys)."""
    import jax
    import jax.numpy as jnp

    from acdzero_jax.envs.cc4 import CC4Env
    from acdzero_jax.envs.cc4 import constants as C
    from acdzero_jax.envs.cc4.policies import get_policy
    from acdzero_jax.envs.cc4.rollout import policy_from_reference

    env = CC4Env()
    base = policy_from_reference(get_policy(args.base))
    T, N, C_, M, S = env.config.episode_length, args.play, args.candidates, args.rollouts, args.from_step
    rollout = rollout_to_end(env, base)

    def to_end(p, state, ts, actions, messages, agent, forced, t, key):
        del p
        return rollout(state, ts, actions, messages, agent, forced, t, key)

    n_cands = 1 + (len(CANDIDATE_CLASSES) if args.candidates_from == "classes" else C_)
    if args.episode_range:
        N = args.episode_range[1] - args.episode_range[0]
    env_steps = 2 * N * T + sum(N * C.N_BLUE * n_cands * M * (T - t) for t in range(S, T))
    return _play(args, agents, params, argv, env, lambda p, obs, key: base(obs, key), to_end, S, env_steps,
                 ("base_score", "base_scores"), (f"{args.base} improved by rollouts to the end", args.base),
                 {"algo": info.get("algo"), "mode": "play_over_base", "base": args.base, "from_step": S,
                  "candidates_from": args.candidates_from,
                  "candidate_classes": list(CANDIDATE_CLASSES) if args.candidates_from == "classes" else None})

if __name__ == "__main__":
    sys.exit(main())
