"""A published CC4 submission's own code, unmodified, on either engine.

    python -m experiments.run_submission --submission PATH/punch_analyse_restore_v1 --env jax \
        --episodes 100 --seed 12345 --out results/published/punch_v1-ours.json
    python -m experiments.run_submission --submission PATH/punch_analyse_restore_v1 --env cyborg \
        --episodes 30 --seed 12345 --out results/published/punch_v1-cyborg.json

``--submission`` is a folder in the format of CybORG's ``Evaluation/evaluation.py`` (``submission.py``
with ``Submission.AGENTS`` and ``Submission.wrap``). On CybORG (``--env cyborg``) it runs through its
own wrapper and the official loop (``evaluation.cyborg.run_submission_cyborg``). On the simulator
(``--env jax``) its agents get what that wrapper hands them, made from the blue view
(``envs.cc4.submission_env``; ``--handing raw`` for wrappers that hand the fixed action space and the
raw observation through ``action_space``, ``fixed`` for BlueFixedActionWrapper subclasses whose agents
get the raw observation and return CybORG action objects, ``mae`` for EnterpriseMAE unchanged). Importing the agents needs what they import
(CybORG, for agents derived from its ``BaseAgent``). Writes the score statistics, the breakdown by
type x zone x phase on both engines and, on the simulator, the interpretable metrics.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
from pathlib import Path

import numpy as np


def load_submission(folder: str):
    """The ``Submission`` class of ``folder/submission.py`` (its folder first on ``sys.path``, so its
    flat imports resolve, as CybORG's evaluation loads it)."""
    path = Path(folder) / "submission.py"
    if not path.exists():
        raise ValueError(f"{folder} is not a submission folder (no submission.py)")
    sys.path.insert(0, str(Path(folder).resolve()))
    for name in [m for m in sys.modules if m == "submission" or m.startswith("submission.")]:
        del sys.modules[name]  # this repository's own submission/ package must not shadow it
    spec = importlib.util.spec_from_file_location("submission", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["submission"] = module
    spec.loader.exec_module(module)
    if not hasattr(module, "Submission") or not hasattr(module.Submission, "AGENTS"):
        raise ValueError(f"{path} defines no Submission with AGENTS")
    return module.Submission


def jax_report(results) -> dict:
    from acdzero_jax.envs.cc4.state import StepInfo  # noqa: F401  (the fields read below)
    from acdzero_jax.evaluation.protocol import breakdown_dict, metrics_from

    rb, eb, rc, collected = [], [], [], {k: [] for k in ("red_any", "red_root", "exists", "verb", "had_red",
                                                         "red_left", "impacts", "impacts_exec")}
    for r in results:
        x = r["extras"]
        p = np.asarray(x.phase)
        rb.append(np.stack([x.reward_by_type[p == k].sum(0) for k in range(3)]))
        eb.append(np.stack([x.events_by_type[p == k].sum(0) for k in range(3)]))
        rc.append(np.array([x.restore_cost[p == k].sum() for k in range(3)]))
        for k, v in (("red_any", x.host_red_user | x.host_red_root), ("red_root", x.host_red_root),
                     ("exists", x.host_exists), ("verb", x.blue_exec_verb), ("had_red", x.blue_exec_had_red),
                     ("red_left", x.blue_exec_red_left), ("impacts", x.impacts_success),
                     ("impacts_exec", x.impacts_executed)):
            collected[k].append(np.asarray(v))
    return {"breakdown": breakdown_dict(np.stack(rb), np.stack(eb), np.stack(rc)),
            "metrics": metrics_from({k: np.stack(v) for k, v in collected.items()})}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--submission", required=True, help="a submission folder (submission.py with Submission)")
    p.add_argument("--env", choices=["jax", "cyborg"], default="jax")
    p.add_argument("--handing", choices=["raw", "fixed", "mae"], default="raw",
                   help="what the wrapper hands the agents on the simulator: raw (EnterpriseMAE handing the fixed "
                        "action space and raw observation through action_space), fixed (BlueFixedActionWrapper "
                        "and its subclasses: the raw observation; actions may be CybORG objects), mae (vectors)")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=12345)
    p.add_argument("--red", choices=["fsm", "discovery_fsm", "sleep", "random_select"], default="fsm")
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    if a.episodes < 1:
        p.error("--episodes must be >= 1")
    from acdzero_jax.envs.cyborg_bridge import CybORGUnavailable
    from acdzero_jax.evaluation.protocol import breakdown_dict, score_stats

    t0 = time.time()
    try:
        sub = load_submission(a.submission)
        log = lambda m: print(m, flush=True)  # noqa: E731
        if a.env == "cyborg":
            from acdzero_jax.evaluation.cyborg import run_submission_cyborg

            results = run_submission_cyborg(sub, a.episodes, a.seed, red=a.red, log=log)
            stack = lambda k: np.stack([r[k] for r in results])  # noqa: E731
            extra = {"breakdown": breakdown_dict(stack("reward_breakdown"), stack("event_breakdown"),
                                                 stack("restore_cost"))}
        else:
            from acdzero_jax.envs.cc4 import CC4Config
            from acdzero_jax.envs.cc4.submission_env import play_submission
            from acdzero_jax.runtime import enable_compilation_cache

            enable_compilation_cache()
            results = play_submission(sub.AGENTS, a.episodes, a.seed, a.handing, log=log,
                                      config=CC4Config(red_team=a.red))
            extra = jax_report(results)
    except (ValueError, ImportError, CybORGUnavailable) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    report = score_stats([r["score"] for r in results])
    report.update(extra)
    report.update({"env": a.env, "seed": a.seed, "red": a.red, "source": f"submission:{Path(a.submission).name}",
                   "handing": a.handing if a.env == "jax" else "its own wrapper", "wall_seconds": time.time() - t0,
                   "command": "python -m experiments.run_submission " + " ".join(sys.argv[1:] if argv is None else argv)})
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(report, indent=1))
    print(f"\n{report['source']} on {a.env}: {report['score_mean']:.1f} +- {report['score_se']:.1f} (se, n={report['episodes']})")
    if a.out:
        print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
