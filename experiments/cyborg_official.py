"""CybORG's official evaluation loop on a submission folder, keeping the episodes' scores instead of every observation.

    python -m experiments.cyborg_official SUBMISSION --seed 12345 --max-eps 100 --out results/keep/cyborg_official_12345

Runs the original's own ``CybORG.Evaluation.evaluation.run_evaluation`` (CC4's official protocol:
its episodes from ``--seed``, 500 steps, FiniteStateRedAgent, the submission's own agents and
wrapper) with ``write_to_file=False``. The loop otherwise keeps every observation of every episode
in memory for its ``full.txt`` log; for an entry whose observations are large (KEEP's graphs) that
exhausts a 24 GiB machine within ~20 episodes. The scores are the loop's own: its list of
per-episode rewards is read where it computes their standard deviation. Prints a progress line per
episode; writes ``OUT/summary.json`` in the official file's layout (``reward.mean`` /
``reward.stdev``) plus ``scores`` (per episode) and how it ran, and ``OUT/summary.txt``. Needs
CybORG (cage-challenge-4) installed; the submission's own dependencies are its own.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from datetime import datetime
from pathlib import Path


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("submission", help="a CC4 submission folder (its submission.py defines Submission)")
    p.add_argument("--seed", type=int, default=12345)
    p.add_argument("--max-eps", type=int, default=100, help="episodes (the official protocol: 100)")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    if a.max_eps < 2:
        p.error("--max-eps must be >= 2 (the loop reports a standard deviation)")
    return a


def main(argv=None):
    args = parse_args(argv)
    if not (Path(args.submission) / "submission.py").exists():
        print(f"error: {args.submission}: not a submission folder (no submission.py)", file=sys.stderr)
        return 2
    from acdzero_jax.envs.cyborg_bridge import CybORGUnavailable, import_cyborg

    try:
        import_cyborg()
    except CybORGUnavailable as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    from CybORG.Evaluation import evaluation as official

    scores, t0 = [], time.time()

    def stdev(values):  # the loop's per-episode rewards, where it takes their standard deviation
        scores.extend(values)
        return statistics.stdev(values)

    official.stdev = stdev
    submission = official.load_submission(str(Path(args.submission).resolve()))
    wrap, episodes = submission.wrap, [0]

    def wrapped(env):  # the submission's own wrapper; its reset also prints a progress line
        env = wrap(env)
        reset = env.reset

        def reset_with_progress(*a, **k):
            if episodes[0]:
                print(f"  [{episodes[0]}/{args.max_eps} episodes] {time.time() - t0:7.0f}s", flush=True)
            episodes[0] += 1
            return reset(*a, **k)

        env.reset = reset_with_progress
        return env

    submission.wrap = wrapped
    start = datetime.now()
    official.run_evaluation(submission, log_path=str(Path(args.out).resolve()) + "/", max_eps=args.max_eps,
                            write_to_file=False, seed=args.seed)
    end = datetime.now()
    if len(scores) != args.max_eps:
        print(f"error: the loop reported {len(scores)} episode scores, expected {args.max_eps}", file=sys.stderr)
        return 1
    report = {
        "submission": {"author": submission.NAME, "team": submission.TEAM, "technique": submission.TECHNIQUE,
                       "folder": str(args.submission)},
        "parameters": {"seed": args.seed, "episode_length": 500, "max_episodes": args.max_eps},  # run_evaluation's
        "time": {"start": str(start), "end": str(end), "elapsed": str(end - start)},
        "reward": {"mean": statistics.mean(scores), "stdev": statistics.stdev(scores)},
        "scores": scores, "write_to_file": False,
        "agents": {a: str(v) for a, v in submission.AGENTS.items()},
        "command": "python -m experiments.cyborg_official " + " ".join(sys.argv[1:] if argv is None else argv)}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(report, indent=1))
    r = report["reward"]
    (out / "summary.txt").write_text(f"{submission.NAME} ({submission.TEAM}), CybORG official loop, seed {args.seed}, "
                                     f"{args.max_eps} episodes: {r['mean']:.2f} (std {r['stdev']:.2f})\n")
    print(f"{submission.NAME}: {r['mean']:.2f} (std {r['stdev']:.2f}) over {args.max_eps} episodes; wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
