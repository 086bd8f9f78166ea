"""Red agents: every action, FSM transitions, session semantics (spec §5), with constructed states."""
import jax
import jax.numpy as jnp
import numpy as np

from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4 import pids
from acdzero_jax.envs.cc4 import actions as A
from acdzero_jax.envs.cc4 import red as red_mod

from .helpers import (add_session, force_red_action, full_topology, local, quiet_red, reset, set_host_state,
                      set_services, slot_of, step, step_many)

RZA_S0, RZA_S1, RZA_U2 = slot_of(C.RZA, "server", 0), slot_of(C.RZA, "server", 1), slot_of(C.RZA, "user", 2)
OZA_S0, CN_S0, CN_U0 = slot_of(C.OZA, "server", 0), slot_of(C.CN, "server", 0), slot_of(C.CN, "user", 0)


def _agent1(seed=0):
    """red_agent_1 active with abstract session 0 on RZA user 2, which it knows as U."""
    state, _ = reset(seed)
    state = quiet_red(full_topology(state))
    state, sid = add_session(state, 1, RZA_U2, abstract=True)
    assert sid == 0
    state = set_host_state(state, 1, RZA_U2, C.H_U)
    state = state.replace(red=state.red.replace(called=state.red.called.at[1].set(True),
                                                known_subnets=state.red.known_subnets.at[1, C.RZA].set(True)))
    return state


def hs(state, agent, slot):
    return int(state.red.host_state[agent, local(agent, slot)])


def test_discover_remote_systems():
    state = set_host_state(_agent1(), 1, RZA_S0, C.H_S)
    state = force_red_action(state, 1, C.R_DRS, subnet=C.RZA)
    s, ts = step(state, quiet=True)
    assert hs(s, 1, RZA_U2) == C.H_UD and hs(s, 1, RZA_S0) == C.H_SD
    others = [slot_of(C.RZA, "user", k) for k in (0, 1, 3)] + [RZA_S1]
    assert all(hs(s, 1, x) == C.H_K for x in others)  # discovered by the sweep, after the transition
    assert int((s.red.host_state[1] != 0).sum()) == 16  # every existing RZA host, nothing else
    assert not bool(ts.extras.host_red_user[RZA_S0])


def test_service_discovery_remembers_ports_and_detection_rates():
    state = set_host_state(_agent1(), 1, RZA_S0, C.H_K)
    for verb, p in ((C.R_ASD, 0.75), (C.R_SSD, 0.25)):
        st = force_red_action(state, 1, verb, slot=RZA_S0)
        s, ts = step_many(st, 800, seed=verb)
        assert (np.asarray(s.red.host_state[:, 1, local(1, RZA_S0)]) == C.H_S).all()
        pm = np.asarray(s.red.pm_scan[:, 1, 0, local(1, RZA_S0)])
        assert (pm >> 3 == 1).all()  # scanned at step 0 from the session's port memory (slot 0)
        rate = np.asarray(ts.observation.net_event[:, RZA_S0]).mean()
        assert abs(rate - p) < 0.05, (verb, rate)
    # a decoy on the target makes every scan visible
    st = state.replace(hosts=state.hosts.replace(svc=state.hosts.svc.at[RZA_S0, C.SVC_D_VSFTPD].set(100)))
    s, ts = step_many(force_red_action(st, 1, C.R_SSD, slot=RZA_S0), 100)
    assert np.asarray(ts.observation.net_event[:, RZA_S0]).all()
    assert (np.asarray(s.red.pm_scan[:, 1, 0, local(1, RZA_S0)]) & 1 == 1).all()  # decoy port 80 remembered


def _scanned(state, agent, slot):
    st = force_red_action(set_host_state(state, agent, slot, C.H_K), agent, C.R_ASD, slot=slot)
    s, _ = step(st, quiet=True)
    assert hs(s, agent, slot) == C.H_S
    return s


def test_exploit_ssh_creates_detected_shell():
    state = set_services(_agent1(), RZA_S0, [C.SVC_SSHD])
    state = _scanned(state, 1, RZA_S0)
    s, ts = step_many(force_red_action(state, 1, C.R_ERS, slot=RZA_S0), 400)
    on = np.asarray(s.red.sess_alive[:, 1] & (s.red.sess_host[:, 1] == RZA_S0))
    assert (on.sum(1) == 1).all()
    sid = np.argmax(on, axis=1)
    sess = np.asarray(s.red.sess[:, 1])[np.arange(400), sid]
    assert ((sess & (1 << 9)) == 0).all()  # plain shell
    pid = np.asarray(s.red.sess_pid[:, 1])[np.arange(400), sid]
    assert ((pid >= 1) & (pid <= 9)).all()  # the host's first process above its initial ones
    assert np.asarray(jax.vmap(lambda m, p: pids.test_bits(m, RZA_S0, p))(s.hosts.sus_pids, pid)).all()  # detected
    assert (np.asarray(s.red.host_state[:, 1, local(1, RZA_S0)]) == C.H_U).all()
    assert np.asarray(s.hosts.cmd_file[:, RZA_S0]).all()
    assert np.asarray(ts.observation.proc_event[:, RZA_S0]).all() and np.asarray(ts.observation.net_event[:, RZA_S0]).all()
    src_rate = np.asarray(ts.observation.net_event[:, RZA_U2]).mean()  # the source host, p 0.95
    assert abs(src_rate - 0.95) < 0.04


def test_exploit_needs_memory_abstract_source_and_no_block():
    state = set_host_state(set_services(_agent1(), RZA_S0, [C.SVC_SSHD]), 1, RZA_S0, C.H_S)
    s, ts = step(force_red_action(state, 1, C.R_ERS, slot=RZA_S0), quiet=True)  # never scanned
    assert hs(s, 1, RZA_S0) == C.H_S and not (s.red.sess_alive[1] & (s.red.sess_host[1] == RZA_S0)).any()
    # a plain shell as source: scans and exploits fail
    scanned = _scanned(state, 1, RZA_S0)
    st, shell = add_session(scanned, 1, RZA_U2, abstract=False)
    s, _ = step(force_red_action(st, 1, C.R_ERS, slot=RZA_S0, session=shell), quiet=True)
    assert hs(s, 1, RZA_S0) == C.H_S


def _exploit_success_rate(services, n=1200):
    state = set_services(_agent1(), RZA_S0, services)
    state = _scanned(state, 1, RZA_S0)
    s, ts = step_many(force_red_action(state, 1, C.R_ERS, slot=RZA_S0), n, seed=7)
    ok = np.asarray((s.red.sess_alive[:, 1] & (s.red.sess_host[:, 1] == RZA_S0)).any(1))
    return ok.mean(), np.asarray(ts.observation.proc_event[:, RZA_S0]).mean()


def test_exploit_selection_drops_the_top_weight():
    ssh, http, mysql, smtp = C.SVC_SSHD, C.SVC_APACHE, C.SVC_MYSQL, C.SVC_SMTP
    assert _exploit_success_rate([ssh])[0] == 1.0
    assert _exploit_success_rate([ssh, smtp])[0] == 1.0  # {SSH, Haraka}: Haraka is top -> SSH
    assert _exploit_success_rate([ssh, mysql])[0] == 1.0  # SQLi needs 80/443 too
    rate, _ = _exploit_success_rate([ssh, http, mysql])  # {SSH, RFI, SQLi} -> SSH or RFI (fails)
    assert abs(rate - 0.5) < 0.05
    rate, proc = _exploit_success_rate([ssh, http, mysql, smtp])  # {SSH, RFI, SQLi} after dropping Haraka
    assert abs(rate - 2 / 3) < 0.05
    assert abs(proc - (1 / 3 + 1 / 3 * 0.95)) < 0.05  # SQLi raises its process event with p 0.95


def test_exploit_against_decoy_fails_loudly():
    # ports {22, 80 decoy, 25 real smtp}: {SSH, HTTPRFI} after dropping Haraka; RFI hits the decoy
    state = set_services(_agent1(), RZA_S0, [C.SVC_SSHD, C.SVC_SMTP])
    state = state.replace(hosts=state.hosts.replace(svc=state.hosts.svc.at[RZA_S0, C.SVC_D_APACHE].set(100)))
    state = _scanned(state, 1, RZA_S0)
    s, ts = step_many(force_red_action(state, 1, C.R_ERS, slot=RZA_S0), 800, seed=3)
    ok = np.asarray((s.red.sess_alive[:, 1] & (s.red.sess_host[:, 1] == RZA_S0)).any(1))
    assert abs(ok.mean() - 0.5) < 0.06
    assert np.asarray(ts.observation.net_event[:, RZA_S0]).all()  # SSH or decoy hit: always visible


def test_foreign_exploit_is_reassigned_and_marked_F():
    state, _ = reset(1)
    state = quiet_red(full_topology(state))
    state, _ = add_session(state, 0, CN_U0, abstract=True)
    state = set_services(state, RZA_S0, [C.SVC_SSHD])
    state = _scanned(state, 0, RZA_S0)
    s, ts = step(force_red_action(state, 0, C.R_ERS, slot=RZA_S0), quiet=True)
    assert hs(s, 0, RZA_S0) == C.H_F
    assert not (s.red.sess_alive[0] & (s.red.sess_host[0] == RZA_S0)).any()
    mine = s.red.sess_alive[1] & (s.red.sess_host[1] == RZA_S0)
    assert int(mine.sum()) == 1 and bool((mine & s.red.sess_abstract[1]).any())
    assert bool(s.red.active[1]) and bool(s.red.known_ids[1, 0])
    assert hs(s, 1, RZA_S0) == C.H_U  # agent 1's first decision will read it with step counter 0
    # F is permanent: a later sweep of the contractor network does not touch it
    s2, _ = step(force_red_action(s, 0, C.R_DRS, subnet=C.CN), quiet=True)
    assert hs(s2, 0, RZA_S0) == C.H_F


def test_privilege_escalation_and_reveal():
    state = _agent1()
    state, shell = add_session(state, 1, RZA_S0, abstract=False)
    state = set_host_state(state, 1, RZA_S0, C.H_U)
    s, _ = step(force_red_action(state, 1, C.R_PE, slot=RZA_S0), quiet=True)
    assert bool(s.red.sess_root[1, shell]) and bool(s.hosts.esc_file[RZA_S0])
    assert hs(s, 1, RZA_S0) == C.H_R
    assert hs(s, 1, OZA_S0) == C.H_K and hs(s, 1, CN_S0) == C.H_K  # RZA server_host_0's links
    # escalation needs an abstract source session (id 0 here is one; use the shell instead)
    s2, _ = step(force_red_action(state, 1, C.R_PE, slot=RZA_S0, session=shell), quiet=True)
    assert not bool(s2.red.sess_root[1, shell]) and hs(s2, 1, RZA_S0) == C.H_U


def test_impact_is_scored_whether_or_not_it_succeeds():
    state, _ = reset(0)
    state = quiet_red(full_topology(state))
    state, _ = add_session(state, 2, OZA_S0, abstract=True, root=True)
    state = set_host_state(state, 2, OZA_S0, C.H_R)
    s, ts = step(force_red_action(state, 2, C.R_IMP, slot=OZA_S0), quiet=True)
    assert int(s.hosts.svc[OZA_S0, C.SVC_OT]) == -1 and bool(ts.extras.host_impacted[OZA_S0])
    assert float(ts.reward) == -1.0 and int(ts.extras.impacts_success) == 1  # OZA RIA in phase 0
    s, ts = step(force_red_action(s, 2, C.R_IMP, slot=OZA_S0), quiet=True)  # OT already stopped
    assert float(ts.reward) == -1.0 and int(ts.extras.impacts_success) == 0
    # on a host without OTService: fails, still costs RIA of the target's zone (phase 1: RZA -3)
    state = _agent1()
    state, _ = add_session(state, 1, RZA_S0, root=True)
    state = set_host_state(state, 1, RZA_S0, C.H_R).replace(t=jnp.int32(200))
    s, ts = step(force_red_action(state, 1, C.R_IMP, slot=RZA_S0), quiet=True)
    assert float(ts.reward) == -3.0 and int(ts.extras.impacts_success) == 0
    # without a privileged session: nothing happens, but the executed Impact is scored
    state = set_host_state(_agent1(), 1, RZA_S0, C.H_R)
    s, ts = step(force_red_action(state, 1, C.R_IMP, slot=RZA_S0), quiet=True)
    assert float(ts.reward) == -1.0


def test_impact_needs_its_source_session_alive_at_execution():
    """Impact's StopService is a targeted local action: when blue (who executes first in a tick)
    Restores the host of the Impact's source session, the Impact fails (it is still scored)."""
    state, _ = reset(0)
    state = quiet_red(full_topology(state))
    src_host = slot_of(C.OZA, "user", 0)
    state, src = add_session(state, 2, src_host, abstract=True)
    state, _ = add_session(state, 2, OZA_S0, abstract=True, root=True)
    state = set_host_state(state, 2, OZA_S0, C.H_R)
    state = force_red_action(state, 2, C.R_IMP, slot=OZA_S0, session=src)
    blue = int(C.SUBNET_BLUE[C.OZA])

    def restore_now(s, slot):  # blue's Restore of ``slot`` executes this tick
        b = s.blue
        return s.replace(blue=b.replace(action=b.action.at[blue].set(A.action_index(blue, C.B_RESTORE, slot=slot)),
                                        remaining=b.remaining.at[blue].set(1)))

    s, ts = step(restore_now(state, src_host), quiet=True)
    assert not (s.red.sess_alive[2] & (s.red.sess_host[2] == src_host)).any()  # the source is gone
    assert int(s.hosts.svc[OZA_S0, C.SVC_OT]) >= 0 and int(ts.extras.impacts_success) == 0
    assert int(ts.extras.impacts_executed) == 1
    # restoring another host leaves the source alive: the Impact goes through
    s, ts = step(restore_now(state, slot_of(C.OZA, "user", 1)), quiet=True)
    assert int(s.hosts.svc[OZA_S0, C.SVC_OT]) == -1 and int(ts.extras.impacts_success) == 1


def test_degrade_services():
    state = _agent1()
    state = set_services(state, RZA_S0, [C.SVC_SSHD, C.SVC_APACHE])
    state, _ = add_session(state, 1, RZA_S0, root=True)
    state = set_host_state(state, 1, RZA_S0, C.H_R)
    s = state
    for i in range(6):
        s, ts = step(force_red_action(s, 1, C.R_DEG, slot=RZA_S0), quiet=True, key=i)
        want = max(100 - 20 * (i + 1), 0)
        assert int(s.hosts.svc[RZA_S0, C.SVC_SSHD]) == want and int(s.hosts.svc[RZA_S0, C.SVC_APACHE]) == want
        assert int(s.hosts.svc[RZA_S0, C.SVC_MYSQL]) == -1
    assert bool(ts.extras.host_degraded[RZA_S0])


def test_stale_session_ids_drop_actions():
    state = _agent1()
    state, extra = add_session(state, 1, RZA_S1, abstract=True)
    state = state.replace(red=red_mod.delete_sessions(state.red, jnp.zeros_like(state.red.sess_alive).at[1, extra].set(True)))
    assert bool(state.red.known_ids[1, extra]) and not bool(state.red.sess_alive[1, extra])
    state = set_host_state(state, 1, RZA_S0, C.H_K)
    s, ts = step(force_red_action(state, 1, C.R_ASD, slot=RZA_S0, session=extra), quiet=True)
    assert int(ts.extras.red_actions_dropped) == 1
    assert hs(s, 1, RZA_S0) == C.H_K  # no observation, no transition


def test_session_loss_turns_held_hosts_into_KD():
    state = _agent1()
    state, shell = add_session(state, 1, RZA_S0, root=True)
    state = set_host_state(state, 1, RZA_S0, C.H_R)
    state = state.replace(red=red_mod.delete_sessions(state.red, jnp.zeros_like(state.red.sess_alive).at[1, shell].set(True)))
    s, _ = step(state, quiet=True)
    assert hs(s, 1, RZA_S0) == C.H_KD


def test_red_session_check_renumbers_to_zero():
    state = _agent1()
    state, other = add_session(state, 1, RZA_S1, abstract=True)
    state = state.replace(red=red_mod.delete_sessions(state.red, jnp.zeros_like(state.red.sess_alive).at[1, 0].set(True)))
    s, _ = step(state, quiet=True)
    assert bool(s.red.sess_alive[1, 0]) and int(s.red.sess_host[1, 0]) == RZA_S1
    assert not bool(s.red.sess_alive[1, other])
    assert bool(s.red.known_ids[1, other])  # the old id stays known (stale)


def test_deactivated_agent_stays_silent_and_loses_nothing_it_knew():
    state = _agent1()
    state = state.replace(red=red_mod.delete_sessions(state.red, state.red.sess_alive))
    s, _ = step(state, quiet=True)
    assert not bool(s.red.active[1])
    assert hs(s, 1, RZA_U2) == C.H_U  # observation never read while inactive


def test_fsm_action_choice_follows_the_probability_rows():
    state = _agent1()
    red = state.red
    for st, row in ((C.H_K, (.5, .25, .25)), (C.H_SD, None), (C.H_R, None)):
        r = red.replace(host_state=jnp.zeros_like(red.host_state).at[1, local(1, RZA_S0)].set(st))
        u = jax.random.uniform(jax.random.key(st), (4000, C.N_RED, red_mod.N_RED_UNIFORMS))
        out = jax.jit(jax.vmap(red_mod.decide, in_axes=(None, 0)))(r, u)
        verbs = np.asarray(out.act_verb[:, 1])
        freq = np.bincount(verbs, minlength=10)[:9] / len(verbs)
        np.testing.assert_allclose(freq, C.FSM_ACTION_PROBS[st], atol=0.03)
        assert (np.asarray(out.act_host[:, 1]) == local(1, RZA_S0)).all()
        durations = np.asarray(out.act_remaining[:, 1]) + 1  # one tick already applied
        np.testing.assert_array_equal(durations, C.RED_DURATION[verbs])


def test_footholds_of_an_agent_that_already_decided_are_K():
    # (a freshly activated agent marks them U: see test_foreign_exploit_is_reassigned_and_marked_F)
    state, _ = reset(0)
    state = quiet_red(full_topology(state))
    state, _ = add_session(state, 3, slot_of(C.RZB, "user", 1), abstract=True)  # active before this intake
    s, _ = step(state, quiet=True)
    assert bool(s.red.called[3])
    assert hs(s, 3, slot_of(C.RZB, "user", 1)) == C.H_K  # it does not know it holds a shell there
    assert bool(s.red.known_subnets[3, C.RZB])
