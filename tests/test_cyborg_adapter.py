"""The optional CybORG adapter. Tests marked `cyborg` need CybORG 4.0 and skip cleanly without it:
    pytest -m cyborg tests/test_bridge.py     (in an environment with CybORG installed)
"""
import builtins

import numpy as np
import pytest

from acdzero_jax.envs import cyborg_bridge as bridge
from acdzero_jax.evaluation import cyborg as cyborg_eval


def test_missing_cyborg_gives_an_install_hint(monkeypatch):
    real_import = builtins.__import__

    def fake_import(name, *args, **kwargs):
        if name == "CybORG" or name.startswith("CybORG."):
            raise ImportError("No module named 'CybORG'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake_import)
    with pytest.raises(bridge.CybORGUnavailable, match="not on PyPI"):
        bridge.import_cyborg()


def _cyborg_or_skip():
    try:
        bridge.import_cyborg()
    except bridge.CybORGUnavailable:
        pytest.skip("CybORG 4.0 is not installed")


@pytest.mark.cyborg
def test_action_layout_matches_the_original_labels():
    _cyborg_or_skip()
    from acdzero_jax.envs.cc4 import actions as A

    env = bridge.make_cyborg_env(seed=0)
    env.reset(seed=0)
    for i, agent in enumerate(bridge.AGENTS):
        labels = env.action_labels(agent)
        assert len(labels) == A.N_ACTIONS[i]
        for idx, label in enumerate(labels):
            ours = A.action_label(i, idx)
            theirs = label.replace("[Invalid] ", "")
            if ours.startswith(("Allow", "Block")):  # "Verb to <- from" vs CybORG's own wording
                verb, pair = ours.split(" ", 1)
                to, frm = pair.split(" <- ")
                assert theirs.split(" ")[0] == verb and to in theirs and frm in theirs, (idx, ours, label)
            else:
                assert theirs == ours, (idx, ours, label)


@pytest.mark.cyborg
def test_flat_observation_equals_the_original_wrapper():
    _cyborg_or_skip()
    from acdzero_jax.envs.cc4 import actions as A
    from acdzero_jax.envs.cc4.obs_flat import FLAT_SIZES, flat_observation

    env = bridge.make_cyborg_env(seed=3)
    obs, info = env.reset(seed=3)
    view = bridge.CybORGBlueView(env)
    bo = view.reset(obs, info)
    rng = np.random.default_rng(0)
    for step in range(40):
        ours = np.asarray(flat_observation(bo))
        for i, a in enumerate(bridge.AGENTS):
            np.testing.assert_array_equal(ours[i, :FLAT_SIZES[i]], np.asarray(obs[a]), err_msg=f"step {step} {a}")
        acts = np.array([rng.choice(np.nonzero(view.action_mask[i])[0]) for i in range(5)])
        msgs = rng.random((5, 8)) < 0.5
        sent, ex, exd = view.submit(acts)
        obs, rew, term, trunc, info = env.step({a: int(sent[i]) for i, a in enumerate(bridge.AGENTS)},
                                               messages={a: msgs[i] for i, a in enumerate(bridge.AGENTS)})
        bo = view.after_step(obs, msgs, ex, exd)


@pytest.mark.cyborg
def test_official_loop_reproduces_the_reference_sleep_episode():
    _cyborg_or_skip()
    from acdzero_jax.envs.cc4.policies import sleep
    from acdzero_jax.envs.cc4.rollout import policy_from_reference

    res = cyborg_eval.run_cyborg_episodes(policy_from_reference(sleep), 1, seed=1000, log=None)
    assert res[0]["score"] == -8216.0  # reference.json, sleep, seed 1000
    assert len(res[0]["rewards"]) == 498
    # the report-only reward breakdown attributes every point of CybORG's own reward to a type and zone
    rb = res[0]["reward_breakdown"]
    assert res[0]["unattributed"] == 0.0 and rb.sum() <= res[0]["score"] and rb.sum() > res[0]["score"] - 100
    assert rb[:, 2].sum() < 0 and rb[:, 0].sum() < 0  # RIA and LWF: a sleeping blue loses both
    assert res[0]["restore_cost"].sum() == 0.0  # Sleep never Restores


@pytest.mark.cyborg
def test_stopped_ot_service_is_seen_on_the_true_state():
    _cyborg_or_skip()
    env = bridge.make_cyborg_env(seed=1)
    env.reset(seed=1)
    assert not cyborg_eval.ot_stopped(env).any()
    state = cyborg_eval._state(env)
    name, host = next((n, h) for n, h in state.hosts.items() if "operational_zone_a" in n and "user_host_0" in n)
    svc = next(v for k, v in host.services.items() if getattr(k, "name", "") == "OTSERVICE")
    svc.active = False  # what a successful Impact does
    from acdzero_jax.envs.cc4 import constants as C

    stopped = cyborg_eval.ot_stopped(env)
    assert stopped.sum() == 1 and C.host_name(int(np.nonzero(stopped)[0][0])) == name


class _Unreadable:
    """Stands in for the engine's state while the blue view runs: any access is an error."""

    def __getattr__(self, name):
        raise AssertionError(f"the blue view read the true state (.{name})")


def _true_decoys(env) -> np.ndarray:
    from acdzero_jax.envs.cc4 import constants as C

    state = cyborg_eval._state(env)
    out = np.zeros((C.N_HOSTS, 4), bool)
    for slot in range(C.N_HOSTS):
        host = state.hosts.get(C.host_name(slot))
        for p in (host.processes if host is not None else []):
            k = bridge.DECOY_BY_NAME.get(bridge.name_of(p.name))
            if k is not None and getattr(p, "decoy_type", None) is not None and p.decoy_type.name != "NONE":
                out[slot, k] = True
    return out


@pytest.mark.cyborg
def test_the_blue_view_never_reads_the_true_state():
    """The view is built from the agents' observations only (spec §8.3b): with the engine's state
    replaced by an object that raises on any access while the view runs, an episode of decoys,
    Analyses and Restores goes through; and what the view knows agrees with the true state: every
    decoy that appears is known at once, no decoy is known that never existed since the host's last
    Restore, and Analyse finds only files that are on the host."""
    _cyborg_or_skip()
    from acdzero_jax.envs.cc4 import actions as A
    from acdzero_jax.envs.cc4 import constants as C

    env = bridge.make_cyborg_env(seed=5)
    ec = env.env.environment_controller

    def blind(fn, *args):
        real, ec.state = ec.state, _Unreadable()
        try:
            return fn(*args)
        finally:
            ec.state = real

    obs, info = env.reset(seed=5)
    view = bridge.CybORGBlueView(env)
    blind(view.reset, obs, info)
    rng = np.random.default_rng(5)
    prev = cum = _true_decoys(env)
    n_decoys = n_analyses = 0
    for step in range(150):
        acts = []
        for i in range(C.N_BLUE):
            ok = np.nonzero(view.action_mask[i])[0]
            verbs = A.ACTION_VERB[i, ok]
            pick = ok[np.isin(verbs, (C.B_DECOY, C.B_ANALYSE, C.B_RESTORE))]
            acts.append(rng.choice(pick if rng.random() < 0.8 else ok))
        sent, ex, exd = view.submit(np.array(acts))
        obs, rew, term, trunc, info = env.step({a: int(sent[i]) for i, a in enumerate(bridge.AGENTS)})
        bo = blind(view.after_step, obs, np.zeros((5, 8), bool), ex, exd)
        true = _true_decoys(env)
        for i in np.nonzero(ex)[0]:
            verb, h = A.ACTION_VERB[i, exd[i]], A.ACTION_HOST[i, exd[i]]
            if verb == C.B_RESTORE:
                cum[h] = true[h]
            if verb == C.B_ANALYSE:
                files = {bridge.name_of(f.name) for f in cyborg_eval._state(env).hosts[C.host_name(h)].files}
                # blue executes before red within a step (both engines), so red may add a file after
                # the Analyse ran: what Analyse found is on the host, not necessarily all of it
                assert not (view.found[h] & ~np.array(["cmd.sh" in files, "escalate.sh" in files])).any()
                n_analyses += 1
        cum = cum | true
        known = np.asarray(bo.decoys)
        assert not (true & ~prev & ~known).any(), f"step {step}: a new decoy is not known"
        assert not (known & ~cum).any(), f"step {step}: a decoy is known that never existed"
        n_decoys += int((true & ~prev).sum())
        prev = true
    assert n_decoys >= 5 and n_analyses >= 5, (n_decoys, n_analyses)
    assert not np.asarray(bo.host_exists)[(C.HOST_SUBNET == C.CN) & (C.HOST_K >= 0)].any()


@pytest.mark.cyborg
def test_episode_record_and_viewer_on_cyborg(tmp_path):
    """``cc4_view --env cyborg`` records an episode of the original: its score is the official
    loop's, and the page is written."""
    _cyborg_or_skip()
    from acdzero_jax.evaluation.episode import load_record
    from experiments import cc4_view

    out, rec_path = tmp_path / "e.html", tmp_path / "e.json"
    assert cc4_view.main(["--env", "cyborg", "--policy", "sleep", "--seed", "1000", "--out", str(out),
                          "--save-record", str(rec_path)]) == 0
    rec = load_record(rec_path)
    assert rec["engine"] == "cyborg" and rec["score"] == -8216.0  # reference.json, sleep, seed 1000
    assert any(rec["truth"]["red_user"][t] or rec["truth"]["red_root"][t] for t in range(rec["T"]))
    assert out.stat().st_size > 50_000


@pytest.mark.cyborg
def test_a_policy_written_for_the_original_runs_unchanged_on_both():
    """The same function of (observations, infos) drives CybORG's EnterpriseMAE and our
    PettingZoo env: same spaces, same mask lengths, same step signature."""
    _cyborg_or_skip()
    from acdzero_jax.envs.cc4.pettingzoo import parallel_env
    from tests.test_pettingzoo import original_style_policy

    for env in (bridge.make_cyborg_env(seed=2), parallel_env(seed=2)):
        obs, infos = env.reset(seed=2)
        rng = np.random.default_rng(0)
        for _ in range(5):
            obs, rew, term, trunc, infos = env.step(original_style_policy(obs, infos, rng))
            assert set(rew) >= set(bridge.AGENTS)
        assert [np.asarray(obs[a]).shape for a in bridge.AGENTS] == [(92,)] * 4 + [(210,)]
        assert [len(infos[a]["action_mask"]) for a in bridge.AGENTS] == [82] * 4 + [242]


@pytest.mark.cyborg
def test_every_red_team_plays_on_cyborg_as_its_class():
    _cyborg_or_skip()
    from CybORG.Agents import DiscoveryFSRed, FiniteStateRedAgent, RandomSelectRedAgent, SleepAgent

    from acdzero_jax.envs.cc4 import constants as C
    from acdzero_jax.envs.cc4.policies import sleep
    from acdzero_jax.envs.cc4.rollout import policy_from_reference

    want = {"fsm": FiniteStateRedAgent, "discovery_fsm": DiscoveryFSRed, "sleep": SleepAgent,
            "random_select": RandomSelectRedAgent}
    for red in C.RED_TEAMS:
        env = bridge.make_cyborg_env(seed=0, red=red)
        env.reset(seed=0)
        agents = env.env.environment_controller.agent_interfaces
        assert all(type(agents[f"red_agent_{i}"].agent) is want[red] for i in range(C.N_RED)), red
    with pytest.raises(ValueError, match="unknown red team"):
        bridge.make_cyborg_env(seed=0, red="apt")
    # a sleeping red against a sleeping blue: nothing ever fails on the original either
    res = cyborg_eval.run_cyborg_episodes(policy_from_reference(sleep), 1, seed=1000, log=None, red="sleep")
    assert res[0]["score"] == 0.0


@pytest.mark.cyborg
def test_a_resumed_fidelity_run_plays_the_same_episodes(tmp_path):
    _cyborg_or_skip()
    import json

    from experiments.studies import fidelity

    base = ["--policies", "random", "--episodes", "2", "--jax-episodes", "2", "--seed", "1000"]
    assert fidelity.main([*base, "--out", str(tmp_path / "full.md")]) == 0
    part = tmp_path / "part.md"
    assert fidelity.main([*base[:3], "1", *base[4:], "--out", str(part)]) == 0  # stopped after 1 episode
    assert fidelity.main([*base, "--out", str(part), "--resume"]) == 0
    full, resumed = (json.loads(p.with_suffix(".json").read_text())[0]["scores"]["cyborg"]
                     for p in (tmp_path / "full.md", part))
    assert resumed == full and len(full) == 2
