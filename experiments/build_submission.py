"""Copy a trained policy into the CAGE Challenge 4 submission folder.

    python -m experiments.build_submission --checkpoint results/checkpoints/cpu-seed0 [--out submission]

Then, in an environment with CybORG 4.0 and acdzero_jax installed:
    python -m CybORG.Evaluation.evaluation --max-eps 2 submission/ /tmp/out
"""
from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

FILES = ("config.json", "policy.json", "policy.msgpack")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--out", default="submission")
    a = p.parse_args(argv)
    src, dst = Path(a.checkpoint), Path(a.out) / "policy"
    missing = [f for f in FILES if not (src / f).exists()]
    if missing:
        print(f"error: {src} lacks {', '.join(missing)} (train with experiments.cc4_train first)", file=sys.stderr)
        return 2
    dst.mkdir(parents=True, exist_ok=True)
    for f in FILES:
        shutil.copy2(src / f, dst / f)
    print(f"wrote {dst} from {src}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
