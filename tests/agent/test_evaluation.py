"""Evaluation metrics on hand-constructed trajectories; eval CLI on reference policies and bad input."""
import json

import numpy as np
import pytest

from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.evaluation.protocol import actions_from, compromise_intervals, metrics_from, score_stats

H = C.N_HOSTS
RZA0 = int(C.SERVER0_SLOT[C.RZA])


def _traj(T=20):
    exists = np.zeros((1, T, H), bool)
    exists[:, :, [RZA0, RZA0 + 1, RZA0 + 2, RZA0 + 3]] = True
    z = lambda *s, dt=bool: np.zeros((1, T) + s, dt)  # noqa: E731
    return {"red_any": z(H), "red_root": z(H), "exists": exists, "verb": z(5, dt=np.int32), "host": z(5, dt=np.int32) - 1,
            "had_red": z(5), "red_left": z(5), "impacts": z(dt=np.int32), "impacts_exec": z(dt=np.int32)}


def test_time_to_recover_and_clean_ratio():
    tr = _traj()
    # host 0 compromised after step 3 until step 10 (clean again from step 10): TTR 7
    tr["red_any"][0, 3:10, RZA0] = True
    tr["red_root"][0, 5:10, RZA0] = True
    # host 1 compromised from step 15 to the end: censored interval of 5
    tr["red_any"][0, 15:, RZA0 + 1] = True
    m = metrics_from(tr)
    assert m["mean_ttr_recovered"] == 7.0
    assert m["mean_ttr"] == (7 + 5) / 2 and m["unrecovered_fraction"] == 0.5
    np.testing.assert_allclose(m["clean_hosts"], 1 - (7 + 5) / (20 * 4))
    np.testing.assert_allclose(m["non_escalated"], 1 - 5 / (20 * 4))
    closed, still_open = compromise_intervals(tr["red_any"][0], tr["exists"][0, 0])
    assert closed == [7] and still_open == [5]


def test_recovery_precision_and_error():
    tr = _traj()
    tr["verb"][0, 2, 0] = C.B_RESTORE  # necessary, clears the host
    tr["had_red"][0, 2, 0] = True
    tr["verb"][0, 4, 0] = C.B_REMOVE  # necessary but leaves a privileged session
    tr["had_red"][0, 4, 0] = True
    tr["red_left"][0, 4, 0] = True
    tr["verb"][0, 6, 1] = C.B_RESTORE  # unnecessary
    tr["verb"][0, 8, 1] = C.B_ANALYSE  # not a recovery action
    tr["impacts"][0, 9] = 2
    m = metrics_from(tr)
    np.testing.assert_allclose(m["recovery_precision"], 2 / 3)
    np.testing.assert_allclose(m["recovery_error"], 100 * 2 / 3)
    assert m["impact_count"] == 2.0 and m["recoveries_per_episode"] == 3.0


def test_action_counts_per_agent_and_host():
    tr = {k: np.concatenate([v, v]) for k, v in _traj().items()}  # two episodes
    tr["verb"][0, 2, 0], tr["host"][0, 2, 0] = C.B_RESTORE, RZA0
    tr["verb"][0, 5, 0], tr["host"][0, 5, 0] = C.B_RESTORE, RZA0
    tr["verb"][1, 3, 0], tr["host"][1, 3, 0] = C.B_REMOVE, RZA0 + 1
    tr["verb"][1, 4, 2] = C.B_BLOCK  # a zone pair: counted for the agent, on no host
    a = actions_from(tr)
    assert a["per_episode"]["Restore|blue_agent_0"] == [2.0, 0.0]
    assert a["per_episode"]["Remove|blue_agent_0"] == [0.0, 1.0]
    assert a["per_episode"]["BlockTrafficZone|blue_agent_2"] == [0.0, 1.0]
    assert a["per_episode"]["Analyse|blue_agent_4"] == [0.0, 0.0]
    assert a["by_host"] == {"Restore": {C.host_name(RZA0): 1.0}, "Remove": {C.host_name(RZA0 + 1): 0.5}}


def test_no_recovery_actions_and_score_stats():
    m = metrics_from(_traj())
    assert m["recovery_precision"] == 1.0 and m["recovery_error"] == 0.0 and m["mean_ttr"] == 0.0
    s = score_stats([-10.0, -20.0, -30.0])
    assert s["score_mean"] == -20.0 and s["score_std"] == 10.0 and s["episodes"] == 3
    np.testing.assert_allclose(s["score_se"], 10 / np.sqrt(3))


def test_eval_of_sleep_reproduces_the_scoring_helper(tmp_path):
    import jax

    from acdzero_jax.envs.cc4 import CC4Env
    from acdzero_jax.envs.cc4.policies import sleep
    from acdzero_jax.envs.cc4.rollout import policy_from_reference, run_episodes
    from experiments import cc4_eval

    out = tmp_path / "sleep.json"
    assert cc4_eval.main(["--policy", "sleep", "--episodes", "3", "--batch", "3", "--seed", "7", "--out", str(out)]) == 0
    rep = json.loads(out.read_text())
    for k in ("score_mean", "score_std", "score_se", "scores", "episodes", "breakdown", "metrics", "actions"):
        assert k in rep
    assert all(sum(v) == 0 for v in rep["actions"]["per_episode"].values()) and rep["actions"]["by_host"] == {}
    assert set(rep["metrics"]) >= {"clean_hosts", "non_escalated", "recovery_precision", "mean_ttr", "impact_count",
                                   "recovery_error"}
    # same episodes through the simulator's own scoring helper
    key = jax.random.split(jax.random.key(7), 1)[0]
    res = run_episodes(CC4Env(), policy_from_reference(sleep), key, 3)
    np.testing.assert_allclose(rep["scores"], np.asarray(res.score), rtol=1e-6)


def test_eval_rejects_bad_checkpoints(tmp_path, capsys):
    from experiments import cc4_eval

    assert cc4_eval.main(["--checkpoint", str(tmp_path), "--episodes", "1"]) == 2
    assert "not a run folder" in capsys.readouterr().err
    (tmp_path / "config.json").write_text(json.dumps({"train": {"algo": "ppo_flat"}}))
    assert cc4_eval.main(["--checkpoint", str(tmp_path), "--episodes", "1"]) == 2
    assert "not a policy checkpoint" in capsys.readouterr().err


def test_a_policy_made_for_another_observation_is_refused(tmp_path):
    """Checkpoints record the observation version; one made for another observation fails clearly."""
    import jax

    from acdzero_jax import checkpoint as ckpt
    from acdzero_jax.config import TRAIN_PRESETS, to_dict
    from acdzero_jax.loading import load_act
    from acdzero_jax.agent.networks import make_networks

    cfg = TRAIN_PRESETS["smoke"]
    nets = make_networks(cfg.net)
    params = jax.eval_shape(jax.vmap(nets.init), jax.random.split(jax.random.key(0), 5))
    params = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), params)
    (tmp_path / "config.json").write_text(json.dumps({"train": to_dict(cfg)}))
    info = {"algo": cfg.algo, "train": to_dict(cfg)}
    ckpt.save_policy(tmp_path, params, {**info, **ckpt.obs_version(cfg.net)})
    load_act(tmp_path)  # the current observation loads
    ckpt.save_policy(tmp_path, params, info)  # no obs_version: made before it existed (version 1)
    from acdzero_jax.envs.cc4 import obs_graph as G

    with pytest.raises(ckpt.CheckpointError, match=f"graph observation version 1.*reads version {G.OBS_VERSION}"):
        load_act(tmp_path)
