"""The six red agents of CC4 (spec §5): sessions, knowledge, decisions and actions.

Everything red does lives in this file. All six agents of an episode are of one class, the red
*team* (``CC4Config.red_team``, ``RedState.team``); the official one is the FiniteStateRedAgent. The model keeps what the rules need, not how CybORG
stores it: a session table per agent (ids allocated as ``max live id + 1``, so stale ids can be
reused), the FSM host states, known subnets, known source-session ids (never pruned) and a port
memory per abstract session; no processes, PIDs or observation dictionaries.

Knowledge arrays (``host_state``, ``pm_scan``, ``act_host``) use each agent's *local* host index
(``constants.RED_LOCAL_SLOTS``): the hosts of its own subnets plus the foreign server_host_0s its
servers link to -- the only hosts it can ever learn of. Sessions store global host slots.

Mapping of the original's per-step loop (spec §3.2, §5.3) onto pure functions:

* :func:`decide` -- action intake at the start of a step: every *active* agent without an action
  in progress picks a host uniformly among its known non-F hosts, a verb from the host state's
  probability row, a source session uniformly among its known ids (stale ones included) and, for
  DiscoverRemoteSystems, a subnet uniformly among its known subnets; then all actions tick.
* :func:`execute` -- the red part of the execution phase (after blue and green). An action whose
  source-session id did not exist when the step's actions were filtered (its start) is *dropped*:
  no effect, no observation, no FSM transition.
* :func:`end_of_step` -- new sessions (exploit shells; foreign ones are re-assigned to the zone's
  agent as abstract sessions), (de)activation, RedSessionCheck's renumbering to id 0, and the
  knowledge update the agent performs when it next reads its observation: FSM transition of the
  executed action, newly seen hosts (state U before the agent's first decision, K after) and the
  session-loss check (U/UD/R/RD without a session -> KD).

Red teams (read from the original's ``CybORG/Agents/SimpleAgents``; a mixture draws one team per
episode at reset):

* ``fsm`` -- ``FiniteStateRedAgent`` (spec §5.3): host uniform over the known non-F hosts, verb
  from the state's row of ``C.FSM_ACTION_PROBS``.
* ``discovery_fsm`` -- ``DiscoveryFSRed`` (``FSMRedVariants.py``), the same automaton (same
  transitions, sessions, exploits and knowledge update) with three changes in the decision:

  1. *host-state priority* (``set_host_state_priority_list``): K, KD, S, SD 20; U, UD 10; R, RD
     0. Among the states the agent's known non-F hosts are in, one is drawn with probability
     proportional to its priority (uniformly among them if all those priorities are 0, i.e. only
     R / RD hosts are left), then the host among that state's hosts;
  2. *server preference* (``prioritise_servers``): when that leaves more than one host and some
     of them have a known hostname containing "server", a uniform such server with probability
     0.75 (``u <= 0.75``), else a uniform non-server one (a server if all are servers). A hostname
     is known for every host the agent has held a session on (RedSessionCheck listings, exploit
     results, its start host) and for the server_host_0s a PrivilegeEscalate revealed; hosts found
     by a ping sweep or a scan are known by IP only (``RedState.hostname_known``);
  3. *its own action table* (``state_transitions_probability``, ``C.RED_ACTION_PROBS``):
     K: DRS .25 / ASD .75; KD: ASD 1; S: DRS .25 / ERS .75; SD: ERS 1; U, UD: PE 1; R: DRS 1;
     RD: Impact .5 / Degrade .5 (StealthServiceDiscovery, DiscoverDeception and Withdraw 0).
* ``random_select`` -- ``RandomSelectRedAgent`` (``RandomSelectRedAgent.py``): no automaton. Each
  decision draws a command uniformly among the 10 of its action space (the 9 verbs and Sleep) whose
  every parameter has at least one known value, then each parameter uniformly among its known
  values: the source session and the subnet as above; an IP (ASD, SSD, DiscoverDeception, ERS)
  among every IP it has seen (``host_state != unknown``, F included); a hostname (PE, Impact,
  Degrade) among the hosts it knows by name; Withdraw takes both and acts on the hostname's host.
  Its action space is also filled by the scenario's OSINT at reset, which the FSM agents never
  read: each agent's starting host (agents 1-5: a uniform non-router host of the prior-knowledge
  subnet) is known by IP and name from the start. *Withdraw* (needs a live source session)
  removes the agent's sessions on the host -- plain shells and abstract sessions other than id 0,
  and the source session itself if it is there -- and fails if there are none; so red_agent_0
  can lose its foothold (phishing may seed it again). The knowledge update (new hosts, session
  loss, the FSM states it does not use) is the same as for the automata.
* ``sleep`` -- ``SleepAgent``: every agent always Sleeps. Red still holds red_agent_0's start
  session and the phishing footholds green creates (and RedSessionCheck still runs), so blue
  still sees the false-positive events of green and its own actions still cost.

The teams' extra draws (DiscoveryFSRed's state and server coin, RandomSelect's command, IP and
hostname) come from a key of their own, so an FSM-only
configuration (``CC4Config.fsm_only``) keeps the FiniteStateRedAgent's random stream; the general
path reproduces the fast one exactly for the FSM team (tested).

Documented choices where the original cannot be reproduced literally:

* The knowledge update is applied at the end of the step in which the observation is produced,
  and only for agents that are active then (an inactive agent's observation is never read).
* A foreign exploit shell is created directly as the zone owner's abstract session (CybORG creates
  it for the attacker and re-assigns it at the end of the same step; nothing observes the
  intermediate state). Likewise phishing sessions go straight to the zone's red agent; at most
  two phishing footholds per zone and step are created (more is counted as overflow).
* Each session records the PID of its process (pids.py): blue's Remove kills it iff it is
  unprivileged and the PID is on the monitoring agent's suspicious-PID list -- because its
  creation raised a process event (SSHBruteForce always, SQLInjection with p = 0.95) or because
  it was given a PID that an earlier, detected shell had (PID reuse, spec §9.2).
* RedSessionCheck's ``sessions_count == 0`` early exit is not modelled. The count rises with each
  new session and falls when Remove's StopProcess kills one or a session is re-assigned to another
  agent (Restore does not lower it), so it is 0 only when the agent holds no session at all, and
  then the check has nothing to do either way.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4 import pids
from acdzero_jax.envs.cc4.sampling import choose_uniform, choose_weighted, lowest_set_bit, pack_bits, first_set_index
from acdzero_jax.envs.cc4.state import (
    SESS_ALIVE, SESS_HOST_MASK, SESS_PID_MASK, SESS_PID_SHIFT, SESS_ROOT, CC4Config, HostState, RedState, Topology,
    pack_session,
)

_AGENTS = jnp.arange(C.N_RED)
_HOST_SUBNET = jnp.asarray(C.HOST_SUBNET)
_FSM_PROBS = jnp.asarray(C.FSM_ACTION_PROBS)
_ACTION_PROBS = jnp.asarray(C.RED_ACTION_PROBS)  # [team, state, verb]
_STATE_PRIORITY = jnp.asarray(C.RED_STATE_PRIORITY)
_USES_PRIORITY = jnp.asarray(C.RED_USES_PRIORITY)
_PRIORITISE_SERVERS = jnp.asarray(C.RED_PRIORITISE_SERVERS)
_LOCAL_IS_SERVER = jnp.asarray(C.RED_LOCAL_IS_SERVER)
_RS_COMMANDS = jnp.asarray(C.RS_COMMANDS, jnp.int32)
_RS_NEEDS = jnp.asarray(C.RS_NEEDS)  # [10, 4]: session, subnet, ip, name
_RS_TARGETS_NAME = jnp.asarray(C.RS_NEEDS[:, C.RS_PARAMS.index("name")])
_FSM_SUCCESS = jnp.asarray(C.FSM_SUCCESS).astype(jnp.int32)
_RED_DURATION = jnp.asarray(C.RED_DURATION)
_HOST_OWNER = jnp.asarray(C.HOST_RED_OWNER)
_L2G = jnp.asarray(np.maximum(C.RED_LOCAL_SLOTS, 0))  # [R, L] (padding -> slot 0, never valid)
_LOCAL_VALID = jnp.asarray(C.RED_LOCAL_VALID)
_LOCAL_SUBNET = jnp.asarray(C.RED_LOCAL_SUBNET)
_LOCAL_FOREIGN = jnp.asarray(C.RED_LOCAL_FOREIGN)
_LOCAL_REVEALS = jnp.asarray(C.RED_LOCAL_REVEALS)
_G2L = jnp.asarray(C.RED_G2L)
_USER_SLOTS = jnp.asarray(C.USER_SLOTS)
_USER_OWNER = jnp.asarray(C.HOST_RED_OWNER[C.USER_SLOTS])
_USER_OWNER_WORDS = np.stack([  # [R, 3]: packed bool[80] "user slot in the agent's zone"
    np.packbits((C.HOST_RED_OWNER[C.USER_SLOTS] == r).astype(np.uint8)[:96].tolist() + [0] * 16,
                bitorder="little").view(np.uint32)[:3] for r in range(C.N_RED)])
_BLOCK_SUBNET_ONEHOT = jnp.asarray(
    (C.RED_LOCAL_BLOCK_SUBNET[:, :, None] == np.arange(C.N_SUBNETS)[None, None, :]))  # [R, 3, 9]

N_RED_UNIFORMS = 10  # uniforms per agent per step used by decide + execute + end_of_step
MAX_PHISH_PER_ZONE = 2
N_PID_UNIFORMS = MAX_PHISH_PER_ZONE * C.N_RED + C.N_RED  # PID increments: footholds, then shells
MAX_NEW_MEMORIES = 2  # port memories handed out per agent and step


@struct.dataclass
class RedExecution:
    """What red did this step (inputs to end_of_step and to the reward/info)."""

    executed: jnp.ndarray  # bool[R]: an action reached its execution tick
    dropped: jnp.ndarray  # bool[R]: ... but its source session was gone (no effect)
    verb: jnp.ndarray  # int32[R]
    local: jnp.ndarray  # int32[R]: target, local index
    host: jnp.ndarray  # int32[R]: target, global slot
    subnet: jnp.ndarray  # int32[R]
    success: jnp.ndarray  # bool[R]
    new_shell: jnp.ndarray  # bool[R]: exploit created a shell on ``host``
    shell_detected: jnp.ndarray  # bool[R]: ... whose creation raised a process event
    reveal: jnp.ndarray  # bool[R]: successful PE that reveals linked server_host_0s
    impact_executed: jnp.ndarray  # bool[R]: Impact reached execution (scored, even if dropped)
    impact_success: jnp.ndarray  # bool[R]


# ---------------------------------------------------------------------------------------------
# Presence summaries (derived from the session table)
# ---------------------------------------------------------------------------------------------
def any_red_on_host(red: RedState) -> jnp.ndarray:
    """bool[H]: some red agent has a live session on the host."""
    return jnp.zeros(C.N_HOSTS, bool).at[red.sess_host].max(red.sess_alive)


def red_host_summary(red: RedState):
    """(user, root) bool[H]: hosts with an unprivileged / a privileged live red session."""
    # one scatter: counts of unprivileged sessions in bits 0-8, of privileged ones above (<= 288 each)
    code = jnp.where(red.sess_alive, jnp.where(red.sess_root, 1 << 9, 1), 0)
    count = jnp.zeros(C.N_HOSTS, jnp.int32).at[red.sess_host].add(code)
    return (count & 511) > 0, (count >> 9) > 0


def local_presence(red: RedState) -> jnp.ndarray:
    """bool[R, L]: each agent holds a live session on each of its reachable hosts."""
    local = jnp.take_along_axis(_G2L, red.sess_host, axis=1)  # [R, S]
    idx = jnp.where(red.sess_alive & (local >= 0), local, C.RED_LOCAL)
    rows = jnp.broadcast_to(_AGENTS[:, None], idx.shape)
    return jnp.zeros((C.N_RED, C.RED_LOCAL), bool).at[rows, idx].set(True, mode="drop")


# ---------------------------------------------------------------------------------------------
# Session table helpers
# ---------------------------------------------------------------------------------------------
def allocate(red: RedState, agent, host, mask, abstract, pid, t, cfg: CC4Config):
    """Create sessions for requests ``m`` with ``mask[m]`` (in request order), ids ``max + 1``.

    All arguments are arrays of shape ``[M]`` (``host``: global slot; ``pid``: the PID offset of
    the session's process, pids.py). Abstract sessions also get
    a free port-memory slot (at most ``MAX_NEW_MEMORIES`` per agent and step). Returns
    ``(red, overflow_count)``.
    """
    S, P = cfg.max_sessions, cfg.max_port_memories
    max_id = jnp.max(jnp.where(red.sess_alive, jnp.arange(S), -1), axis=1)  # [R]
    same = agent[:, None] == agent[None, :]
    earlier = jnp.arange(agent.shape[0])[None, :] < jnp.arange(agent.shape[0])[:, None]  # [m, m']: m' < m
    rank = (same & earlier & mask[None, :]).sum(1)
    new_id = max_id[agent] + 1 + rank
    ok = mask & (new_id < S)
    sid = jnp.where(ok, new_id, S)  # out of range -> dropped by the scatters below

    want_pm = ok & abstract
    rank_pm = (same & earlier & want_pm[None, :]).sum(1)
    free = ~red.pm_used & jnp.uint32((1 << P) - 1 if P < 32 else 0xFFFFFFFF)
    first, has_first = lowest_set_bit(free)
    second, has_second = lowest_set_bit(free & (free - jnp.uint32(1)))  # clear the lowest, again
    slot = jnp.where(rank_pm == 0, first[agent], second[agent])
    has_slot = want_pm & jnp.where(rank_pm == 0, has_first[agent], (rank_pm == 1) & has_second[agent])
    pm_slot = jnp.where(has_slot, slot, P)

    r = jnp.where(ok, agent, 0)
    record = pack_session(host, True, abstract, False, jnp.where(has_slot, slot, -1), pid)
    taken = jnp.where((agent[:, None] == _AGENTS[None, :]) & has_slot[:, None],
                      jnp.uint32(1) << slot.astype(jnp.uint32)[:, None], jnp.uint32(0))  # [M, R]
    red = red.replace(
        sess=red.sess.at[r, sid].set(record, mode="drop"),
        pm_used=red.pm_used | jnp.bitwise_or.reduce(taken, axis=0),
        pm_birth=red.pm_birth.at[r, pm_slot].set(t, mode="drop"),
    )
    overflow = (mask & ~ok).sum() + (want_pm & ~has_slot).sum()
    return red, overflow.astype(jnp.int32)


def delete_sessions(red: RedState, kill: jnp.ndarray) -> RedState:
    """Delete the sessions ``kill`` (bool[R, S]) and free their port memories."""
    kill = kill & red.sess_alive
    pm = red.sess_pm
    freed = jnp.where(kill & (pm >= 0), jnp.uint32(1) << jnp.maximum(pm, 0).astype(jnp.uint32), jnp.uint32(0))
    return red.replace(sess=jnp.where(kill, red.sess & ~SESS_ALIVE, red.sess),
                       pm_used=red.pm_used & ~jnp.bitwise_or.reduce(freed, axis=1))


def phishing_requests(phished_users):
    """Allocation requests ``(agent, host, mask, overflow)`` for phished user hosts (bool[80]):
    an abstract foothold of the zone's red agent, at most ``MAX_PHISH_PER_ZONE`` per zone and step."""
    mine = pack_bits(phished_users)[None, :] & _USER_OWNER_WORDS  # [R, 3] packed
    first, _ = first_set_index(mine)
    word, bit = first // 32, (first % 32).astype(jnp.uint32)
    mine_rest = mine & ~jnp.where(jnp.arange(mine.shape[1])[None, :] == word[:, None], jnp.uint32(1) << bit[:, None], 0)
    second, _ = first_set_index(mine_rest)
    n = jax.lax.population_count(mine).astype(jnp.int32).sum(1)
    agent = jnp.concatenate([_AGENTS, _AGENTS])
    host = _USER_SLOTS[jnp.concatenate([first, second])]
    mask = jnp.concatenate([n >= 1, n >= 2])
    return agent, host, mask, jnp.maximum(n - MAX_PHISH_PER_ZONE, 0).sum().astype(jnp.int32)


# ---------------------------------------------------------------------------------------------
# Decision (action intake) and ticking
# ---------------------------------------------------------------------------------------------
def _choose_host(red: RedState, options, u_host, u_team):
    """The host a deciding agent acts on (``FiniteStateRedAgent._choose_host``) for any red team.

    With a host-state priority list (DiscoveryFSRed) a state is drawn first, with probability
    proportional to its priority among the states the agent's hosts are in (uniformly among them
    if all those priorities are 0), then a host of that state; with ``prioritise_servers``, when
    that leaves more than one host and some have a known hostname containing "server", a server
    with probability 0.75, else a non-server (a server if there is none). ``u_team``: float[R, 3].
    """
    hs = red.host_state
    avail = (options[:, :, None] & (hs[:, :, None] == jnp.arange(C.N_HOST_STATES))).any(1)  # [R, 10]
    w = _STATE_PRIORITY[red.team] * avail
    state = jnp.where(w.sum(1) > 0, choose_weighted(w, u_team[:, 0]), choose_uniform(avail, u_team[:, 0])[0])
    pool = jnp.where(_USES_PRIORITY[red.team], options & (hs == state[:, None]), options)
    servers = pool & red.hostname_known & _LOCAL_IS_SERVER
    others = pool & ~servers
    prefer = _PRIORITISE_SERVERS[red.team] & (pool.sum(1) > 1) & servers.any(1)
    pick_server = (u_team[:, 1] <= C.P_PRIORITISE_SERVER) | ~others.any(1)
    pool = jnp.where(prefer[:, None], jnp.where(pick_server[:, None], servers, others), pool)
    return choose_uniform(pool, u_host)


def _random_select(red: RedState, u_team):
    """RandomSelectRedAgent's (verb, local target): a uniform command among those whose every
    parameter has a known value (Sleep always qualifies), then a uniform known IP (scans, exploits,
    DiscoverDeception) or a uniform known hostname (PrivilegeEscalate, Impact, Degrade, Withdraw).
    The session and the subnet are drawn as for every team. ``u_team``: float[R, 3]."""
    known_ip = red.host_state != C.H_UNKNOWN  # every IP seen in an observation (F included)
    have = jnp.stack([red.known_ids.any(1), red.known_subnets.any(1), known_ip.any(1),
                      red.hostname_known.any(1)], axis=1)  # [R, 4], in C.RS_PARAMS order
    ok = ~(_RS_NEEDS[None] & ~have[:, None, :]).any(-1)  # [R, 10]
    command, _ = choose_uniform(ok, u_team[:, 0])
    ip, _ = choose_uniform(known_ip, u_team[:, 1])
    name, _ = choose_uniform(red.hostname_known, u_team[:, 2])
    return _RS_COMMANDS[command], jnp.where(_RS_TARGETS_NAME[command], name, ip)


def decide(red: RedState, u: jnp.ndarray, u_team: jnp.ndarray | None = None,
           teams: tuple[int, ...] = (C.RT_FSM,)) -> RedState:
    """Action intake for the red agents at the start of a step, then one tick for all.

    ``u``: float[R, N_RED_UNIFORMS]; columns 0-3 are used here. ``u_team``: float[R, 3], the
    extra draws of the other red teams' host choice; ``None`` when every episode's red is the
    FiniteStateRedAgent (``CC4Config.fsm_only``: uniform host, the FSM table, no extra draws).
    ``teams`` (static, ``CC4Config.team_indices``): the teams the episodes may play; a rule of a
    team that cannot occur is not computed.
    """
    deciding = red.active & (red.act_remaining <= 0)
    hs = red.host_state
    options = (hs != C.H_UNKNOWN) & (hs != C.H_F)
    if u_team is None:
        host, any_host = choose_uniform(options, u[:, 0])
        probs = _FSM_PROBS
    else:
        host, any_host = _choose_host(red, options, u[:, 0], u_team)
        any_host = any_host & (red.team != C.RT_SLEEP)  # SleepAgent: always Sleep
        probs = _ACTION_PROBS[red.team]
    state = jnp.take_along_axis(hs, host[:, None], axis=1)[:, 0]
    verb = jnp.where(any_host, choose_weighted(probs[state], u[:, 1]), C.R_SLEEP)
    if u_team is not None and C.RT_RANDOM in teams:
        rs_verb, rs_host = _random_select(red, u_team)
        rs = red.team == C.RT_RANDOM
        verb, host = jnp.where(rs, rs_verb, verb), jnp.where(rs, rs_host, host)
    session, _ = choose_uniform(red.known_ids, u[:, 2])
    subnet, _ = choose_uniform(red.known_subnets, u[:, 3])

    take = deciding & (verb != C.R_SLEEP)
    act_verb = jnp.where(take, verb, red.act_verb)
    act_remaining = jnp.where(take, _RED_DURATION[verb], red.act_remaining)
    return red.replace(
        called=red.called | red.active,
        act_verb=act_verb,
        act_host=jnp.where(take, host, red.act_host),
        act_subnet=jnp.where(take, subnet, red.act_subnet),
        act_session=jnp.where(take, session, red.act_session),
        act_remaining=act_remaining - (act_verb != C.R_SLEEP),  # tick every stored action
    )


# ---------------------------------------------------------------------------------------------
# Execution
# ---------------------------------------------------------------------------------------------
def _exploit_choice(ports, u):
    """Sub-exploit chosen from remembered ports (spec §5.6). ports: bool[R, 5] for 22,80,443,3390,25."""
    p22, p80, p443, p3390, p25 = (ports[:, i] for i in range(5))
    cand = jnp.stack([p22, p80, p443, p3390 & (p80 | p443), p25], axis=1)  # SSH, RFI, HTTPS-RFI, SQLi, Haraka
    n = cand.sum(1)
    # Weights increase with the exploit index, so the top-weight candidate is the last True one.
    top = (C.EX_HARAKA - jnp.argmax(cand[:, ::-1], axis=1)).astype(jnp.int32)
    other, _ = choose_uniform(cand & (jnp.arange(5)[None, :] != top[:, None]), u)
    first = jnp.argmax(cand, axis=1).astype(jnp.int32)
    return jnp.where(n > 1, other, first), n > 0


def execute(red: RedState, hosts: HostState, topo: Topology, blocks, alive_at_start, u, t):
    """Execute the red actions whose tick has come. Returns ``(red, hosts, RedExecution)``.

    ``alive_at_start``: bool[R, S], the session table when the step's actions were filtered.
    ``u``: float[R, N_RED_UNIFORMS]; columns 4-8 are used here.
    """
    v, loc, s, sid = red.act_verb, red.act_host, red.act_subnet, red.act_session
    h = _L2G[_AGENTS, loc]
    executed = (red.act_remaining <= 0) & (v != C.R_SLEEP)
    start_ok = jnp.take_along_axis(alive_at_start, sid[:, None], axis=1)[:, 0]
    dropped = executed & ~start_ok
    run = executed & start_ok

    def of_source(a):
        return jnp.take_along_axis(a, sid[:, None], axis=1)[:, 0]

    src_alive = of_source(red.sess_alive)
    src_abs = src_alive & of_source(red.sess_abstract)
    src_host = of_source(red.sess_host)
    blocked = blocks[_HOST_SUBNET[src_host], _HOST_SUBNET[h]]

    on_h = red.sess_alive & (red.sess_host == h[:, None])  # [R, S]
    has_sess = on_h.any(1)
    has_root = (on_h & red.sess_root).any(1)
    svc_row = hosts.svc[h].astype(jnp.int32)  # [R, 9] current services of each target
    svc = svc_row >= 0
    base = topo.base_services[h]

    # DiscoverRemoteSystems / DiscoverDeception: need only a live source session.
    drs_ok = run & (v == C.R_DRS) & src_alive
    dd_ok = run & (v == C.R_DD) & src_alive

    # Service discovery: abstract source, no block; remembers ports (incl. decoys) in the session.
    scan_ok = run & ((v == C.R_ASD) | (v == C.R_SSD)) & src_abs & ~blocked
    decoy_bits = ((svc[:, C.SVC_D_APACHE] | svc[:, C.SVC_D_VSFTPD]).astype(jnp.int16)
                  + 2 * svc[:, C.SVC_D_TOMCAT].astype(jnp.int16)
                  + 4 * svc[:, C.SVC_D_HARAKA].astype(jnp.int16))
    has_decoy = svc[:, C.SVC_D_APACHE:].any(1)
    p_detect = jnp.where(v == C.R_ASD, C.P_AGGRESSIVE_SCAN_EVENT, C.P_STEALTH_SCAN_EVENT)
    scan_event = scan_ok & ((u[:, 4] <= p_detect) | has_decoy)
    P = red.pm_birth.shape[1]
    pm_slot = of_source(red.sess_pm)
    safe_slot = jnp.maximum(pm_slot, 0)
    pm_val = red.pm_scan[_AGENTS, safe_slot, loc].astype(jnp.int32)
    pm_idx = jnp.where(scan_ok & (pm_slot >= 0), pm_slot, P)
    pm_scan = red.pm_scan.at[_AGENTS, pm_idx, loc].set(((t + 1) * 8).astype(jnp.int16) + decoy_bits, mode="drop")

    # ExploitRemoteService: abstract source that has scanned the target, no block, some exploit.
    in_memory = (pm_slot >= 0) & ((pm_val >> 3) > red.pm_birth[_AGENTS, safe_slot])
    bits = pm_val & 7
    ports = jnp.stack([jnp.ones_like(in_memory), base[:, C.SVC_APACHE] | (bits & 1 > 0), bits & 2 > 0,
                       base[:, C.SVC_MYSQL], base[:, C.SVC_SMTP] | (bits & 4 > 0)], axis=1)
    exploit, applicable = _exploit_choice(ports, u[:, 5])
    ers_try = run & (v == C.R_ERS) & src_abs & in_memory & ~blocked & applicable
    is_ssh, is_sqli = exploit == C.EX_SSH, exploit == C.EX_SQLI
    ers_ok = ers_try & (is_ssh | is_sqli)
    # Exploits that reach a decoy (no real service of that kind listening first): network events.
    hits_decoy = ers_try & (
        ((exploit == C.EX_HTTPRFI) & ~svc[:, C.SVC_APACHE] & (svc[:, C.SVC_D_APACHE] | svc[:, C.SVC_D_VSFTPD]))
        | ((exploit == C.EX_HTTPSRFI) & svc[:, C.SVC_D_TOMCAT])
        | ((exploit == C.EX_HARAKA) & ~svc[:, C.SVC_SMTP] & svc[:, C.SVC_D_HARAKA]))
    shell_detected = ers_ok & (is_ssh | (u[:, 6] < C.P_SQLI_PROCESS_EVENT))
    ssh_src_event = ers_ok & is_ssh & (u[:, 7] < C.P_SSH_ROUTE_EVENT)

    # PrivilegeEscalate: needs a session on the host; escalates a random one unless already root
    # (escalation itself needs an abstract source session).
    pe_any = run & (v == C.R_PE) & has_sess
    pe_ok = pe_any & (has_root | src_abs)
    escalate = pe_any & ~has_root & src_abs
    pick, _ = choose_uniform(on_h, u[:, 8])
    make_root = escalate[:, None] & (jnp.arange(on_h.shape[1])[None, :] == pick[:, None])

    # Impact / DegradeServices need a privileged session on the host. Impact stops OTService through
    # a targeted local action (StopService), which also needs its source session alive at execution
    # (a Remove / Restore earlier in the tick kills it); DegradeServices has no such check.
    impact_executed = executed & (v == C.R_IMP)
    imp_ok = run & (v == C.R_IMP) & src_alive & has_root & svc[:, C.SVC_OT]
    deg_ok = run & (v == C.R_DEG) & has_root

    # Withdraw (RandomSelectRedAgent only; the FSM tables give it probability 0): needs a live
    # source session; removes the agent's sessions on the host -- its plain shells and its abstract
    # sessions other than id 0, and the source session itself if it is there; fails if none.
    ids = jnp.arange(on_h.shape[1])[None, :]
    withdrawn = on_h & (~red.sess_abstract | (ids != 0) | (ids == sid[:, None]))
    wd_ok = run & (v == C.R_WD) & src_alive & withdrawn.any(1)

    # Host effects (several agents may touch one host in a step: combine with scatters).
    H = C.N_HOSTS
    net = hosts.net_event.at[h].max(scan_event | (ers_ok & is_ssh) | hits_decoy).at[src_host].max(ssh_src_event)
    proc = hosts.proc_event.at[h].max(shell_detected)
    # Only the zone's agent can hold a privileged session on a host, so at most one agent degrades
    # or impacts a given host in a step: row updates cannot collide.
    degraded = jnp.where(svc, jnp.maximum(svc_row - 20, 0), svc_row).astype(jnp.int8)
    svc_all = hosts.svc.at[jnp.where(deg_ok, h, H)].set(degraded, mode="drop")
    svc_all = svc_all.at[jnp.where(imp_ok, h, H), C.SVC_OT].set(jnp.int8(-1), mode="drop")
    hosts = hosts.replace(
        net_event=net, proc_event=proc, svc=svc_all,
        cmd_file=hosts.cmd_file.at[h].max(ers_ok),
        esc_file=hosts.esc_file.at[h].max(escalate),
    )
    success = drs_ok | scan_ok | dd_ok | ers_ok | pe_ok | imp_ok | deg_ok | wd_ok
    ex = RedExecution(executed=executed, dropped=dropped, verb=v, local=loc, host=h, subnet=s, success=success,
                      new_shell=ers_ok, shell_detected=shell_detected, reveal=pe_ok & src_alive,
                      impact_executed=impact_executed, impact_success=imp_ok)
    red = red.replace(
        sess=jnp.where(make_root, red.sess | SESS_ROOT, red.sess), pm_scan=pm_scan,
        act_verb=jnp.where(executed, C.R_SLEEP, v),  # the action is consumed once executed
        act_remaining=jnp.where(executed, 0, red.act_remaining),
    )
    red = delete_sessions(red, wd_ok[:, None] & withdrawn)
    return red, hosts, ex


# ---------------------------------------------------------------------------------------------
# End of step: new sessions, re-assignment, activation, RedSessionCheck, knowledge update
# ---------------------------------------------------------------------------------------------
def _renumber_to_zero(red: RedState, u) -> RedState:
    """RedSessionCheck: an active agent without session 0 renumbers a random live one to 0."""
    need = red.sess_alive.any(1) & ~red.sess_alive[:, 0]
    pick, _ = choose_uniform(red.sess_alive, u)
    pick = jnp.where(need, pick, 0)
    ids = jnp.arange(red.sess_alive.shape[1])[None, :]

    moved = jnp.take_along_axis(red.sess, pick[:, None], axis=1)  # [R, 1]
    sess = jnp.where(need[:, None] & (ids == 0), moved, red.sess)
    sess = jnp.where(need[:, None] & (ids == pick[:, None]), sess & ~SESS_ALIVE, sess)
    return red.replace(sess=sess)


def end_of_step(red: RedState, hosts: HostState, ex: RedExecution, topo: Topology, phished_users, u, u_pid, t,
                cfg: CC4Config):
    """New sessions, (de)activation, RedSessionCheck and the knowledge update.

    ``phished_users``: bool[80] footholds from this step's green phishing. ``u``: float[R,
    N_RED_UNIFORMS]; column 9 is used here. ``u_pid``: float[2 * MAX_PHISH_PER_ZONE * R + R], the
    new processes' PID increments. Returns ``(red, hosts, overflow, pid_overflow)``: ``hosts`` with
    the detected shells' PIDs on the suspicious-PID lists.

    Sessions are created in the original's order: phishing (green phase), exploit shells inside the
    attacker's zone (red phase), then re-assigned foreign shells (end of step). The phishing
    footholds are created here rather than before red executes; nothing red does in the same step
    could use them (their ids only become known at the end of the step).
    """
    foreign = _LOCAL_FOREIGN[_AGENTS, ex.local]
    p_agent, p_host, p_mask, p_over = phishing_requests(phished_users)
    owner = jnp.maximum(_HOST_OWNER[ex.host], 0)
    zeros = jnp.zeros(C.N_RED, bool)
    # PIDs: footholds first, then the shells by attacking agent, each above the host's live top
    # (every live session lies in its own agent's zone, so only the host's zone agent's sessions
    # -- one row of the table per request -- can be on it)
    req_host = jnp.concatenate([p_host, ex.host])
    rows = red.sess[jnp.concatenate([p_agent, owner])]  # [18, S]
    on = ((rows & SESS_ALIVE) != 0) & ((rows & SESS_HOST_MASK) == req_host[:, None])
    red_top = jnp.where(on, (rows >> SESS_PID_SHIFT) & SESS_PID_MASK, 0).max(1)
    top = jnp.maximum(red_top, jnp.maximum(pids.highest(hosts.decoy_pids[req_host]), 0))
    pid, pid_over = pids.sequential_at(top, req_host, jnp.concatenate([p_mask, ex.new_shell]), u_pid)
    p_pid, shell_pid = pid[: p_host.shape[0]], pid[p_host.shape[0]:]
    red, overflow = allocate(
        red,
        agent=jnp.concatenate([p_agent, _AGENTS, owner]),
        host=jnp.concatenate([p_host, ex.host, ex.host]),
        mask=jnp.concatenate([p_mask, ex.new_shell & ~foreign, ex.new_shell & foreign]),
        abstract=jnp.concatenate([jnp.ones_like(p_mask), zeros, ~zeros]),
        pid=jnp.concatenate([p_pid, shell_pid, shell_pid]),
        t=t, cfg=cfg)
    overflow = overflow + p_over
    # the end-of-turn Monitor lists the PID of every shell whose creation raised a process event
    hosts = hosts.replace(sus_pids=pids.set_bits(hosts.sus_pids, ex.host, shell_pid, ex.new_shell & ex.shell_detected))

    active = red.sess_alive.any(1)
    red = _renumber_to_zero(red, u[:, 9])
    # Every live abstract session appears in the agent's session listing: its id becomes known.
    red = red.replace(active=active, known_ids=red.known_ids | (red.sess_alive & red.sess_abstract))

    # Knowledge update (what the agent does when it next reads this step's observation).
    hs = red.host_state
    applied = ex.executed & ~ex.dropped & active
    # (a) FSM transition of the executed action.
    cur = jnp.take_along_axis(hs, ex.local[:, None], axis=1)[:, 0]
    nxt = jnp.where(ex.success, _FSM_SUCCESS[cur, jnp.minimum(ex.verb, 8)], cur)
    nxt = jnp.where((nxt == C.H_U) & foreign, C.H_F, nxt)
    single = applied & (ex.verb != C.R_DRS) & (cur != C.H_UNKNOWN)
    lidx = jnp.arange(C.RED_LOCAL)[None, :]
    hs = jnp.where(single[:, None] & (lidx == ex.local[:, None]), nxt[:, None], hs)
    drs = (applied & (ex.verb == C.R_DRS) & ex.success)[:, None] & (_LOCAL_SUBNET == ex.subnet[:, None])
    # DRS success: K->KD, S->SD, U->UD, R->RD (the odd states <= R gain their "D").
    hs = hs + (drs & (hs & 1 == 1) & (hs <= C.H_R)).astype(hs.dtype)
    # (b) newly seen hosts: U before the agent's first decision, K afterwards.
    presence = local_presence(red)
    exists = topo.red_local_exists
    revealed = (ex.reveal & applied)[:, None] & _LOCAL_REVEALS[_AGENTS, ex.local]
    seen = (drs & exists) | revealed | presence
    new_state = jnp.where(red.called, C.H_K, C.H_U)[:, None]
    hs = jnp.where(active[:, None] & seen & (hs == C.H_UNKNOWN), new_state, hs)
    # (c) session-loss check.
    held = (hs == C.H_U) | (hs == C.H_UD) | (hs == C.H_R) | (hs == C.H_RD)
    hs = jnp.where(active[:, None] & held & ~presence, C.H_KD, hs)

    # Subnets listed with the agent's own sessions become known (only its own zone can appear).
    in_block = presence[:, : 3 * C.SLOTS_PER_SUBNET].reshape(C.N_RED, 3, C.SLOTS_PER_SUBNET).any(2)
    known_subnets = red.known_subnets | (in_block[:, :, None] & _BLOCK_SUBNET_ONEHOT).any(1)
    # Hostnames: listed with its sessions (RedSessionCheck, exploit results) or revealed by PE.
    hostname_known = red.hostname_known | (active[:, None] & (presence | revealed))
    red = red.replace(host_state=hs, known_subnets=known_subnets, hostname_known=hostname_known)
    return red, hosts, overflow, pid_over
