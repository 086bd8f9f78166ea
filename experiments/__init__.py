"""The commands: what a user runs, at the top; benchmarks, the paper's tables and the studies below.

Train and evaluate
  * ``python -m experiments.cc4_train``: train ACDZero (or a baseline) on the JAX simulator.
  * ``python -m experiments.cc4_eval``: evaluate a run, a reference policy or a ceiling, on ours or CybORG.
  * ``python -m experiments.cc4_view``: watch episodes in the browser viewer.
  * ``python -m experiments.policy_search``: tune a rule set over thousands of episodes (CEM).
Compare
  * ``python -m experiments.compare_policies``: two defenders' reports, paired on the same episodes.
  * ``python -m experiments.compare_engines``: one policy's report on ours against CybORG's, part by part.
Submit (CybORG)
  * ``python -m experiments.build_submission``: a CC4 submission folder from a run.
  * ``python -m experiments.run_submission``: a submission's own agents on either engine.
  * ``python -m experiments.cyborg_official``: CybORG's own evaluation loop on a submission.

Subpackages: ``bench`` (speed), ``tables`` (the paper's tables and the run suite), ``studies``
(one module per question in RESULTS.md). Each opens with the list of its commands.
"""
