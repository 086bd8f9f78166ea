"""Copy a trained policy into the CAGE Challenge 4 submission folder.

    python -m experiments.build_submission --checkpoint results/checkpoints/cpu-seed0 [--out submission]
    python -m experiments.build_submission --policy tuned_triage --out runs/sub_tuned_triage

A reference policy (``--policy``: one of ``cc4_eval --policy``'s names) is written as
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
    from acdzero_jax.loading import REFERENCE_FILE

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    src_group = p.add_mutually_exclusive_group(required=True)
    src_group.add_argument("--checkpoint", help="a trained run folder (or a reported policy's)")
    src_group.add_argument("--policy", help="a reference policy name (e.g. tuned_triage)")
    p.add_argument("--out", default="submission")
    a = p.parse_args(argv)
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
    dst.mkdir(parents=True, exist_ok=True)
    for f in (*FILES, REFERENCE_FILE):  # what an earlier build left
        (dst / f).unlink(missing_ok=True)
    if a.policy is not None:
        (dst / REFERENCE_FILE).write_text(json.dumps({"policy": a.policy}) + "\n")
    else:
        for f in FILES:
            shutil.copy2(src / f, dst / f)
    here = Path(__file__).resolve().parents[1] / "submission"
    if Path(a.out).resolve() != here.resolve():
        for f in ("submission.py", "__init__.py"):
            shutil.copy2(here / f, Path(a.out) / f)
    print(f"wrote {dst} ({'reference policy ' + a.policy if a.policy else 'from ' + a.checkpoint})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
