"""Evaluate a checkpoint (or a reference policy) with the official CC4 protocol.

    python -m experiments.cc4_eval --checkpoint results/checkpoints/cpu-seed0 --episodes 100 --out eval.json
    python -m experiments.cc4_eval --checkpoint DIR --search          # acting with the search
    python -m experiments.cc4_eval --policy blind_recover --episodes 5 --record episodes/   # + records
    python -m experiments.cc4_eval --policy sleep --episodes 100      # reference policies
    python -m experiments.cc4_eval --checkpoint DIR --blind           # the same policy without its alerts
    python -m experiments.cc4_eval --env cyborg --checkpoint DIR --episodes 10   # on the original CybORG

Reports mean, std, standard error, min/max of the score (sum of the first 498 step rewards per
episode, fresh topology each episode), its breakdown by type x zone x phase, and the metrics of
``acdzero_jax.evaluation`` (definitions in the README), as a printed table and JSON.
``--record DIR`` also writes each episode's record (``acdzero_jax.episode``; one JSON per episode)
for ``experiments.cc4_view``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from acdzero_jax.envs.cc4.constants import RED_TEAMS
from acdzero_jax.envs.cc4.policies import POLICIES as POLICY_NAMES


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


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="run folder with config.json and policy.msgpack")
    src.add_argument("--policy", choices=sorted(POLICY_NAMES), help="a reference policy")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    add_search_args(p)
    p.add_argument("--greedy", action="store_true", help="the actor takes its argmax instead of sampling")
    p.add_argument("--blind", action="store_true",
                   help="blind the policy: no event bits, no alert memory, no messages (rollout.blind_observation)")
    p.add_argument("--red", choices=list(RED_TEAMS), default="fsm",
                   help="red agent class: fsm = FiniteStateRedAgent (official), discovery_fsm = DiscoveryFSRed, "
                        "sleep = SleepAgent, random_select = RandomSelectRedAgent")
    p.add_argument("--env", choices=["jax", "cyborg"], default="jax", help="simulator to evaluate on")
    p.add_argument("--batch", type=int, default=50, help="episodes in parallel per chunk (jax)")
    p.add_argument("--expect-algo", default=None, help="fail unless the checkpoint is this algorithm")
    p.add_argument("--out", default=None, help="write the report here (JSON)")
    p.add_argument("--record", default=None, metavar="DIR",
                   help="also write one episode record per episode here (for experiments.cc4_view)")
    a = p.parse_args(argv)
    if a.episodes < 1:
        p.error("--episodes must be >= 1")
    if a.blind and a.env != "jax":
        p.error("--blind runs on the embedded simulator only (--env jax)")
    check_search_args(p, a)
    return a


def evaluate_jax(act, episodes: int, seed: int, batch: int, params=None, runner=None, record: str = "",
                 red: str = "fsm") -> dict:
    """Official-protocol report of ``act(obs, key)`` (or ``act(params, obs, key)`` with ``params``;
    ``runner``: a compiled ``rollout.episode_runner`` to reuse). ``record``: also keep each
    episode's record (``acdzero_jax.episode``) under ``report["records"]``, labelled with it.
    ``red``: the red team (``CC4Config.red_team``)."""
    from acdzero_jax.envs.cc4 import CC4Config, CC4Env
    from acdzero_jax.envs.cc4.rollout import run_episodes_chunked
    from acdzero_jax.episode import collect_for_record, records_from
    from acdzero_jax.evaluation import breakdown_dict, collect_for_metrics, metrics_from, score_stats

    collect = (lambda ts: {**collect_for_metrics(ts), **collect_for_record(ts)}) if record else collect_for_metrics
    t0 = time.time()
    chunks = run_episodes_chunked(CC4Env(CC4Config(red_team=red)), act, seed, episodes, batch, collect=collect,
                                  log=lambda m: print(m, flush=True), params=params, runner=runner)
    cat = lambda f: np.concatenate([f(c) for c in chunks])  # noqa: E731
    collected = {key: cat(lambda c: c.collected[key]) for key in chunks[0].collected}
    report = score_stats(cat(lambda c: c.score))
    report["breakdown"] = breakdown_dict(cat(lambda c: c.reward_breakdown), cat(lambda c: c.event_breakdown),
                                         cat(lambda c: c.restore_cost))
    report["metrics"] = metrics_from(collected)
    report["wall_seconds"] = time.time() - t0
    if record:
        report["records"] = records_from(collected, cat(lambda c: c.score), engine="jax", source=record, seed=seed)
    return report


def load_policy(args):
    """``(act, info, title)`` for ``--checkpoint`` / ``--policy`` with ``--search``, ``--greedy``,
    ``--blind``...: the one loading path of every engine (``CheckpointError`` / ``ValueError``)."""
    if args.policy:
        from acdzero_jax.envs.cc4.policies import get_policy
        from acdzero_jax.envs.cc4.rollout import policy_from_reference

        act, info, title = policy_from_reference(get_policy(args.policy)), {"policy": args.policy}, args.policy
    else:
        from acdzero_jax.loading import load_act

        act, info = load_act(args.checkpoint, search=args.search, expect_algo=args.expect_algo,
                             greedy=args.greedy, search_explore=args.search_explore,
                             search_set=tuple(args.search_set))
        mode = ("search (exploring)" if args.search_explore else "search") if args.search else (
            "greedy actor" if args.greedy else "actor")
        title = f"{args.checkpoint} ({info['algo']}, {mode}{''.join(', ' + x for x in args.search_set)})"
    if args.blind:
        from acdzero_jax.envs.cc4.rollout import blinded

        act, title = blinded(act), title + " [blinded]"
    return act, info, title


def evaluate(act, title: str, args) -> dict:
    """The report of ``act`` on ``args.env`` (records under ``report["records"]`` with ``--record``)."""
    if args.env == "cyborg":
        from acdzero_jax.envs.cyborg_adapter import evaluate_cyborg

        return evaluate_cyborg(act, args.episodes, args.seed, record=title if args.record else "", red=args.red)
    return evaluate_jax(act, args.episodes, args.seed, args.batch, record=title if args.record else "", red=args.red)


def print_report(rep: dict, title: str):
    m = rep["metrics"]
    print(f"\n{title}")
    print(f"score: mean {rep['score_mean']:.1f}  std {rep['score_std']:.1f}  se {rep['score_se']:.1f}  "
          f"min {rep['score_min']:.0f}  max {rep['score_max']:.0f}  (n={rep['episodes']})")
    print(f"{'clean hosts':22s} {m['clean_hosts']:.3f}     {'non-escalated':22s} {m['non_escalated']:.3f}")
    print(f"{'recovery precision':22s} {m['recovery_precision']:.3f}     {'recovery error %':22s} {m['recovery_error']:.1f}")
    print(f"{'mean TTR (steps)':22s} {m['mean_ttr']:.1f}      {'impacts / episode':22s} {m['impact_count']:.2f}")
    b = rep["breakdown"]
    if "by_type" in b:  # not computed on CybORG
        print("reward by type: " + ", ".join(f"{k} {v:.1f}" for k, v in b["by_type"].items())
              + f", restore cost {b['restore_cost']:.1f}")


def load_and_evaluate(args):
    """``(report, info, title)`` of ``args``' policy on its engine, or ``None`` after printing a
    clear error (a bad checkpoint, a wrong flag combination, CybORG missing)."""
    from acdzero_jax.checkpoint import CheckpointError
    from acdzero_jax.envs.cyborg_adapter import CybORGUnavailable
    from acdzero_jax.runtime import enable_compilation_cache

    enable_compilation_cache()
    try:
        act, info, title = load_policy(args)
        print(f"evaluating {title} on {args.env} for {args.episodes} episodes (seed {args.seed})", flush=True)
        return evaluate(act, title, args), info, title
    except (CheckpointError, ValueError, CybORGUnavailable) as e:
        print(f"error: {e}", file=sys.stderr)
        return None


def main(argv=None):
    args = parse_args(argv)
    done = load_and_evaluate(args)
    if done is None:
        return 2
    report, info, title = done
    records = report.pop("records", None)
    if records is not None:
        from acdzero_jax.episode import write_records

        paths = write_records(args.record, records)
        print(f"wrote {len(paths)} episode records to {args.record}/ (view: python -m experiments.cc4_view "
              f"--record {paths[0]} --out episode.html)")
    report.update({"env": args.env, "seed": args.seed, "search": args.search,
                   "search_explore": args.search_explore, "search_set": list(args.search_set), "greedy": args.greedy, "blind": args.blind, "red": args.red,
                   "source": args.checkpoint or f"policy:{args.policy}",
                   "algo": info.get("algo", args.policy), "ablate": info.get("ablate", ""),
                   "command": "python -m experiments.cc4_eval " + " ".join(sys.argv[1:] if argv is None else argv)})
    if args.out:  # written before printing, so a report is never lost
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(report, indent=1))
    print_report(report, title)
    if args.out:
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
