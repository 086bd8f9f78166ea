"""Turn a run folder (or a reference policy name) into an acting function for evaluation.

Also the evaluation command's flags and flow (``cc4_eval``, reused by ``cc4_view`` and
``red_teams``): the policy named by ``--checkpoint`` / ``--policy`` with ``--search``,
``--greedy``, ``--blind``..., evaluated on ``--env`` (``acdzero_jax.evaluation.engines``).
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import sys
from pathlib import Path

import jax

from acdzero_jax import checkpoint as ckpt


def load_run_config(run_dir: str | Path):
    from acdzero_jax.config import from_dict

    p = Path(run_dir) / "config.json"
    if not p.exists():
        raise ckpt.CheckpointError(f"{run_dir} is not a run folder (no config.json)")
    try:
        meta = json.loads(p.read_text())
        return from_dict(meta["train"]), meta
    except (KeyError, TypeError, ValueError) as e:
        raise ckpt.CheckpointError(f"{p}: not a valid run config ({e})") from e


def with_search_settings(cfg, items) -> "TrainConfig":
    """``cfg`` with its ``SearchConfig`` fields changed by ``key=value`` strings (validated)."""
    from acdzero_jax.config import apply_overrides
    from acdzero_jax.agent.search import SearchConfig

    keys = [f.name for f in dataclasses.fields(SearchConfig)]
    for item in items:
        key = item.split("=", 1)[0].strip()
        if "=" not in item or key not in keys:
            raise ValueError(f"search setting {item!r}: expected key=value with key one of {', '.join(keys)}")
    return apply_overrides(cfg, [f"search.{x.strip()}" for x in items])  # SearchConfig checks the result


def load_act(run_dir: str | Path, search: bool = False, expect_algo: str | None = None, greedy: bool = False,
             search_explore: bool = False, search_set: tuple[str, ...] = ()):
    """``(act(obs, key) -> (flat actions int32[5], messages bool[5, 8]), info)`` for one environment.

    ``search=True`` runs the MCTS at evaluation temperature (ACDZero only; with ``search_explore``
    with its training-time exploration instead); otherwise the
    distilled actor acts alone (the paper's deployment mode), sampling from its policy unless
    ``greedy``. DQN policies are always greedy. ``search_set`` changes the search's settings for
    this evaluation (``SearchConfig`` fields as ``key=value``, e.g. ``num_simulations=64``); the
    networks are the checkpoint's.
    """
    act, params, info = load_policy_fn(run_dir, search, expect_algo, greedy, search_explore, search_set)
    return functools.partial(act, params), info


REFERENCE_FILE = "reference.json"  # a submission's policy/ folder naming a reference policy instead of a run
DEPLOY_FILE = "deploy.json"  # a submission's policy/ folder: how the run's networks act ({"search": true}: the MCTS)


def deploys_search(policy_dir: str | Path) -> bool:
    """Whether a submission's ``policy/`` folder acts with the search (its ``deploy.json``; none: the actor)."""
    deploy = Path(policy_dir) / DEPLOY_FILE
    if not deploy.exists():
        return False
    try:
        search = json.loads(deploy.read_text())["search"]
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise ckpt.CheckpointError(f"{deploy}: expected {{\"search\": true|false}} ({e})") from e
    if not isinstance(search, bool):
        raise ckpt.CheckpointError(f"{deploy}: \"search\" must be true or false, not {search!r}")
    return search


def load_submission_act(policy_dir: str | Path):
    """``(act(obs, key), info)`` for a CC4 submission's ``policy/`` folder: a trained run's files
    (``build_submission --checkpoint``; its distilled actor, or the search over its networks when
    ``deploy.json`` says ``{"search": true}``, ``build_submission --search``), or ``reference.json``
    naming a reference policy (``build_submission --policy NAME``; blue's view only, like every
    reference policy)."""
    ref = Path(policy_dir) / REFERENCE_FILE
    if not ref.exists():
        search = deploys_search(policy_dir)
        act, info = load_act(policy_dir, search=search)
        return act, {**info, "search": search}
    from acdzero_jax.envs.cc4.policies import get_policy
    from acdzero_jax.envs.cc4.rollout import policy_from_reference

    try:
        name = json.loads(ref.read_text())["policy"]
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise ckpt.CheckpointError(f"{ref}: expected {{\"policy\": NAME}} ({e})") from e
    return policy_from_reference(get_policy(name)), {"policy": name}


def load_policy_fn(run_dir: str | Path, search: bool = False, expect_algo: str | None = None, greedy: bool = False,
                   search_explore: bool = False, search_set: tuple[str, ...] = ()):
    """``(act(params, obs, key), params, info)``: :func:`load_act` with the parameters as an argument,
    so one compiled evaluation serves every checkpoint of a configuration (e.g. a run's snapshots)."""
    cfg, meta = load_run_config(run_dir)
    if search_set:
        if not search:
            raise ValueError("search settings (--search-set) need --search")
        cfg = with_search_settings(cfg, search_set)
    if expect_algo and cfg.algo != expect_algo:
        raise ckpt.CheckpointError(f"{run_dir}: checkpoint is algo {cfg.algo!r}, expected {expect_algo!r}")
    if cfg.algo == "dqn_flat":
        from acdzero_jax.training.dqn import QNet, dqn_policy
        import jax.numpy as jnp
        from acdzero_jax.envs.cc4.obs_flat import FLAT_SIZE

        net = QNet(cfg.dqn.hidden)
        tmpl = jax.vmap(lambda k: net.init(k, jnp.zeros(FLAT_SIZE)))(jax.random.split(jax.random.key(0), 5))
        params, info = ckpt.load_policy(run_dir, tmpl, expect={"algo": cfg.algo}, obs=ckpt.obs_version("mlp"))
        if search:
            raise ValueError("--search needs an ACDZero checkpoint (this one is dqn_flat)")
        return (lambda p, obs, key: dqn_policy(cfg, p)(obs, key)), params, {**info, "config": meta}
    if search and not cfg.uses_search:
        raise ValueError(f"--search needs an ACDZero checkpoint trained with search (this one: {cfg.algo} "
                         f"{cfg.ablate}); its dynamics model is not trained for planning")
    agents, params, info = _load_agents(run_dir, cfg)

    def act(p, obs, key):
        return agents.act(p, obs, key, search=search, greedy=greedy, search_explore=search_explore)

    return act, params, {**info, "config": meta}


def load_agents(run_dir: str | Path):
    """``(agents, params, info)``: a graph/MLP checkpoint's :class:`~acdzero_jax.agent.ACDZeroAgents`
    and parameters, for tools that need more than acting (the actor's policy, its values)."""
    cfg, meta = load_run_config(run_dir)
    if cfg.algo == "dqn_flat":
        raise ckpt.CheckpointError(f"{run_dir}: a dqn_flat checkpoint has no actor-critic agents")
    agents, params, info = _load_agents(run_dir, cfg)
    return agents, params, {**info, "config": meta}


def _load_agents(run_dir, cfg):
    from acdzero_jax.agent.agents import ACDZeroAgents
    from acdzero_jax.agent.networks import make_networks

    nets = make_networks(cfg.net)
    tmpl = jax.vmap(nets.init)(jax.random.split(jax.random.key(0), 5))
    params, info = ckpt.load_policy(run_dir, tmpl, expect={"algo": cfg.algo}, obs=ckpt.obs_version(cfg.net))
    return ACDZeroAgents(nets, cfg.search, messages=cfg.messages), params, info


def add_search_args(p: argparse.ArgumentParser):
    """The flags that make a checkpoint act with its search (``cc4_eval`` and ``cc4_view``)."""
    p.add_argument("--search", action="store_true", help="act with MCTS (temperature 0.1) instead of the actor")
    p.add_argument("--search-explore", action="store_true",
                   help="with --search: search as in training (root noise / Gumbel noise, temperature 1), sampling")
    p.add_argument("--search-set", action="append", default=[], metavar="KEY=VALUE",
                   help="with --search: change a search setting for this evaluation (a SearchConfig field, "
                        "e.g. --search-set num_simulations=64; repeatable); recorded in the report")


def check_search_args(p: argparse.ArgumentParser, a):
    if a.search_explore and not a.search:
        p.error("--search-explore needs --search")
    if a.search_set and not a.search:
        p.error("--search-set needs --search")


def eval_parser(description: str = "Evaluate a checkpoint (or a reference policy) with the official CC4 protocol."):
    """The flags of ``python -m experiments.cc4_eval`` (checked by :func:`check_eval_args`)."""
    from acdzero_jax.envs.cc4.constants import RED_TEAMS
    from acdzero_jax.envs.cc4.policies import POLICIES
    from acdzero_jax.evaluation.engines import ENGINES

    p = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="run folder with config.json and policy.msgpack")
    src.add_argument("--policy", choices=sorted(POLICIES), help="a reference policy")
    src.add_argument("--ceiling", metavar="NAME",
                     help="a ceiling: a rule set told the true red sessions, never a defender "
                          "(acdzero_jax.envs.cc4.ceilings: perfect_detection, restore_everywhere, ...)")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    add_search_args(p)
    p.add_argument("--greedy", action="store_true", help="the actor takes its argmax instead of sampling")
    p.add_argument("--blind", action="store_true",
                   help="blind the policy: no event bits, no alert memory, no messages (rollout.blind_observation)")
    p.add_argument("--hide-analyse", action="store_true",
                   help="hide what the policy's own Analyses found (rollout.unanalysed_observation)")
    p.add_argument("--red", choices=list(RED_TEAMS), default="fsm",
                   help="red agent class: fsm = FiniteStateRedAgent (official), discovery_fsm = DiscoveryFSRed, "
                        "sleep = SleepAgent, random_select = RandomSelectRedAgent")
    p.add_argument("--env", choices=list(ENGINES), default="jax", help="simulator to evaluate on")
    p.add_argument("--batch", type=int, default=50, help="episodes in parallel per chunk (jax)")
    p.add_argument("--expect-algo", default=None, help="fail unless the checkpoint is this algorithm")
    p.add_argument("--out", default=None, help="write the report here (JSON)")
    p.add_argument("--record", default=None, metavar="DIR",
                   help="also write one episode record per episode here (for experiments.cc4_view)")
    return p


def check_eval_args(p: argparse.ArgumentParser, a):
    if a.episodes < 1:
        p.error("--episodes must be >= 1")
    if (a.blind or a.hide_analyse) and a.env != "jax":
        p.error("--blind and --hide-analyse run on the embedded simulator only (--env jax)")
    if getattr(a, "ceiling", None):
        from acdzero_jax.evaluation.ceiling_runner import CEILING_NAMES

        if a.ceiling not in CEILING_NAMES:
            p.error(f"--ceiling {a.ceiling!r}: unknown; choose one of {', '.join(CEILING_NAMES)}")
        if a.blind or a.hide_analyse or a.search or a.greedy:
            p.error("--ceiling takes none of --blind, --hide-analyse, --search, --greedy (it is a rule set told the truth)")
    check_search_args(p, a)
    return a


def load_policy(args):
    """``(act, info, title)`` for ``--checkpoint`` / ``--policy`` with ``--search``, ``--greedy``,
    ``--blind``...: the one loading path of every engine (``CheckpointError`` / ``ValueError``).
    A ``--ceiling``'s ``act(obs, truth, key)`` comes from its own runner (``info["ceiling"]``)."""
    if getattr(args, "ceiling", None):
        from acdzero_jax.evaluation.ceiling_runner import load_ceiling

        return load_ceiling(args.ceiling)
    if args.policy:
        from acdzero_jax.envs.cc4.policies import get_policy
        from acdzero_jax.envs.cc4.rollout import policy_from_reference

        act, info, title = policy_from_reference(get_policy(args.policy)), {"policy": args.policy}, args.policy
    else:
        act, info = load_act(args.checkpoint, search=args.search, expect_algo=args.expect_algo,
                             greedy=args.greedy, search_explore=args.search_explore,
                             search_set=tuple(args.search_set))
        mode = ("search (exploring)" if args.search_explore else "search") if args.search else (
            "greedy actor" if args.greedy else "actor")
        title = f"{args.checkpoint} ({info['algo']}, {mode}{''.join(', ' + x for x in args.search_set)})"
    if args.blind:
        from acdzero_jax.envs.cc4.rollout import blinded

        act, title = blinded(act), title + " [blinded]"
    if args.hide_analyse:
        from acdzero_jax.envs.cc4.rollout import unanalysed

        act, title = unanalysed(act), title + " [Analyse results hidden]"
    return act, info, title


def load_and_evaluate(args):
    """``(report, info, title)`` of ``args``' policy on its engine, or ``None`` after printing a
    clear error (a bad checkpoint, a wrong flag combination, CybORG missing)."""
    from acdzero_jax.checkpoint import CheckpointError
    from acdzero_jax.envs.cyborg_bridge import CybORGUnavailable
    from acdzero_jax.runtime import enable_compilation_cache

    enable_compilation_cache()
    try:
        act, info, title = load_policy(args)
        print(f"evaluating {title} on {args.env} for {args.episodes} episodes (seed {args.seed})", flush=True)
        from acdzero_jax.evaluation.engines import evaluate

        return evaluate(act, args.env, args.episodes, args.seed, getattr(args, "batch", 50),
                        record=title if args.record else "", red=args.red,
                        sees_truth="ceiling" in info), info, title
    except (CheckpointError, ValueError, CybORGUnavailable) as e:
        print(f"error: {e}", file=sys.stderr)
        return None


def evaluate_and_write(args, command: str) -> int:
    """``cc4_eval``'s flow for parsed ``args``: evaluate, write the report (``--out``) and the
    records (``--record``), print the summary; 0, or 2 after a clear error."""
    from acdzero_jax.evaluation.engines import print_report

    done = load_and_evaluate(args)
    if done is None:
        return 2
    report, info, title = done
    records = report.pop("records", None)
    if records is not None:
        from acdzero_jax.evaluation.episode import write_records

        paths = write_records(args.record, records)
        print(f"wrote {len(paths)} episode records to {args.record}/ (view: python -m experiments.cc4_view "
              f"--record {paths[0]} --out episode.html)")
    report.update({"env": args.env, "seed": args.seed, "search": args.search,
                   "search_explore": args.search_explore, "search_set": list(args.search_set), "greedy": args.greedy, "blind": args.blind,
                   "hide_analyse": args.hide_analyse, "red": args.red,
                   "source": args.checkpoint or (f"ceiling:{args.ceiling}" if getattr(args, "ceiling", None)
                                                 else f"policy:{args.policy}"),
                   "algo": info.get("algo", args.policy), "ablate": info.get("ablate", ""),
                   "command": command})
    if args.out:  # written before printing, so a report is never lost
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(report, indent=1))
    print_report(report, title)
    if args.out:
        print(f"wrote {args.out}")
    return 0
