"""Policy search at the simulator's speed: tune a rule set (``envs.cc4.rules``) over thousands of episodes.

    python -m experiments.policy_search --generations 60 --out results/policy_search/cem-s0
    python -m experiments.policy_search --generations 80 --out results/policy_search/cem-s0 --resume
    python -m experiments.policy_search --generations 40 --detection perfect --out results/policy_search/perfect-s0

The cross-entropy method over the family's parameter vector (a diagonal Gaussian, started at
``alert_triage``'s point): each generation draws ``--population`` vectors, plays every one on the
same ``--episodes`` fresh episodes (common random numbers: one set of episode keys per generation,
new every generation, drawn from ``--seed``; never the validation or evaluation seeds), and refits
the Gaussian to the ``--elite`` best. The current mean and ``alert_triage`` are always in the
population, so each generation's line says where the mean stands against the heuristic, paired.
A progress line per generation (best, mean, the mean vector's score - alert_triage's, episodes/s),
``log.jsonl`` and ``state.json`` after each (``--resume`` continues exactly; ``--generations`` is
the total). After the last generation the candidates (the mean vector of every tenth and the last
generation and the ten best vectors seen) are played on ``--val-episodes`` episodes of the
validation seed ``--val-seed`` (777) beside ``alert_triage``; the best there is ``best.json``. The
evaluation seed (12345) is never played here: ``cc4_eval --policy tuned_triage`` reports it.

``--detection perfect`` searches the same family told the true red sessions (a ceiling, through
``evaluation.ceiling_runner``): what of a rule set's gap is detection, what is action.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from acdzero_jax.envs.cc4 import rules
from acdzero_jax.envs.cc4.env import CC4Config, CC4Env
from acdzero_jax.envs.cc4.rollout import run_episodes
from acdzero_jax.evaluation.stats import mean_ci

SCHEMA = 1


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="run folder (state.json, log.jsonl, best.json)")
    p.add_argument("--generations", type=int, default=60, help="total generations (with --resume: up to this many)")
    p.add_argument("--population", type=int, default=32, help="vectors per generation (incl. the mean and alert_triage)")
    p.add_argument("--elite", type=int, default=8, help="best vectors the Gaussian is refitted to")
    p.add_argument("--episodes", type=int, default=64, help="episodes per vector per generation (common to all)")
    p.add_argument("--sigma", type=float, default=10.0, help="initial standard deviation of the weights")
    p.add_argument("--sigma-decoys", type=float, default=1.0, help="initial standard deviation of max_decoys")
    p.add_argument("--min-sigma", type=float, default=0.5, help="floor of every standard deviation (keeps exploring)")
    p.add_argument("--smoothing", type=float, default=0.7, help="weight of the refit in the new mean / std")
    p.add_argument("--chunk", type=int, default=8, help="vectors played in parallel per call (memory)")
    p.add_argument("--seed", type=int, default=0, help="the search's seed (its episodes and draws)")
    p.add_argument("--detection", choices=("blue", "perfect"), default="blue",
                   help="blue: the defenders' view; perfect: told the true red sessions (a ceiling)")
    p.add_argument("--val-seed", type=int, default=777, help="validation seed the final choice is made on")
    p.add_argument("--val-episodes", type=int, default=200)
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    a = p.parse_args(argv)
    for name in ("generations", "population", "elite", "episodes", "chunk", "val_episodes"):
        if getattr(a, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    if not 2 < a.population or not 1 <= a.elite <= a.population:
        p.error("--population must be > 2 and --elite within [1, population]")
    if a.sigma <= 0 or a.sigma_decoys <= 0 or a.min_sigma < 0 or not 0 < a.smoothing <= 1:
        p.error("--sigma, --sigma-decoys must be > 0, --min-sigma >= 0 and --smoothing in (0, 1]")
    if a.val_seed == 12345:
        p.error("--val-seed 12345 is the evaluation seed: choose on a validation seed (777)")
    return a


def make_scorer(detection: str, episodes: int, chunk: int):
    """Jitted ``(params f32[c, P], key) -> scores f32[c, episodes]``: each vector on the same episodes."""
    env = CC4Env(CC4Config())
    if detection == "perfect":
        from acdzero_jax.evaluation.ceiling_runner import told_the_truth

        def act(params):
            return lambda obs, truth, k: (rules.rule_policy(params, told_the_truth(obs, truth), obs.action_mask, k),
                                          jnp.zeros((5, 8), bool))
    else:
        def act(params):
            return lambda obs, k: (rules.rule_policy(params, obs, obs.action_mask, k), jnp.zeros((5, 8), bool))

    def one(params, key):
        return run_episodes(env, act(params), key, episodes, sees_truth=detection == "perfect").score

    return jax.jit(jax.vmap(one, in_axes=(0, None)))


def score_all(scorer, params: np.ndarray, key, chunk: int) -> np.ndarray:
    """f32[n, episodes]: every vector of ``params`` [n, P] on the episodes of ``key`` (padded chunks)."""
    out = []
    for i in range(0, len(params), chunk):
        part = params[i:i + chunk]
        pad = np.concatenate([part, np.repeat(part[-1:], chunk - len(part), 0)]) if len(part) < chunk else part
        out.append(np.asarray(scorer(jnp.asarray(pad, jnp.float32), key))[:len(part)])
    return np.concatenate(out)


def _initial_state(a) -> dict:
    std = np.full(rules.N_PARAMS, a.sigma)
    std[rules.INDEX["max_decoys"]] = a.sigma_decoys
    return {"schema": SCHEMA, "generation": 0, "mean": rules.triage_params().tolist(), "std": std.tolist(),
            "hall": [], "seconds": 0.0, "episodes_played": 0}


CONFIG_KEYS = ("population", "elite", "episodes", "sigma", "sigma_decoys", "min_sigma", "smoothing", "seed", "detection")


def generation(state: dict, a, scorer) -> dict:
    """One CEM generation from ``state`` (returns the new state and this generation's log line)."""
    g = state["generation"]
    key = jax.random.fold_in(jax.random.key(a.seed), g)
    k_draw, k_episodes = jax.random.split(key)
    mean, std = np.asarray(state["mean"]), np.asarray(state["std"])
    draws = mean + std * np.asarray(jax.random.normal(k_draw, (a.population - 2, rules.N_PARAMS)))
    draws[:, rules.INDEX["max_decoys"]] = np.clip(draws[:, rules.INDEX["max_decoys"]], 0.0, 4.0)
    pop = np.concatenate([mean[None], rules.triage_params()[None], draws]).astype(np.float32)
    t0 = time.time()
    scores = score_all(scorer, pop, k_episodes, a.chunk)  # [P, E]
    seconds = time.time() - t0
    means = scores.mean(1)
    order = np.argsort(-means)
    elite = pop[order[:a.elite]]
    new_mean = a.smoothing * elite.mean(0) + (1 - a.smoothing) * mean
    new_std = np.maximum(a.smoothing * elite.std(0) + (1 - a.smoothing) * std, a.min_sigma)
    diff = mean_ci(scores[0] - scores[1])  # the mean vector - alert_triage, paired over the episodes
    line = {"generation": g, "best": float(means[order[0]]), "population_mean": float(means.mean()),
            "mean_vector": float(means[0]), "alert_triage": float(means[1]),
            "mean_minus_triage": diff["mean"], "mean_minus_triage_se": diff["se"],
            "std_mean": float(new_std.mean()), "episodes_per_s": float(scores.size / seconds), "seconds": seconds}
    hall = state["hall"] + [{"generation": g, "params": pop[i].tolist(), "train_score": float(means[i]),
                             "role": "mean" if i == 0 else "draw"} for i in (order[:3].tolist() + [0])
                            if i != 1]
    hall = sorted({json.dumps(h["params"]): h for h in hall}.values(), key=lambda h: -h["train_score"])[:50]
    means_hist = state.get("means", []) + [{"generation": g, "params": mean.tolist(), "train_score": float(means[0])}]
    new = {**state, "generation": g + 1, "mean": new_mean.tolist(), "std": new_std.tolist(), "hall": hall,
           "means": means_hist, "seconds": state["seconds"] + seconds,
           "episodes_played": state["episodes_played"] + int(scores.size)}
    return new, line


def validate(state: dict, a) -> dict:
    """The final choice: candidates on ``--val-episodes`` of ``--val-seed`` beside alert_triage."""
    final = {"generation": state["generation"], "params": state["mean"], "train_score": None, "role": "final mean"}
    picks = [final] + [{**m, "role": "generation mean"} for m in state.get("means", []) if m["generation"] % 10 == 0] \
        + state["hall"][:10]
    uniq = list({json.dumps(np.round(p["params"], 6).tolist()): p for p in picks}.values())
    scorer = make_scorer(a.detection, a.val_episodes, a.chunk)
    pop = np.array([rules.triage_params()] + [p["params"] for p in uniq], np.float32)
    scores = score_all(scorer, pop, jax.random.key(a.val_seed), a.chunk)
    base = scores[0]
    rows = []
    for p, s in zip(uniq, scores[1:]):
        own, d = mean_ci(s), mean_ci(s - base)
        rows.append({**p, "val_score": own["mean"], "val_se": own["se"],
                     "val_minus_triage": d["mean"], "val_minus_triage_se": d["se"]})
    rows.sort(key=lambda r: -r["val_score"])
    best = rows[0]
    return {"schema": SCHEMA, "detection": a.detection, "val_seed": a.val_seed, "val_episodes": a.val_episodes,
            "alert_triage_val": float(base.mean()), "params": rules.as_dict(best["params"]), "chosen": best,
            "candidates": rows}


def main(argv=None):
    a = parse_args(argv)
    out = Path(a.out)
    state_path, log_path = out / "state.json", out / "log.jsonl"
    config = {k: getattr(a, k) for k in CONFIG_KEYS}
    if a.resume:
        if not state_path.is_file():
            print(f"error: --resume: {state_path} not found (start without --resume)", file=sys.stderr)
            return 2
        state = json.loads(state_path.read_text())
        saved = json.loads((out / "config.json").read_text())
        if saved != config:
            changed = {k: (saved.get(k), v) for k, v in config.items() if saved.get(k) != v}
            print(f"error: --resume with other settings than the run's: {changed}", file=sys.stderr)
            return 2
    else:
        if state_path.exists():
            print(f"error: {out} already holds a search (use --resume, or another --out)", file=sys.stderr)
            return 2
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(json.dumps(config, indent=1))
        state = _initial_state(a)
        log_path.write_text("")
    scorer = make_scorer(a.detection, a.episodes, a.chunk)
    print(f"policy search ({a.detection} detection): generation {state['generation']} -> {a.generations}, "
          f"{a.population} vectors x {a.episodes} episodes", flush=True)
    while state["generation"] < a.generations:
        state, line = generation(state, a, scorer)
        tmp = state_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(state))
        tmp.replace(state_path)
        with log_path.open("a") as f:
            f.write(json.dumps(line) + "\n")
        print(f"gen {line['generation']:4d}  best {line['best']:8.1f}  population {line['population_mean']:8.1f}  "
              f"mean vector {line['mean_vector']:8.1f} ({line['mean_minus_triage']:+.1f} +- "
              f"{line['mean_minus_triage_se']:.1f} vs alert_triage)  {line['episodes_per_s']:.0f} episodes/s", flush=True)
    if not (out / "best.json").exists() or (json.loads((out / "best.json").read_text()).get("generations") != state["generation"]):
        result = validate(state, a)
        result.update({"generations": state["generation"], "seconds": state["seconds"],
                       "episodes_played": state["episodes_played"],
                       "command": "python -m experiments.policy_search " + " ".join(sys.argv[1:] if argv is None else argv)})
        (out / "best.json").write_text(json.dumps(result, indent=1))
        c = result["chosen"]
        print(f"chosen on {a.val_episodes} episodes of seed {a.val_seed}: {c['val_score']:.1f} +- {c['val_se']:.1f} "
              f"({c['val_minus_triage']:+.1f} +- {c['val_minus_triage_se']:.1f} vs alert_triage, paired); "
              f"wrote {out / 'best.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
