"""Copy a trained policy into the CAGE Challenge 4 submission folder.

    python -m experiments.build_submission --checkpoint results/checkpoints/strong-seed0 [--search] [--out submission]
    python -m experiments.build_submission --policy tuned_triage --out runs/sub_tuned_triage

With ``--search`` the submission acts with the MCTS over the run's learned model
(``cc4_eval --search``; ``policy/deploy.json``), otherwise with its distilled actor alone. A reference policy (``--policy``: one of ``cc4_eval --policy``'s names) is written as
``policy/reference.json`` naming it; the submission then runs that rule set on blue's view.
Without ``--out`` the repository's ``submission/`` folder is filled; any other folder gets a copy
of ``submission.py`` beside ``policy/``.

Then, in an environment with CybORG 4.0 and acdzero_jax installed:
    python -m CybORG.Evaluation.evaluation --max-eps 2 submission/ /tmp/out
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

FILES = ("config.json", "policy.json", "policy.msgpack")


def main(argv=None):
    from acdzero_jax.loading import DEPLOY_FILE, REFERENCE_FILE, load_run_config

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    src_group = p.add_mutually_exclusive_group(required=True)
    src_group.add_argument("--checkpoint", help="a trained run folder (or a reported policy's)")
    src_group.add_argument("--policy", help="a reference policy name (e.g. tuned_triage)")
    p.add_argument("--search", action="store_true",
                   help="act with the MCTS over the run's learned model (cc4_eval --search), not the actor alone")
    p.add_argument("--out", default="submission")
    a = p.parse_args(argv)
    if a.search and a.policy is not None:
        print("error: --search needs --checkpoint (a reference policy does not search)", file=sys.stderr)
        return 2
    dst = Path(a.out) / "policy"
    if a.policy is not None:
        from acdzero_jax.envs.cc4.policies import POLICIES

        if a.policy not in POLICIES:
            print(f"error: --policy {a.policy!r} is not a reference policy; choose one of {sorted(POLICIES)}",
                  file=sys.stderr)
            return 2
    else:
        src = Path(a.checkpoint)
        missing = [f for f in FILES if not (src / f).exists()]
        if missing:
            print(f"error: {src} lacks {', '.join(missing)} (train with experiments.cc4_train first)", file=sys.stderr)
            return 2
        if a.search and not load_run_config(src)[0].uses_search:
            print(f"error: --search needs a run trained with the search ({src} was not)", file=sys.stderr)
            return 2
    dst.mkdir(parents=True, exist_ok=True)
    for f in (*FILES, REFERENCE_FILE, DEPLOY_FILE):  # what an earlier build left
        (dst / f).unlink(missing_ok=True)
    if a.policy is not None:
        (dst / REFERENCE_FILE).write_text(json.dumps({"policy": a.policy}) + "\n")
    else:
        for f in FILES:
            shutil.copy2(src / f, dst / f)
        (dst / DEPLOY_FILE).write_text(json.dumps({"search": a.search}) + "\n")
    here = Path(__file__).resolve().parents[1] / "submission"
    if Path(a.out).resolve() != here.resolve():
        for f in ("submission.py", "__init__.py"):
            shutil.copy2(here / f, Path(a.out) / f)
    what = f"reference policy {a.policy}" if a.policy else f"from {a.checkpoint}, {'search' if a.search else 'actor'}"
    print(f"wrote {dst} ({what})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
