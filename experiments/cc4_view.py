"""See an episode: a self-contained HTML viewer (and a static figure) of one CC4 episode.

    python -m experiments.cc4_view --policy blind_recover --seed 0 --out episode.html --png episode.png
    python -m experiments.cc4_view --checkpoint results/checkpoints/cpu-seed0 --seed 12345 --out episode.html
    python -m experiments.cc4_view --record episodes/episode_0003.json --out episode.html   # from cc4_eval --record
    python -m experiments.cc4_view --env cyborg --policy sleep --seed 1000 --out cyborg.html   # needs CybORG

Plays ``--episodes`` episodes (default 1) of the official protocol from ``--seed`` on the chosen
engine -- the same episodes as ``cc4_eval`` with the same ``--seed``, ``--episodes`` and
``--batch`` -- and shows episode ``--episode`` of them. The page embeds the episode record and
makes no network request (``acdzero_jax.evaluation.viewer``); ``--save-record`` also writes the record.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from acdzero_jax.envs.cc4.policies import POLICIES as POLICY_NAMES
from acdzero_jax.loading import add_search_args, check_search_args


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="run folder with config.json and policy.msgpack")
    src.add_argument("--policy", choices=sorted(POLICY_NAMES), help="a reference policy")
    src.add_argument("--record", help="an episode record (cc4_eval --record DIR writes them)")
    p.add_argument("--env", choices=["jax", "sim", "cyborg"], default="jax", help="engine (sim = jax)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--episodes", type=int, default=1, help="episodes played (as cc4_eval --episodes)")
    p.add_argument("--episode", type=int, default=0, help="which of them to show")
    p.add_argument("--batch", type=int, default=50, help="episodes in parallel per chunk (jax; as cc4_eval)")
    add_search_args(p)
    p.add_argument("--greedy", action="store_true", help="the actor takes its argmax instead of sampling")
    p.add_argument("--blind", action="store_true", help="the policy without its alerts (rollout.blind_observation)")
    p.add_argument("--hide-analyse", action="store_true",
                   help="the policy without what its Analyses found (rollout.unanalysed_observation)")
    p.add_argument("--expect-algo", default=None)
    p.add_argument("--red", choices=["fsm"], default="fsm", help="red agents (the FiniteStateRedAgent)")
    p.add_argument("--out", required=True, help="the HTML page to write")
    p.add_argument("--png", default=None, help="also write a static summary figure here")
    p.add_argument("--save-record", default=None, help="also write the episode record (JSON) here")
    a = p.parse_args(argv)
    if a.env == "sim":
        a.env = "jax"
    if a.episodes < 1 or not 0 <= a.episode < a.episodes:
        p.error(f"--episode must be in [0, --episodes) (got {a.episode} of {a.episodes})")
    check_search_args(p, a)
    if (a.blind or a.hide_analyse) and a.env != "jax":
        p.error("--blind and --hide-analyse run on the embedded simulator only (--env jax)")
    return a


def main(argv=None):
    args = parse_args(argv)
    from acdzero_jax.evaluation.episode import load_record
    from acdzero_jax.evaluation.viewer import render_html, summary_figure

    if args.record:
        try:
            rec = load_record(args.record)
        except ValueError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    else:
        from acdzero_jax.loading import load_and_evaluate

        args.record = True  # evaluate() keeps the records
        done = load_and_evaluate(args)
        if done is None:
            return 2
        report = done[0]
        rec = report["records"][args.episode]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(render_html(rec))
    print(f"wrote {out} (episode {rec['episode']} of seed {rec['seed']}, score {rec['score']:.1f}, {rec['engine']})")
    if args.save_record:
        Path(args.save_record).parent.mkdir(parents=True, exist_ok=True)
        Path(args.save_record).write_text(json.dumps(rec, separators=(",", ":")))
        print(f"wrote {args.save_record}")
    if args.png:
        summary_figure(rec, args.png)
        print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
