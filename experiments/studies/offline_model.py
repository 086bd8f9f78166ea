"""Learn ACDZero's model (h, g, R, f) offline from existing defenders' trajectories (the paper's extension 2).

    python -m experiments.studies.offline_model --preset strong --behaviours all --epsilons 0 0.2 \
        --actors results/checkpoints/strong-seed0 --prior alert_triage --total-steps 3000192 --seed 0 \
        --out results/offline_model/strong-offline-s0
    python -m experiments.studies.offline_model --out results/offline_model/strong-offline-s0 --resume

The recipe's networks and loss (``training.offline``): ``--behaviours`` reference policies
(``envs.cc4.policies``; ``all`` = every one) and ``--actors`` trained actors (run folders: their
distilled actor, sampling), each at every exploration rate of ``--epsilons`` (an agent's action
replaced, with that probability, by a valid action of a uniformly drawn class), take turns, one
update each; the learner never acts. ``f``'s policy clones the behaviours' actions, or with
``--prior POLICY`` learns that heuristic's distribution at every decision (the search's prior). Writes an ACDZero run folder: ``config.json`` (the training
config as run, plus ``offline``: the behaviours), ``metrics.jsonl`` (one line per update: losses,
the behaviour, its episodes' score), ``checkpoint/`` (every ``--checkpoint-every`` updates and at
the end; ``--resume`` continues exactly), ``policy.msgpack``. Its actor is ``f``'s policy (cloned
from the behaviours) and ``cc4_eval --search`` searches its learned g/R/f;
``experiments.studies.model_ranking`` checks its values against the truth.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def parse_args(argv=None):
    from acdzero_jax.config import TRAIN_PRESETS

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="strong", choices=sorted(TRAIN_PRESETS), help="the recipe whose networks learn")
    p.add_argument("--behaviours", nargs="+", default=["all"], metavar="POLICY",
                   help="reference policies whose trajectories it learns from ('all': every one)")
    p.add_argument("--actors", nargs="*", default=[], metavar="RUN", help="trained actors (run folders) as behaviours")
    p.add_argument("--epsilons", type=float, nargs="+", default=[0.0, 0.2],
                   help="each behaviour at each of these exploration rates over the action classes")
    p.add_argument("--prior", default=None, metavar="POLICY",
                   help="f's policy (the search's prior) learns this reference policy's distribution at every "
                        "decision (policies.TEACHER_TARGETS) instead of cloning whichever behaviour acted")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a TrainConfig field (as cc4_train)")
    p.add_argument("--total-steps", type=int, default=None, help="env-steps of behaviour data (default: the preset's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True)
    p.add_argument("--resume", action="store_true", help="continue the run in --out exactly (its own settings)")
    p.add_argument("--checkpoint-every", type=int, default=20)
    p.add_argument("--no-progress", action="store_true", help="a plain line per update instead of a progress bar")
    a = p.parse_args(argv)
    if a.checkpoint_every < 1:
        p.error("--checkpoint-every must be >= 1")
    if a.total_steps is not None and a.total_steps < 1:
        p.error("--total-steps must be >= 1")
    if any(not 0.0 <= e <= 1.0 for e in a.epsilons):
        p.error("--epsilons must lie in [0, 1]")
    return a


def behaviour_spec(args) -> dict:
    """What the run learns from, as config.json records it (names resolved, checked)."""
    from acdzero_jax.envs.cc4.policies import POLICIES

    names = sorted(POLICIES) if args.behaviours == ["all"] else list(args.behaviours)
    unknown = [n for n in names if n not in POLICIES]
    if unknown:
        raise ValueError(f"--behaviours {unknown}: not reference policies; choose from {sorted(POLICIES)} or 'all'")
    for run in args.actors:
        if not (Path(run) / "policy.msgpack").exists():
            raise ValueError(f"--actors {run}: not a run folder or snapshot (no policy.msgpack)")
    from acdzero_jax.envs.cc4.policies import TEACHER_TARGETS

    if args.prior is not None and args.prior not in TEACHER_TARGETS:
        raise ValueError(f"--prior {args.prior!r}: choose one of {sorted(TEACHER_TARGETS)}")
    return {"policies": names, "actors": [str(r) for r in args.actors], "epsilons": sorted(set(args.epsilons)),
            "prior": args.prior}


def make_behaviours(spec: dict):
    """The :class:`training.offline.Behaviour` list of a spec (every source at every epsilon)."""
    from acdzero_jax.envs.cc4.policies import get_policy
    from acdzero_jax.envs.cc4.rollout import policy_from_reference
    from acdzero_jax.loading import load_act
    from acdzero_jax.training.offline import Behaviour, with_exploration

    sources = [Behaviour(n, policy_from_reference(get_policy(n))) for n in spec["policies"]]
    for run in spec["actors"]:
        act, _ = load_act(run)
        sources.append(Behaviour(f"actor:{Path(run).name}", act))
    return [with_exploration(b, e) for b in sources for e in spec["epsilons"]]


def prepare(args, out: Path):
    """``(train config, meta)`` of a new run (written to config.json) or of the run to resume."""
    import dataclasses

    from acdzero_jax.config import TRAIN_PRESETS, apply_overrides, from_dict, to_dict
    from acdzero_jax.training.offline import offline_config

    cfg_path = out / "config.json"
    if args.resume:
        if not cfg_path.exists():
            raise ValueError(f"--resume: {cfg_path} not found (nothing to resume)")
        meta = json.loads(cfg_path.read_text())
        if "offline" not in meta:
            raise ValueError(f"--resume: {out} is not an offline-model run (config.json has no 'offline')")
        cfg = from_dict(meta["train"])
        if args.total_steps:  # a longer (or shorter) run than the one recorded
            cfg = dataclasses.replace(cfg, total_env_steps=args.total_steps)
            meta["train"] = to_dict(cfg)
            cfg_path.write_text(json.dumps(meta, indent=1))
        return cfg, meta
    if (out / "checkpoint").exists():
        raise ValueError(f"{out} already holds a run; use --resume to continue it or another --out")
    spec = behaviour_spec(args)
    cfg = apply_overrides(TRAIN_PRESETS[args.preset], args.set)
    if args.total_steps:
        cfg = dataclasses.replace(cfg, total_env_steps=args.total_steps)
    cfg = offline_config(cfg)
    meta = {"preset": args.preset, "seed": args.seed, "train": to_dict(cfg), "offline": spec,
            "command": "python -m experiments.studies.offline_model " + " ".join(sys.argv[1:])}
    out.mkdir(parents=True, exist_ok=True)
    cfg_path.write_text(json.dumps(meta, indent=1))
    return cfg, meta


def main(argv=None):
    args = parse_args(argv)
    from acdzero_jax.runtime import enable_compilation_cache

    enable_compilation_cache()
    import jax
    import numpy as np

    from acdzero_jax import checkpoint as ckpt
    from acdzero_jax.config import to_dict
    from acdzero_jax.training.offline import make_offline_train
    from experiments.cc4_train import Logger

    out = Path(args.out)
    try:
        cfg, meta = prepare(args, out)
        behaviours = make_behaviours(meta["offline"])
    except (ValueError, ckpt.CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    trainer = make_offline_train(cfg, behaviours, prior=meta["offline"].get("prior"))
    run_obs = ckpt.obs_version(cfg.net)
    update_j = jax.jit(trainer.update)
    state = jax.jit(trainer.init)(jax.random.key(meta["seed"]))
    start, episodes_total = 0, 0
    if args.resume:
        try:
            state, saved = ckpt.load_state(out, state, obs=run_obs)
        except ckpt.CheckpointError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        start, episodes_total = int(saved["update"]), int(saved["episodes_total"])
        print(f"resumed {out} at update {start} ({saved['env_steps']} env-steps)")
    n_updates = cfg.n_updates
    names = [b.name for b in behaviours]
    print(f"offline model ({cfg.net.representation} h{cfg.net.hidden}, K={cfg.unroll_steps}) from {len(names)} "
          f"behaviours ({', '.join(names)}) for {n_updates} updates x {cfg.steps_per_update} env-steps -> {out}",
          flush=True)
    log = Logger(out, start, n_updates, progress=not args.no_progress)
    try:
        for u in range(start, n_updates):
            t0 = time.time()
            state, m = update_j(state)
            m = jax.device_get(m)
            dt = time.time() - t0
            bad = sorted(k for k in ("loss", "value", "kl_distill", "grad_norm") if not np.isfinite(np.asarray(m[k])).all())
            if bad:
                print(f"error: non-finite {', '.join(bad)} at update {u + 1}; stopping without saving this update "
                      f"(the last checkpoint is the last good state)", file=sys.stderr, flush=True)
                return 3
            episodes_total += int(m["episodes"])
            row = {"update": u + 1, "env_steps": int(state.env_steps), "episodes": int(m["episodes"]),
                   "episodes_total": episodes_total, "behaviour_name": names[int(m["behaviour"])],
                   "score": float(m["score_sum"] / m["episodes"]) if m["episodes"] else float("nan"),
                   "env_steps_per_s": cfg.steps_per_update / dt, "seconds": dt,
                   **{k: float(np.mean(v)) for k, v in m.items() if k not in ("episodes", "score_sum")}}
            log.log(row)
            if (u + 1) % args.checkpoint_every == 0 or u + 1 == n_updates:
                ckpt.save_state(out, state, {"update": u + 1, "env_steps": int(state.env_steps),
                                             "episodes_total": episodes_total, **run_obs})
    finally:
        log.close()
    ckpt.save_policy(out, state.params, {"algo": cfg.algo, "ablate": cfg.ablate, "train": to_dict(cfg), **run_obs,
                                         "update": n_updates, "env_steps": int(state.env_steps),
                                         "offline": meta["offline"]})
    print(f"done: run folder {out} (config.json, metrics.jsonl, checkpoint/, policy.msgpack)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
