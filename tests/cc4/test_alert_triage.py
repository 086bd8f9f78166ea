"""``policies.alert_triage``: the best public heuristic's triage, rule by rule, and the blue-side
memory it reads (``last_removed``: when the agents last Removed a host)."""
import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acdzero_jax.config import TEACHERS, AuxConfig
from acdzero_jax.envs.cc4 import CC4Env, actions as A, constants as C, policies
from acdzero_jax.envs.cc4.policies import TriageOptions, alert_triage_target

AGENT = 1  # operational zone A: one subnet


@pytest.fixture(scope="module")
def start():
    """A fresh observation where agent 1 has analysed each of its hosts once and decoyed all."""
    _, ts = CC4Env().reset(jax.random.key(0))
    obs = ts.observation
    mine = np.where((C.HOST_BLUE == AGENT) & np.asarray(obs.host_exists))[0]
    last = obs.last_analysed.at[mine].set(jnp.arange(len(mine)) + 10)
    obs = obs.replace(t=jnp.int32(40), last_analysed=last, analysed=obs.analysed.at[mine].set(True),
                      decoys=obs.decoys.at[mine, 3].set(True))
    return obs, mine


def _support(obs, options=TriageOptions()):
    p = np.asarray(jax.jit(alert_triage_target, static_argnums=2)(obs, obs.action_mask, options))
    np.testing.assert_allclose(p.sum(-1), 1.0, rtol=1e-6)
    assert not (p[~np.asarray(obs.action_mask)] > 0).any(), "the target puts mass on a masked action"
    return set(np.nonzero(p[AGENT])[0].tolist())


def _idx(verb, host):
    return A.action_index(AGENT, verb, slot=int(host))


def test_the_tiers_in_order(start):
    obs, mine = start
    # nothing pending, every host decoyed: the round-robin Analyse of the host analysed longest ago
    assert _support(obs) == {_idx(C.B_ANALYSE, mine[0])}
    # a connection alert after the host's last Analyse: Analyse it (a server before a user host)
    user = next(h for h in mine if C.HOST_IS_USER[h])
    server = next(h for h in mine if C.HOST_IS_SERVER[h])
    obs = obs.replace(last_analysed=obs.last_analysed.at[server].set(30))  # not the round-robin's next
    oldest = min((h for h in mine if h != server), key=lambda h: int(obs.last_analysed[h]))
    assert _support(obs) == {_idx(C.B_ANALYSE, oldest)}
    a = obs.replace(last_net=obs.last_net.at[user].set(35))
    assert _support(a) == {_idx(C.B_ANALYSE, user)}
    a = a.replace(last_proc=a.last_proc.at[server].set(36))
    assert _support(a) == {_idx(C.B_ANALYSE, server)}
    assert _support(a, TriageOptions(alert_priority=False)) == {_idx(C.B_ANALYSE, oldest)}
    # an alert its last Analyse saw is not aimed at again
    seen = obs.replace(last_net=obs.last_net.at[user].set(int(obs.last_analysed[user]) - 1))
    assert _support(seen) == {_idx(C.B_ANALYSE, oldest)}
    # cmd.sh alone: Remove (before any Analyse); escalate.sh: Restore (before any Remove)
    cmd = a.replace(found_cmd=a.found_cmd.at[mine[3]].set(True))
    assert _support(cmd) == {_idx(C.B_REMOVE, mine[3])}
    assert _support(cmd, TriageOptions(remove=False)) == {_idx(C.B_RESTORE, mine[3])}
    esc = cmd.replace(found_cmd=cmd.found_cmd.at[mine[4]].set(True), found_esc=cmd.found_esc.at[mine[4]].set(True))
    assert _support(esc) == {_idx(C.B_RESTORE, mine[4])}
    # a busy agent Sleeps
    busy = esc.replace(busy=esc.busy.at[AGENT].set(True))
    assert _support(busy) == {int(A.SLEEP_INDEX[AGENT])}


def test_a_remove_is_done_once_per_analyse_that_finds_the_shell(start):
    obs, mine = start
    h = mine[3]
    cmd = obs.replace(found_cmd=obs.found_cmd.at[h].set(True))
    assert _support(cmd) == {_idx(C.B_REMOVE, h)}
    removed = cmd.replace(last_removed=cmd.last_removed.at[h].set(int(cmd.last_analysed[h]) + 1))
    assert _idx(C.B_REMOVE, h) not in _support(removed)  # the file stays, the shell is gone
    again = removed.replace(last_analysed=removed.last_analysed.at[h].set(int(removed.last_removed[h]) + 2))
    assert _support(again) == {_idx(C.B_REMOVE, h)}  # a later Analyse found it again


def test_decoys_go_on_hosts_without_one_the_last_analysed_first(start):
    obs, mine = start
    bare = obs.replace(decoys=obs.decoys.at[mine[2]].set(False).at[mine[6]].set(False))
    # mine[6] was analysed later (step 16) than mine[2] (step 12)
    assert _support(bare) == {_idx(C.B_DECOY, mine[6])}
    assert _support(bare, TriageOptions(decoys=False)) == {_idx(C.B_ANALYSE, mine[0])}


def test_decoy_alarm_restores_a_host_whose_haraka_decoy_saw_a_connection(start):
    obs, mine = start
    h = mine[1]
    haraka = obs.replace(decoys=obs.decoys.at[h, 2].set(True), last_net=obs.last_net.at[h].set(38))
    assert _support(haraka, TriageOptions(decoy_alarm=True)) == {_idx(C.B_RESTORE, h)}
    assert _support(haraka) == {_idx(C.B_ANALYSE, h)}  # off by default: an alert to analyse


def test_variants_are_registered_policies_and_teachers():
    assert set(policies.TRIAGE_VARIANTS) <= set(policies.POLICIES)
    assert "alert_triage" in TEACHERS and set(policies.TEACHER_TARGETS) == set(TEACHERS)
    assert AuxConfig(teacher="alert_triage").teacher == "alert_triage"


def test_env_records_the_agents_removes_and_forgets_them_at_restore():
    env = CC4Env()
    state, ts = env.reset(jax.random.key(2))
    h = int(np.where((C.HOST_BLUE == AGENT) & np.asarray(ts.observation.host_exists))[0][0])
    sleep = jnp.asarray(A.SLEEP_INDEX)
    step = jax.jit(env.step)
    no_msg = jnp.zeros((5, 8), bool)
    remove = sleep.at[AGENT].set(_idx(C.B_REMOVE, h))
    for t in range(3):  # Remove takes 3 ticks: it executes in step 2
        state, ts = step(state, remove if t == 0 else sleep, no_msg, jax.random.key(10 + t))
    assert int(ts.observation.last_removed[h]) == 2
    chex.assert_trees_all_equal(np.asarray(ts.observation.last_removed[np.arange(C.N_HOSTS) != h]),
                                np.full(C.N_HOSTS - 1, -1, np.int32))
    restore = sleep.at[AGENT].set(_idx(C.B_RESTORE, h))
    for t in range(5):
        state, ts = step(state, restore if t == 0 else sleep, no_msg, jax.random.key(20 + t))
    assert int(ts.observation.last_removed[h]) == -1


def test_alert_triage_plays_jitted_episodes_with_every_kind_of_its_actions():
    from acdzero_jax.envs.cc4.rollout import policy_from_reference, run_episodes

    env = CC4Env()
    verbs = lambda ts: ts.extras.blue_exec_verb  # noqa: E731
    res = run_episodes(env, policy_from_reference(policies.alert_triage), jax.random.key(5), 2, collect=verbs)
    used = set(np.unique(np.asarray(res.collected)).tolist())
    assert {C.B_ANALYSE, C.B_REMOVE, C.B_RESTORE, C.B_DECOY} <= used, used
    assert np.isfinite(np.asarray(res.score)).all()
