"""A triage entry's own code against ``policies.alert_triage``, decision by decision, on the same states.

    python -m experiments.studies.triage_parity --submission PATH/heuristic_v0_3 --episodes 100 --seed 12345 \
        --out results/triage/parity_v0_3_12345.json

Plays the entry (a CC4 submission folder whose wrapper subclasses BlueFixedActionWrapper, such as
``siljakluge/ExplainabilityCC4``'s heuristic; ``--handing fixed``) on the simulator with
``play_submission``, the episodes ``cc4_eval --seed`` plays. At every step where an agent is idle
its submission is compared with ``alert_triage_target`` on the same blue observation: it *agrees*
when ``alert_triage`` could have taken it (the action is in the target's support). A disagreement
is classified by the rule that differs:

* ``router``: a host action on a router (outside the fixed action space; our simulator runs it as
  Sleeps of the verb's duration, see ``envs.cc4.submission_env``);
* ``order``: the same verb as ``alert_triage``'s tier but another host (FIFO queues and a rotation
  against "servers first", "most recently analysed" and "analysed longest ago");
* ``<ours> -> <theirs>``: another verb (a different rule decides the tier).

Writes the counts per class and per agent, the score and the command; the note beside the entry's
rows in RESULTS.md says what each class moves in the score (the variants of ``alert_triage``).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np


class TriageParity:
    """``on_step`` for ``play_submission``: counts agreements with ``alert_triage`` by class."""

    def __init__(self, options=None):
        import jax

        from acdzero_jax.envs.cc4 import policies

        opts = options or policies.TriageOptions()
        self._target = jax.jit(lambda o: policies.alert_triage_target(o, o.action_mask, opts))
        self.counts, self.by_agent = Counter(), Counter()

    def classify(self, obs, submitted) -> list:
        """Per agent: None (no submission: busy or absent), "agree", or the class of the disagreement."""
        from acdzero_jax.envs.cc4 import actions as A
        from acdzero_jax.envs.cc4 import constants as C

        target = None
        out = []
        for i, sub in enumerate(submitted):
            if sub is None:
                out.append(None)
                continue
            if isinstance(sub, tuple):
                out.append("router")
                continue
            if target is None:
                target = np.asarray(self._target(obs))
            support = np.where(target[i] > 0)[0]
            if target[i, sub] > 0:
                out.append("agree")
            else:
                ours = {C.BLUE_VERB_NAMES[A.ACTION_VERB[i, j]] for j in support}
                theirs = C.BLUE_VERB_NAMES[A.ACTION_VERB[i, sub]]
                out.append("order" if theirs in ours else f"{'/'.join(sorted(ours))} -> {theirs}")
        return out

    def __call__(self, obs, submitted):
        for i, c in enumerate(self.classify(obs, submitted)):
            if c is not None:
                self.counts[c] += 1
                self.by_agent[(i, c)] += 1

    def summary(self) -> dict:
        from acdzero_jax.envs.cc4.constants import BLUE_AGENT_NAMES

        n = sum(self.counts.values())
        return {"decisions": n, "agree_fraction": self.counts["agree"] / n if n else float("nan"),
                "classes": dict(self.counts.most_common()),
                "by_agent": {name: {c: k for (j, c), k in sorted(self.by_agent.items()) if j == i}
                             for i, name in enumerate(BLUE_AGENT_NAMES)}}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--submission", required=True, help="a submission folder (submission.py with Submission)")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=12345)
    p.add_argument("--out", default=None, help="JSON report")
    a = p.parse_args(argv)
    if a.episodes < 1:
        p.error("--episodes must be >= 1")
    from acdzero_jax.envs.cc4.submission_env import play_submission
    from acdzero_jax.evaluation.protocol import score_stats
    from acdzero_jax.runtime import enable_compilation_cache
    from experiments.run_submission import load_submission

    enable_compilation_cache()
    t0 = time.time()
    try:
        sub = load_submission(a.submission)
    except (ValueError, ImportError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    parity = TriageParity()
    results = play_submission(sub.AGENTS, a.episodes, a.seed, "fixed", log=lambda m: print(m, flush=True),
                              on_step=parity)
    report = {"source": f"submission:{Path(a.submission).name}", "seed": a.seed, "against": "alert_triage",
              **score_stats([r["score"] for r in results]), **parity.summary(), "wall_seconds": time.time() - t0,
              "command": "python -m experiments.studies.triage_parity " + " ".join(sys.argv[1:] if argv is None else argv)}
    print(f"\n{report['source']}: {report['score_mean']:.1f} +- {report['score_se']:.1f} (n={report['episodes']}); "
          f"agrees with alert_triage on {100 * report['agree_fraction']:.1f} % of {report['decisions']} decisions")
    for c, k in report["classes"].items():
        print(f"  {c:40s} {k:7d}")
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(report, indent=1))
        print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
