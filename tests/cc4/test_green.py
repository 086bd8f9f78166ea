"""Green users: local work, service access, false positives, phishing (spec §6) and the reward (§7)."""
import jax.numpy as jnp
import numpy as np

from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4 import pids

from .helpers import add_session, blue_action, full_topology, quiet_red, reset, slot_of, step, step_many

N = 1500


def _clean(seed=0):
    state, _ = reset(seed)
    return quiet_red(full_topology(state))


def test_local_work_fails_with_degraded_reliability():
    state = _clean()
    users = C.USER_SLOTS
    # every service of every user host at reliability 60 -> fail w.p. 0.4 when working locally
    svc = state.hosts.svc
    svc = svc.at[users].set(jnp.where(svc[users] >= 0, 60, -1).astype(jnp.int8))
    s, ts = step_many(state.replace(hosts=state.hosts.replace(svc=svc)), N, green=True)
    lwf = np.asarray(ts.extras.events_by_type[:, C.LWF]).sum(1)
    expected = len(users) * (1 / 3) * 0.4
    assert abs(lwf.mean() - expected) / expected < 0.05
    np.testing.assert_allclose(np.asarray(ts.extras.reward_by_type[:, C.LWF]).sum(1),
                               -(np.asarray(ts.extras.events_by_type[:, C.LWF]) * -C.REWARD_TABLE[0, :, C.LWF]).sum(1))
    # fresh services never fail
    s, ts = step_many(state, 200, green=True)
    assert int(np.asarray(ts.extras.events_by_type[:, C.LWF]).sum()) == 0


def test_decoys_count_as_services_for_local_work():
    state = _clean()
    u = slot_of(C.OZA, "user", 0)
    svc = state.hosts.svc.at[u].set(jnp.full(C.N_SERVICES, -1, jnp.int8).at[C.SVC_SSHD].set(0).at[C.SVC_D_VSFTPD].set(100))
    s, ts = step_many(state.replace(hosts=state.hosts.replace(svc=svc)), N, green=True)
    lwf = np.asarray(ts.extras.events_by_type[:, C.LWF, C.OZA])
    assert abs(lwf.mean() - (1 / 3) * 0.5) < 0.04  # sshd at 0 and a fresh decoy: half the picks fail


def test_access_fails_both_ways_when_blocked_and_raises_events():
    state = _clean()
    blocks = jnp.ones((9, 9), bool) & ~jnp.eye(9, dtype=bool)
    state = state.replace(blue=state.blue.replace(blocks=blocks))
    s, ts = step_many(state, 400, green=True)
    asf = np.asarray(ts.extras.events_by_type[:, C.ASF]).sum(1)
    # every access leaving its own subnet fails; the own subnet's servers are always reachable
    assert asf.mean() > 0.5 * len(C.USER_SLOTS) / 3 * 0.5
    assert np.asarray(ts.observation.net_event)[:, C.HOST_IS_SERVER].any()
    # CN users in phase 0 are charged ASF -5 each
    cn = np.asarray(ts.extras.events_by_type[:, C.ASF, C.CN])
    np.testing.assert_allclose(np.asarray(ts.extras.reward_by_type[:, C.ASF, C.CN]), -5.0 * cn)
    # unblocked: access never fails
    s, ts = step_many(_clean(), 200, green=True)
    assert int(np.asarray(ts.extras.events_by_type[:, C.ASF]).sum()) == 0


def test_false_positive_rates():
    state = _clean()
    s, ts = step_many(state, 3000, green=True)
    proc = np.asarray(ts.observation.proc_event)[:, C.USER_SLOTS].mean()
    assert abs(proc - (1 / 3) * 0.01) < 0.0015  # successful local work -> process event p 0.01


def test_phishing_creates_a_foothold_for_the_zone_agent():
    # the email needs a sender: some red session somewhere (red_agent_0's, on a CN server here)
    state, _ = add_session(_clean(), 0, slot_of(C.CN, "server", 0), abstract=True)
    s, ts = step_many(state, 3000, green=True)
    alive = np.asarray(s.red.sess_alive).copy()  # [N, 6, S]
    alive[:, 0, 0] = False  # the sender's own session
    n_new = alive.sum((1, 2))
    rate = n_new.mean() / len(C.USER_SLOTS)
    assert abs(rate - (1 / 3) * 0.01) < 0.15 * (1 / 3) * 0.01  # local work (1/3), success, phishing p 0.01
    i = int(np.argmax(n_new > 0))
    agent = int(np.argmax(alive[i].any(1)))
    sid = int(np.argmax(alive[i, agent]))
    host = int(np.asarray(s.red.sess_host)[i, agent, sid])
    assert C.HOST_RED_OWNER[host] == agent and C.HOST_IS_USER[host]
    assert bool(np.asarray(s.red.sess_abstract)[i, agent, sid])
    pid = int(np.asarray(s.red.sess_pid)[i, agent, sid])
    assert 1 <= pid and not bool(pids.test_bits(s.hosts.sus_pids[i], host, pid))  # no event: not listed
    assert bool(np.asarray(s.red.active)[i, agent])


def test_phishing_needs_some_red_session_somewhere():
    """PhishingEmail picks its sender among the red agents holding a session and fails without one,
    so a red team that has lost every session (a RandomSelect red that withdrew) stays out."""
    s, _ = step_many(_clean(), 3000, green=True)
    assert not np.asarray(s.red.sess_alive).any()


def test_reward_table_by_phase_and_zone():
    # OZA local-work failures cost -10 each in phase 1 and -1 otherwise
    state = _clean()
    users = np.asarray([u for u in C.USER_SLOTS if C.HOST_SUBNET[u] == C.OZA])
    svc = state.hosts.svc.at[users].set(jnp.where(state.hosts.svc[users] >= 0, 0, -1).astype(jnp.int8))
    state = state.replace(hosts=state.hosts.replace(svc=svc))
    for t, per in ((0, -1.0), (200, -10.0), (400, -1.0)):
        s, ts = step(state.replace(t=jnp.int32(t)), key=t)
        n = int(ts.extras.events_by_type[C.LWF, C.OZA])
        assert float(ts.extras.reward_by_type[C.LWF, C.OZA]) == per * n
        assert float(ts.reward) == float(np.asarray(ts.extras.reward_by_type).sum())
    np.testing.assert_array_equal(C.REWARD_TABLE[1, C.OZA], [-10, 0, -10])
    np.testing.assert_array_equal(C.REWARD_TABLE[0, C.CN], [0, -5, -5])
    np.testing.assert_array_equal(C.REWARD_TABLE[2, C.OZB], [-10, 0, -10])


def test_restore_cost_is_per_submission():
    state = _clean()
    a = blue_action(0, C.B_RESTORE, slot=slot_of(C.RZA, "server", 0))
    a = a.at[1].set(int(blue_action(1, C.B_RESTORE, slot=slot_of(C.OZA, "server", 0))[1]))
    s, ts = step(state, a)
    assert float(ts.extras.restore_cost) == -2.0
