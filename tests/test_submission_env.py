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
        if raw["success"] == "IN_PROGRESS":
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
            else:
                assert str(act) == label == A.action_label(i, idx)
        assert space["labels"][A.SLEEP_INDEX[i]] == "Sleep" and len(raw["message"]) == 4
    agents = {a: RoundRobin() for a in AGENTS}
    files_seen = 0
    for _ in range(120):
        before = env.obs
        obs, reward, done = env.step({a: agents[a].get_action(obs[a], env.action_space(a)) for a in AGENTS})
        for i, a in enumerate(AGENTS):
            _, raw = env.action_space(a)
            busy = env.obs.remaining[i] > 0
            assert (raw["success"] == "IN_PROGRESS") == busy
            hosts = [k for k in raw if k not in ("success", "action", "message")]
            idx = int(env.obs.action[i])
            analysed = not busy and A.ACTION_VERB[i, idx] == C.B_ANALYSE
            if hosts:  # an entry only for the host of an Analyse that completed now and found malware
                assert analysed and hosts == [C.host_name(int(A.ACTION_HOST[i, idx]))]
                h = int(A.ACTION_HOST[i, idx])
                names = {f["File Name"] for f in raw[hosts[0]]["Files"]}
                assert names == {n for n, f in (("cmd.sh", env.obs.found_cmd[h]), ("escalate.sh", env.obs.found_esc[h]))
                                 if f}
                files_seen += 1
            elif analysed:
                h = int(A.ACTION_HOST[i, idx])
                assert not (env.obs.found_cmd[h] or env.obs.found_esc[h])
        del before
    assert files_seen > 0  # red got in somewhere and an Analyse saw it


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
    with pytest.raises(TypeError, match="blue_agent_2 returned 'Sleep'"):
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
