"""Attributed-graph observations (one fixed-shape ``jraph.GraphsTuple`` per blue agent) and the
graph-edit action interface.

Only information the original gives a blue agent is used (spec §8.3b): the hosts of its own zone
(names and interfaces, no services), this step's events (and the agent's memory of past ones),
what its own actions returned (Analyse's files, the decoys DeployDecoy placed) and its own
in-progress actions, the block table entries into its own subnets, the mission phase, the comms
policy and the messages it received. Nothing here reads services or red state (tested: states
that differ only there give identical observations). ``OBS_VERSION`` names this observation;
checkpoints record it and refuse to load under another.

Audit (every input -> where a blue agent gets it in the original):

======================================  ===========================================================
feature                                 source in CybORG CC4 (blue agent's view)
======================================  ===========================================================
host node exists, server / user role    initial OSINT (``Interfaces``, ``System info``) of its
                                        zone's hosts, equivalently its action mask; the role is
                                        the hostname's (contractor hosts: unknown, never used)
process / network event this step       BlueFlatWrapper event bits (spec §8.2)
recency of past events                  the agent's memory of those bits (reset by its Restore)
restoring / removing / analysing /      its own submitted action and its known duration (§3.3)
decoying this host now
analysed since its Restore, and how     its own actions (version 3: the step of its last Analyse)
long ago its last Analyse ran
file nodes (cmd.sh / escalate.sh found) the raw result of its own Analyse
port nodes (a decoy listening there)    the raw result of its own DeployDecoy (the new process and
                                        its service name, hence the port); removed by its Restore
subnet id, own-zone flag                the scenario layout in its observation (subnet one-hot)
messages (8 bits per sender)            the message bits of the flat vector
pair edges: blocked, policy says block  the flat vector's blocked-from and comms-policy rows
globals: phase, step, steps to next     the phase element of the flat vector and the step count
phase, busy, remaining ticks, agent id  its own submissions
======================================  ===========================================================

Added in version 3: the recency of the host's last Analyse (the tenth host feature, zero before);
``agent_graph(..., version=2)`` still builds version 2 for checkpoints trained on it.
Dropped in version 2: the ports of real services and the "has OTService" host role (both read the
initial service layout, which blue never sees).

Nodes (fixed order; ``nodes["mask"]`` marks the ones that exist this step). Categorical features
are carried as integer codes -- ``nodes["type"]`` and ``nodes["kind"]`` -- and one-hot encoded
by the network's input layer (:func:`onehot_node_features` gives the explicit one-hot view); the
continuous/binary features are ``nodes["x"]`` (F = 10). This keeps a step's observation of 5
agents small enough to build and store at simulator speed.

=========  =====  =================  ====================================================================
type       count  kind (one-hot)     ``x`` features
=========  =====  =================  ====================================================================
Host       48     role (server/user) process / network event this step; recency of the last process /
                                     network event (exp(-age/10)); being restored / removed / analysed /
                                     decoyed by the agent's running action; analysed since its Restore;
                                     (version 3) recency of its last Analyse, 1 - min(age, 250) / 250
                                     (0: none since its Restore), so a network can find the host
                                     analysed longest ago, as a turn over the hosts does.
                                     (OS: always Linux in CC4, so it carries no information.)
Subnet     9      subnet id          own-zone flag; the 8-bit message received from the agent defending
                                     this subnet (on each of the sender's subnets); sender flag
Port       288    port number        6 per host (22, 1, 80, 3390, 25, 443): which decoy the agent
                  (22,1,80,3390,     deployed listens there (Apache, Tomcat, Haraka, Vsftpd); a port
                  25,443)            node exists only where one does
File       96     cmd.sh /           2 per host, present when the last Analyse found them: density
                  escalate.sh        (0.9), signed (0)
=========  =====  =================  ====================================================================

Agents 0-3 use the first 16 host slots (48 for agent 4); absent hosts, their ports and files are
masked. Edges (``edges["type"]`` in port->host, file->host, host->subnet, subnet->host,
subnet<->subnet along the wiring (spec §1.4), pair): the pair edges, one per Block/Allow target
(other subnet -> own subnet, 24 padded), carry ``edges["x"]`` = (pair blocked, comms policy says
it should be blocked); other edges have zeros there. Globals (G = 12): phase one-hot, step
fraction, steps to the next phase (/167), busy flag, remaining ticks (/5), agent one-hot.

Graph-edit actions (242 per agent, same layout for all agents; ``GRAPH_TO_FLAT`` maps them to the
simulator's flat indices): ``v * 48 + h`` for host verbs v in (Analyse, Remove, Restore,
DeployDecoy) on host node h; ``192 + v * 24 + p`` for pair verbs (Block, Allow) on pair edge p;
240 Monitor; 241 Sleep. The mask is the flat mask permuted (absent hosts and padding are masked;
it does not depend on the agent being busy -- the simulator discards busy submissions).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import jraph
import numpy as np

from acdzero_jax.envs.cc4 import actions as A
from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4.state import BlueObservation

OBS_VERSION = 4  # bump when a feature changes; checkpoints record it (checkpoint.py)
OBS_VERSIONS = (2, 3, 4)  # the versions ``agent_graph`` builds (a network reads the one it was trained on)
# version 4: a cmd.sh File node's second feature says the agents Removed on its host since the Analyse
# that found it (``obs.last_removed >= obs.last_analysed``), what alert_triage's Remove rule reads
ANALYSE_AGE = 250.0  # steps over which the Analyse recency falls from 1 to 0 (version 3)

# --------------------------------------------------------------------------------------------
# Layout
# --------------------------------------------------------------------------------------------
N_HOST, N_SUBNET, PORTS_PER_HOST, FILES_PER_HOST = 48, C.N_SUBNETS, 6, 2
N_PORT, N_FILE = N_HOST * PORTS_PER_HOST, N_HOST * FILES_PER_HOST
HOST0, SUBNET0 = 0, N_HOST
PORT0 = SUBNET0 + N_SUBNET
FILE0 = PORT0 + N_PORT
N_NODES = FILE0 + N_FILE  # 441
NODE_TYPES = ("host", "subnet", "port", "file")
T_HOST, T_SUBNET, T_PORT, T_FILE = range(4)
N_FEATURES = 10
KIND_SIZES = (2, N_SUBNET, PORTS_PER_HOST, FILES_PER_HOST)  # categorical codes per node type
KIND_OFFSET = np.cumsum((0,) + KIND_SIZES[:-1])
N_KINDS = int(sum(KIND_SIZES))  # 19
N_PAIRS = 24
EDGE_TYPES = ("port->host", "file->host", "host->subnet", "subnet->host", "subnet-subnet", "pair")
N_EDGE_FEATURES = 2
N_GLOBALS = 12
PORT_NUMBERS = (22, 1, 80, 3390, 25, 443)
RECENCY_SCALE = 10.0

HOST_VERBS = (C.B_ANALYSE, C.B_REMOVE, C.B_RESTORE, C.B_DECOY)
PAIR_VERBS = (C.B_BLOCK, C.B_ALLOW)
N_GRAPH_ACTIONS = len(HOST_VERBS) * N_HOST + len(PAIR_VERBS) * N_PAIRS + 2  # 242
MONITOR_ACTION, SLEEP_ACTION = N_GRAPH_ACTIONS - 2, N_GRAPH_ACTIONS - 1

_AGENT_SLOTS = np.full((C.N_BLUE, N_HOST), -1, dtype=np.int32)
_AGENT_PAIRS = np.full((C.N_BLUE, N_PAIRS, 2), -1, dtype=np.int32)
for _a in range(C.N_BLUE):
    _s, _p = A.agent_slots(_a), A.agent_pairs(_a)
    _AGENT_SLOTS[_a, : len(_s)] = _s
    _AGENT_PAIRS[_a, : len(_p)] = _p
AGENT_SLOTS = _AGENT_SLOTS  # [B, 48] global slot of each host node (-1 padding)
AGENT_PAIRS = _AGENT_PAIRS  # [B, 24, (to, from)]


def _edges():
    h = np.arange(N_HOST)
    senders, receivers, types = [], [], []

    def add(s, r, t):
        senders.append(np.asarray(s)), receivers.append(np.asarray(r)), types.append(np.full(len(s), t))

    add(PORT0 + np.arange(N_PORT), np.repeat(h, PORTS_PER_HOST), 0)
    add(FILE0 + np.arange(N_FILE), np.repeat(h, FILES_PER_HOST), 1)
    add(h, np.full(N_HOST, -1), 2)  # receiver: the host's subnet (per agent, filled below)
    add(np.full(N_HOST, -1), h, 3)
    links = np.array(C.SUBNET_LINKS)
    add(SUBNET0 + np.concatenate([links[:, 0], links[:, 1]]), SUBNET0 + np.concatenate([links[:, 1], links[:, 0]]), 4)
    add(np.full(N_PAIRS, -1), np.full(N_PAIRS, -1), 5)
    return np.concatenate(senders), np.concatenate(receivers), np.concatenate(types)


_S, _R, EDGE_TYPE = _edges()
N_EDGES = len(_S)  # 520
E_PAIR0 = N_EDGES - N_PAIRS
E_HOST_SUBNET0 = N_PORT + N_FILE
E_SUBNET_HOST0 = E_HOST_SUBNET0 + N_HOST
EDGE_RANGES = {}  # edge type name -> (first, end) in the fixed edge order
_lo = 0
for _name in EDGE_TYPES:
    _n = int((EDGE_TYPE == EDGE_TYPES.index(_name)).sum())
    EDGE_RANGES[_name] = (_lo, _lo + _n)
    _lo += _n
SENDERS = np.tile(_S, (C.N_BLUE, 1))
RECEIVERS = np.tile(_R, (C.N_BLUE, 1))
_host_subnet = np.where(AGENT_SLOTS >= 0, C.HOST_SUBNET[np.maximum(AGENT_SLOTS, 0)], C.BLUE_SUBNETS[0][0])
RECEIVERS[:, E_HOST_SUBNET0:E_SUBNET_HOST0] = SUBNET0 + _host_subnet
SENDERS[:, E_SUBNET_HOST0:E_SUBNET_HOST0 + N_HOST] = SUBNET0 + _host_subnet
_pairs = np.where(AGENT_PAIRS >= 0, AGENT_PAIRS, 0)
SENDERS[:, E_PAIR0:] = SUBNET0 + _pairs[:, :, 1]  # from
RECEIVERS[:, E_PAIR0:] = SUBNET0 + _pairs[:, :, 0]  # to (own subnet)
PAIR_VALID = (AGENT_PAIRS[:, :, 0] >= 0)

# Graph action <-> flat action (per agent).
GRAPH_TO_FLAT = np.full((C.N_BLUE, N_GRAPH_ACTIONS), -1, dtype=np.int32)
for _a in range(C.N_BLUE):
    for _v, _verb in enumerate(HOST_VERBS):
        for _h in range(N_HOST):
            if AGENT_SLOTS[_a, _h] >= 0:
                GRAPH_TO_FLAT[_a, _v * N_HOST + _h] = A.action_index(_a, _verb, slot=int(AGENT_SLOTS[_a, _h]))
    for _v, _verb in enumerate(PAIR_VERBS):
        for _p in range(N_PAIRS):
            if PAIR_VALID[_a, _p]:
                GRAPH_TO_FLAT[_a, len(HOST_VERBS) * N_HOST + _v * N_PAIRS + _p] = A.action_index(
                    _a, _verb, pair=tuple(int(x) for x in AGENT_PAIRS[_a, _p]))
    GRAPH_TO_FLAT[_a, MONITOR_ACTION] = A.MONITOR_INDEX[_a]
    GRAPH_TO_FLAT[_a, SLEEP_ACTION] = A.SLEEP_INDEX[_a]
FLAT_TO_GRAPH = np.full((C.N_BLUE, A.MAX_ACTIONS), -1, dtype=np.int32)
for _a in range(C.N_BLUE):
    _valid = GRAPH_TO_FLAT[_a] >= 0
    FLAT_TO_GRAPH[_a, GRAPH_TO_FLAT[_a, _valid]] = np.nonzero(_valid)[0]
# Per graph action: verb and target (host node, pair edge) for action embeddings.
GRAPH_ACTION_VERB = np.array([v for v in HOST_VERBS for _ in range(N_HOST)]
                             + [v for v in PAIR_VERBS for _ in range(N_PAIRS)] + [C.B_MONITOR, C.B_SLEEP], dtype=np.int32)
GRAPH_ACTION_HOST = np.array([h for _ in HOST_VERBS for h in range(N_HOST)] + [-1] * (len(PAIR_VERBS) * N_PAIRS + 2),
                             dtype=np.int32)
GRAPH_ACTION_PAIR = np.array([-1] * (len(HOST_VERBS) * N_HOST) + [p for _ in PAIR_VERBS for p in range(N_PAIRS)]
                             + [-1, -1], dtype=np.int32)


def graph_to_flat(actions: jnp.ndarray) -> jnp.ndarray:
    """Graph action per agent (int32[..., 5]) -> the simulator's flat index (Sleep for padding)."""
    table = jnp.asarray(GRAPH_TO_FLAT)
    flat = jnp.take_along_axis(jnp.broadcast_to(table, actions.shape[:-1] + table.shape),
                               actions[..., None].astype(jnp.int32), axis=-1)[..., 0]
    return jnp.where(flat >= 0, flat, jnp.asarray(A.SLEEP_INDEX))


def flat_to_graph(actions: jnp.ndarray) -> jnp.ndarray:
    """Flat index per agent -> graph action (Sleep's for masked/padding indices)."""
    table = jnp.asarray(FLAT_TO_GRAPH)
    g = jnp.take_along_axis(jnp.broadcast_to(table, actions.shape[:-1] + table.shape),
                            actions[..., None].astype(jnp.int32), axis=-1)[..., 0]
    return jnp.where(g >= 0, g, SLEEP_ACTION)


def graph_action_mask(obs: BlueObservation) -> jnp.ndarray:
    """bool[5, 242]: the flat mask in graph-action order."""
    table = jnp.asarray(GRAPH_TO_FLAT)
    return (table >= 0) & jnp.take_along_axis(obs.action_mask, jnp.maximum(table, 0), axis=1)


# --------------------------------------------------------------------------------------------
# Builder
# --------------------------------------------------------------------------------------------
_SLOTS = jnp.asarray(np.maximum(AGENT_SLOTS, 0))
_SLOT_VALID = jnp.asarray(AGENT_SLOTS >= 0)
# Host nodes come in blocks of 16 slots (one per agent subnet): gathering whole blocks is much
# cheaper than gathering slot by slot. Padding blocks repeat the agent's first block (masked).
_AGENT_BLOCKS = jnp.asarray([[C.SUBNET_BLOCK[s] for s in subs] + [C.SUBNET_BLOCK[subs[0]]] * (3 - len(subs))
                             for subs in C.BLUE_SUBNETS], dtype=jnp.int32)  # [B, 3]
DTYPE = jnp.float32
_PORT_REAL = np.zeros((PORTS_PER_HOST, C.N_SERVICES), bool)  # which services listen on which port
for _i, _port in enumerate(PORT_NUMBERS):
    _PORT_REAL[_i] = C.SERVICE_PORT == _port
_PORT_SVC = jnp.asarray(_PORT_REAL)
# Blue agent defending each subnet (-1: contractor network and internet).
_OWNER = np.array([int(C.SUBNET_BLUE[s]) for s in range(C.N_SUBNETS)], dtype=np.int32)


def agent_hosts(x: jnp.ndarray, agent) -> jnp.ndarray:
    """``x[H, ...]`` per host slot -> ``[48, ...]`` in ``agent``'s host-node order."""
    blocks = x[: C.N_HOST_SLOTS].reshape((C.N_BLOCKS, C.SLOTS_PER_SUBNET) + x.shape[1:])
    return blocks[_AGENT_BLOCKS[agent]].reshape((N_HOST,) + x.shape[1:])


def _static_kinds():
    kind = np.zeros((C.N_BLUE, N_NODES), dtype=np.int32)
    slots = np.maximum(AGENT_SLOTS, 0)
    kind[:, HOST0:SUBNET0] = np.where(C.HOST_IS_SERVER[slots], 0, 1)  # from the hostname
    kind[:, SUBNET0:PORT0] = np.arange(N_SUBNET)
    kind[:, PORT0:FILE0] = np.tile(np.arange(PORTS_PER_HOST), N_HOST)
    kind[:, FILE0:] = np.tile(np.arange(FILES_PER_HOST), N_HOST)
    return kind


NODE_KIND = _static_kinds()  # [B, N]
NODE_TYPE = np.repeat([T_HOST, T_SUBNET, T_PORT, T_FILE], [N_HOST, N_SUBNET, N_PORT, N_FILE]).astype(np.int32)


def onehot_node_features(graph: jraph.GraphsTuple) -> jnp.ndarray:
    """Explicit features ``[..., N, 4 + 21 + 10]``: type one-hot, kind one-hot, ``x`` (masked)."""
    t, k = graph.nodes["type"], graph.nodes["kind"]
    code = jnp.asarray(KIND_OFFSET)[t] + k
    x = jnp.concatenate([jax.nn.one_hot(t, 4), jax.nn.one_hot(code, N_KINDS), graph.nodes["x"].astype(jnp.float32)], -1)
    return x * graph.nodes["mask"][..., None]


def analyse_recency(obs: BlueObservation, agent) -> jnp.ndarray:
    """f32[48]: ``1 - min(age, ANALYSE_AGE) / ANALYSE_AGE`` of each host node's last Analyse, where
    ``age`` counts the steps since it ran (0: the step just executed); 0 where none ran since the host's Restore."""
    last = agent_hosts(obs.last_analysed, agent)
    age = (obs.t - 1 - last).astype(jnp.float32)
    return jnp.where(last >= 0, 1.0 - jnp.minimum(age, ANALYSE_AGE) / ANALYSE_AGE, 0.0).astype(DTYPE)


def graph_observation(obs: BlueObservation, version: int = OBS_VERSION) -> jraph.GraphsTuple:
    """One padded graph per blue agent; every leaf has a leading agent axis of size 5."""
    return jax.vmap(lambda a: agent_graph(obs, a, version))(jnp.arange(C.N_BLUE))


def check_version(version: int) -> int:
    if version not in OBS_VERSIONS:
        raise ValueError(f"graph observation version {version!r} is not one this code builds {OBS_VERSIONS}")
    return version


def agent_graph(obs: BlueObservation, agent, version: int = OBS_VERSION) -> jraph.GraphsTuple:
    """The graph observation of one agent (``agent`` may be traced, e.g. under ``vmap``), in
    observation ``version`` (static; ``OBS_VERSIONS``)."""
    check_version(version)
    f32 = lambda x: x.astype(DTYPE)  # noqa: E731
    hosts = lambda x: agent_hosts(x, agent)  # noqa: E731
    slots, slot_valid = _SLOTS[agent], _SLOT_VALID[agent]
    exists = hosts(obs.host_exists) & slot_valid  # [48]
    t_now = obs.t - 1  # the step just executed

    # Own running action: verb and target host.
    verb = jnp.asarray(A.ACTION_VERB)[agent, obs.action[agent]]
    target = jnp.asarray(A.ACTION_HOST)[agent, obs.action[agent]]
    running = (obs.remaining[agent] > 0) & (slots == target)

    def recency(last):
        last = hosts(last)
        return jnp.where(last >= 0, jnp.exp(-(t_now - last).astype(jnp.float32) / RECENCY_SCALE), 0.0).astype(DTYPE)

    host_x = jnp.stack([
        f32(hosts(obs.proc_event)), f32(hosts(obs.net_event)), recency(obs.last_proc), recency(obs.last_net),
        f32(running & (verb == C.B_RESTORE)), f32(running & (verb == C.B_REMOVE)),
        f32(running & (verb == C.B_ANALYSE)), f32(running & (verb == C.B_DECOY)),
        f32(hosts(obs.analysed)), analyse_recency(obs, agent) if version >= 3 else jnp.zeros(N_HOST, DTYPE),
    ], -1)

    # Ports: a port node exists where a decoy the agent deployed listens (DeployDecoy's result names
    # the decoy, hence its port); blue never learns which real services listen (spec §8.3b).
    dec = hosts(obs.decoys)[:, None, :] & _PORT_SVC[None, :, C.SVC_D_APACHE:]  # [48, 6, 4]
    listening = dec.any(-1) & exists[:, None]
    port_x = jnp.concatenate([f32(dec), jnp.zeros(listening.shape + (N_FEATURES - 4,), DTYPE)], -1)

    files = hosts(jnp.stack([obs.found_cmd, obs.found_esc], -1)) & exists[:, None]  # [48, 2]
    file_x = jnp.broadcast_to(jnp.asarray([0.9] + [0.0] * (N_FEATURES - 1), DTYPE), files.shape + (N_FEATURES,))
    if version >= 4:  # the shell behind cmd.sh was Removed after the Analyse that found the file
        removed = (hosts(obs.last_removed) >= 0) & (hosts(obs.last_removed) >= hosts(obs.last_analysed))
        file_x = file_x.at[:, 0, 1].set(f32(removed))

    owner = jnp.asarray(_OWNER)
    from_other = (owner >= 0) & (owner != agent)  # [9]
    msg = obs.messages[jnp.maximum(owner, 0)] & from_other[:, None]  # [9, 8]
    subnet_x = jnp.concatenate([f32(jnp.asarray(C.BLUE_ZONE)[agent])[:, None], f32(msg), f32(from_other)[:, None]], -1)

    node_mask = jnp.concatenate([exists, jnp.ones(N_SUBNET, bool), listening.reshape(N_PORT), files.reshape(N_FILE)])
    x = jnp.concatenate([host_x, subnet_x, port_x.reshape(N_PORT, N_FEATURES), file_x.reshape(N_FILE, N_FEATURES)],
                        axis=0) * f32(node_mask)[:, None]

    # Edges: masks follow the endpoints; pair edges carry the block / policy bits.
    senders, receivers = jnp.asarray(SENDERS)[agent], jnp.asarray(RECEIVERS)[agent]
    valid = jnp.asarray(PAIR_VALID)[agent]
    edge_mask = jnp.concatenate([(node_mask[senders] & node_mask[receivers])[:E_PAIR0], valid])
    pairs = jnp.asarray(_pairs)[agent]
    blocked = obs.blocks[pairs[:, 1], pairs[:, 0]] & valid
    should = jnp.asarray(C.POLICY_SHOULD_BLOCK)[obs.phase][pairs[:, 0], pairs[:, 1]] & valid
    edge_x = jnp.concatenate([jnp.zeros((E_PAIR0, 2), DTYPE), f32(jnp.stack([blocked, should], -1))], axis=0)

    starts = jnp.asarray(C.phase_starts())
    next_start = jnp.where(obs.phase == 0, starts[0], jnp.where(obs.phase == 1, starts[1], C.EPISODE_STEPS - 1))
    g32 = lambda x: jnp.asarray(x, jnp.float32).reshape(1)  # noqa: E731
    g = jnp.concatenate([
        jax.nn.one_hot(obs.phase, 3), g32(obs.t) / (C.EPISODE_STEPS - 1), g32(next_start - obs.t) / 167.0,
        g32(obs.busy[agent]), g32(obs.remaining[agent]) / 5.0, jax.nn.one_hot(agent, C.N_BLUE),
    ])

    return jraph.GraphsTuple(
        nodes={"x": x, "type": jnp.asarray(NODE_TYPE), "kind": jnp.asarray(NODE_KIND)[agent], "mask": node_mask},
        edges={"x": edge_x, "type": jnp.asarray(EDGE_TYPE), "mask": edge_mask},
        senders=senders, receivers=receivers, globals=g[None, :],
        n_node=jnp.full((1,), N_NODES, jnp.int32), n_edge=jnp.full((1,), N_EDGES, jnp.int32),
    )


# --------------------------------------------------------------------------------------------
# Compact graphs (agents defending one subnet)
# --------------------------------------------------------------------------------------------
# Agents 0..3 defend one subnet: only their first 16 host nodes and 8 pair edges can ever exist
# (the other 32 hosts, their ports and files, and 16 pairs are padding, masked in every graph).
# ``compact_graph`` drops that padding -- the same graph, with every node and edge that can exist,
# in the same layout with fewer host slots -- so a network that reads its sizes from the graph
# (``layout_of``) does a third of the host-level work for these agents.
class GraphLayout(NamedTuple):
    n_host: int
    n_pairs: int
    subnet0: int
    port0: int
    file0: int
    n_nodes: int
    edge_ranges: dict  # edge type -> (first, end)


def graph_layout(n_host: int = N_HOST, n_pairs: int = N_PAIRS) -> GraphLayout:
    n_links = EDGE_RANGES["subnet-subnet"][1] - EDGE_RANGES["subnet-subnet"][0]
    sizes = dict(zip(EDGE_TYPES, (PORTS_PER_HOST * n_host, FILES_PER_HOST * n_host, n_host, n_host, n_links, n_pairs)))
    ranges, lo = {}, 0
    for name in EDGE_TYPES:
        ranges[name] = (lo, lo + sizes[name])
        lo += sizes[name]
    subnet0 = n_host
    port0 = subnet0 + N_SUBNET
    file0 = port0 + PORTS_PER_HOST * n_host
    return GraphLayout(n_host, n_pairs, subnet0, port0, file0, file0 + FILES_PER_HOST * n_host, ranges)


LAYOUT = graph_layout()
assert LAYOUT.edge_ranges == EDGE_RANGES and LAYOUT.n_nodes == N_NODES
COMPACT_AGENTS = tuple(a for a in range(C.N_BLUE) if len(C.BLUE_SUBNETS[a]) == 1)  # (0, 1, 2, 3)
COMPACT_LAYOUT = graph_layout(C.SLOTS_PER_SUBNET, int(PAIR_VALID[list(COMPACT_AGENTS)].sum(1).max()))
assert COMPACT_AGENTS == tuple(range(len(COMPACT_AGENTS)))  # a prefix of the agents
assert not (AGENT_SLOTS[list(COMPACT_AGENTS), COMPACT_LAYOUT.n_host:] >= 0).any()
assert not PAIR_VALID[list(COMPACT_AGENTS), COMPACT_LAYOUT.n_pairs:].any()


def layout_of(graph: jraph.GraphsTuple) -> GraphLayout:
    """The layout of an (unbatched) graph, from its static node and edge counts."""
    n_nodes, n_edges = graph.nodes["mask"].shape[-1], graph.senders.shape[-1]
    for layout in (LAYOUT, COMPACT_LAYOUT):
        if layout.n_nodes == n_nodes and layout.edge_ranges["pair"][1] == n_edges:
            return layout
    raise ValueError(f"unknown graph layout: {n_nodes} nodes, {n_edges} edges (expected {N_NODES}/{N_EDGES} "
                     f"or the compact {COMPACT_LAYOUT.n_nodes}/{COMPACT_LAYOUT.edge_ranges['pair'][1]})")


def _compact_tables():
    c = COMPACT_LAYOUT
    keep_nodes = np.concatenate([np.arange(c.n_host), SUBNET0 + np.arange(N_SUBNET),
                                 PORT0 + np.arange(PORTS_PER_HOST * c.n_host), FILE0 + np.arange(FILES_PER_HOST * c.n_host)])
    new_index = np.full(N_NODES, -1, np.int32)
    new_index[keep_nodes] = np.arange(len(keep_nodes))
    keep_edges = np.concatenate([np.arange(EDGE_RANGES[t][0], EDGE_RANGES[t][0] + c.edge_ranges[t][1] - c.edge_ranges[t][0])
                                 for t in EDGE_TYPES])
    return keep_nodes, new_index, keep_edges


_KEEP_NODES, _NEW_INDEX, _KEEP_EDGES = _compact_tables()
# the kept edges only join kept nodes, for every compact agent
assert (_NEW_INDEX[SENDERS[list(COMPACT_AGENTS)][:, _KEEP_EDGES]] >= 0).all()
assert (_NEW_INDEX[RECEIVERS[list(COMPACT_AGENTS)][:, _KEEP_EDGES]] >= 0).all()


def compact_graph(graph: jraph.GraphsTuple) -> jraph.GraphsTuple:
    """An unbatched graph of a one-subnet agent (0..3) without its padding (``COMPACT_LAYOUT``).

    Only valid for those agents: the nodes and edges dropped are padding for them alone.
    """
    nodes = jax.tree.map(lambda x: x[_KEEP_NODES], graph.nodes)
    edges = jax.tree.map(lambda x: x[_KEEP_EDGES], graph.edges)
    index = jnp.asarray(_NEW_INDEX)
    return graph._replace(nodes=nodes, edges=edges, senders=index[graph.senders[_KEEP_EDGES]],
                          receivers=index[graph.receivers[_KEEP_EDGES]],
                          n_node=jnp.full((1,), COMPACT_LAYOUT.n_nodes, jnp.int32),
                          n_edge=jnp.full((1,), len(_KEEP_EDGES), jnp.int32))
