"""JaxMARL's own IPPO / MAPPO baseline files, unmodified, trained on the simulator and evaluated.

    python -m experiments.studies.jaxmarl_baseline --file PATH/JaxMARL/baselines/IPPO/ippo_rnn.py \
        --config experiments/studies/jaxmarl_configs/ippo_rnn_cc4.yaml --seed 0 --out results/jaxmarl/ippo-s0
    python -m experiments.studies.jaxmarl_baseline --file PATH/JaxMARL/baselines/MAPPO/mappo_rnn.py \
        --config experiments/studies/jaxmarl_configs/mappo_rnn_cc4.yaml --seed 0 --out results/jaxmarl/mappo-s0

``--file`` is a baseline file of github:FLAIROx/JaxMARL (fetched, never committed here; it imports
distrax, hydra, omegaconf and wandb, which this package does not need). Its ``make_train(config)``
runs as written: the only change is the environment's name and config (``ENV_NAME: CC4``; the YAML
beside this script holds the rest of the file's own defaults), and ``jaxmarl.make("CC4", **kwargs)``
returning ``envs.cc4.jaxmarl_env.CC4MultiAgentEnv``. ``--set KEY=VALUE`` overrides a config value
(e.g. ``TOTAL_TIMESTEPS=1e6``). After training (one jitted call, as the file's own ``main`` runs it),
the actor is evaluated by the official protocol on ``--val-seed`` (50 episodes) and ``--eval-seed``
(100 episodes): the episodes ``cc4_eval --seed`` plays (the same environment keys), sampled from
the actor's distribution as its file samples, with its GRU state carried over the episode. Writes
``OUT/config.json`` (the config as run, the file, its git commit where it has one), ``OUT/params.msgpack``
(the actor's parameters), ``OUT/eval_val<seed>.json`` and ``OUT/eval.json`` (``cc4_eval``-like
reports: ``scores`` per episode and the interpretable metrics) and the training throughput.
``--evaluate-only`` evaluates the actor saved in ``--out`` again (its file and config as trained),
rewriting only the two reports.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

CONFIGS = Path(__file__).parent / "jaxmarl_configs"


def _parse_value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        try:
            return float(text)
        except ValueError:
            return text


def load_config(path: str, overrides: list[str]) -> dict:
    from omegaconf import OmegaConf  # as the files' own hydra mains read their YAML (5e-4 is a float)

    if not Path(path).exists():
        raise ValueError(f"no config file {path}")
    config = OmegaConf.to_container(OmegaConf.load(path))
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"--set takes KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        if k not in config:
            raise ValueError(f"--set {k}: not a key of {path} (keys: {sorted(config)})")
        config[k] = _parse_value(v)
    return config


def load_baseline(path: str):
    """The baseline file as a module (its own imports resolve from its folder)."""
    p = Path(path)
    if not p.exists() or p.suffix != ".py":
        raise ValueError(f"--file {path}: not a Python file")
    sys.path.insert(0, str(p.parent))
    spec = importlib.util.spec_from_file_location(f"jaxmarl_baseline_{p.stem}", p)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if not hasattr(module, "make_train"):
        raise ValueError(f"{path} defines no make_train(config)")
    return module


def register_cc4():
    """``jaxmarl.make("CC4", **kwargs)`` -> ``CC4MultiAgentEnv``; every other name as JaxMARL makes it."""
    import jaxmarl

    from acdzero_jax.envs.cc4 import CC4Config
    from acdzero_jax.envs.cc4.jaxmarl_env import CC4MultiAgentEnv

    make = getattr(jaxmarl.make, "__wrapped__", jaxmarl.make)

    def make_env(name, **kwargs):
        if name == "CC4":
            observation = kwargs.pop("observation", "flat")
            return CC4MultiAgentEnv(CC4Config(**kwargs), observation=observation)
        return make(name, **kwargs)

    make_env.__wrapped__ = make
    jaxmarl.make = make_env


def _actor(module, train_state_tree, config):
    """(params, apply, hidden_size, hidden init) of the trained actor (IPPO: its actor-critic)."""
    states = train_state_tree[0][0]  # outs["runner_state"] = ((train_states, env_state, ...), update count)
    actor = states[0] if isinstance(states, tuple) else states
    hidden = int(config.get("GRU_HIDDEN_DIM", config.get("HIDDEN_SIZE")))
    return actor.params, actor.apply_fn, hidden, module.ScannedRNN.initialize_carry


def evaluate(module, params, apply_fn, hidden, init_carry, seed: int, episodes: int, batch: int = 50) -> dict:
    """``cc4_eval``-like report of ``episodes`` episodes with ``cc4_eval``'s keys
    (rollout.run_episodes_chunked): the official scores and the interpretable metrics."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from acdzero_jax.envs.cc4 import CC4Config
    from acdzero_jax.envs.cc4 import constants as C
    from acdzero_jax.envs.cc4.jaxmarl_env import AGENTS, CC4MultiAgentEnv
    from acdzero_jax.envs.cc4.scoring import episode_score
    from acdzero_jax.evaluation.protocol import collect_for_metrics, metrics_from, score_stats

    env = CC4MultiAgentEnv(CC4Config())
    T = env.config.episode_length

    def episode(key):
        k_reset, k_run = jax.random.split(key)
        obs, state = env.reset(k_reset)
        h = init_carry(len(AGENTS), hidden)

        def step(carry, k):
            obs, state, h = carry
            k_pol, k_env = jax.random.split(k)
            x = jnp.stack([obs[a] for a in AGENTS])
            out = apply_fn(params, h, (x[None], jnp.zeros((1, len(AGENTS)), bool)))
            h, pi = out[0], out[1]
            act = {a: pi.sample(seed=k_pol)[0][i] for i, a in enumerate(AGENTS)}
            # the same step through the simulator itself, for its per-step record (the metrics)
            executed, _ = env.executed_actions(state, act)
            _, ts = env.env.step(state.env_state, executed, jnp.zeros((C.N_BLUE, C.MESSAGE_BITS), bool), k_env)
            obs, state, reward, _, _ = env.step_env(k_env, state, act)
            return (obs, state, h), (reward[AGENTS[0]], collect_for_metrics(ts))

        _, (rewards, collected) = jax.lax.scan(step, (obs, state, h), jax.random.split(k_run, T))
        return episode_score(rewards, env.config.steps - 2), collected

    run = jax.jit(jax.vmap(episode))
    scores, parts = [], []
    for k in jax.random.split(jax.random.key(seed), (episodes + batch - 1) // batch):
        s, col = jax.device_get(run(jax.random.split(k, min(batch, episodes - len(scores)))))
        scores += [float(x) for x in s]
        parts.append(col)
    collected = {key: np.concatenate([c[key] for c in parts]) for key in parts[0]}
    return {**score_stats(scores), "metrics": metrics_from(collected)}


def trained_actor(module, config, params_file: Path):
    """``(params, apply_fn, hidden, init_carry)`` of a saved actor: the file's own network, built by
    its ``make_train`` for one update (the shapes), with the saved parameters."""
    import jax
    from flax import serialization

    tiny = dict(config, TOTAL_TIMESTEPS=int(config["NUM_STEPS"]) * int(config["NUM_ENVS"]))
    outs = jax.jit(module.make_train(tiny))(jax.random.PRNGKey(0))
    params, apply_fn, hidden, init_carry = _actor(module, outs["runner_state"], tiny)
    return serialization.from_bytes(params, params_file.read_bytes()), apply_fn, hidden, init_carry


def write_reports(module, actor, a, env_steps: int, command: str, out: Path):
    for seed, n, name in ((a.val_seed, a.val_episodes, f"eval_val{a.val_seed}.json"), (a.eval_seed, a.episodes, "eval.json")):
        report = evaluate(module, *actor, seed, n)
        report.update({"env": "jax", "seed": seed, "red": "fsm", "source": f"jaxmarl:{Path(a.file).stem}",
                       "env_steps": env_steps, "command": command})
        (out / name).write_text(json.dumps(report, indent=1))
        print(f"seed {seed}: {report['score_mean']:.1f} +- {report['score_se']:.1f} (n={n}) -> {out / name}", flush=True)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--file", required=True, help="a JaxMARL baseline file (baselines/IPPO/ippo_rnn.py, MAPPO/mappo_rnn.py)")
    p.add_argument("--config", required=True, help="its config for CC4 (experiments/studies/jaxmarl_configs/*.yaml)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--val-seed", type=int, default=777)
    p.add_argument("--val-episodes", type=int, default=50)
    p.add_argument("--eval-seed", type=int, default=12345)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--out", required=True)
    p.add_argument("--evaluate-only", action="store_true",
                   help="no training: evaluate the actor saved in --out (its params.msgpack and config.json) again")
    a = p.parse_args(argv)
    try:
        config = load_config(a.config, a.set)
        module = load_baseline(a.file)
    except (ValueError, ImportError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    import jax
    from flax import serialization

    from acdzero_jax.runtime import enable_compilation_cache

    enable_compilation_cache()
    register_cc4()
    config["SEED"] = a.seed
    out = Path(a.out)
    if a.evaluate_only:
        if not (out / "params.msgpack").exists() or not (out / "config.json").exists():
            print(f"error: --evaluate-only: {out} holds no trained actor (params.msgpack, config.json)", file=sys.stderr)
            return 2
        saved = json.loads((out / "config.json").read_text())
        config = dict(saved["config"])
        actor = trained_actor(module, config, out / "params.msgpack")
        command = saved["command"]  # the reports stay those of the run; re-evaluated by this code
        print(f"evaluating the actor of {out} (trained by: {command})", flush=True)
        write_reports(module, actor, a, int(saved["env_steps"]), command, out)
        return 0
    out.mkdir(parents=True, exist_ok=True)
    commit = subprocess.run(["git", "-C", str(Path(a.file).parent), "rev-parse", "HEAD"], capture_output=True,
                            text=True).stdout.strip() or None
    command = "python -m experiments.studies.jaxmarl_baseline " + " ".join(sys.argv[1:] if argv is None else argv)
    print(f"training {Path(a.file).name} (JaxMARL {commit or 'commit unknown'}) on CC4, seed {a.seed}", flush=True)
    t0 = time.time()
    train = jax.jit(module.make_train(config))  # the file's own make_train: config gains NUM_UPDATES etc.
    outs = jax.block_until_ready(train(jax.random.PRNGKey(a.seed)))
    wall = time.time() - t0
    env_steps = int(config["NUM_UPDATES"]) * int(config["NUM_STEPS"]) * int(config["NUM_ENVS"])
    print(f"trained {env_steps:,} env-steps in {wall:.0f}s ({env_steps / wall:,.0f} env-steps/s incl. compilation)",
          flush=True)
    params, apply_fn, hidden, init_carry = _actor(module, outs["runner_state"], config)
    (out / "params.msgpack").write_bytes(serialization.to_bytes(params))
    (out / "config.json").write_text(json.dumps({
        "file": str(a.file), "jaxmarl_commit": commit, "config": {k: v for k, v in config.items()
                                                                  if isinstance(v, (int, float, str, bool, dict, list))},
        "seed": a.seed, "env_steps": env_steps, "train_wall_seconds": wall, "env_steps_per_s": env_steps / wall,
        "command": command}, indent=1))
    write_reports(module, (params, apply_fn, hidden, init_carry), a, env_steps, command, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
