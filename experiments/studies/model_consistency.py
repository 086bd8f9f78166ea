"""How well a checkpoint's learned model predicts what it will see: latent rollouts against encodings.

    python -m experiments.studies.model_consistency --checkpoint RUN --rollouts 4 --seed 777 \
        --out results/diagnostics/model_consistency.json

The search plans over the dynamics ``g``: its Q-values are the reward head's and the prediction
head's outputs on unrolled latents. This plays ``--rollouts`` training rollouts of the checkpoint
(its preset's environments and steps, acting as at the end of its training: with the search if it
was trained with one) and, along each agent's chain of next decisions (``unroll_steps`` of them, the
actions actually taken), compares the unrolled latent at chain decision k + 1 with the encoding
``h`` of the observation seen there (cosine distance ``1 - cos``: 0 = the same direction, 1 =
unrelated), against three baselines:

* ``copy``: the encoding at chain decision k (the model predicting "nothing changes");
* ``other_action`` (k = 0 only): the latent after a different valid action, drawn uniformly (how
  much the taken action matters to the model);
* ``shuffled``: the encoding of another sample of the rollouts (chance level).

It also reports the explained variance of the reward head (the decisions' option rewards) and of the
value head on the unrolled latents (the lambda-returns at chain decision k + 1), and of the critic
at the root, over the same decisions; and, for networks with a host head (the red-presence loss),
how well it predicts which hosts hold red at chain decision k + 1 (the simulator's true state, a
training label) from the unrolled latent, from the current one, and at the root itself. The evaluation seed 12345 is refused. Results JSON, one row
per unroll step.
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
    p.add_argument("--checkpoint", required=True, help="an ACDZero run folder or snapshot (graph networks)")
    p.add_argument("--rollouts", type=int, default=4, help="training rollouts to measure on (n_envs x rollout_steps each)")
    p.add_argument("--seed", type=int, default=777)
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    if a.seed == EVAL_SEED:
        p.error(f"--seed {EVAL_SEED} is the evaluation seed of the reported tables; use a validation seed")
    if a.rollouts < 1:
        p.error("--rollouts must be >= 1")
    return a


def cosine_distance(x, y, eps: float = 1e-6):
    """``1 - cos(x, y)`` over the last axis (0 for parallel vectors, 2 for opposite ones)."""
    import jax.numpy as jnp

    norm = lambda v: v / jnp.sqrt(jnp.maximum((v ** 2).sum(-1, keepdims=True), eps ** 2))  # noqa: E731
    return 1.0 - (norm(x) * norm(y)).sum(-1)


def model_diagnostics(nets, cfg, params, agent, mb, key):
    """Per-sample diagnostics of one agent's model on a batch flattened to ``[N]`` (a :class:`Batch`
    of that agent; ``params`` unstacked). Returns a dict of arrays ``[K, N]`` and their weights."""
    import jax
    import jax.numpy as jnp

    from acdzero_jax.envs.cc4 import obs_graph as G
    from acdzero_jax.training.ppo import host_nodes, lookup_samples, red_probe_loss

    views = jax.vmap(lambda o: G.agent_graph(o, agent, nets.obs_version))(mb.obs)
    root = jax.vmap(nets.represent, in_axes=(None, 0))(params, views)
    _, v_root = jax.vmap(nets.predict, in_axes=(None, 0, 0))(params, root.latent, root.keys)
    dyn = jax.vmap(nets.dynamics, in_axes=(None, 0, 0, 0))
    pred = jax.vmap(nets.predict, in_axes=(None, 0, 0))
    w = mb.decision.astype(jnp.float32)
    # a uniformly drawn valid action other than the taken one (the taken one if it is the only one)
    u = jax.random.uniform(key, mb.valid.shape)
    other_ok = mb.valid & (jnp.arange(mb.valid.shape[-1]) != mb.action[:, None])
    other = jnp.argmax(jnp.where(other_ok, u, -1.0), -1)
    other = jnp.where(other_ok.any(-1), other, mb.action)
    out = {k: [] for k in ("d_model", "d_copy", "d_shuffled", "w_latent", "r_pred", "r_target", "w_reward",
                           "v_pred", "v_target", "w_value")}
    latent, here = root.latent, root.latent
    head = jax.vmap(nets.host_head, in_axes=(None, 0, 0)) if nets.host_head is not None else None
    for k in range(cfg.unroll_steps):
        if k == 0:
            lat_other, _ = dyn(params, root.latent, root.keys, other)
        latent, r_pred = dyn(params, latent, root.keys, mb.unroll_action[k])
        _, v_pred = pred(params, latent, root.keys)
        found, target = lookup_samples(mb.sample_id, mb.unroll_next[k], root.latent)
        wk = w * mb.unroll_valid[k] * found
        out["d_model"].append(cosine_distance(latent, target))
        out["d_copy"].append(cosine_distance(here, target))
        out["d_shuffled"].append(cosine_distance(jnp.roll(target, 1, axis=0), target))
        out["w_latent"].append(wk)
        if k == 0:
            out["d_other_action"] = cosine_distance(lat_other, target)
        if nets.host_head is not None:  # red presence at chain decision k + 1: from the unroll / from now
            _, label = lookup_samples(mb.sample_id, mb.unroll_next[k], mb.red_label)
            _, exists = lookup_samples(mb.sample_id, mb.unroll_next[k], host_nodes(mb.obs, agent))
            for name, lat in (("red_model", latent), ("red_copy", root.latent)):
                loss, acc = red_probe_loss(head(params, root.keys, lat), label, exists, wk)
                out.setdefault(name, []).append(jnp.stack([loss, acc]))
        out["r_pred"].append(r_pred)
        out["r_target"].append(mb.unroll_reward[k])
        out["w_reward"].append(w if k == 0 else w * mb.unroll_valid[k - 1])
        out["v_pred"].append(v_pred)
        out["v_target"].append(mb.unroll_value[k])
        out["w_value"].append(w * mb.unroll_valid[k])
        here = target
    res = {k: jnp.stack(v) for k, v in out.items() if isinstance(v, list)}
    res.update(d_other_action=out["d_other_action"], v_root=v_root, v_root_target=mb.target, w_root=w)
    if head is not None:  # the red probe at the root itself, over the decisions
        res["red_observed"] = jnp.stack(red_probe_loss(head(params, root.keys, root.latent), mb.red_label,
                                                       host_nodes(mb.obs, agent), w))
    return res


def weighted_mean(x, w):
    return float((x * w).sum() / max(w.sum(), 1e-12))


def explained(pred, target, w):
    m = weighted_mean(target, w)
    var = weighted_mean((target - m) ** 2, w)
    return float(1.0 - weighted_mean((target - pred) ** 2, w) / max(var, 1e-12))


def summarise(d: dict) -> dict:
    """The per-unroll-step table from the concatenated per-sample arrays (agents x samples pooled)."""
    K = d["d_model"].shape[1]
    rows = []
    for k in range(K):
        sl = lambda name: d[name][:, k]  # noqa: E731  [5, N]
        wl, wr, wv = sl("w_latent"), sl("w_reward"), sl("w_value")
        row = {"k": k + 1, "decisions": int(wl.sum()),
               "d_model": weighted_mean(sl("d_model"), wl), "d_copy": weighted_mean(sl("d_copy"), wl),
               "d_shuffled": weighted_mean(sl("d_shuffled"), wl),
               "reward_ev": explained(sl("r_pred"), sl("r_target"), wr),
               "reward_target_std": float(np.sqrt(weighted_mean((sl("r_target") - weighted_mean(sl("r_target"), wr)) ** 2, wr))),
               "value_ev": explained(sl("v_pred"), sl("v_target"), wv)}
        if k == 0:
            row["d_other_action"] = weighted_mean(d["d_other_action"], wl)
        if "red_model" in d:  # per rollout and agent: (log-loss, accuracy), averaged
            for name in ("red_model", "red_copy"):
                row[f"{name}_logloss"], row[f"{name}_acc"] = (float(x) for x in d[name][:, :, k].mean((0, 1)))
        rows.append(row)
    out = {"unroll": rows, "root_value_ev": explained(d["v_root"], d["v_root_target"], d["w_root"])}
    if "red_observed" in d:
        out["red_observed_logloss"], out["red_observed_acc"] = (float(x) for x in d["red_observed"].mean((0, 1)))
    return out


def main(argv=None):
    args = parse_args(argv)
    from acdzero_jax.runtime import enable_compilation_cache

    enable_compilation_cache()
    import jax
    import jax.numpy as jnp

    from acdzero_jax.checkpoint import CheckpointError
    from acdzero_jax.loading import load_policy_fn, load_run_config
    from acdzero_jax.training.ppo import batch_axes, make_train, map_batch

    try:
        cfg, _ = load_run_config(args.checkpoint)
        if cfg.algo != "acdzero" or cfg.net.representation != "gnn" or cfg.unroll_steps < 1:
            raise ValueError(f"{args.checkpoint}: needs an ACDZero checkpoint with the graph networks and a latent "
                             f"unroll (got algo {cfg.algo!r}, representation {cfg.net.representation!r}, "
                             f"unroll_steps {cfg.unroll_steps})")
        _, params, info = load_policy_fn(args.checkpoint)
    except (CheckpointError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    t0 = time.time()
    train = make_train(cfg)
    init, nets = train.init, train.networks
    k_init, k_diag = jax.random.split(jax.random.key(args.seed))
    # acting as at the end of training (past the warm-up: with the search if it was trained with one)
    runner = jax.jit(init)(k_init).replace(params=params, update=jnp.int32(cfg.n_updates))
    collect = jax.jit(train.collect)
    n = cfg.rollout_steps * cfg.n_envs
    flat = lambda b: map_batch(b, obs=lambda x: x.reshape((n,) + x.shape[2:]),  # noqa: E731
                               per_agent=lambda x: x.reshape((x.shape[0], n) + x.shape[3:]),
                               unroll=lambda x: x.reshape(x.shape[:2] + (n,)))

    @jax.jit
    def diag(params, batch, key):
        mb = flat(batch)
        axes = batch_axes(shared_obs=True)
        f = lambda p, a, m, k: model_diagnostics(nets, cfg, p, a, m, k)  # noqa: E731
        return jax.vmap(f, in_axes=(0, 0, axes, 0))(params, jnp.arange(5), mb, jax.random.split(key, 5))

    parts = []
    for r in range(args.rollouts):
        runner, batch, _ = collect(runner)
        parts.append(jax.device_get(diag(params, batch, jax.random.fold_in(k_diag, r))))
        print(f"rollout {r + 1}/{args.rollouts}  {time.time() - t0:6.1f}s", flush=True)
    d = {k: (np.stack if k.startswith("red_") else np.concatenate)([p[k] for p in parts], axis=0 if k.startswith("red_") else -1)
         for k in parts[0]}
    report = {"checkpoint": args.checkpoint, "seed": args.seed, "rollouts": args.rollouts,
              "env_steps": args.rollouts * n, "searching": bool(cfg.uses_search),
              **summarise(d), "wall_seconds": time.time() - t0,
              "command": "python -m experiments.studies.model_consistency " + " ".join(sys.argv[1:] if argv is None else argv)}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1))
    print(f"root value EV {report['root_value_ev']:.3f}")
    for row in report["unroll"]:
        other = f"  other action {row['d_other_action']:.3f}" if "d_other_action" in row else ""
        print(f"k={row['k']}: cosine distance model {row['d_model']:.3f}  copy {row['d_copy']:.3f}  "
              f"shuffled {row['d_shuffled']:.3f}{other} | reward EV {row['reward_ev']:.3f} "
              f"(std {row['reward_target_std']:.3f})  value EV {row['value_ev']:.3f}  (n = {row['decisions']})")
        if "red_model_logloss" in row:
            print(f"     red presence at k: log-loss model {row['red_model_logloss']:.3f} (acc {row['red_model_acc']:.3f})  "
                  f"from now {row['red_copy_logloss']:.3f} ({row['red_copy_acc']:.3f})")
    if "red_observed_logloss" in report:
        print(f"red presence at the root: log-loss {report['red_observed_logloss']:.3f} (acc {report['red_observed_acc']:.3f})")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
