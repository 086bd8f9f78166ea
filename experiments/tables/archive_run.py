"""Make finished run folders fit to commit (``checkpoint.archive_run``).

    python -m experiments.tables.archive_run results/levers/teacher_alerted_floor25-s1 [RUN ...]

Gzips each run's ``metrics.jsonl`` (floats kept to 6 significant digits; the reports' figures are
unchanged) and removes the resumable ``checkpoint/`` and the ``snapshots/``, keeping the config,
policy, evaluations and curves: a finished run leaves in the tree only what its results need. A
run short of its planned updates is refused unless ``--stopped`` says it was stopped on purpose
(a collapse, a plan's rule); ``--keep-state`` only compacts the metrics.
"""
from __future__ import annotations

import argparse
import sys

from acdzero_jax.checkpoint import CheckpointError, archive_run


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run folders (with config.json)")
    p.add_argument("--digits", type=int, default=6, help="significant digits kept for the metrics' floats")
    p.add_argument("--stopped", action="store_true", help="the runs were stopped on purpose before their planned end")
    p.add_argument("--keep-state", action="store_true", help="keep checkpoint/ and snapshots/ (compact the metrics only)")
    a = p.parse_args(argv)
    if a.digits < 3:
        p.error(f"--digits must be >= 3 (got {a.digits}): fewer would change the reported figures")
    for run in a.runs:
        try:
            done = archive_run(run, digits=a.digits, keep_state=a.keep_state, stopped=a.stopped)
        except CheckpointError as e:
            sys.exit(f"archive_run: {e}")
        size = done.get("metrics_bytes")
        print(f"{run}: metrics {size[0]:,} -> {size[1]:,} bytes" if size else f"{run}: no metrics",
              f"; removed {', '.join(done['removed'])}" if done.get("removed") else "", sep="")


if __name__ == "__main__":
    main()
