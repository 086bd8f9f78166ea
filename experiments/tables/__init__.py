"""The paper's tables, re-made: the run suite, the tables from its results, and the time each method takes to score.

* ``python -m experiments.tables.run_suite``: trains and evaluates every (method, seed) job of the
  suite (plan ``results/tables/PLAN.md``), resumable, two workers.
* ``python -m experiments.tables.paper_tables``: Table I and II, the levers table and the claims
  from ``results/`` (what ``tests/test_results_tables.py`` checks README and RESULTS against).
* ``python -m experiments.tables.time_to_score``: each method's score against training time.
* ``python -m experiments.tables.critic_ev``: the critics' explained variance over training (``aux.truth_critic``).
* ``python -m experiments.tables.archive_run``: a finished run reduced to its reported policies.
"""
