"""PIDs (pids.py, spec §9.2's correction): new processes above the host's live top, the
suspicious-PID list, reuse by an undetected foothold, and Remove / Restore on processes, from
constructed states; invariants under random play."""
import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings, strategies as st

from acdzero_jax.envs.cc4 import CC4Config, constants as C, pids
from acdzero_jax.envs.cc4 import red as red_mod
from acdzero_jax.envs.cc4.policies import random as random_policy

from .helpers import SLEEP, add_session, blue_action, full_topology, list_pid, quiet_red, random_play, reset, slot_of, step

RZA_S0 = slot_of(C.RZA, "server", 0)  # blue agent 0 monitors RZA; red agent 1 owns it
RZA_U2 = slot_of(C.RZA, "user", 2)


def _base():
    state, _ = reset(0)
    return quiet_red(full_topology(state))


def _run(state, first, n, key=0):
    for i in range(n):
        state, ts = step(state, first if i == 0 else SLEEP, key=key + i, quiet=True)
    return state, ts


def _alive_pids(state, agent, slot):
    on = np.asarray(state.red.sess_alive[agent] & (state.red.sess_host[agent] == slot))
    return sorted(np.asarray(state.red.sess_pid[agent])[on].tolist())


def _bits(mask_row):
    return [w * 32 + b for w in range(pids.N_WORDS) for b in range(32) if (int(mask_row[w]) >> b) & 1]


def test_increment_is_uniform_on_1_to_9():
    u = jnp.arange(65536, dtype=jnp.float32) / 65536  # every 16-bit uniform once
    counts = np.bincount(np.asarray(pids.increment(u)), minlength=10)
    assert counts[0] == 0 and (counts[1:] > 0).all() and counts[1:].max() - counts[1:].min() <= 1


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 3), st.booleans(), st.floats(0, 0.99998)), min_size=1, max_size=8),
       st.lists(st.integers(0, 40), min_size=4, max_size=4))
def test_new_pids_rise_above_the_host_top_in_request_order(reqs, tops):
    top = jnp.zeros(C.N_HOSTS, jnp.int32).at[:4].set(jnp.array(tops))
    host, mask, u = (jnp.array([r[i] for r in reqs]) for i in range(3))
    pid, over = pids.sequential(top, host, mask, u.astype(jnp.float32))
    cur = list(tops)
    for (h, m, x), p in zip(reqs, np.asarray(pid)):
        if m:
            cur[h] += 1 + min(int(np.float32(x) * 9), 8)
            assert p == cur[h]
    assert int(over) == 0


def test_bitmask_helpers_round_trip():
    m = pids.empty_masks()
    host = jnp.array([5, 5, 5, 7, 9])
    pid = jnp.array([3, 3, 700, 31, 32])
    m = pids.set_bits(m, host, pid, jnp.array([True, True, True, True, False]))
    assert _bits(m[5]) == [3, 700] and _bits(m[7]) == [31] and _bits(m[9]) == []
    m = pids.set_bits(m, jnp.array([5]), jnp.array([3]), jnp.array([True]))  # already set: unchanged
    assert _bits(m[5]) == [3, 700]
    np.testing.assert_array_equal(np.asarray(pids.highest(m))[[5, 7, 9]], [700, 31, -1])
    assert np.asarray(pids.test_bits(m, jnp.array([5, 5, 7]), jnp.array([700, 699, 31]))).tolist() == [True, False, True]


def test_remove_kills_an_undetected_foothold_on_a_reused_pid():
    state, _ = add_session(_base(), 1, RZA_U2, detected=True, pid=4)  # a detected shell, PID 4 listed
    s, ts = _run(state, blue_action(0, C.B_REMOVE, slot=RZA_U2), 3)
    assert int(ts.extras.blue_exec_verb[0]) == C.B_REMOVE and _alive_pids(s, 1, RZA_U2) == []
    # a phishing foothold arrives afterwards: the host's top is back at 0, and the increment
    # drawn is 4, so it gets the killed shell's PID (no event: it is never detected itself)
    ex = red_mod.execute(s.red, s.hosts, s.topo, s.blue.blocks, s.red.sess_alive,
                         jnp.zeros((C.N_RED, red_mod.N_RED_UNIFORMS)), s.t)[2]
    phished = jnp.asarray(C.USER_SLOTS == RZA_U2)
    for inc, killed in ((4, True), (5, False)):
        u_pid = jnp.zeros(red_mod.N_PID_UNIFORMS).at[C.HOST_RED_OWNER[RZA_U2]].set((inc - 0.5) / 9)
        red, hosts, _, _ = red_mod.end_of_step(s.red, s.hosts, ex, s.topo, phished,
                                               jnp.zeros((C.N_RED, red_mod.N_RED_UNIFORMS)), u_pid, s.t, CC4Config())
        s2 = s.replace(red=red, hosts=hosts)
        assert _alive_pids(s2, 1, RZA_U2) == [inc]
        assert bool(pids.test_bits(hosts.sus_pids, RZA_U2, inc)) == killed  # listed only as the old shell's PID
        s3, ts3 = _run(s2, blue_action(0, C.B_REMOVE, slot=RZA_U2), 3, key=10)
        assert _alive_pids(s3, 1, RZA_U2) == ([] if killed else [inc])
        assert bool(ts3.extras.blue_exec_had_red[0]) and bool(ts3.extras.blue_exec_red_left[0]) != killed


def test_a_listed_decoy_is_killed_and_restarted_and_root_is_untouched():
    state, root_sid = add_session(_base(), 1, RZA_S0, root=True, pid=20)  # an escalated shell at PID 20
    state = list_pid(state, RZA_S0, 20)  # ... whose PID is listed: root's processes survive Remove
    s, _ = _run(state, blue_action(0, C.B_DECOY, slot=RZA_S0), 2)
    kinds = np.where(np.asarray(s.hosts.decoy_svc_pid[RZA_S0]) >= 0)[0]
    assert len(kinds) == 1
    k = int(kinds[0])
    old = int(s.hosts.decoy_svc_pid[RZA_S0, k])
    assert 21 <= old <= 29 and _bits(s.hosts.decoy_pids[RZA_S0]) == [old]  # above the root shell
    s = list_pid(s, RZA_S0, old)  # an earlier detected shell had the decoy's PID
    s, ts = _run(s, blue_action(0, C.B_REMOVE, slot=RZA_S0), 3)
    assert int(ts.extras.blue_exec_verb[0]) == C.B_REMOVE
    new = int(s.hosts.decoy_svc_pid[RZA_S0, k])
    assert 21 <= new <= 29  # restarted above the live top (the root shell; the old process is gone)
    assert _bits(s.hosts.decoy_pids[RZA_S0]) == [new]
    assert int(s.hosts.svc[RZA_S0, C.SVC_D_APACHE + k]) == 100  # the decoy service is still there
    assert _alive_pids(s, 1, RZA_S0) == [20]
    # Restore removes every process created after reset; the list survives
    s, _ = _run(s, blue_action(0, C.B_RESTORE, slot=RZA_S0), 5)
    assert _bits(s.hosts.decoy_pids[RZA_S0]) == [] and (np.asarray(s.hosts.decoy_svc_pid[RZA_S0]) == -1).all()
    assert _alive_pids(s, 1, RZA_S0) == [] and 20 in _bits(s.hosts.sus_pids[RZA_S0])


def test_a_redeployed_vsftpd_leaves_its_old_process_running():
    from .helpers import set_services

    state = set_services(_base(), RZA_S0, [C.SVC_SSHD, C.SVC_APACHE, C.SVC_SMTP])  # only Tomcat / Vsftpd fit
    s = state
    for i in range(6):  # three deployments (2 ticks each)
        s, _ = step(s, blue_action(0, C.B_DECOY, slot=RZA_S0), key=i, quiet=True)
    live = _bits(s.hosts.decoy_pids[RZA_S0])
    svc = np.asarray(s.hosts.decoy_svc_pid[RZA_S0])
    assert len(live) == 3 and all(b > a for a, b in zip(live, live[1:]))
    assert set(svc[svc >= 0]) <= set(live) and svc[3] >= 0  # Vsftpd deployed at least once
    assert live[-1] in svc  # the newest process is some service's


def test_pid_invariants_under_random_play():
    def fields(state, ts):
        r, h = state.red, state.hosts
        return r.sess_alive, r.sess_host, r.sess_pid, h.decoy_pids, h.decoy_svc_pid, ts.extras.pid_overflow

    alive, host, pid, dpids, svc, over = random_play(fields, random_policy, 3, 3)
    assert (over == 0).all()
    for e, t in [(e, t) for e in range(3) for t in range(0, 499, 7)]:
        on = alive[e, t]
        for h in np.unique(host[e, t][on]):
            red_p = pid[e, t][on & (host[e, t] == h)]
            dec = _bits(dpids[e, t, h])
            everything = list(red_p[red_p > 0]) + dec
            assert len(everything) == len(set(everything))  # live PIDs on a host are distinct
        for h in range(C.N_HOSTS):
            s = svc[e, t, h]
            assert set(s[s >= 0]) <= set(_bits(dpids[e, t, h]))  # each decoy service runs a live process
