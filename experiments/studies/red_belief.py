"""Does the defender know where red is? Its red-presence belief, and every defender's detection, against the truth.

    python -m experiments.studies.red_belief --checkpoint results/checkpoints/strong-seed0 --policy alert_triage --episodes 100 --seed 12345 --out results/red_belief/strong_12345.json
    python -m experiments.studies.red_belief --policy alert_triage --policy tuned_triage --episodes 20 --out /tmp/belief.json

Each defender plays ``--episodes`` episodes of ``--seed`` on the simulator (its own play: the states
are its own decision points). The truth -- which hosts hold a red session at the observation's step
(``StepInfo``; the metrics' path, never the defender's) -- is recorded beside what it did and, for a
learned actor, what it believed. Two readings, over every agent's existing hosts at its decision
points:

* **belief** (learned actors with a red-presence head, ``AuxConfig.red_probe_coef``): the head's
  ``sigmoid`` against the truth -- ROC AUC (all agents, and per agent), the Brier score and the
  calibration (10 equal-width bins: mean belief, fraction holding red, count; ECE);
* **implicit detection** (every defender: "a host it acts on"), **recall within k steps**: of red's arrivals on a defended host (no red at the step before, red
  now; arrivals later than ``T - k`` are left out), the fraction the host's agent Removed or
  Restored within ``k`` steps (``acted``), Analysed within ``k`` steps (``analysed``), and for
  actors with a head believed (> 0.5 at one of its decisions; ``believed``), for each ``--k``; and
  the precision of its Removes and Restores (the host held red when it acted).

Writes ``--out`` (JSON) and a Markdown table beside it (``.md``).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

DEFAULT_K = (1, 5, 10, 25, 50)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", action="append", default=[], help="a trained run (repeatable)")
    p.add_argument("--policy", action="append", default=[], help="a reference policy (repeatable)")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=12345)
    p.add_argument("--batch", type=int, default=25, help="episodes played in parallel")
    p.add_argument("--k", default=",".join(map(str, DEFAULT_K)), help="comma-separated windows (steps)")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    if not a.checkpoint and not a.policy:
        p.error("give at least one --checkpoint or --policy")
    if a.episodes < 1 or a.batch < 1:
        p.error("--episodes and --batch must be >= 1")
    try:
        a.k = tuple(int(x) for x in a.k.split(","))
    except ValueError:
        p.error(f"--k: expected comma-separated integers, got {a.k!r}")
    if any(k < 0 for k in a.k):
        p.error("--k: windows must be >= 0")
    for c in a.checkpoint:
        if not Path(c).is_dir():
            p.error(f"--checkpoint {c}: no such run folder")
    return a


def defender(checkpoint: str | None = None, policy: str | None = None):
    """``(name, step(obs, key) -> (actions, messages, belief f32[5, 48] | None))``."""
    import jax
    import jax.numpy as jnp

    from acdzero_jax.agent.agents import map_agents
    from acdzero_jax.envs.cc4.policies import get_policy
    from acdzero_jax.envs.cc4.rollout import policy_from_reference

    if policy is not None:
        act = policy_from_reference(get_policy(policy))
        return policy, lambda obs, key: (*act(obs, key), None)

    from acdzero_jax.loading import load_agents

    agents, params, _ = load_agents(checkpoint)
    nets = agents.networks
    if nets.host_head is None:  # no belief to read: what it does is still read
        return str(checkpoint), lambda obs, key: (*agents.act(params, obs, key), None)

    def step(obs, key):
        actions, messages = agents.act(params, obs, key)
        views, _, _ = agents.views(jax.tree.map(lambda x: x[None], obs))  # [1, 5, ...]

        def one(p, v):
            root = jax.vmap(nets.represent, in_axes=(None, 0))(p, v)
            return jax.nn.sigmoid(jax.vmap(nets.host_head, in_axes=(None, 0, 0))(p, root.keys, root.latent))

        belief = map_agents(nets, one, params, jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), views))  # [5, 1, 48]
        return actions, messages, belief[:, 0]
    return str(checkpoint), step


def play(step, episodes: int, seed: int, batch: int, log=print) -> dict:
    """numpy arrays ``[N, T, ...]``: truth (red any, per host), exists, decision, action, belief."""
    import jax
    import jax.numpy as jnp

    from acdzero_jax.envs.cc4 import CC4Env
    from acdzero_jax.envs.cc4.rollout import in_chunks

    env = CC4Env()
    T = env.config.episode_length

    def one(key):
        k_reset, k_run = jax.random.split(key)
        state, ts = env.reset(k_reset)

        def body(carry, k):
            state, ts = carry
            k_act, k_env = jax.random.split(k)
            obs, info = ts.observation, ts.extras
            actions, messages, belief = step(obs, k_act)
            rec = {"truth": info.host_red_user | info.host_red_root, "exists": obs.host_exists, "decision": ~obs.busy,
                   "action": actions}
            if belief is not None:
                rec["belief"] = belief.astype(jnp.float16)
            state, ts = env.step(state, actions, messages, k_env)
            return (state, ts), rec

        return jax.lax.scan(body, (state, ts), jax.random.split(k_run, T))[1]

    run = jax.jit(lambda k, n: jax.vmap(one)(jax.random.split(k, n)), static_argnums=1)
    out = in_chunks(run, seed, episodes, batch, log)
    return {k: np.concatenate([o[k] for o in out]) for k in out[0]}


def calibration(p: np.ndarray, y: np.ndarray, bins: int = 10) -> dict:
    """Brier score, ECE and the reliability table of probabilities ``p`` for the bool labels ``y``."""
    idx = np.minimum((p * bins).astype(int), bins - 1)
    table, ece = [], 0.0
    for b in range(bins):
        m = idx == b
        if m.any():
            table.append({"bin": [b / bins, (b + 1) / bins], "count": int(m.sum()), "mean_belief": float(p[m].mean()),
                          "frac_red": float(y[m].mean())})
            ece += m.mean() * abs(p[m].mean() - y[m].mean())
    return {"brier": float(((p - y) ** 2).mean()), "ece": float(ece), "reliability": table}


def analyse(rec: dict, ks=DEFAULT_K) -> dict:
    """The readings (module docstring) of one defender's recorded play."""
    from acdzero_jax.envs.cc4 import actions as A
    from acdzero_jax.envs.cc4 import constants as C
    from acdzero_jax.envs.cc4 import obs_graph as G
    from acdzero_jax.evaluation.stats import roc_auc

    truth, exists, dec, act = rec["truth"], rec["exists"], rec["decision"], rec["action"]
    N, T, _ = truth.shape
    slots, slot_ok = np.maximum(G.AGENT_SLOTS, 0), G.AGENT_SLOTS >= 0  # [5, 48]
    label = truth[:, :, slots]  # [N, T, 5, 48]
    at = dec[..., None] & slot_ok & exists[:, :, slots]  # an agent's existing host at its decision
    out: dict = {"episodes": int(N), "decision_host_pairs": int(at.sum()), "base_rate": float(label[at].mean())}
    if "belief" in rec:
        b = rec["belief"].astype(np.float32)
        out["belief"] = {"auc": roc_auc(b[at], label[at]),
                         "auc_per_agent": [roc_auc(b[:, :, a][at[:, :, a]], label[:, :, a][at[:, :, a]])
                                           for a in range(C.N_BLUE)],
                         **calibration(b[at], label[at])}
    # what each agent did to which host
    agent = np.arange(C.N_BLUE)
    host = A.ACTION_HOST[agent, act]  # [N, T, 5] global host slot (-1: none)
    verb = A.ACTION_VERB[agent, act]
    recover = dec & (host >= 0) & np.isin(verb, [C.B_REMOVE, C.B_RESTORE])
    analysed = dec & (host >= 0) & (verb == C.B_ANALYSE)
    n_rec = recover.sum()
    held = np.take_along_axis(truth, np.maximum(host, 0), axis=2)  # [N, T, 5]: the acted-on host held red
    out["recoveries_per_episode"] = float(n_rec / N)
    out["recovery_precision"] = float((held & recover).sum() / max(n_rec, 1))
    H = truth.shape[2]

    def per_host(mask):  # [N, T, 5] acts -> [N, T, H]: the host's agent did it at step t
        m = np.zeros((N, T, H), bool)
        n_i, t_i, a_i = np.nonzero(mask)
        m[n_i, t_i, host[n_i, t_i, a_i]] = True
        return m

    acted, looked = per_host(recover), per_host(analysed)
    believed = None
    if "belief" in rec:
        believed = np.zeros((N, T, H), bool)
        hit = (rec["belief"].astype(np.float32) > 0.5) & at
        n_i, t_i, a_i, s_i = np.nonzero(hit)
        believed[n_i, t_i, slots[a_i, s_i]] = True
    defended = C.HOST_BLUE >= 0
    arrive = truth[:, 1:] & ~truth[:, :-1] & defended  # [N, T-1, H] red arrives at step t + 1
    recall = {}
    for k in ks:
        n_i, t_i, h_i = np.nonzero(arrive[:, : max(T - 1 - k, 0)])
        t_i = t_i + 1
        row = {"arrivals": int(len(t_i))}
        for name, m in (("acted", acted), ("analysed", looked), ("believed", believed)):
            if m is None:
                continue
            cum = np.concatenate([np.zeros((N, 1, H), int), np.cumsum(m, 1)], 1)  # [N, T+1, H]
            row[name] = float(((cum[n_i, np.minimum(t_i + k + 1, T), h_i] - cum[n_i, t_i, h_i]) > 0).mean()) \
                if len(t_i) else float("nan")
        recall[str(k)] = row
    out["recall_within_k"] = recall
    return out


def markdown(results: dict, ks) -> str:
    lines = ["| defender | belief AUC | ECE | Brier | recovery precision | recoveries / ep. | "
             + " | ".join(f"acted <= {k}" for k in ks) + " | " + " | ".join(f"believed <= {k}" for k in ks) + " |",
             "|---" * (6 + 2 * len(ks)) + "|"]
    fmt = lambda x: "" if x is None or (isinstance(x, float) and np.isnan(x)) else f"{x:.3f}"  # noqa: E731
    for name, r in results.items():
        b = r.get("belief", {})
        rk = r["recall_within_k"]
        lines.append(f"| `{name}` | {fmt(b.get('auc'))} | {fmt(b.get('ece'))} | {fmt(b.get('brier'))} | "
                     f"{fmt(r['recovery_precision'])} | {r['recoveries_per_episode']:.1f} | "
                     + " | ".join(fmt(rk[str(k)].get("acted")) for k in ks) + " | "
                     + " | ".join(fmt(rk[str(k)].get("believed")) for k in ks) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    a = parse_args(argv)
    results = {}
    for ckpt_dir, pol in [(c, None) for c in a.checkpoint] + [(None, p) for p in a.policy]:
        try:
            name, step = defender(ckpt_dir, pol)
        except (ValueError, OSError) as e:
            print(f"red_belief: {e}", file=sys.stderr)
            return 2
        print(f"{name}: {a.episodes} episodes of seed {a.seed}")
        results[name] = analyse(play(step, a.episodes, a.seed, a.batch), a.k)
        b = results[name].get("belief")
        print(f"  belief AUC {b['auc']:.3f}, ECE {b['ece']:.3f}" if b else "  (no belief head)",
              f"recall acted <= {a.k[-1]}: {results[name]['recall_within_k'][str(a.k[-1])]['acted']:.3f}")
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    payload = {"command": "python -m experiments.studies.red_belief " + " ".join(argv if argv is not None else sys.argv[1:]),
               "seed": a.seed, "episodes": a.episodes, "k": list(a.k), "defenders": results}
    out.write_text(json.dumps(payload, indent=1))
    out.with_suffix(".md").write_text(markdown(results, a.k))
    print(f"wrote {out} and {out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
