"""``experiments.studies.red_belief``: its readings on a recorded play whose answers are known."""
from __future__ import annotations

import numpy as np
import pytest

from acdzero_jax.envs.cc4 import actions as A
from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4 import obs_graph as G
from experiments.studies import red_belief

AGENT = 1


def _record(T=12, arrive=3, restore_at=5, believe_from=4):
    node = 2
    host = int(G.AGENT_SLOTS[AGENT, node])
    truth = np.zeros((1, T, C.N_HOSTS), bool)
    truth[0, arrive:restore_at + 1, host] = True
    exists = np.ones((1, T, C.N_HOSTS), bool)
    decision = np.ones((1, T, C.N_BLUE), bool)
    action = np.tile(A.SLEEP_INDEX, (1, T, 1)).astype(np.int32)
    action[0, restore_at, AGENT] = A.action_index(AGENT, C.B_RESTORE, slot=host)
    action[0, 1, AGENT] = A.action_index(AGENT, C.B_ANALYSE, slot=host)  # before red: a miss of nothing
    belief = np.full((1, T, C.N_BLUE, G.N_HOST), 0.05, np.float16)
    belief[0, believe_from:restore_at + 1, AGENT, node] = 0.95
    return {"truth": truth, "exists": exists, "decision": decision, "action": action, "belief": belief}


def test_recall_within_k_counts_the_steps_from_red_s_arrival():
    r = red_belief.analyse(_record(), ks=(0, 1, 2, 5))
    rk = r["recall_within_k"]
    assert rk["1"]["arrivals"] == 1
    assert [rk[k]["acted"] for k in ("0", "1", "2", "5")] == [0.0, 0.0, 1.0, 1.0]  # restored 2 steps after
    assert [rk[k]["believed"] for k in ("0", "1", "2")] == [0.0, 1.0, 1.0]  # believed from 1 step after
    assert rk["5"]["analysed"] == 0.0  # its Analyse came before red
    assert r["recovery_precision"] == 1.0 and r["recoveries_per_episode"] == 1.0


def test_a_belief_that_separates_the_truth_has_auc_one_and_its_calibration_table():
    r = red_belief.analyse(_record(believe_from=3))  # believed exactly while red is there
    assert r["belief"]["auc"] == pytest.approx(1.0)
    bins = {tuple(b["bin"]): b for b in r["belief"]["reliability"]}
    assert bins[(0.9, 1.0)]["frac_red"] == 1.0 and bins[(0.0, 0.1)]["frac_red"] == 0.0
    assert r["belief"]["ece"] == pytest.approx(0.05, abs=1e-3)


def test_bad_arguments_are_named():
    with pytest.raises(SystemExit):
        red_belief.parse_args(["--out", "x.json"])  # no defender
    with pytest.raises(SystemExit):
        red_belief.parse_args(["--policy", "alert_triage", "--k", "1,a", "--out", "x.json"])
    with pytest.raises(SystemExit):
        red_belief.parse_args(["--checkpoint", "no/such/run", "--out", "x.json"])
