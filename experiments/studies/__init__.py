"""The studies behind RESULTS.md: one module per question (each docstring gives its command).

Where the points are
  * ``score_anatomy``: each score split into the contractor network's floor, Restores, red's
    impacts per zone and green's failed work, on both engines (with the ceilings).
  * ``rule_ablation``: what each knob of a tuned rule set is worth, one at a time, paired.
Does the search help?
  * ``oracle_bound``: a look-ahead with the true simulator as its model, its upper bound.
  * ``search_advantage``: the search against its own actor, paired over the rest of an episode.
  * ``model_consistency``, ``model_ranking``: does the learned model predict and rank actions?
  * ``offline_model``: a model learned offline from existing defenders (the paper's extension).
Can the observation tell where red is?
  * ``red_probe``: a per-host red-presence probe on the observation.
  * ``red_belief``: does a defender know where red is? Its belief's AUC and calibration against the
    truth, and every defender's recall of red's arrivals within k steps.
Is the simulator the original?
  * ``fidelity``, ``cc4_calibrate``: our figures against the original CybORG's.
  * ``red_teams``: the defenders against every red team, on both engines.
Parity with published entries
  * ``triage_parity``: our ``alert_triage`` against the public heuristic's own code, decision by decision.
Other libraries' baselines
  * ``jaxmarl_baseline`` (configs in ``jaxmarl_configs/``): JaxMARL's own IPPO / MAPPO on the simulator.
"""
