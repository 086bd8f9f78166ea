"""``envs.cc4.rules``: the parametrised rule family. ``alert_triage`` is one of its points (the same
action sets, state by state), the knobs do what their names say, and bad parameters are clear errors."""
from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acdzero_jax.envs.cc4 import CC4Env, actions as A, constants as C, rules
from acdzero_jax.envs.cc4.policies import alert_triage_target, random
from tests.cc4.helpers import random_play

AGENT = 1


@pytest.fixture(scope="module")
def visited():
    """Observations along real episodes played by alert_triage's point (its own states) and by random blue."""
    triage = lambda o, m, k: rules.rule_policy(jnp.asarray(rules.triage_params()), o, m, k)  # noqa: E731
    obs = [random_play(lambda state, ts: ts.observation, policy, 5, 2, steps=150) for policy in (triage, random)]
    return jax.tree.map(lambda *x: np.concatenate(x), *obs)


def test_alert_triage_is_a_point_of_the_family(visited):
    p = jnp.asarray(rules.triage_params())
    flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), visited)
    ours = jax.jit(jax.vmap(lambda o: rules.rule_target(p, o, o.action_mask)))(flat)
    theirs = jax.jit(jax.vmap(lambda o: alert_triage_target(o, o.action_mask)))(flat)
    np.testing.assert_allclose(np.asarray(ours), np.asarray(theirs), atol=1e-6)



def test_scores_are_the_weighted_features(visited):
    """The per-host tables ``rule_scores`` gathers from are the definition ``features`` spells out,
    for any weights: the score is ``features @ weights`` on every candidate, -inf elsewhere."""
    flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), visited)
    draws = rules.triage_params() + np.random.default_rng(0).normal(0, 30, (4, rules.N_PARAMS)).astype(np.float32)
    draws[:, rules.INDEX["max_decoys"]] = [0, 1, 2, 4]

    def both(p, o):
        return (rules.rule_scores(p, o, o.action_mask), rules.features(o, o.action_mask) @ p[:len(rules.FEATURES)],
                rules.candidates(o, o.action_mask, p))

    for p in draws:
        fast, slow, cand = jax.jit(jax.vmap(lambda o: both(jnp.asarray(p), o)))(flat)
        fast, slow, cand = map(np.asarray, (fast, slow, cand))
        assert cand.any() and (~cand).any()
        assert np.isneginf(fast[~cand]).all()
        np.testing.assert_allclose(fast[cand], slow[cand], rtol=1e-5, atol=1e-3)

def _obs():
    _, ts = CC4Env().reset(jax.random.key(0))
    obs = ts.observation
    mine = np.where((C.HOST_BLUE == AGENT) & np.asarray(obs.host_exists))[0]
    return obs.replace(t=jnp.int32(40), last_analysed=obs.last_analysed.at[mine].set(30)), mine


def _support(obs, params):
    p = np.asarray(rules.rule_target(jnp.asarray(params), obs, obs.action_mask))
    assert not (p[~np.asarray(obs.action_mask)] > 0).any()
    return {A.action_label(AGENT, i) for i in np.nonzero(p[AGENT])[0]}


def test_the_knobs_do_what_they_say():
    obs, mine = _obs()
    decoyed = obs.replace(decoys=obs.decoys.at[mine, 3].set(True))
    tri = rules.triage_params()
    # one decoy a host: nothing left to decoy, the round-robin Analyse; two: decoys again
    assert all(s.startswith("Analyse") for s in _support(decoyed, tri))
    two = tri.copy()
    two[rules.INDEX["max_decoys"]] = 2
    assert all(s.startswith("DeployDecoy") for s in _support(decoyed, two))
    # Remove versus Restore of a user shell
    h = mine[0]
    found = decoyed.replace(found_cmd=decoyed.found_cmd.at[h].set(True))
    assert _support(found, tri) == {f"Remove {C.host_name(h)}"}
    restore = rules.params_from({**rules.TRIAGE_WEIGHTS, "restore_cmd": 95.0})
    assert _support(found, restore) == {f"Restore {C.host_name(h)}"}
    # a sleep weight above every rule: the agent Sleeps
    lazy = rules.params_from({**rules.TRIAGE_WEIGHTS, "sleep": 1000.0})
    assert _support(found, lazy) == {"Sleep"}
    # blocks: a pair green does not use this phase is a candidate only when its weight says so
    blocker = rules.params_from({**rules.TRIAGE_WEIGHTS, "block_unused": 500.0})
    picked = _support(decoyed, blocker)
    assert picked and all(s.startswith("BlockTrafficZone") for s in picked)
    used = np.asarray(C.GREEN_DEST | C.GREEN_DEST.transpose(0, 2, 1))[int(decoyed.phase)]
    for s in picked:
        idx = next(i for i in range(A.N_ACTIONS[AGENT]) if A.action_label(AGENT, i) == s)
        assert not used[A.ACTION_PAIR_FROM[AGENT, idx], A.ACTION_PAIR_TO[AGENT, idx]]
        assert A.ACTION_PAIR_FROM[AGENT, idx] != C.CN


def test_a_busy_agent_sleeps():
    obs, _ = _obs()
    busy = obs.replace(busy=jnp.ones(C.N_BLUE, bool))
    p = np.asarray(rules.rule_target(jnp.asarray(rules.triage_params()), busy, busy.action_mask))
    assert (p[np.arange(C.N_BLUE), A.SLEEP_INDEX] == 1).all()


def test_bad_parameters_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown rule parameters"):
        rules.params_from({"restore_root": 1.0})
    with pytest.raises(ValueError, match="not found"):
        rules.load_params(tmp_path / "none.json")
    (tmp_path / "bad.json").write_text(json.dumps({"weights": {}}))
    with pytest.raises(ValueError, match="not a rule-parameter file"):
        rules.load_params(tmp_path / "bad.json")
    (tmp_path / "ok.json").write_text(json.dumps({"params": rules.as_dict(rules.triage_params())}))
    np.testing.assert_array_equal(rules.load_params(tmp_path / "ok.json"), rules.triage_params())
