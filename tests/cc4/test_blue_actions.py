"""Each blue action's effect on a constructed state (spec §3.2, §4)."""
import jax
import jax.numpy as jnp
import numpy as np

from acdzero_jax.envs.cc4 import actions as A, constants as C

from .helpers import SLEEP, add_session, blue_action, full_topology, quiet_red, reset, set_services, slot_of, step

RZA_S0 = slot_of(C.RZA, "server", 0)
RZA_U2 = slot_of(C.RZA, "user", 2)


def _base(seed=0):
    state, _ = reset(seed)
    return quiet_red(full_topology(state))


def _run(state, first_actions, n, key=0):
    """Submit ``first_actions`` once, then Sleep for n-1 steps; return all timesteps."""
    out = []
    for i in range(n):
        state, ts = step(state, first_actions if i == 0 else SLEEP, key=key + i, quiet=True)
        out.append(ts)
    return state, out


def test_restore_resets_host_and_costs_on_submission():
    state = _base()
    state = set_services(state, RZA_S0, [C.SVC_SSHD, C.SVC_APACHE])
    state, sid = add_session(state, 1, RZA_S0, abstract=False, detected=False)
    state, _ = add_session(state, 1, RZA_S0, abstract=True, root=True)
    svc = state.hosts.svc.at[RZA_S0, C.SVC_APACHE].set(40).at[RZA_S0, C.SVC_D_TOMCAT].set(100)
    state = state.replace(hosts=state.hosts.replace(svc=svc, cmd_file=state.hosts.cmd_file.at[RZA_S0].set(True)))
    restore = blue_action(0, C.B_RESTORE, slot=RZA_S0)
    # submit Restore on every step: only the first is taken, the others are discarded but cost -1
    rewards, s = [], state
    for i in range(5):
        s, ts = step(s, restore, key=i, quiet=True)
        rewards.append(float(ts.extras.restore_cost))
        if i < 4:
            assert bool(ts.observation.busy[0])
            assert (s.red.sess_alive & (s.red.sess_host == RZA_S0)).any()  # nothing happens before the tick
    assert rewards == [-1.0] * 5
    assert int(ts.extras.blue_exec_verb[0]) == C.B_RESTORE and bool(ts.extras.blue_exec_had_red[0])
    assert not bool(ts.extras.blue_exec_red_left[0])
    assert not (s.red.sess_alive & (s.red.sess_host == RZA_S0)).any()
    np.testing.assert_array_equal(np.asarray(s.hosts.svc[RZA_S0]) >= 0, np.asarray(s.topo.base_services[RZA_S0]))
    assert int(s.hosts.svc[RZA_S0, C.SVC_APACHE]) == 100 and not bool(s.hosts.cmd_file[RZA_S0])
    assert not bool(ts.observation.busy[0])


def test_remove_kills_only_detected_unprivileged_sessions():
    state = _base()
    state, detected = add_session(state, 1, RZA_S0, detected=True)
    state, hidden = add_session(state, 1, RZA_S0, abstract=True, detected=False)  # e.g. a phishing foothold
    state, rooted = add_session(state, 1, RZA_S0, detected=True, root=True)
    state, other = add_session(state, 1, RZA_U2, detected=True)
    s, tss = _run(state, blue_action(0, C.B_REMOVE, slot=RZA_S0), 3)
    assert [int(t.extras.blue_exec_verb[0]) for t in tss] == [C.B_SLEEP, C.B_SLEEP, C.B_REMOVE]
    alive = np.asarray(s.red.sess_alive[1])
    host = np.asarray(s.red.sess_host[1])
    on = alive & (host == RZA_S0)
    assert on.sum() == 2  # the undetected and the privileged session survive
    assert (alive & (host == RZA_U2)).sum() == 1  # other hosts untouched
    assert bool(tss[-1].extras.blue_exec_red_left[0])


def test_deploy_decoy_respects_compatibility():
    keys = range(40)
    kinds = {True: set(), False: set()}
    for has_apache in (True, False):
        state = _base()
        services = [C.SVC_SSHD, C.SVC_SMTP] + ([C.SVC_APACHE] if has_apache else [])
        state = set_services(state, RZA_S0, services)
        for k in keys:
            s, tss = _run(state, blue_action(0, C.B_DECOY, slot=RZA_S0), 2, key=1000 * k)
            assert int(tss[-1].extras.blue_exec_verb[0]) == C.B_DECOY
            deployed = np.where(np.asarray(s.hosts.svc[RZA_S0, C.SVC_D_APACHE:]) >= 0)[0]
            assert len(deployed) == 1
            kinds[has_apache].add(int(deployed[0]))
    # Haraka needs nothing on 25 (smtp is real here); Apache needs nothing on 80.
    assert kinds[True] == {1, 3}  # Tomcat, Vsftpd
    assert kinds[False] == {0, 1, 3}  # Apache, Tomcat, Vsftpd


def test_decoys_stack_and_vsftpd_is_always_possible():
    state = _base()
    state = set_services(state, RZA_S0, [C.SVC_SSHD, C.SVC_APACHE, C.SVC_SMTP])
    decoy = blue_action(0, C.B_DECOY, slot=RZA_S0)
    s = state
    for i in range(12):
        s, ts = step(s, decoy, key=i, quiet=True)
    on = np.asarray(s.hosts.svc[RZA_S0, C.SVC_D_APACHE:]) >= 0
    assert on.tolist() == [False, True, False, True]  # only Tomcat and Vsftpd fit; both got deployed


def test_block_and_allow():
    state = _base()
    pair = (C.RZA, C.CN)  # (to, from)
    s, tss = _run(state, blue_action(0, C.B_BLOCK, pair=pair), 1)
    assert bool(s.blue.blocks[C.CN, C.RZA]) and int(s.blue.blocks.sum()) == 1
    assert bool(tss[0].observation.blocks[C.CN, C.RZA])
    s, _ = _run(s, blue_action(0, C.B_ALLOW, pair=pair), 1)
    assert int(s.blue.blocks.sum()) == 0
    # agent 4 blocks into each of its three subnets
    s, _ = _run(state, blue_action(4, C.B_BLOCK, pair=(C.OFF, C.INET)), 1)
    assert bool(s.blue.blocks[C.INET, C.OFF])


def test_analyse_reports_red_files():
    state = _base()
    state = state.replace(hosts=state.hosts.replace(cmd_file=state.hosts.cmd_file.at[RZA_S0].set(True)))
    s, tss = _run(state, blue_action(0, C.B_ANALYSE, slot=RZA_S0), 2)
    assert int(tss[0].extras.blue_exec_verb[0]) == C.B_SLEEP and int(tss[1].extras.blue_exec_verb[0]) == C.B_ANALYSE
    assert bool(s.blue.found_cmd[RZA_S0]) and not bool(s.blue.found_esc[RZA_S0]) and bool(s.blue.analysed[RZA_S0])


def test_monitor_and_sleep_change_nothing():
    state = _base()
    s1, _ = _run(state, SLEEP, 1, key=5)
    s2, _ = _run(state, jnp.asarray(A.MONITOR_INDEX), 1, key=5)
    s2 = s2.replace(blue=s2.blue.replace(action=s1.blue.action))  # only the recorded index differs
    jax.tree.map(np.testing.assert_array_equal, s1, s2)


def test_action_table_round_trip():
    for agent in range(5):
        n = A.N_ACTIONS[agent]
        for idx in range(A.MAX_ACTIONS):
            verb, host, to, frm = A.decode(agent, idx)
            if idx >= n:
                assert verb == "Sleep(padding)"
                continue
            v = C.BLUE_VERB_NAMES.index(verb)
            back = A.action_index(agent, v, slot=host if host >= 0 else None,
                                  pair=(to, frm) if to >= 0 else None)
            assert back == idx
    assert A.N_ACTIONS.tolist() == [82, 82, 82, 82, 242]
    assert A.SLEEP_INDEX.tolist() == [49, 49, 49, 49, 145]
    # spec §8.3 boundaries for agent 4
    assert A.first_index(4, C.B_REMOVE) == 49 and A.first_index(4, C.B_RESTORE) == 97
    assert A.first_index(4, C.B_ALLOW) == 146 and A.first_index(4, C.B_BLOCK) == 170
    assert A.first_index(4, C.B_DECOY) == 194
    assert A.action_label(4, 146) == "AllowTrafficZone admin_network_subnet <- contractor_network_subnet"
