"""Train ACDZero (or a baseline) on the embedded JAX CC4 simulator.

    python -m experiments.cc4_train --preset demo --seed 0 --out runs/demo-seed0
    python -m experiments.cc4_train --preset cpu --seed 0 --out runs/cpu-seed0 --search gumbel
    python -m experiments.cc4_train --preset cpu --out runs/cpu-seed0 --resume          # continue exactly
    python -m experiments.cc4_train --preset smoke --algo ppo_flat --out runs/smoke-ppo --set lr=1e-3

Writes into ``--out``: ``config.json``, ``metrics.jsonl`` (one line per update), checkpoints
(``checkpoint/``, every ``--checkpoint-every`` updates and at the end), ``policy.msgpack`` for
``experiments.cc4_eval`` and ``learning_curve.png``. ``--resume`` restores the full training state
(parameters, optimiser, environments, PRNG key) and continues with results identical to an
uninterrupted run. ``--init-from RUN`` starts a new run (its own configuration, seed and
optimiser) from another run's parameters, for fine-tuning; a head that the new configuration adds
starts from its initialisation. ``--snapshot-every N`` also keeps the policy every N updates in
``snapshots/uNNNNNN/`` (each a run folder that ``cc4_eval --checkpoint`` and
``experiments.tables.time_to_score`` read; ``policy.json`` records its env-steps and training seconds).

A non-finite loss, gradient norm or parameter stops the run at once with exit status 3 and a
message naming the update and the offending metric; nothing from that update is saved, so the last
checkpoint is the last good state (``--resume`` continues from it, after a change of configuration:
the same one meets the same value). The run folder records it in ``diverged.json`` (the update, the
metrics, the last checkpoint and the training seconds before it; ``checkpoint.read_diverged``),
which a later ``--resume`` removes.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path


def parse_args(argv=None):
    from acdzero_jax.config import TRAIN_PRESETS
    from acdzero_jax.config import ABLATIONS, ALGOS

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1], parents=[multi_host_parser()])
    p.add_argument("--preset", choices=sorted(TRAIN_PRESETS), default="demo")
    p.add_argument("--algo", choices=ALGOS, default=None, help="default: the preset's (acdzero)")
    p.add_argument("--ablate", choices=[a for a in ABLATIONS if a], default=None)
    p.add_argument("--search", choices=["muzero", "gumbel"], default=None, help="search policy (acdzero)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="run folder")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument("--init-from", default=None, metavar="RUN",
                   help="fine-tune: start from the parameters of RUN (a run folder or snapshot of the same algo); "
                        "parameters its networks lack start from this run's initialisation; optimiser, "
                        "environments and PRNG start fresh from --seed")
    p.add_argument("--total-steps", type=int, default=None, help="total env-steps (overrides the preset)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. --set lr=1e-3 --set net.hidden=64 (repeatable)")
    p.add_argument("--checkpoint-every", type=int, default=None,
                   help="updates between checkpoints (default 20; --resume: the run's own)")
    p.add_argument("--snapshot-every", type=int, default=None,
                   help="keep the policy every N updates in snapshots/ (0 = off, the default; --resume: the run's own)")
    p.add_argument("--validate", type=int, default=None, metavar="EPISODES",
                   help="score each snapshot on EPISODES episodes of the validation seed as it is written "
                        "(validation.jsonl, and the progress line); 0 = off, the default; --resume: the run's own")
    p.add_argument("--validate-seed", type=int, default=None,
                   help=f"the validation seed (default {VALIDATION_SEED}; never the evaluation seed {EVAL_SEED})")
    p.add_argument("--max-minutes", type=float, default=None, metavar="M",
                   help="stop once the updates' own time reaches M minutes of training (equal wall-clock "
                        "budgets; checkpoint and policy saved there; --resume: the run's own)")
    p.add_argument("--devices", type=int, default=None,
                   help="data parallel: shard the environments over N devices (0 = all, default 1)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (log lines only)")
    return p.parse_args(argv)


VALIDATION_SEED, EVAL_SEED = 777, 12345


def build_config(args):
    from acdzero_jax.config import TRAIN_PRESETS, apply_overrides, with_search_policy

    cfg = TRAIN_PRESETS[args.preset]
    if args.search:  # before the ablation, which may need the paper's search
        cfg = with_search_policy(cfg, args.search)
    flags = [f"{key}={value}" for key, value in (("algo", args.algo), ("ablate", args.ablate),
                                                 ("total_env_steps", args.total_steps), ("devices", args.devices))
             if value is not None and value != ""]
    return apply_overrides(cfg, flags + args.overrides)  # checked as a whole: --algo with the --set it needs


def multi_host_parser() -> argparse.ArgumentParser:
    """The multi-host flags (read before the package is imported: ``init_multi_host``)."""
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--coordinator", default=None, help="multi-host: jax.distributed coordinator host:port")
    p.add_argument("--num-processes", type=int, default=None, help="multi-host: total processes")
    p.add_argument("--process-id", type=int, default=None, help="multi-host: this process's index")
    return p


def init_multi_host(argv=None) -> int:
    """``jax.distributed.initialize`` for ``--coordinator`` runs, before anything touches a JAX
    backend (importing the package does: module-level arrays), so the flags are read here first."""
    known, _ = multi_host_parser().parse_known_args(argv)
    if not known.coordinator:
        return 0
    if known.num_processes is None or known.process_id is None:
        print("error: --coordinator needs --num-processes and --process-id", file=sys.stderr)
        return 2
    import jax

    # CPU collectives across processes (the option only concerns the CPU client)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(known.coordinator, known.num_processes, known.process_id)
    return 0


def main(argv=None):
    if init_multi_host(argv):
        return 2
    args = parse_args(argv)
    from acdzero_jax.runtime import enable_compilation_cache

    enable_compilation_cache()
    out = Path(args.out)
    try:
        cfg, meta_cfg = prepare_run(args, out)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return train_run(cfg, meta_cfg, out, args)


def prepare_run(args, out: Path):
    from acdzero_jax.config import from_dict, removed_options, to_dict

    cfg_path = out / "config.json"
    if args.max_minutes is not None and args.coordinator:
        raise ValueError("--max-minutes is a single-process budget (each process times its own updates); "
                         "give multi-host runs a --total-steps instead")
    if args.resume and args.init_from:
        raise ValueError("--init-from starts a new run and --resume continues one (a resumed run keeps its "
                         "parameters from its checkpoint); give one of them")
    if args.resume:
        if not cfg_path.exists():
            raise ValueError(f"--resume: {cfg_path} not found (nothing to resume)")
        saved = json.loads(cfg_path.read_text())
        removed = removed_options(saved["train"])
        if removed:
            raise ValueError(f"--resume: {out} trains with options removed on 2026-12-20 ({removed}); its policies "
                             "still evaluate, but the run cannot continue on this code")
        cfg = from_dict(saved["train"])
        if args.total_steps:
            cfg = dataclasses.replace(cfg, total_env_steps=args.total_steps)
        saving = resolve_saving(args, saved.get("saving"), has_snapshots=(out / "snapshots").is_dir())
        if saving != saved.get("saving"):  # a later --resume keeps what this one was told
            saved["saving"] = saving
            cfg_path.write_text(json.dumps(saved, indent=1))
        return cfg, saved
    if (out / "checkpoint").exists():
        raise ValueError(f"{out} already holds a run; use --resume to continue it or another --out")
    if args.init_from and not (Path(args.init_from) / "policy.msgpack").exists():
        raise ValueError(f"--init-from {args.init_from}: not a run folder or snapshot (no policy.msgpack)")
    cfg = build_config(args)
    if args.init_from and cfg.algo == "dqn_flat":
        raise ValueError("--init-from fine-tunes the policy-gradient learners (acdzero, gcn_ppo, ppo_flat), not dqn_flat")
    if cfg.algo != "dqn_flat":
        cfg = cfg.resolved()
    meta = {"preset": args.preset, "seed": args.seed, "train": to_dict(cfg),
            "saving": resolve_saving(args, None, has_snapshots=False),
            **({"init_from": str(args.init_from)} if args.init_from else {}),
            "command": "python -m experiments.cc4_train " + " ".join(sys.argv[1:])}
    out.mkdir(parents=True, exist_ok=True)
    cfg_path.write_text(json.dumps(meta, indent=1))
    return cfg, meta


def resolve_saving(args, saved: dict | None, has_snapshots: bool) -> dict:
    """How often the run checkpoints and keeps snapshots: the flags, else the run's own (``--resume``).

    Sets ``args.checkpoint_every`` / ``args.snapshot_every`` and returns them as the ``saving``
    record of config.json, so that resuming a run keeps its snapshots coming without repeating the
    flags. A run from before that record which kept snapshots must be told (no silent gap).
    """
    saved = saved or {}
    if args.snapshot_every is None and "snapshot_every" not in saved and has_snapshots:
        raise ValueError("--resume: this run kept snapshots/ but its config.json does not record how often; "
                         "pass --snapshot-every N to keep them coming (or --snapshot-every 0 to stop)")
    ckpt_every = args.checkpoint_every if args.checkpoint_every is not None else saved.get("checkpoint_every", 20)
    snap_every = args.snapshot_every if args.snapshot_every is not None else saved.get("snapshot_every", 0)
    if ckpt_every < 1 or snap_every < 0:
        raise ValueError(f"--checkpoint-every must be >= 1 and --snapshot-every >= 0, got {ckpt_every} and {snap_every}")
    validate = args.validate if args.validate is not None else saved.get("validate", 0)
    seed = args.validate_seed if args.validate_seed is not None else saved.get("validate_seed", VALIDATION_SEED)
    if validate < 0:
        raise ValueError(f"--validate must be >= 0 episodes, got {validate}")
    if validate and not snap_every:
        raise ValueError("--validate scores the snapshots as they are written: it needs --snapshot-every N")
    if seed == EVAL_SEED:
        raise ValueError(f"--validate-seed {EVAL_SEED} is the evaluation seed of the reported tables; no choice "
                         "made during training may see it")
    minutes = args.max_minutes if args.max_minutes is not None else saved.get("max_minutes")
    if minutes is not None and minutes <= 0:
        raise ValueError(f"--max-minutes must be > 0, got {minutes}")
    args.checkpoint_every, args.snapshot_every, args.validate, args.validate_seed = ckpt_every, snap_every, validate, seed
    args.max_minutes = minutes
    return {"checkpoint_every": ckpt_every, "snapshot_every": snap_every,
            **({"validate": validate, "validate_seed": seed} if validate else {}),
            **({"max_minutes": minutes} if minutes is not None else {})}


def _truncate_jsonl(path: Path, start_update: int):
    """Keep the lines of ``path`` up to ``start_update`` (a resumed run redoes the rest)."""
    if path.exists():
        lines = [l for l in path.read_text().splitlines() if l.strip()]
        path.write_text("".join(l + "\n" for l in lines if json.loads(l)["update"] <= start_update))


class Validator:
    """Scores each snapshot as it is written: the official protocol (actor, sampling) on ``episodes``
    episodes of the validation seed, one compilation for the run (the parameters are an argument).
    Appends ``{snapshot, update, env_steps, train_seconds, score, score_se, episodes, seed}`` to
    ``validation.jsonl``, the rows ``experiments.tables.time_to_score`` would compute for the same seed, and
    keeps the best row so far in ``validation_best.json`` (the snapshot to deploy)."""

    def __init__(self, out: Path, episodes: int, seed: int, start_update: int):
        self.path, self.episodes, self.seed, self.runner = out / "validation.jsonl", episodes, seed, None
        _truncate_jsonl(self.path, start_update)

    def __call__(self, snap: Path, train_seconds: float) -> dict:
        import numpy as np

        from acdzero_jax.envs.cc4 import CC4Env
        from acdzero_jax.envs.cc4.rollout import episode_runner
        from acdzero_jax.evaluation.protocol import collect_for_metrics, evaluate_jax
        from acdzero_jax.loading import load_policy_fn

        act, params, _ = load_policy_fn(snap)
        info = json.loads((snap / "policy.json").read_text())
        if self.runner is None:
            self.runner = episode_runner(CC4Env(), act, collect_for_metrics, with_params=True)
        t0 = time.time()
        scores = np.asarray(evaluate_jax(act, self.episodes, self.seed, min(self.episodes, 50), params=params,
                                         runner=self.runner, progress=False)["scores"], np.float64)
        row = {"snapshot": snap.name, "update": info["update"], "env_steps": info["env_steps"],
               "train_seconds": train_seconds, "score": float(scores.mean()),
               "score_se": float(scores.std(ddof=1) / np.sqrt(len(scores))) if len(scores) > 1 else 0.0,
               "episodes": len(scores), "seed": self.seed, "seconds": time.time() - t0}
        with self.path.open("a") as f:
            f.write(json.dumps(row) + "\n")
        rows = [json.loads(line) for line in self.path.read_text().splitlines() if line.strip()]
        best = max(rows, key=lambda r: r["score"])
        (self.path.parent / "validation_best.json").write_text(json.dumps(best, indent=1))
        return row


class Logger:
    """metrics.jsonl writer (truncates lines beyond ``start_update`` on resume) + console/tqdm, with
    the time left at the recent pace and the latest validation score (``--validate``)."""

    def __init__(self, out: Path, start_update: int, total_updates: int, progress: bool,
                 max_minutes: float | None = None):
        self.path = out / "metrics.jsonl"
        _truncate_jsonl(self.path, start_update)
        # a wall-clock budget (--max-minutes) bounds the time left: its seconds not yet trained
        self.budget = None
        if max_minutes is not None:
            lines = self.path.read_text().splitlines() if self.path.exists() else []
            self.budget = 60 * max_minutes - sum(json.loads(l)["seconds"] for l in lines if l.strip())
        self.f = self.path.open("a")
        self.total, self.recent, self.val, self.score = total_updates, [], None, float("nan")
        self.bar = None
        if progress:
            try:
                from tqdm import tqdm

                self.bar = tqdm(total=total_updates, initial=start_update, unit="upd", dynamic_ncols=True)
            except ImportError:
                pass

    def validated(self, row: dict):
        """Show a snapshot's validation score from now on (and say it once)."""
        self.val = row
        msg = (f"validation {row['snapshot']}: {row['score']:.1f} +- {row['score_se']:.1f} "
               f"({row['episodes']} episodes, seed {row['seed']}, {row['seconds']:.0f}s)")
        (self.bar.write if self.bar is not None else print)(msg)

    def log(self, row: dict):
        self.f.write(json.dumps(row) + "\n")
        self.f.flush()
        if not math.isnan(row["score"]):
            self.score = row["score"]  # the last finished training episodes' mean (episodes end every ~500 steps)
        self.recent = (self.recent + [row["seconds"]])[-50:]
        left = (self.total - row["update"]) * sum(self.recent) / len(self.recent)
        if self.budget is not None:
            self.budget -= row["seconds"]
            left = max(0.0, min(left, self.budget))
        post = {"steps": row["env_steps"], "eps": row["episodes_total"],
                "score": "-" if math.isnan(self.score) else f"{self.score:.0f}",
                **({"val": f"{self.val['score']:.0f}@{self.val['snapshot']}"} if self.val else {}),
                **({"ent": f"{row['entropy']:.2f}"} if "entropy" in row else {}),
                "sps": f"{row['env_steps_per_s']:.0f}", "left": f"{int(left // 3600)}h{int(left % 3600 // 60):02d}m"}
        if self.bar is not None:
            self.bar.set_postfix(post, refresh=False)
            self.bar.update(1)
        else:
            print(f"update {row['update']}: " + " ".join(f"{k}={v}" for k, v in post.items()), flush=True)

    def close(self):
        if self.bar is not None:
            self.bar.close()
        self.f.close()


def train_run(cfg, meta_cfg, out: Path, args) -> int:
    import jax
    import numpy as np

    from acdzero_jax import checkpoint as ckpt
    from acdzero_jax.training import make_trainer
    from acdzero_jax.training.parallel import barrier, gather, jit_sharded, place

    trainer = make_trainer(cfg)
    init_j, update_j, shardings = jit_sharded(trainer.init, trainer.update, cfg.n_envs, cfg.devices)
    run_obs = ckpt.obs_version("mlp" if cfg.algo == "dqn_flat" else cfg.net)
    seed = meta_cfg["seed"]
    runner = init_j(jax.random.key(seed))
    episodes_total, start = 0, 0
    main_process = jax.process_index() == 0
    if args.resume:
        try:
            restored, meta = ckpt.load_state(out, gather(runner), obs=run_obs)
        except ckpt.CheckpointError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        runner = place(restored, shardings)
        start, episodes_total = int(meta["update"]), int(meta["episodes_total"])
        print(f"resumed {out} at update {start} ({meta['env_steps']} env-steps)")
        if main_process:
            (out / ckpt.DIVERGED_FILE).unlink(missing_ok=True)  # it trains on from its last good state
    elif meta_cfg.get("init_from"):
        src = meta_cfg["init_from"]
        try:
            params, _, added = ckpt.load_policy_into(src, gather(runner).params, expect={"algo": cfg.algo}, obs=run_obs)
        except ckpt.CheckpointError as e:
            print(f"error: --init-from: {e}", file=sys.stderr)
            return 2
        runner = place(gather(runner).replace(params=params), shardings)
        print(f"initialised from {src}" + (f" (new parameters: {', '.join(added)})" if added else ""))
    n_updates = cfg.n_updates
    what = (f"Q-network h{cfg.dqn.hidden}" if cfg.algo == "dqn_flat" else
            f"{'search ' + cfg.search.policy if cfg.uses_search else 'no search'}, net {cfg.net.representation} "
            f"h{cfg.net.hidden}")
    print(f"training {cfg.algo}{'/' + cfg.ablate if cfg.ablate else ''} ({what}) for {n_updates} updates x "
          f"{cfg.steps_per_update} env-steps -> {out}", flush=True)
    log = Logger(out, start, n_updates, progress=not args.no_progress, max_minutes=args.max_minutes) \
        if main_process else None
    validator = Validator(out, args.validate, args.validate_seed, start) if main_process and args.validate else None
    all_finite = jax.jit(lambda p: jax.tree.reduce(lambda a, x: a & jax.numpy.isfinite(x).all(), p, True))
    train_seconds = sum(json.loads(l)["seconds"] for l in (out / "metrics.jsonl").read_text().splitlines()
                        if l.strip()) if main_process else 0.0
    t_start = time.time()
    if jax.process_count() > 1:  # compile first, then start the first update's collectives together
        update_j = update_j.lower(runner).compile()
        barrier("cc4_train:compiled")
    last_saved = start
    compile_s = None
    done = start  # updates done so far
    diverged = False  # a non-finite value stopped the run
    if args.max_minutes is not None and train_seconds >= 60 * args.max_minutes:
        print(f"the run has had its {args.max_minutes:g} minutes of training (--max-minutes); nothing to train",
              flush=True)
        n_updates = start
    try:
        for u in range(start, n_updates):
            t0 = time.time()
            runner, m = update_j(runner)
            m = jax.device_get(m)
            dt = time.time() - t0
            train_seconds += dt
            if compile_s is None:
                compile_s = dt
            bad = sorted(k for k in ("loss", "ppo", "value", "grad_norm", "entropy", "kl_distill")
                         if k in m and not np.isfinite(np.asarray(m[k])).all())
            if bad or not bool(all_finite(runner.params)):
                what = f"metric(s) {', '.join(bad)}" if bad else "the parameters"
                if main_process:
                    (out / ckpt.DIVERGED_FILE).write_text(json.dumps(
                        {"update": u + 1, "what": what, "last_checkpoint": last_saved,
                         "train_seconds": train_seconds - dt}, indent=1))
                where = (f"The last checkpoint ({out / 'checkpoint'}, update {last_saved}) is the last good state: "
                         "lower lr or change the configuration, then --resume." if last_saved else
                         "No checkpoint was written before it: start again with a lower lr or another configuration.")
                print(f"error: non-finite {what} at update {u + 1}; stopping without saving this update. {where}",
                      file=sys.stderr, flush=True)
                diverged = True
                break
            episodes_total += int(m["episodes"])
            row = {"update": u + 1, "env_steps": int(runner.env_steps), "episodes": int(m["episodes"]),
                   "episodes_total": episodes_total,
                   "score": float(m["score_sum"] / m["episodes"]) if m["episodes"] else float("nan"),
                   "env_steps_per_s": cfg.steps_per_update / dt, "decisions_per_s": float(m["decisions"]) / dt,
                   "seconds": dt, **{k: float(v) for k, v in m.items() if k not in ("episodes", "score_sum")}}
            if main_process:
                log.log(row)
            if args.snapshot_every and (u + 1) % args.snapshot_every == 0:
                params = gather(runner.params)  # a collective: every process takes part
                if main_process:
                    snap = save_snapshot(out, params, cfg, u + 1, int(runner.env_steps), train_seconds, run_obs)
                    if args.validate:
                        log.validated(validator(snap, train_seconds))
            done = u + 1
            out_of_time = args.max_minutes is not None and train_seconds >= 60 * args.max_minutes
            if (u + 1) % args.checkpoint_every == 0 or u + 1 == n_updates or out_of_time:
                state = gather(runner)
                if main_process:
                    ckpt.save_state(out, state, {"update": u + 1, "env_steps": int(runner.env_steps),
                                                 "episodes_total": episodes_total, **run_obs})
                last_saved = u + 1
            if out_of_time:
                print(f"stopping at update {u + 1}: {train_seconds / 60:.1f} minutes of training reached the "
                      f"budget (--max-minutes {args.max_minutes:g})", flush=True)
                break
    finally:
        if log is not None:
            log.close()
    if diverged:  # the curve up to the last good update; no policy (the last good one is in snapshots/)
        if main_process:
            plot_learning_curve(out)
        return 3
    from acdzero_jax.config import to_dict

    params = gather(runner.params)
    if not main_process:
        return 0
    ckpt.save_policy(out, params, {"algo": cfg.algo, "ablate": cfg.ablate, "train": to_dict(cfg), **run_obs,
                                                 "update": done, "env_steps": int(runner.env_steps)})
    png = plot_learning_curve(out)
    wall = time.time() - t_start
    print(f"done: {done - start} updates in {wall:.0f}s (first update incl. compilation {compile_s or 0:.1f}s)")
    print(f"run folder: {out}  (config.json, metrics.jsonl, checkpoint/, policy.msgpack{', ' + png.name if png else ''})")
    return 0


def save_snapshot(out: Path, params, cfg, update: int, env_steps: int, train_seconds: float, obs: dict) -> Path:
    """The policy after ``update`` as a small run folder ``out/snapshots/uNNNNNN``."""
    from acdzero_jax import checkpoint as ckpt
    from acdzero_jax.config import to_dict

    d = out / "snapshots" / f"u{update:06d}"
    d.mkdir(parents=True, exist_ok=True)
    (d / "config.json").write_text((out / "config.json").read_text())
    ckpt.save_policy(d, params, {"algo": cfg.algo, "ablate": cfg.ablate, "train": to_dict(cfg), **obs, "update": update,
                                 "env_steps": env_steps, "train_seconds": train_seconds})
    return d


def plot_learning_curve(out: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from acdzero_jax.checkpoint import read_metrics

    rows = read_metrics(out)  # metrics.jsonl, or an archived run's metrics.jsonl.gz
    if not rows:
        return None
    steps = np.array([r["env_steps"] for r in rows])
    score = np.array([r["score"] for r in rows], dtype=float)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    ok = ~np.isnan(score)
    if ok.any():
        axes[0].plot(steps[ok], score[ok], ".", alpha=0.4, label="episodes finished in the update")
        if ok.sum() >= 5:
            k = max(1, ok.sum() // 10)
            roll = np.convolve(score[ok], np.ones(k) / k, mode="valid")
            axes[0].plot(steps[ok][k - 1:], roll, "-", label=f"rolling mean ({k})")
        axes[0].legend()
    else:
        axes[0].text(0.5, 0.5, "no episode finished yet\n(499 steps per episode)", ha="center", va="center",
                     transform=axes[0].transAxes)
    axes[0].set(xlabel="env steps", ylabel="training episode score (498 steps)", title="score")
    for key in ("loss", "ppo", "kl_distill", "value"):
        if key in rows[0]:
            axes[1].plot(steps, [r[key] for r in rows], label=key)
    axes[1].set(xlabel="env steps", title="losses", yscale="symlog")
    axes[1].legend()
    fig.tight_layout()
    png = out / "learning_curve.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


if __name__ == "__main__":
    sys.exit(main())
