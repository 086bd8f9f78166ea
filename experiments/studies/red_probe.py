"""Can the graph observation tell where red is? A supervised probe (diagnostic, true state as label).

    python -m experiments.studies.red_probe --out results/red_probe.json
    python -m experiments.studies.red_probe --checkpoint results/checkpoints/cpu-seed0 --out probe_cpu.json

States come from ``--envs`` episodes played by a reference policy that never reads an alert
(``blind_recover`` by default, so the labels are not shaped by a policy reacting to them), sampled
every ``--every`` steps. For each blue agent and each existing host of its zone the label is the
simulator's true "this host holds a red session" bit (any privilege; ``StepInfo.host_red_*``: the
metrics path, never the agents'). The input is the agent's graph observation, as training sees it,
either intact ("seeing") or with every alert removed (``rollout.blind_observation``: "blinded").

Probes (train on the first 3/4 of the episodes, test on the rest):

* ``fresh``: the representation ``h`` (the ``--net`` preset's, fresh parameters) and a linear
  head on its host-target keys, trained together with the logistic loss: can ``h`` carry the bit?
* ``frozen`` (with ``--checkpoint``): the trained agents' ``h`` kept fixed, a linear head per agent
  on its keys: does the trained representation carry it?

Reports test AUC and log-loss for each probe and input, against the base rate's log-loss (a
constant prediction), into ``--out``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from acdzero_jax.evaluation.stats import roc_auc as auc


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", default="blind_recover", help="reference policy that plays the episodes")
    p.add_argument("--checkpoint", default=None, help="also probe this run's trained representation (frozen)")
    p.add_argument("--net", default="cpu", help="network preset of the fresh probe")
    p.add_argument("--envs", type=int, default=16, help="episodes (3/4 train, 1/4 test)")
    p.add_argument("--every", type=int, default=50, help="sample a state every N steps (from step N)")
    p.add_argument("--steps", type=int, default=600, help="optimiser steps per probe")
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    if a.envs < 4:
        p.error("--envs must be >= 4 (a quarter of them is the test set)")
    return a


def collect(policy_name: str, n_envs: int, every: int, seed: int):
    """Observations [N] (stacked BlueObservation), labels bool[N, 137], episode index [N]."""
    import jax
    import jax.numpy as jnp

    from acdzero_jax.envs.cc4 import CC4Env
    from acdzero_jax.envs.cc4 import constants as C
    from acdzero_jax.envs.cc4.policies import get_policy

    env, policy = CC4Env(), get_policy(policy_name)

    def episode(key):
        k_reset, k_run = jax.random.split(key)
        state, ts = env.reset(k_reset)

        def step(carry, k):
            state, ts = carry
            k_act, k_env = jax.random.split(k)
            act = policy(ts.observation, ts.observation.action_mask, k_act)
            state, ts = env.step(state, act, jnp.zeros((C.N_BLUE, C.MESSAGE_BITS), bool), k_env)
            red = ts.extras.host_red_user | ts.extras.host_red_root
            return (state, ts), (ts.observation, red)

        _, (obs, red) = jax.lax.scan(step, (state, ts), jax.random.split(k_run, C.EPISODE_STEPS - 1))
        idx = jnp.arange(every - 1, C.EPISODE_STEPS - 1, every)
        return jax.tree.map(lambda x: x[idx], obs), red[idx]

    obs, red = jax.jit(jax.vmap(episode))(jax.random.split(jax.random.key(seed), n_envs))
    per_env = red.shape[1]
    flat = lambda x: x.reshape((-1,) + x.shape[2:])  # noqa: E731
    return jax.tree.map(flat, obs), np.asarray(flat(red)), np.repeat(np.arange(n_envs), per_env)


def main(argv=None):
    args = parse_args(argv)
    from acdzero_jax.runtime import enable_compilation_cache

    enable_compilation_cache()
    import jax
    import jax.numpy as jnp
    import optax

    from acdzero_jax.envs.cc4 import constants as C
    from acdzero_jax.envs.cc4 import obs_graph as G
    from acdzero_jax.envs.cc4.rollout import blind_observation
    from acdzero_jax.agent.networks import NETWORK_PRESETS, make_networks

    t0 = time.time()
    obs, red, episode = collect(args.policy, args.envs, args.every, args.seed)
    train = episode < (3 * args.envs) // 4
    slot_ok = G.AGENT_SLOTS >= 0
    labels = red[:, np.maximum(G.AGENT_SLOTS, 0)]  # [N, 5, 48]
    valid = np.asarray(obs.host_exists)[:, np.maximum(G.AGENT_SLOTS, 0)] & slot_ok[None]
    print(f"{len(red)} states ({train.sum()} train), {valid.sum()} (agent, host) labels, "
          f"red base rate {labels[valid].mean():.3f} ({time.time() - t0:.0f}s)", flush=True)

    def graphs(o):
        return jax.vmap(G.graph_observation)(o)  # leaves [N, 5, ...]

    inputs = {"seeing": jax.jit(graphs)(obs), "blinded": jax.jit(lambda o: graphs(jax.vmap(blind_observation)(o)))(obs)}
    y = jnp.asarray(labels, jnp.float32)
    w = jnp.asarray(valid, jnp.float32)
    tr, te = jnp.asarray(train), jnp.asarray(~train)
    base = float(labels[valid & train[:, None, None]].mean())

    def logloss(p, yy):
        p = np.clip(p, 1e-6, 1 - 1e-6)
        return float(-(yy * np.log(p) + (1 - yy) * np.log(1 - p)).mean())

    def report(logits):
        test = (valid & ~train[:, None, None])
        p = 1 / (1 + np.exp(-np.asarray(logits)))
        return {"auc": auc(p[test], labels[test]), "logloss": logloss(p[test], labels[test]),
                "base_logloss": logloss(np.full(test.sum(), base), labels[test])}

    def fit(init_params, logits_fn, data):
        """Full-batch Adam on the mean logistic loss over the training states' valid labels.
        ``logits_fn(params, data)``; the data are arguments of the compiled loop, not constants."""
        tx = optax.adam(args.lr)

        def loss(params, data, y, wt):
            ll = optax.sigmoid_binary_cross_entropy(logits_fn(params, data), y) * wt
            return ll.sum() / wt.sum()

        @jax.jit
        def run(params, data, y, wt):
            def step(carry, _):
                params, opt = carry
                l, g = jax.value_and_grad(loss)(params, data, y, wt)
                upd, opt = tx.update(g, opt, params)
                return (optax.apply_updates(params, upd), opt), l

            (params, _), losses = jax.lax.scan(step, (params, tx.init(params)), None, args.steps)
            return params, losses

        params, losses = run(init_params, data, y, w * tr[:, None, None])
        return params, np.asarray(losses)

    results = {"policy": args.policy, "states": int(len(red)), "train_states": int(train.sum()),
               "labels": int(valid.sum()), "red_base_rate": float(labels[valid].mean()), "probes": {},
               "command": "python -m experiments.studies.red_probe " + " ".join(sys.argv[1:] if argv is None else argv)}
    nets = make_networks(NETWORK_PRESETS[args.net])

    # fresh: h + a linear head on the host keys, one network shared by the agents (agent one-hot in globals)
    for name, g in inputs.items():
        key = jax.random.key(args.seed)
        h0 = nets.init(key)

        def host_keys(hp, graph):
            return nets.represent(hp, graph).keys[: G.N_HOST]  # [48, K]

        k_dim = jax.eval_shape(lambda: host_keys(h0, jax.tree.map(lambda x: x[0, 0], g))).shape[-1]
        p0 = {"h": h0, "w": jnp.zeros(k_dim), "b": jnp.float32(np.log(base / (1 - base)))}

        def logits_fresh(params, graphs):
            keys = jax.vmap(jax.vmap(host_keys, in_axes=(None, 0)), in_axes=(None, 0))(params["h"], graphs)  # [N,5,48,K]
            return keys @ params["w"] + params["b"]

        params, losses = fit(p0, logits_fresh, g)
        results["probes"][f"fresh/{name}"] = {**report(jax.jit(logits_fresh)(params, g)),
                                              "final_train_loss": float(losses[-1])}
        print(f"fresh {name}: {results['probes'][f'fresh/{name}']} ({time.time() - t0:.0f}s)", flush=True)

    if args.checkpoint:
        from acdzero_jax.loading import load_run_config
        from acdzero_jax import checkpoint as ckpt

        cfg, _ = load_run_config(args.checkpoint)
        tnets = make_networks(cfg.net)
        tmpl = jax.vmap(tnets.init)(jax.random.split(jax.random.key(0), C.N_BLUE))
        trained, _ = ckpt.load_policy(args.checkpoint, tmpl, obs=ckpt.obs_version(cfg.net))
        for name, g in inputs.items():
            def agent_keys(hp, graph):
                return tnets.represent(hp, graph).keys[: G.N_HOST]

            keys = jax.jit(jax.vmap(jax.vmap(agent_keys, in_axes=(0, 0)), in_axes=(None, 0)))(trained, g)  # [N,5,48,K]
            keys = jax.lax.stop_gradient(keys)
            p0 = {"w": jnp.zeros((C.N_BLUE, keys.shape[-1])), "b": jnp.full(C.N_BLUE, np.log(base / (1 - base)))}

            def logits_frozen(params, keys):
                return jnp.einsum("nahk,ak->nah", keys, params["w"]) + params["b"][None, :, None]

            params, losses = fit(p0, logits_frozen, keys)
            results["probes"][f"frozen/{name}"] = {**report(logits_frozen(params, keys)),
                                                   "final_train_loss": float(losses[-1]),
                                                   "checkpoint": args.checkpoint}
            print(f"frozen {name}: {results['probes'][f'frozen/{name}']} ({time.time() - t0:.0f}s)", flush=True)
    results["wall_seconds"] = time.time() - t0
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
