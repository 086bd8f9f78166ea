"""A submission's own agents on the simulator (envs.cc4.submission_env): what the wrapper hands them,
built from blue's view, and the published entry itself in miniature (marked cyborg: it needs its code)."""
import os
from pathlib import Path

import numpy as np
import pytest

from acdzero_jax.envs.cc4 import CC4Config
from acdzero_jax.envs.cc4 import actions as A
from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4.submission_env import AGENTS, SubmissionEnv, play_submission


class RoundRobin:
    """An agent written against CybORG's interface as a third party would: it reads the fixed action
    space's ``str()`` and labels and the raw observation's host entries, nothing of ours."""

    def __init__(self):
        self.i, self.waiting, self.seen = 0, 0, []

    def get_action(self, observation, action_space):
        space, raw = action_space
        names = [str(a) for a in space["actions"]]
        hosts = [n.split(" ")[1] for n in names if n.startswith("Analyse ")]
        self.seen.append(raw)
        files = [h for h in raw if h not in ("success", "action", "message") and raw[h].get("Files")]
        if files:
            return names.index(f"Restore {files[0]}")
        if str(raw["success"]) == "IN_PROGRESS":
            return space["labels"].index("Sleep")
        self.i = (self.i + 1) % len(hosts)
        return names.index(f"Analyse {hosts[self.i]}")


def test_the_raw_handing_is_built_from_blue_view_only():
    env = SubmissionEnv("raw", seed=0)
    obs = env.reset()
    assert [obs[a].shape for a in AGENTS] == [(92,)] * 4 + [(210,)]
    for i, a in enumerate(AGENTS):
        space, raw = env.action_space(a)
        assert len(space["actions"]) == len(space["labels"]) == A.N_ACTIONS[i]
        for idx, (act, label) in enumerate(zip(space["actions"], space["labels"])):
            if A.ACTION_HOST[i, idx] >= 0 and not env.mask[i, idx]:  # a host absent this episode
                assert str(act) == "Sleep" and label.startswith("[Invalid] ")
            elif A.ACTION_PAIR_TO[i, idx] >= 0:  # CybORG's str() of a traffic action names no subnet
                assert label == A.action_label(i, idx) and str(act) == label.split(" ")[0]
            else:
                assert str(act) == label == A.action_label(i, idx)
        assert space["labels"][A.SLEEP_INDEX[i]] == "Sleep" and str(raw["success"]) == "UNKNOWN"
        assert all(str(h).startswith(C.SUBNET_NAMES[s]) for h in raw if h != "success"
                   for s in [C.HOST_SUBNET[int(np.where([C.host_name(k) == h for k in range(C.N_HOSTS)])[0][0])]])
    agents = {a: RoundRobin() for a in AGENTS}
    files_seen = alerts_seen = 0
    for _ in range(120):
        obs, reward, done = env.step({a: agents[a].get_action(obs[a], env.action_space(a)) for a in AGENTS})
        o = env.obs
        for i, a in enumerate(AGENTS):
            _, raw = env.action_space(a)
            busy = o.remaining[i] > 0
            assert (str(raw["success"]) == "IN_PROGRESS") == busy and len(raw["message"]) == 4
            assert ("action" in raw) == (not busy)
            idx = int(o.action[i])
            analysed = not busy and A.ACTION_VERB[i, idx] == C.B_ANALYSE
            target = int(A.ACTION_HOST[i, idx])
            for h in (k for k in raw if k not in ("success", "action", "message")):
                slot = [k for k in range(C.N_HOSTS) if C.host_name(k) == h][0]
                assert C.HOST_BLUE[slot] == i  # only hosts of the agent's own zone
                alerted = bool(o.proc_event[slot] or o.net_event[slot])
                assert ("Processes" in raw[h]) == alerted or (not busy and slot == target)
                alerts_seen += alerted
                if "Files" in raw[h]:  # what the Analyse that completed now found
                    assert analysed and slot == target
                    names = {f["File Name"] for f in raw[h]["Files"]}
                    assert names == {n for n, f in (("cmd.sh", o.found_cmd[slot]), ("escalate.sh", o.found_esc[slot]))
                                     if f}
                    files_seen += 1
            if analysed and (o.found_cmd[target] or o.found_esc[target]):
                assert "Files" in raw[C.host_name(target)]
    assert files_seen > 0 and alerts_seen > 0  # red got in somewhere, an Analyse saw it, Monitor raised alerts


def test_play_submission_plays_the_official_protocol_and_rejects_bad_actions():
    agents = {a: RoundRobin() for a in AGENTS}
    res = play_submission(agents, 2, seed=1, log=None, config=CC4Config(steps=30))
    assert [len(r["rewards"]) for r in res] == [29, 29]  # one call per executed step
    assert all(r["score"] == pytest.approx(sum(r["rewards"][:28])) for r in res)
    assert len(agents["blue_agent_0"].seen) == 58
    env = SubmissionEnv("raw", seed=0, config=CC4Config(steps=30))
    env.reset()
    with pytest.raises(ValueError, match="blue_agent_1 returned action 500"):
        env.step({"blue_agent_1": 500})
    with pytest.raises(ValueError, match="blue_agent_2 returned 'Sleep'"):
        env.step({"blue_agent_2": "Sleep"})
    with pytest.raises(ValueError, match="unknown handing"):
        SubmissionEnv("labels")


class AnalyseThenRestore:
    """The round-robin loop as a third party writes it against CybORG's interface: a state machine
    over the fixed action space's labels and the raw observation's ``Files``, counting ticks itself."""

    def __init__(self, episode_length: int):
        self.episode_length, self.calls = episode_length, 0

    def get_action(self, observation, action_space):
        if self.calls % self.episode_length == 0:  # a new episode: the official loop calls once per step
            self.i, self.state, self.wait = 0, "analyse", 0
        self.calls += 1
        space, raw = action_space
        names = [str(a) for a in space["actions"]]
        hosts = [n.split(" ")[1] for n in names if n.startswith("Analyse ")]
        sleep = space["labels"].index("Sleep")
        if self.state == "wait":  # Analyse takes 2 ticks
            self.state = "check"
            return sleep
        if self.state == "check":
            if raw.get(hosts[self.i], {}).get("Files"):
                self.state, self.wait = "restoring", 5  # Restore takes 5 ticks: 4 Sleeps, then Analyse
                return names.index(f"Restore {hosts[self.i]}")
            self.i = (self.i + 1) % len(hosts)
        elif self.state == "restoring":
            self.wait -= 1
            if self.wait:
                return sleep
            self.i = (self.i + 1) % len(hosts)
        self.state = "wait"
        return names.index(f"Analyse {hosts[self.i]}")


def test_a_third_party_loop_through_the_adapter_plays_the_reference_policys_episodes():
    """The same loop written twice -- ours on BlueObservation (policies.analyse_restore), a third
    party's on the raw handing -- plays exactly the same episodes: the adapter hands an Analyse's
    result at the step the original does, and play_submission uses cc4_eval's episode keys."""
    import jax

    from acdzero_jax.envs.cc4 import CC4Env, policies
    from acdzero_jax.envs.cc4.rollout import policy_from_reference, run_episodes_chunked

    cfg = CC4Config(steps=80)
    ours = run_episodes_chunked(CC4Env(cfg), policy_from_reference(policies.analyse_restore), 5, 3, 2, log=None)
    ours = np.concatenate([np.asarray(jax.device_get(c.rewards)) for c in ours])
    agents = {a: AnalyseThenRestore(cfg.episode_length) for a in AGENTS}
    theirs = play_submission(agents, 3, seed=5, log=None, config=cfg, batch=2)
    np.testing.assert_array_equal(np.stack([r["rewards"] for r in theirs]), ours)
    assert sum(int(r["extras"].restore_cost.sum() != 0) for r in theirs) >= 1  # some Restore happened


@pytest.mark.cyborg
def test_the_published_entry_runs_unmodified_on_the_simulator(tmp_path):
    """``ACDZERO_SUBMISSION``: a published CC4 submission folder (e.g. PUNCH-Cyber/cage-4-submissions'
    punch_analyse_restore_v1, fetched outside this repository); its agents import CybORG."""
    folder = os.environ.get("ACDZERO_SUBMISSION")
    if not folder or not (Path(folder) / "submission.py").exists():
        pytest.skip("set ACDZERO_SUBMISSION to a CC4 submission folder (its code is not in this repository)")
    pytest.importorskip("CybORG")
    from experiments import run_submission

    out = tmp_path / "rep.json"
    assert run_submission.main(["--submission", folder, "--env", "jax", "--episodes", "1", "--seed", "3",
                                "--out", str(out)]) == 0
    import json

    rep = json.loads(out.read_text())
    assert rep["episodes"] == 1 and rep["metrics"]["recoveries_per_episode"] > 0
    assert np.isfinite(rep["score_mean"])


class TriageFromRaw:
    """``alert_triage``'s rules written as a third party writes an entry for BlueFixedActionWrapper
    (the style of ``siljakluge/ExplainabilityCC4``'s heuristic): it reads only the raw observation --
    the hosts of its first observation, ``success`` as a ``TernaryEnum``, the completed action's
    class and ``hostname``, host entries with ``Files`` (Analyse), ``Processes`` with ``System
    info`` (Monitor's alerts) and a decoy's process (DeployDecoy) -- keeps its own memory and
    returns action objects of the classes the adapter hands it. Ties go to the first host."""

    def get_action(self, obs, action_space):
        if str(obs["success"]) == "UNKNOWN":  # a new episode: the hosts of the first observation
            self.hosts = [h for h in obs if h != "success" and not h.endswith("_router")]
            self.t, self.found, self.analysed, self.removed, self.alert, self.decoy = 0, {}, {}, {}, {}, set()
            self.cls = type(obs["success"])
        self.t += 1
        t, act = self.t, obs.get("action")
        host = getattr(act, "hostname", None)
        verb = type(act).__name__ if not hasattr(act, "text") else str(act).split(" ")[0]
        if verb == "Analyse":
            self.analysed[host], self.found[host] = t, {f["File Name"] for f in obs.get(host, {}).get("Files", [])}
        elif verb == "Remove":
            self.removed[host] = t
        elif verb == "Restore":  # the host is back to its snapshot: files, decoys and our record of it
            for memo in (self.found, self.analysed, self.removed, self.alert):
                memo.pop(host, None)
            self.decoy.discard(host)
        elif verb == "DeployDecoy":
            self.decoy.add(host)
        for h in self.hosts:  # (the first observation's entries are the hosts themselves, not alerts)
            if t > 1 and "System info" in obs.get(h, {}):
                self.alert[h] = t
        if str(obs["success"]) == "IN_PROGRESS":
            return self.action("Sleep")
        found, last = (lambda h: self.found.get(h, set())), (lambda h: self.analysed.get(h, -1))
        for verb, pool in (("Restore", [h for h in self.hosts if "escalate.sh" in found(h)]),
                           ("Remove", [h for h in self.hosts if found(h) == {"cmd.sh"} and self.removed.get(h, -1) < last(h)]),
                           ("Analyse", [h for h in self.hosts if "server" in h and self.alert.get(h, -1) >= max(last(h), 0)]),
                           ("Analyse", [h for h in self.hosts if self.alert.get(h, -1) >= max(last(h), 0)]),
                           ("DeployDecoy", sorted((h for h in self.hosts if h not in self.decoy), key=lambda h: -last(h))),
                           ("Analyse", sorted(self.hosts, key=last))):
            if pool:
                return self.action(verb, pool[0])

    def action(self, verb, host=None):
        from acdzero_jax.envs.cc4.submission_env import ActionLabel, _cyborg_classes

        classes = _cyborg_classes()[1]
        if classes is None:
            return ActionLabel(verb if host is None else f"{verb} {host}", **({"hostname": host} if host else {}))
        cls = classes[C.BLUE_VERB_NAMES.index(verb)]
        return cls() if verb == "Sleep" else cls(session=0, agent="blue_agent_0", hostname=host)


def test_an_entry_written_to_the_raw_handing_decides_as_alert_triage_does():
    """The parity of the triage reference and an entry in the published heuristic's style: on every
    step where an agent is idle, the action the raw-handing agent returns is one ``alert_triage``
    could take on the same blue observation (experiments.studies.triage_parity's check; the published entry
    itself is compared the same way, marked cyborg, below)."""
    from experiments.studies.triage_parity import TriageParity

    parity = TriageParity()
    agents = {a: TriageFromRaw() for a in AGENTS}
    play_submission(agents, 2, seed=3, handing="fixed", log=None, config=CC4Config(steps=120), on_step=parity)
    s = parity.summary()
    assert s["decisions"] > 200 and s["classes"] == {"agree": s["decisions"]}, s["classes"]


def test_the_fixed_handing_hands_the_raw_observation_and_maps_action_objects_back():
    """BlueFixedActionWrapper's handing: the first observation lists the agent's hosts (routers
    included) in CybORG's order; action objects map back to indices; a router action, outside the
    fixed space, runs as Sleeps for its verb's duration and then reports completion."""
    from acdzero_jax.envs.cc4.submission_env import _cyborg_classes, _make_action

    classes = _cyborg_classes()[1]
    env = SubmissionEnv("fixed", seed=0, config=CC4Config(steps=30))
    obs = env.reset()
    first = list(obs["blue_agent_4"])
    assert first[0] == "success" and str(obs["blue_agent_4"]["success"]) == "UNKNOWN"
    assert [h for h in first if h.endswith("_router")] == [
        "public_access_zone_subnet_router", "admin_network_subnet_router", "office_network_subnet_router"]
    assert env.action_space("blue_agent_0") == A.N_ACTIONS[0]
    router = C.ROUTER_SLOT0 + int(np.where(C.BLOCK_SUBNET == C.RZA)[0][0])
    user = int(np.where((C.HOST_BLUE == 0) & C.HOST_IS_USER & np.asarray(env.obs.host_exists))[0][0])
    obs, _, _ = env.step({"blue_agent_0": _make_action(classes, 0, C.B_DECOY, router),
                          "blue_agent_1": _make_action(classes, 1, C.B_MONITOR)})
    assert env.submitted[0] == ("router", C.B_DECOY, router) and env.submitted[1] == A.MONITOR_INDEX[1]
    assert str(obs["blue_agent_0"]["success"]) == "IN_PROGRESS" and "action" not in obs["blue_agent_0"]
    obs, _, _ = env.step({"blue_agent_0": _make_action(classes, 0, C.B_ANALYSE, user)})  # discarded: in progress
    assert env.submitted[0] is None and str(obs["blue_agent_0"]["success"]) == "TRUE"
    assert str(obs["blue_agent_0"]["action"]) == f"DeployDecoy {C.host_name(router)}"
    assert obs["blue_agent_0"][C.host_name(router)]["Processes"][0]["service_name"] in (
        "apache2", "tomcat", "haraka", "vsftpd")
    obs, _, _ = env.step({"blue_agent_0": _make_action(classes, 0, C.B_DECOY, user)})
    assert env.submitted[0] == A.action_index(0, C.B_DECOY, user)
    env.step({})
    decoy = env.raw[0][C.host_name(user)]["Processes"][-1]
    assert decoy["service_name"] in ("apache2", "tomcat", "haraka", "vsftpd") and env.obs.decoys[user].any()
    with pytest.raises(ValueError, match="Restore of a router"):
        env.step({"blue_agent_0": _make_action(classes, 0, C.B_RESTORE, router)})
    with pytest.raises(ValueError, match="not an action of its space"):
        env.step({"blue_agent_1": _make_action(classes, 0, C.B_ANALYSE, user)})  # another agent's host


# the rules where siljakluge/ExplainabilityCC4's Heuristic_Agent_v0_3 and alert_triage differ
# (RESULTS.md, "The triage reference"): its rotation includes the routers; FIFO queues instead of
# servers first / most recently analysed / analysed longest ago; one decoy per host for the episode
# (ours re-deploys after a Restore); Monitor as its first action
ENTRY_DIFFERENCES = {"router", "order", "DeployDecoy -> Analyse", "DeployDecoy -> Monitor", "Analyse -> DeployDecoy"}


@pytest.mark.cyborg
def test_the_published_triage_entry_decides_as_alert_triage_where_their_rules_agree(tmp_path):
    """``ACDZERO_TRIAGE_ENTRY``: a submission folder holding ``Heuristic/Heuristic_Agent_v0_3.py`` and
    ``wrappers/heuristic_wrapper.py`` of siljakluge/ExplainabilityCC4 with its heuristic Submission
    (fetched outside this repository; its code imports CybORG). Every decision it makes on our
    simulator is one alert_triage could make, or falls under a rule difference named above."""
    folder = os.environ.get("ACDZERO_TRIAGE_ENTRY")
    if not folder or not (Path(folder) / "submission.py").exists():
        pytest.skip("set ACDZERO_TRIAGE_ENTRY to the heuristic's submission folder (its code is not in this repository)")
    pytest.importorskip("CybORG")
    import json

    from experiments.studies import triage_parity

    out = tmp_path / "parity.json"
    assert triage_parity.main(["--submission", folder, "--episodes", "2", "--seed", "3", "--out", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert rep["decisions"] > 500 and rep["agree_fraction"] > 0.3
    assert set(rep["classes"]) - {"agree"} <= ENTRY_DIFFERENCES, rep["classes"]
