"""Static facts of CAGE Challenge 4: subnets, host-slot layout, agents, phases, tables.

Everything here is a rule of the original scenario (``../shared/cc4/spec.md``), written once so
that the simulator, the observation builders, the networks and the CybORG adapter all read the
same numbers. Arrays are numpy (static, baked into jitted code as constants).

Host-slot layout (137 slots, fixed for every episode; absent hosts are masked):

* slots ``16*b + k`` for the 8 non-internet subnets in sorted order ``b`` (ADM, CN, OFF, OZA,
  OZB, PAZ, RZA, RZB): ``k = 0..5`` are ``server_host_0..5``, ``k = 6..15`` are
  ``user_host_0..9`` -- exactly the BlueFlatWrapper slot order (spec §8.1);
* slots ``128 + b``: the subnet routers (always present, never discovered by red);
* slot ``136``: ``root_internet_host_0``.
"""
from __future__ import annotations

import numpy as np

# ---------------------------------------------------------------------------------------------
# Subnets (sorted order, spec §1.1) and zones
# ---------------------------------------------------------------------------------------------
SUBNET_NAMES = (
    "admin_network_subnet",
    "contractor_network_subnet",
    "internet_subnet",
    "office_network_subnet",
    "operational_zone_a_subnet",
    "operational_zone_b_subnet",
    "public_access_zone_subnet",
    "restricted_zone_a_subnet",
    "restricted_zone_b_subnet",
)
SUBNET_SHORT = ("ADM", "CN", "INET", "OFF", "OZA", "OZB", "PAZ", "RZA", "RZB")
ADM, CN, INET, OFF, OZA, OZB, PAZ, RZA, RZB = range(9)
N_SUBNETS = 9

# Subnets that own host slots (all but the internet), in sorted order: block b -> subnet.
BLOCK_SUBNET = np.array([ADM, CN, OFF, OZA, OZB, PAZ, RZA, RZB], dtype=np.int32)
N_BLOCKS = 8
SUBNET_BLOCK = np.full(N_SUBNETS, -1, dtype=np.int32)
SUBNET_BLOCK[BLOCK_SUBNET] = np.arange(N_BLOCKS)

# Original generation order (RZA, OZA, RZB, OZB, CN, PAZ, ADM, OFF): numbering of green agents.
GENERATION_ORDER = (RZA, OZA, RZB, OZB, CN, PAZ, ADM, OFF)

# ---------------------------------------------------------------------------------------------
# Host slots
# ---------------------------------------------------------------------------------------------
SLOTS_PER_SUBNET = 16
MAX_SERVERS = 6
MAX_USERS = 10
MIN_SERVERS, MIN_USERS = 1, 3
N_HOST_SLOTS = N_BLOCKS * SLOTS_PER_SUBNET  # 128 server/user slots
ROUTER_SLOT0 = N_HOST_SLOTS  # 128..135
INTERNET_SLOT = ROUTER_SLOT0 + N_BLOCKS  # 136
N_HOSTS = INTERNET_SLOT + 1  # 137

_slot = np.arange(N_HOSTS)
HOST_SUBNET = np.where(
    _slot < N_HOST_SLOTS,
    BLOCK_SUBNET[np.minimum(_slot // SLOTS_PER_SUBNET, N_BLOCKS - 1)],
    np.where(_slot < INTERNET_SLOT, BLOCK_SUBNET[np.clip(_slot - ROUTER_SLOT0, 0, N_BLOCKS - 1)], INET),
).astype(np.int32)
HOST_K = np.where(_slot < N_HOST_SLOTS, _slot % SLOTS_PER_SUBNET, -1).astype(np.int32)
HOST_IS_SERVER = (HOST_K >= 0) & (HOST_K < MAX_SERVERS)
HOST_IS_USER = HOST_K >= MAX_SERVERS
HOST_IS_ROUTER = (_slot >= ROUTER_SLOT0) & (_slot < INTERNET_SLOT)
HOST_IS_INTERNET = _slot == INTERNET_SLOT
# "server_host_0" of each non-internet subnet.
SERVER0_SLOT = np.full(N_SUBNETS, -1, dtype=np.int32)
SERVER0_SLOT[BLOCK_SUBNET] = np.arange(N_BLOCKS) * SLOTS_PER_SUBNET
HOST_IS_SERVER0 = HOST_IS_SERVER & (HOST_K == 0)
HOST_IS_OT = np.isin(HOST_SUBNET, [OZA, OZB]) & (HOST_K >= 0)  # OTService on every OZ host


def host_name(slot: int) -> str:
    """The original's hostname of a slot (e.g. ``restricted_zone_a_subnet_user_host_3``)."""
    s = SUBNET_NAMES[HOST_SUBNET[slot]]
    if HOST_IS_INTERNET[slot]:
        return "root_internet_host_0"
    if HOST_IS_ROUTER[slot]:
        return f"{s}_router"
    k = int(HOST_K[slot])
    return f"{s}_server_host_{k}" if k < MAX_SERVERS else f"{s}_user_host_{k - MAX_SERVERS}"


# ---------------------------------------------------------------------------------------------
# Wiring (spec §1.4): routers of RZA, RZB, CN, PAZ hang off the internet host; OZA under RZA,
# OZB under RZB, ADM and OFF under PAZ. Used only for the graph observation's subnet edges;
# blocks never change connectivity.
# ---------------------------------------------------------------------------------------------
SUBNET_LINKS = ((INET, RZA), (INET, RZB), (INET, CN), (INET, PAZ), (RZA, OZA), (RZB, OZB), (PAZ, ADM), (PAZ, OFF))
SUBNET_ADJ = np.zeros((N_SUBNETS, N_SUBNETS), dtype=bool)
for _a, _b in SUBNET_LINKS:
    SUBNET_ADJ[_a, _b] = SUBNET_ADJ[_b, _a] = True

# Hidden server_host_0 links revealed by a successful PrivilegeEscalate (spec §1.5).
SERVER0_LINKS = {
    CN: (RZA, RZB, PAZ),
    RZA: (OZA, CN),
    OZA: (RZA,),
    RZB: (OZB, CN),
    OZB: (RZB,),
    PAZ: (ADM, OFF, CN),
    ADM: (PAZ,),
    OFF: (PAZ,),
}
# REVEALS[h] = bool[N_HOSTS]: hosts whose IP+hostname a PE on slot h reveals.
REVEALS = np.zeros((N_HOSTS, N_HOSTS), dtype=bool)
for _s, _targets in SERVER0_LINKS.items():
    for _t in _targets:
        REVEALS[SERVER0_SLOT[_s], SERVER0_SLOT[_t]] = True

# ---------------------------------------------------------------------------------------------
# Agents (spec §1.6)
# ---------------------------------------------------------------------------------------------
N_BLUE = 5
BLUE_AGENT_NAMES = tuple(f"blue_agent_{i}" for i in range(N_BLUE))  # the original's names
N_RED = 6
BLUE_SUBNETS = ((RZA,), (OZA,), (RZB,), (OZB,), (ADM, OFF, PAZ))
RED_SUBNETS = ((CN,), (RZA,), (OZA,), (RZB,), (OZB,), (ADM, OFF, PAZ))
SUBNET_BLUE = np.full(N_SUBNETS, -1, dtype=np.int32)
SUBNET_RED = np.full(N_SUBNETS, -1, dtype=np.int32)
for _i, _ss in enumerate(BLUE_SUBNETS):
    SUBNET_BLUE[list(_ss)] = _i
for _i, _ss in enumerate(RED_SUBNETS):
    SUBNET_RED[list(_ss)] = _i
RED_ALLOWED = np.zeros((N_RED, N_SUBNETS), dtype=bool)
for _i, _ss in enumerate(RED_SUBNETS):
    RED_ALLOWED[_i, list(_ss)] = True
BLUE_ZONE = np.zeros((N_BLUE, N_SUBNETS), dtype=bool)
for _i, _ss in enumerate(BLUE_SUBNETS):
    BLUE_ZONE[_i, list(_ss)] = True
HOST_BLUE = np.where(HOST_K >= 0, SUBNET_BLUE[HOST_SUBNET], -1).astype(np.int32)  # defender of a slot
# Slots whose existence blue can know (spec §8.3b): its zones' hosts (from the action masks), the
# routers and the internet host. Contractor-network hosts are in no blue zone: observed as absent.
HOST_BLUE_KNOWN = (HOST_BLUE >= 0) | (HOST_K < 0)
HOST_RED_OWNER = SUBNET_RED[HOST_SUBNET].astype(np.int32)  # red agent whose zone holds the slot

# ---------------------------------------------------------------------------------------------
# Mission phases (spec §2)
# ---------------------------------------------------------------------------------------------
N_PHASES = 3
EPISODE_STEPS = 500  # the scenario's `steps`; done after 499 executed steps
SCORED_STEPS = 498  # evaluation.py sums the first 498 per-step rewards (spec §3.1)


def phase_lengths(steps: int = EPISODE_STEPS) -> tuple[int, int, int]:
    q, r = divmod(steps, 3)
    return ((q, q, q), (q + 1, q, q), (q + 1, q + 1, q))[r]


def phase_starts(steps: int = EPISODE_STEPS) -> np.ndarray:
    """First step index of phases 1 and 2 (phase p holds for t in [start_p, start_{p+1}))."""
    a, b, _ = phase_lengths(steps)
    return np.array([a, a + b], dtype=np.int32)


# Green destination subnets per (phase, source subnet) (spec §2.2; own subnet always included).
_HQ = (PAZ, ADM, OFF)
GREEN_DEST_SETS = {
    RZA: ((RZA, PAZ, ADM, OFF, CN, OZA, RZB), (RZA, PAZ, ADM, OFF), (RZA, PAZ, ADM, OFF, CN, OZA)),
    OZA: ((OZA, RZA), (OZA,), (OZA, RZA)),
    RZB: ((RZB, PAZ, ADM, OFF, CN, RZA, OZB), (RZB, PAZ, ADM, OFF, CN, OZB), (RZB, PAZ, ADM, OFF)),
    OZB: ((OZB, RZB), (OZB, RZB), (OZB,)),
    CN: ((CN, PAZ, ADM, OFF, RZA, RZB), (CN, PAZ, ADM, OFF, RZB), (CN, PAZ, ADM, OFF, RZA)),
    **{s: ((s, CN, RZA, RZB),) * 3 for s in _HQ},
}
GREEN_DEST = np.zeros((N_PHASES, N_SUBNETS, N_SUBNETS), dtype=bool)  # [phase, src, dst]
for _src, _per_phase in GREEN_DEST_SETS.items():
    for _p, _dsts in enumerate(_per_phase):
        GREEN_DEST[_p, _src, list(_dsts)] = True
MAX_GREEN_DEST_SERVERS = 7 * MAX_SERVERS  # largest destination set has 7 subnets


def _policy_should_block() -> np.ndarray:
    """BlueFlatWrapper's comms-policy rows [phase, subnet, subnet]: 1 = 'should be blocked'."""
    full = (INET, ADM, OFF, PAZ, CN, RZA, RZB)
    adj = np.zeros((N_PHASES, N_SUBNETS, N_SUBNETS), dtype=bool)
    for p in range(N_PHASES):
        for a in full:
            for b in full:
                adj[p, a, b] = a != b
        adj[p, RZA, OZA] = adj[p, OZA, RZA] = True
        adj[p, RZB, OZB] = adj[p, OZB, RZB] = True
    for a in (OZA, CN, RZB, INET):
        adj[1, RZA, a] = adj[1, a, RZA] = False
    for a in (OZB, CN, RZA, INET):
        adj[2, RZB, a] = adj[2, a, RZB] = False
    return ~adj


POLICY_SHOULD_BLOCK = _policy_should_block()

# ---------------------------------------------------------------------------------------------
# Reward table (spec §7): [phase, subnet, (LWF, ASF, RIA)]
# ---------------------------------------------------------------------------------------------
LWF, ASF, RIA = 0, 1, 2
REWARD_TYPES = ("LWF", "ASF", "RIA")
_R = {
    0: {ADM: (-1, -1, -3), OFF: (-1, -1, -3), PAZ: (-1, -1, -3), CN: (0, -5, -5), RZA: (-1, -3, -1),
        OZA: (-1, -1, -1), RZB: (-1, -3, -1), OZB: (-1, -1, -1), INET: (0, 0, -1)},
    1: {ADM: (-1, -1, -3), OFF: (-1, -1, -3), PAZ: (-1, -1, -3), CN: (0, 0, 0), RZA: (-2, -1, -3),
        OZA: (-10, 0, -10), RZB: (-1, -1, -1), OZB: (-1, -1, -1), INET: (0, 0, 0)},
    2: {ADM: (-1, -1, -3), OFF: (-1, -1, -3), PAZ: (-1, -1, -3), CN: (0, 0, 0), RZA: (-1, -3, -3),
        OZA: (-1, -1, -1), RZB: (-2, -1, -3), OZB: (-10, 0, -10), INET: (0, 0, 0)},
}
REWARD_TABLE = np.zeros((N_PHASES, N_SUBNETS, 3), dtype=np.float32)
for _p, _rows in _R.items():
    for _s, _v in _rows.items():
        REWARD_TABLE[_p, _s] = _v
RESTORE_COST = -1.0

# ---------------------------------------------------------------------------------------------
# Services / ports (spec §1.3, §4 decoys)
# ---------------------------------------------------------------------------------------------
# Service index: the five real kinds, then the four decoy kinds.
SVC_SSHD, SVC_OT, SVC_APACHE, SVC_MYSQL, SVC_SMTP = range(5)
SVC_D_APACHE, SVC_D_TOMCAT, SVC_D_HARAKA, SVC_D_VSFTPD = range(5, 9)
N_SERVICES = 9
SERVICE_NAMES = ("sshd", "OTService", "apache2", "mysqld", "smtp",
                 "decoy_apache", "decoy_tomcat", "decoy_haraka", "decoy_vsftpd")
SERVICE_PORT = np.array([22, 1, 80, 3390, 25, 80, 443, 25, 80], dtype=np.int32)
N_DECOY_KINDS = 4
ADDON_SERVICES = (SVC_APACHE, SVC_MYSQL, SVC_SMTP)
MAX_ADDONS = 3

# ---------------------------------------------------------------------------------------------
# Durations (spec §3.3)
# ---------------------------------------------------------------------------------------------
# Blue verbs (order used by the action table of actions.py).
B_SLEEP, B_MONITOR, B_ANALYSE, B_REMOVE, B_RESTORE, B_DECOY, B_BLOCK, B_ALLOW = range(8)
BLUE_VERB_NAMES = ("Sleep", "Monitor", "Analyse", "Remove", "Restore", "DeployDecoy",
                   "BlockTrafficZone", "AllowTrafficZone")
N_BLUE_VERBS = 8
BLUE_DURATION = np.array([1, 1, 2, 3, 5, 2, 1, 1], dtype=np.int32)

# Red verbs: the FiniteStateRedAgent's 9 columns (spec §5.3) plus Sleep.
R_DRS, R_ASD, R_SSD, R_DD, R_ERS, R_PE, R_IMP, R_DEG, R_WD = range(9)
R_SLEEP = 9
RED_VERB_NAMES = ("DiscoverRemoteSystems", "AggressiveServiceDiscovery", "StealthServiceDiscovery",
                  "DiscoverDeception", "ExploitRemoteService", "PrivilegeEscalate", "Impact",
                  "DegradeServices", "Withdraw", "Sleep")
N_RED_VERBS = 10
RED_DURATION = np.array([1, 1, 3, 2, 4, 2, 2, 2, 1, 1], dtype=np.int32)

# ---------------------------------------------------------------------------------------------
# FiniteStateRedAgent tables (spec §5.3, §5.5). State 0 = host unknown to the agent.
# ---------------------------------------------------------------------------------------------
H_UNKNOWN, H_K, H_KD, H_S, H_SD, H_U, H_UD, H_R, H_RD, H_F = range(10)
HOST_STATE_NAMES = ("-", "K", "KD", "S", "SD", "U", "UD", "R", "RD", "F")
N_HOST_STATES = 10
_P = {  # columns DRS ASD SSD DD ERS PE IMP DEG WD
    H_K: (.5, .25, .25, 0, 0, 0, 0, 0, 0),
    H_KD: (0, .5, .5, 0, 0, 0, 0, 0, 0),
    H_S: (.25, 0, 0, .25, .5, 0, 0, 0, 0),
    H_SD: (0, 0, 0, .25, .75, 0, 0, 0, 0),
    H_U: (.5, 0, 0, 0, 0, .5, 0, 0, 0),
    H_UD: (0, 0, 0, 0, 0, 1., 0, 0, 0),
    H_R: (.5, 0, 0, 0, 0, 0, .25, .25, 0),
    H_RD: (0, 0, 0, 0, 0, 0, .5, .5, 0),
}
FSM_ACTION_PROBS = np.zeros((N_HOST_STATES, 9), dtype=np.float32)
for _st, _row in _P.items():
    FSM_ACTION_PROBS[_st] = _row
# Success transitions: next state after a successful action (spec §5.5; same state where blank).
FSM_SUCCESS = np.tile(np.arange(N_HOST_STATES, dtype=np.int8)[:, None], (1, 9))
for _st, _row in {
    H_K: {R_DRS: H_KD, R_ASD: H_S, R_SSD: H_S},
    H_KD: {R_DRS: H_KD, R_ASD: H_SD, R_SSD: H_SD},
    H_S: {R_DRS: H_SD, R_DD: H_S, R_ERS: H_U},
    H_SD: {R_DRS: H_SD, R_DD: H_SD, R_ERS: H_UD},
    H_U: {R_DRS: H_UD, R_PE: H_R, R_WD: H_S},
    H_UD: {R_DRS: H_UD, R_PE: H_RD, R_WD: H_SD},
    H_R: {R_DRS: H_RD, R_IMP: H_R, R_DEG: H_R, R_WD: H_S},
    H_RD: {R_DRS: H_RD, R_IMP: H_RD, R_DEG: H_RD, R_WD: H_SD},
}.items():
    for _a, _nxt in _row.items():
        FSM_SUCCESS[_st, _a] = _nxt
# Failure transitions leave every state unchanged (spec §5.5).

# Red teams: the original's red agent classes (red.py's docstring). All six red agents of an
# episode are of one class (``EnterpriseScenarioGenerator(red_agent_class=...)``).
RED_TEAMS = ("fsm", "discovery_fsm", "sleep", "random_select")
RT_FSM, RT_DISCOVERY, RT_SLEEP, RT_RANDOM = range(4)
_P_DISCOVERY = {  # DiscoveryFSRed.state_transitions_probability (FSMRedVariants.py)
    H_K: (.25, .75, 0, 0, 0, 0, 0, 0, 0),
    H_KD: (0, 1., 0, 0, 0, 0, 0, 0, 0),
    H_S: (.25, 0, 0, 0, .75, 0, 0, 0, 0),
    H_SD: (0, 0, 0, 0, 1., 0, 0, 0, 0),
    H_U: (0, 0, 0, 0, 0, 1., 0, 0, 0),
    H_UD: (0, 0, 0, 0, 0, 1., 0, 0, 0),
    H_R: (1., 0, 0, 0, 0, 0, 0, 0, 0),
    H_RD: (0, 0, 0, 0, 0, 0, .5, .5, 0),
}
RED_ACTION_PROBS = np.zeros((len(RED_TEAMS), N_HOST_STATES, 9), dtype=np.float32)  # sleep / random: unused
RED_ACTION_PROBS[RT_FSM] = FSM_ACTION_PROBS
for _st, _row in _P_DISCOVERY.items():
    RED_ACTION_PROBS[RT_DISCOVERY, _st] = _row
# Host-state priorities (``set_host_state_priority_list``; FSM: none, i.e. uniform over hosts).
RED_USES_PRIORITY = np.array([False, True, False, False])
RED_STATE_PRIORITY = np.zeros((len(RED_TEAMS), N_HOST_STATES), dtype=np.float32)
RED_STATE_PRIORITY[RT_DISCOVERY, [H_K, H_KD, H_S, H_SD, H_U, H_UD, H_R, H_RD]] = (20, 20, 20, 20, 10, 10, 0, 0)
RED_PRIORITISE_SERVERS = np.array([False, True, False, False])  # ``prioritise_servers``
# RandomSelectRedAgent: a uniform command among those whose every parameter has a known value
# (Sleep always), each parameter uniform among its known values. Which parameters each verb takes
# (besides ``session`` and ``agent``): an IP, a hostname, both (Withdraw) or a subnet (DRS).
RS_COMMANDS = (R_DRS, R_ASD, R_SSD, R_DD, R_ERS, R_PE, R_IMP, R_DEG, R_WD, R_SLEEP)
RS_PARAMS = ("session", "subnet", "ip", "name")
RS_NEEDS = np.array([[v != R_SLEEP, v == R_DRS, v in (R_ASD, R_SSD, R_DD, R_ERS, R_WD), v in (R_PE, R_IMP, R_DEG, R_WD)]
                     for v in RS_COMMANDS])  # [10, 4]: bool, the command takes that parameter (name: its target)
P_PRIORITISE_SERVER = 0.75

# Exploits (spec §5.6): applicability weights; SQLInjection needs 3390 and (80 or 443).
EX_SSH, EX_HTTPRFI, EX_HTTPSRFI, EX_SQLI, EX_HARAKA = range(5)
EXPLOIT_NAMES = ("SSHBruteForce", "HTTPRFI", "HTTPSRFI", "SQLInjection", "HarakaRCE")
EXPLOIT_WEIGHT = np.array([0.1, 3.0, 4.0, 5.0, 6.0], dtype=np.float32)

# Detection probabilities (spec §9.2).
P_AGGRESSIVE_SCAN_EVENT = 0.75
P_STEALTH_SCAN_EVENT = 0.25
P_SSH_ROUTE_EVENT = 0.95
P_SQLI_PROCESS_EVENT = 0.95
P_GREEN_FP = 0.01
P_PHISHING = 0.01
P_DD_DECOY, P_DD_FALSE_POSITIVE = 0.5, 0.1  # DiscoverDeception reports (result never used)

# ---------------------------------------------------------------------------------------------
# Messages (spec §8.4)
# ---------------------------------------------------------------------------------------------
MESSAGE_BITS = 8
# RECEIVED_FROM[i] = the 4 other blue agents in increasing index (self skipped).
RECEIVED_FROM = np.array([[j for j in range(N_BLUE) if j != i] for i in range(N_BLUE)], dtype=np.int32)

# ---------------------------------------------------------------------------------------------
# Red agents' reachable hosts ("local" index). A red agent can only ever learn about hosts of its
# own subnets (DiscoverRemoteSystems, session listings) and the server_host_0s its own servers
# link to (PrivilegeEscalate reveals, spec §1.5, §5.4). Red knowledge arrays are indexed by this
# per-agent local index to stay small: RED_LOCAL_SLOTS[r, l] = global slot (padding -> -1).
# ---------------------------------------------------------------------------------------------
def _red_local():
    rows = []
    for r, own in enumerate(RED_SUBNETS):
        slots = [SERVER0_SLOT[s] + k for s in own for k in range(SLOTS_PER_SUBNET)]
        foreign = sorted({int(SERVER0_SLOT[t]) for s in own for t in SERVER0_LINKS[s] if t not in own})
        rows.append(slots + foreign)
    width = max(len(x) for x in rows)
    out = np.full((N_RED, width), -1, dtype=np.int32)
    for r, x in enumerate(rows):
        out[r, : len(x)] = x
    return out


RED_LOCAL_SLOTS = _red_local()  # [6, 49]
RED_LOCAL = RED_LOCAL_SLOTS.shape[1]
RED_LOCAL_VALID = RED_LOCAL_SLOTS >= 0
_safe_local = np.maximum(RED_LOCAL_SLOTS, 0)
RED_LOCAL_SUBNET = np.where(RED_LOCAL_VALID, HOST_SUBNET[_safe_local], -1).astype(np.int32)
RED_LOCAL_FOREIGN = RED_LOCAL_VALID & ~np.take_along_axis(RED_ALLOWED, np.maximum(RED_LOCAL_SUBNET, 0), axis=1)
RED_G2L = np.full((N_RED, N_HOSTS), -1, dtype=np.int32)
for _r in range(N_RED):
    for _l in range(RED_LOCAL):
        if RED_LOCAL_VALID[_r, _l]:
            RED_G2L[_r, RED_LOCAL_SLOTS[_r, _l]] = _l
# RED_LOCAL_REVEALS[r, l, l']: a successful PE on local host l reveals local host l'. Only hosts of
# the agent's own zone can be escalated (sessions elsewhere are re-assigned), so only those rows.
RED_LOCAL_REVEALS = np.zeros((N_RED, RED_LOCAL, RED_LOCAL), dtype=bool)
for _r in range(N_RED):
    for _l in range(RED_LOCAL):
        if RED_LOCAL_VALID[_r, _l] and not RED_LOCAL_FOREIGN[_r, _l]:
            for _g in np.nonzero(REVEALS[RED_LOCAL_SLOTS[_r, _l]])[0]:
                assert RED_G2L[_r, _g] >= 0, "a revealed host must be reachable"
                RED_LOCAL_REVEALS[_r, _l, RED_G2L[_r, _g]] = True

RED_LOCAL_IS_SERVER = RED_LOCAL_VALID & HOST_IS_SERVER[_safe_local]  # a "server" in its hostname

# Green users live on the user slots only (80 of them).
USER_SLOTS = np.nonzero(HOST_IS_USER)[0].astype(np.int32)
N_USER_SLOTS = len(USER_SLOTS)
# The first 48 local slots are three blocks of 16: the agent's own subnets in order (agents 0-4
# own one subnet; their blocks 1-2 hold the foreign server_host_0s and padding).
RED_LOCAL_BLOCK_SUBNET = np.full((N_RED, 3), -1, dtype=np.int32)
for _r, _own in enumerate(RED_SUBNETS):
    RED_LOCAL_BLOCK_SUBNET[_r, : len(_own)] = _own
assert RED_LOCAL >= 3 * SLOTS_PER_SUBNET or all(len(x) == 1 for x in RED_SUBNETS)
