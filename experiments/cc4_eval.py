"""Evaluate a checkpoint (or a reference policy) with the official CC4 protocol.

    python -m experiments.cc4_eval --checkpoint results/checkpoints/cpu-seed0 --episodes 100 --out eval.json
    python -m experiments.cc4_eval --checkpoint DIR --search          # acting with the search
    python -m experiments.cc4_eval --policy blind_recover --episodes 5 --record episodes/   # + records
    python -m experiments.cc4_eval --policy analyse_restore --episodes 100 --seed 12345   # reference policies
    python -m experiments.cc4_eval --checkpoint DIR --blind           # the same policy without its alerts
    python -m experiments.cc4_eval --env cyborg --checkpoint DIR --episodes 10   # on the original CybORG
    python -m experiments.cc4_eval --ceiling perfect_detection --episodes 100 --seed 12345  # told the truth

Reports mean, std, standard error, min/max of the score (sum of the first 498 step rewards per
episode, fresh topology each episode), its breakdown by type x zone x phase (on both engines), and
the metrics of ``acdzero_jax.evaluation.protocol`` (definitions in the README), as a printed
table and JSON. ``--record DIR`` also writes each episode's record
(``acdzero_jax.evaluation.episode``; one JSON per episode) for ``experiments.cc4_view``. A ``--ceiling``
(``acdzero_jax.envs.cc4.ceilings``) is a rule set told the true red sessions, on either engine: what
perfect knowledge is worth, never a defender. The flags
and the flow live in ``acdzero_jax.loading`` (``cc4_view`` and ``red_teams`` use them too).
"""
from __future__ import annotations

import sys

from acdzero_jax.loading import check_eval_args, eval_parser, evaluate_and_write


def parse_args(argv=None):
    p = eval_parser(__doc__.split("\n\n")[0])
    return check_eval_args(p, p.parse_args(argv))


def main(argv=None):
    args = parse_args(argv)
    return evaluate_and_write(args, "python -m experiments.cc4_eval " + " ".join(sys.argv[1:] if argv is None else argv))


if __name__ == "__main__":
    sys.exit(main())
