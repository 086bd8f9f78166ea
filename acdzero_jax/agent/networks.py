"""ACDZero's networks: representation ``h``, dynamics ``g`` + reward ``R``, prediction ``f``.

An agent's networks are handed to search and training as an :class:`AgentNetworks` -- a frozen
bundle of pure functions with documented signatures -- so a fork can swap any of them without
touching ``search.py`` or ``train.py``:

* ``represent(params, obs) -> Root(latent f32[L], keys f32[N, K])``: ``obs`` is one agent's graph
  (``jraph.GraphsTuple`` from ``obs_graph``) or flat vector (``obs_flat``), as ``observation``
  says. ``keys`` are the action embeddings, read only by the same networks' ``predict`` and
  ``dynamics`` (search and training pass them through untouched). Two layouts, told apart by their
  static row count: one key per action *target* (``N = N_TARGETS``: the 48 host nodes, the 24
  Block/Allow edges, then zero rows for Monitor and Sleep; action ``a`` reads row
  ``ACTION_TARGET[a]``, so the action set follows the graph) -- the GNN and GCN; or one key per
  action (``N = N_ACTIONS``) -- the flat MLP's learnt keys. The target layout holds each distinct
  key once: a 242-row copy would be built, scored and differentiated 5x over for every sample.
* ``predict(params, latent, keys) -> (logits f32[A], value f32[])``: policy prior (before masking)
  and value, in scaled reward units.
* ``dynamics(params, latent, keys, action) -> (next_latent f32[L], reward f32[])``: the action is
  projected to an embedding (verb embedding + projected target key), a GRU cell advances the
  latent state, the reward head ``R(s, a)`` predicts the (scaled) reward of the decision.
* ``host_head(params, keys, latent) -> f32[48]`` (optional, ``None`` if the networks have none):
  one logit per host node of the target layout, read only by training's auxiliary red-presence
  loss (``AuxConfig.red_probe_coef``); search and deployment never call it. The default head
  reads the host keys only, and also ``latent`` with ``NetworkConfig.host_head_latent`` (which
  ``AuxConfig.red_probe_unroll`` turns on, so the dynamics' unrolled latents can say where red is).
* ``truth_value(params, latent, truth) -> f32[]`` (optional, ``None`` without): the asymmetric
  critic's value from the latent and the true state of the agent's host nodes ``truth``
  f32[N_TRUTH_FEATURES] (``training.privileged.truth_features``), read only by training
  (``AuxConfig.truth_critic``); the actor, the search and deployment never call it.

The actor ``pi_theta`` used by PPO and at deployment is ``predict(represent(obs))`` -- the root
prior -- and the critic is its value: actor, critic and search share ``h`` (one representation
learnt by all losses; the distillation loss makes the actor imitate the search).

Representations provided (``NetworkConfig.representation``):

* ``"gnn"`` (default): the paper's two-stage hierarchical GNN over the typed graph -- port and
  file nodes are pooled into their host (intra-entity), hosts are pooled into their subnet, subnet
  nodes exchange messages along the wiring and Block/Allow edges, and the subnet context flows
  back to the hosts. Aggregations are masked sums/means/maxes over the graph's edges
  (``jraph.segment_sum``/``segment_max``), so the embedding is invariant to permutations of hosts
  and works for any number of existing hosts.
* ``"gcn"``: a plain graph convolution (two rounds of degree-normalised neighbourhood averaging
  over all edges), the "GCN" baseline architecture.
* ``"mlp"``: an MLP over the flat BlueFlatWrapper vector, with a learnt key per action.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import jraph
import numpy as np

from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4 import obs_graph as G
from acdzero_jax.envs.cc4.obs_flat import FLAT_SIZE

Params = Any
N_ACTIONS = G.N_GRAPH_ACTIONS
N_TARGETS = G.N_HOST + G.N_PAIRS + 2  # key rows of the target layout: hosts, pairs, Monitor/Sleep
N_TRUTH_FEATURES = G.N_HOST * 3  # the asymmetric critic's truth: per host node red, root red, degraded


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """Network sizes (one place for them). Presets in :data:`NETWORK_PRESETS`."""

    representation: str = "gnn"  # "gnn" | "gcn" | "mlp"
    hidden: int = 64  # width of the GNN / MLP layers
    latent: int = 64  # latent state s (GRU state of the dynamics)
    key: int = 32  # action-target key / action embedding size
    subnet_rounds: int = 2  # message-passing rounds between subnet nodes
    head_hidden: int = 64  # value / reward heads
    # run agents 0..3 on their compact graphs in search and training (same outputs, ~2x less work
    # for them, but every network function is compiled for two graph sizes); off in "smoke", whose
    # runs are dominated by compilation
    compact_graphs: bool = True
    # a linear head on the host keys giving one logit per host node (``AgentNetworks.host_head``),
    # trained only by the auxiliary red-presence loss (``AuxConfig.red_probe_coef``, which turns
    # it on); target-layout representations ("gnn", "gcn") only
    host_head: bool = False
    # the host head also reads the latent (a per-host query term ``keys @ W latent``), so a latent
    # unrolled by the dynamics moves its logits (``AuxConfig.red_probe_unroll``, which turns it on)
    host_head_latent: bool = False
    # a value head reading the latent beside the true state of the agent's hosts
    # (``AgentNetworks.truth_value``), trained and read only by training (``AuxConfig.truth_critic``,
    # which turns it on)
    truth_critic: bool = False
    # the graph observation version the network reads (obs_graph.OBS_VERSIONS; configs saved
    # before this field existed read version 2, ``config.from_dict``)
    obs_version: int = G.OBS_VERSION

    def __post_init__(self):
        G.check_version(self.obs_version)
        if self.host_head_latent and not self.host_head:
            raise ValueError("NetworkConfig.host_head_latent needs host_head")
        if self.host_head and self.representation == "mlp":
            raise ValueError("NetworkConfig.host_head needs one key per host (representation 'gnn' or 'gcn'); "
                             "the flat MLP has one key per action")
        if self.representation not in ("gnn", "gcn", "mlp"):
            raise ValueError(f"NetworkConfig.representation must be 'gnn', 'gcn' or 'mlp', got {self.representation!r}")
        for name in ("hidden", "latent", "key", "head_hidden"):
            if getattr(self, name) < 1:
                raise ValueError(f"NetworkConfig.{name} must be >= 1")


NETWORK_PRESETS = {
    "smoke": NetworkConfig(hidden=16, latent=16, key=8, head_hidden=16, subnet_rounds=1, compact_graphs=False),
    "cpu": NetworkConfig(hidden=32, latent=32, key=16, head_hidden=32, subnet_rounds=2),
    "paper": NetworkConfig(hidden=256, latent=128, key=128, head_hidden=256, subnet_rounds=2),
}


class Root(NamedTuple):
    latent: jax.Array  # f32[L]
    keys: jax.Array  # f32[N_TARGETS, K] (one per action target) or f32[N_ACTIONS, K] (one per action)


@dataclasses.dataclass(frozen=True)
class AgentNetworks:
    """The swappable network functions of one agent (see the module docstring)."""

    observation: str  # "graph" | "flat"
    init: Callable[[jax.Array], Params]
    represent: Callable[[Params, Any], Root]
    predict: Callable[[Params, jax.Array, jax.Array], tuple[jax.Array, jax.Array]]
    dynamics: Callable[[Params, jax.Array, jax.Array, jax.Array], tuple[jax.Array, jax.Array]]
    config: NetworkConfig | None = None
    # ``represent`` also takes the compact graphs of the one-subnet agents (obs_graph.compact_graph)
    # and returns the same Root as for their full graphs; search and training then pass those
    # (``agent.map_agents``). False for a fork's network unless it declares so.
    compact_graphs: bool = False
    host_head: Callable[[Params, jax.Array, jax.Array], jax.Array] | None = None
    truth_value: Callable[[Params, jax.Array, jax.Array], jax.Array] | None = None
    obs_version: int = G.OBS_VERSION  # the graph observation version ``represent`` reads (obs_graph)


# ---------------------------------------------------------------------------------------------
# Static action-layout tables (which key each graph action reads)
# ---------------------------------------------------------------------------------------------
_ACTION_VERB = jnp.asarray(G.GRAPH_ACTION_VERB)
# The graph action layout (obs_graph): one block of N_HOST actions per host verb, one block of
# N_PAIRS per pair verb, then Monitor and Sleep. The code below relies on it (checked here).
_N_HV, _N_PV = len(G.HOST_VERBS), len(G.PAIR_VERBS)
_HOST_END = _N_HV * G.N_HOST
_PAIR_END = _HOST_END + _N_PV * G.N_PAIRS
_TAIL_VERBS = (C.B_MONITOR, C.B_SLEEP)
assert (G.GRAPH_ACTION_VERB == np.concatenate([np.repeat(G.HOST_VERBS, G.N_HOST), np.repeat(G.PAIR_VERBS, G.N_PAIRS),
                                               _TAIL_VERBS])).all()
assert (G.GRAPH_ACTION_HOST[:_HOST_END] == np.tile(np.arange(G.N_HOST), _N_HV)).all()
assert (G.GRAPH_ACTION_PAIR[_HOST_END:_PAIR_END] == np.tile(np.arange(G.N_PAIRS), _N_PV)).all()


# Row of the target-layout keys that each action reads: its host, its pair, or Monitor's / Sleep's row.
ACTION_TARGET = np.concatenate([np.tile(np.arange(G.N_HOST), _N_HV), G.N_HOST + np.tile(np.arange(G.N_PAIRS), _N_PV),
                                G.N_HOST + G.N_PAIRS + np.arange(len(_TAIL_VERBS))]).astype(np.int32)


def _target_keys(host_keys, pair_keys):
    """Target-layout keys ``[N_TARGETS, K]``: the host keys, the pair keys, zeros for Monitor/Sleep."""
    zeros = jnp.zeros((len(_TAIL_VERBS), host_keys.shape[-1]), host_keys.dtype)
    return jnp.concatenate([host_keys, pair_keys, zeros], 0)


def action_keys(keys):
    """Per-action keys ``[N_ACTIONS, K]`` of either layout (``keys[ACTION_TARGET]`` for target keys)."""
    return keys if keys.shape[0] == N_ACTIONS else keys[ACTION_TARGET]


def _check_key_rows(keys):
    if keys.shape[0] not in (N_TARGETS, N_ACTIONS):
        raise ValueError(f"action keys must have N_TARGETS={N_TARGETS} or N_ACTIONS={N_ACTIONS} rows, "
                         f"got shape {keys.shape}")


def _masked_mean(x, mask):
    """Mean of the rows of ``x`` [N, D] where ``mask`` [N] (zero if none); a matrix-vector product,
    which XLA:CPU runs several times faster than a masked reduction over the row axis."""
    m = mask.astype(x.dtype)
    return jnp.einsum("n,nd->d", m, x) / jnp.maximum(m.sum(), 1.0)


def _masked_max(x, mask):
    return jnp.where(mask[:, None], x, -1e9).max(0) * mask.any()


class MLP(nn.Module):
    sizes: tuple[int, ...]
    activate_last: bool = False

    @nn.compact
    def __call__(self, x):
        for i, s in enumerate(self.sizes):
            x = nn.Dense(s)(x)
            if i < len(self.sizes) - 1 or self.activate_last:
                x = nn.relu(x)
        return x


# ---------------------------------------------------------------------------------------------
# Representations
# ---------------------------------------------------------------------------------------------
def typed_inputs(graph, file_features: bool = False):
    """Per-host and per-subnet input features, with ports and files pooled into their host.
    ``file_features`` (networks reading graph observation version >= 4) adds each file node's second
    feature (cmd.sh: a Remove ran since the Analyse that found it) beside its presence.

    The builder puts each host's 6 port nodes and 2 file nodes in consecutive node slots (the
    port->host / file->host edges of ``obs_graph`` connect exactly those), so summing the port
    nodes' one-hot(port) (x) [present, features] over each host's ports -- a sum over its incoming
    port edges with a fixed linear message -- is a reshape. The result is invariant to the order of
    a host's ports and of the hosts themselves (tested against ``jraph.segment_sum`` over the edges).
    Works on full and compact graphs (``obs_graph.layout_of``). Returns
    ``(host_in f32[n_host, Fh], subnet_in f32[9, Fs])``.
    """
    L = G.layout_of(graph)
    n = graph.nodes
    x, mask, kind = n["x"].astype(jnp.float32), n["mask"].astype(jnp.float32), n["kind"]
    host_x = x[: L.n_host] * mask[: L.n_host, None]
    host_kind = jax.nn.one_hot(kind[: L.n_host], G.KIND_SIZES[G.T_HOST]) * mask[: L.n_host, None]
    pm = mask[L.port0:L.file0].reshape(L.n_host, G.PORTS_PER_HOST, 1)
    ports = jnp.concatenate([pm, x[L.port0:L.file0, :4].reshape(L.n_host, G.PORTS_PER_HOST, 4) * pm], -1)
    files = mask[L.file0:].reshape(L.n_host, G.FILES_PER_HOST)
    if file_features:
        files = jnp.concatenate([files, x[L.file0:, 1].reshape(L.n_host, G.FILES_PER_HOST) * files], -1)
    host_in = jnp.concatenate([host_kind, host_x, ports.reshape(L.n_host, -1), files], -1)
    sub_x = x[L.subnet0:L.port0]
    subnet_in = jnp.concatenate([jax.nn.one_hot(kind[L.subnet0:L.port0], G.N_SUBNET), sub_x], -1)
    return host_in, subnet_in


def _pool(values, graph, edge_type: str, src0: int, dst0: int, n_dst: int, reduce: str = "sum"):
    """Aggregate sender values into receivers over the masked edges of one type.

    The fixed graph layout puts each edge type in a contiguous range (``layout_of(graph).edge_ranges``);
    ``values`` holds the sender nodes starting at node index ``src0`` and the result the
    ``n_dst`` receivers starting at ``dst0``.
    """
    lo, hi = G.layout_of(graph).edge_ranges[edge_type]
    snd, rcv = graph.senders[lo:hi] - src0, graph.receivers[lo:hi] - dst0
    ok = graph.edges["mask"][lo:hi]
    msg = values[snd] * ok[:, None]
    total = jraph.segment_sum(msg, rcv, n_dst)
    if reduce == "sum":
        return total
    count = jraph.segment_sum(ok.astype(values.dtype), rcv, n_dst)[:, None]
    if reduce == "mean":
        return total / jnp.maximum(count, 1.0)
    mx = jraph.segment_max(jnp.where(ok[:, None], values[snd], -1e9), rcv, n_dst)
    return jnp.where(count > 0, mx, 0.0)


def _pair_edges(graph):
    L = G.layout_of(graph)
    lo, hi = L.edge_ranges["pair"]
    return (graph.senders[lo:hi] - L.subnet0, graph.receivers[lo:hi] - L.subnet0, graph.edges["mask"][lo:hi],
            graph.edges["x"][lo:hi].astype(jnp.float32))


def _pad_rows(x, n):
    """Zero rows up to ``n`` (keys of the host / pair slots a compact graph leaves out)."""
    return x if x.shape[0] == n else jnp.concatenate([x, jnp.zeros((n - x.shape[0],) + x.shape[1:], x.dtype)])


class HierarchicalGNN(nn.Module):
    """Two-stage hierarchical aggregation (paper §III.B): ports/files -> hosts -> subnets."""

    cfg: NetworkConfig

    @nn.compact
    def __call__(self, graph) -> Root:
        H, cfg, L = self.cfg.hidden, self.cfg, G.layout_of(graph)
        host_mask = graph.nodes["mask"][: L.n_host]
        host_in, subnet_in = typed_inputs(graph, cfg.obs_version >= 4)
        # Stage 1 (intra-entity): each host with its pooled ports and files.
        hosts = MLP((H, H), activate_last=True)(host_in)  # absent hosts are masked by every pooling below
        # Stage 2 (inter-subnet): hosts pooled (mean and max) into their subnet ...
        h_mean = _pool(hosts, graph, "host->subnet", 0, L.subnet0, G.N_SUBNET, "mean")
        h_max = _pool(hosts, graph, "host->subnet", 0, L.subnet0, G.N_SUBNET, "max")
        sub = MLP((H, H), activate_last=True)(jnp.concatenate([subnet_in, h_mean, h_max], -1))
        # ... message passing between subnets along the wiring and the Block/Allow pair edges ...
        p_snd, p_rcv, p_ok, pair_feat = _pair_edges(graph)
        for _ in range(cfg.subnet_rounds):
            wired = _pool(sub, graph, "subnet-subnet", L.subnet0, L.subnet0, G.N_SUBNET, "mean")
            pmsg = nn.Dense(H)(jnp.concatenate([sub[p_snd], pair_feat], -1)) * p_ok[:, None]
            paired = jraph.segment_sum(pmsg, p_rcv, G.N_SUBNET)
            sub = MLP((H, H), activate_last=True)(jnp.concatenate([sub, wired, paired], -1))
        # ... and the subnet context flows back to the hosts.
        ctx = _pool(sub, graph, "subnet->host", L.subnet0, 0, L.n_host)
        hosts = MLP((H, H), activate_last=True)(jnp.concatenate([hosts, ctx], -1))

        pooled = jnp.concatenate([_masked_mean(hosts, host_mask), _masked_max(hosts, host_mask), sub.mean(0),
                                  graph.globals.reshape(-1)], -1)
        latent = MLP((H, cfg.latent))(pooled)
        host_keys = nn.Dense(cfg.key)(hosts)
        pair_keys = nn.Dense(cfg.key)(nn.relu(nn.Dense(H)(jnp.concatenate([sub[p_snd], sub[p_rcv], pair_feat], -1))))
        return Root(latent, _target_keys(_pad_rows(host_keys, G.N_HOST), _pad_rows(pair_keys, G.N_PAIRS)))


class PlainGCN(nn.Module):
    """The "GCN" baseline: degree-normalised graph convolution over the host/subnet graph.

    No typed stages: host (with its pooled ports/files) and subnet nodes share one embedding
    space and every round averages over all neighbours (host<->subnet and subnet<->subnet edges).
    """

    cfg: NetworkConfig
    rounds: int = 2

    @nn.compact
    def __call__(self, graph) -> Root:
        H, cfg, L = self.cfg.hidden, self.cfg, G.layout_of(graph)
        host_mask = graph.nodes["mask"][: L.n_host]
        host_in, subnet_in = typed_inputs(graph, cfg.obs_version >= 4)
        x = jnp.concatenate([nn.Dense(H)(host_in) * host_mask[:, None], nn.Dense(H)(subnet_in)], 0)  # [hosts + 9, H]
        lo, hi = L.edge_ranges["host->subnet"][0], L.edge_ranges["subnet-subnet"][1]
        snd, rcv = graph.senders[lo:hi], graph.receivers[lo:hi]
        ok = graph.edges["mask"][lo:hi].astype(jnp.float32)[:, None]
        n = L.n_host + G.N_SUBNET
        deg = jraph.segment_sum(ok[:, 0], rcv, n) + 1.0
        node_mask = jnp.concatenate([host_mask, jnp.ones(G.N_SUBNET, bool)])[:, None]
        for _ in range(self.rounds):
            msg = jraph.segment_sum(nn.relu(x)[snd] * ok, rcv, n)
            x = nn.Dense(H)((nn.relu(x) + msg) / deg[:, None]) * node_mask
        x = nn.relu(x)
        hosts, sub = x[: L.n_host], x[L.n_host:]
        pooled = jnp.concatenate([_masked_mean(hosts, host_mask), sub.mean(0), graph.globals.reshape(-1)], -1)
        latent = MLP((H, cfg.latent))(pooled)
        p_snd, p_rcv, _, pair_feat = _pair_edges(graph)
        pair_keys = nn.Dense(cfg.key)(jnp.concatenate([sub[p_snd], sub[p_rcv], pair_feat], -1))
        return Root(latent, _target_keys(_pad_rows(nn.Dense(cfg.key)(hosts), G.N_HOST), _pad_rows(pair_keys, G.N_PAIRS)))


class FlatMLP(nn.Module):
    """MLP over the flat vector; each action has a learnt key (a linear policy head)."""

    cfg: NetworkConfig

    @nn.compact
    def __call__(self, flat) -> Root:
        latent = MLP((self.cfg.hidden, self.cfg.hidden, self.cfg.latent))(flat.astype(jnp.float32))
        keys = self.param("action_keys", nn.initializers.normal(0.1), (N_ACTIONS, self.cfg.key))
        return Root(latent, keys)


# ---------------------------------------------------------------------------------------------
# Dynamics and prediction
# ---------------------------------------------------------------------------------------------
class ActionEmbedding(nn.Module):
    """Fixed-size action embedding: verb embedding + projection of the target's key."""

    size: int

    @nn.compact
    def __call__(self, keys, action):
        _check_key_rows(keys)
        verb = nn.Embed(C.N_BLUE_VERBS, self.size)(_ACTION_VERB[action])
        row = action if keys.shape[0] == N_ACTIONS else jnp.asarray(ACTION_TARGET)[action]
        return verb + nn.Dense(self.size, use_bias=False)(keys[row])


def _orthonormal_columns(a):
    """Gram-Schmidt (each column twice, "twice is enough") of the columns of ``a`` [m, n], m >= n.

    Equals ``Q * sign(diag(R))`` of ``jnp.linalg.qr(a)`` (the QR factor with positive diagonal is
    unique) up to float rounding, with plain XLA ops instead of LAPACK's geqrf.
    """
    n = a.shape[1]

    def column(j, q):
        v = jax.lax.dynamic_index_in_dim(a, j, axis=1, keepdims=False)
        for _ in range(2):  # columns not yet filled are zero and drop out of the projection
            v = v - q @ (q.T @ v)
        return jax.lax.dynamic_update_index_in_dim(q, v / jnp.linalg.norm(v), j, axis=1)

    return jax.lax.fori_loop(0, n, column, jnp.zeros_like(a))


def orthogonal_init(scale: float = 1.0):
    """``jax.nn.initializers.orthogonal(scale)`` (2-D kernels: same draw, same matrix up to rounding)
    without LAPACK's QR.

    Why: in jaxlib 0.10's CPU runtime, LAPACK QR kernels split their work over the intra-op thread
    pool and wait for it from inside that pool; on a 2-core machine two QRs running at once (a GRU
    has three recurrent kernels) occupy both pool threads and wait for each other forever. The test
    suite hung there in CI (all pool threads inside ``lapack_sgeqrf_ffi``, ``ParallelBatchMap``).
    """

    def init(key, shape, dtype=jnp.float32):
        if len(shape) != 2:
            raise ValueError(f"orthogonal_init is for 2-D kernels, got shape {shape}")
        n_rows, n_cols = shape
        a = jax.random.normal(key, (n_cols, n_rows) if n_rows < n_cols else (n_rows, n_cols), dtype)
        q = _orthonormal_columns(a)
        return scale * (q.T if n_rows < n_cols else q)

    return init


class Dynamics(nn.Module):
    cfg: NetworkConfig

    @nn.compact
    def __call__(self, latent, keys, action):
        a = ActionEmbedding(self.cfg.key)(keys, action)
        nxt, _ = nn.GRUCell(self.cfg.latent, recurrent_kernel_init=orthogonal_init())(latent, a)
        reward = MLP((self.cfg.head_hidden, 1))(jnp.concatenate([latent, a], -1))[0]
        return nxt, reward


class Prediction(nn.Module):
    """Policy logits scored per action target (bilinear in latent and key) and a value.

    ``logits[a] = <q[verb(a)], key(a)> / sqrt(K) + b[verb(a)]`` with ``q, b`` linear in the latent.
    Computed block by block of the action layout, one small matrix product per block (no
    per-action gather of ``q``): with target-layout keys every host verb scores the same 48 host
    keys and every pair verb the same 24 pair keys; per-action keys are read block by block.
    """

    cfg: NetworkConfig

    @nn.compact
    def __call__(self, latent, keys):
        _check_key_rows(keys)
        K = keys.shape[-1]
        query = nn.Dense(C.N_BLUE_VERBS * K)(latent).reshape(C.N_BLUE_VERBS, K) / jnp.sqrt(K)
        bias = nn.Dense(C.N_BLUE_VERBS)(latent)
        q_host, q_pair = query[np.array(G.HOST_VERBS)], query[np.array(G.PAIR_VERBS)]
        if keys.shape[0] == N_TARGETS:
            host = jnp.einsum("hk,vk->vh", keys[:G.N_HOST], q_host)  # [host verbs, hosts]
            pair = jnp.einsum("pk,vk->vp", keys[G.N_HOST:G.N_HOST + G.N_PAIRS], q_pair)
            tail_keys = keys[G.N_HOST + G.N_PAIRS:]
        else:
            host = jnp.einsum("vhk,vk->vh", keys[:_HOST_END].reshape(_N_HV, G.N_HOST, K), q_host)
            pair = jnp.einsum("vpk,vk->vp", keys[_HOST_END:_PAIR_END].reshape(_N_PV, G.N_PAIRS, K), q_pair)
            tail_keys = keys[_PAIR_END:]
        tail = (tail_keys * query[np.array(_TAIL_VERBS)]).sum(-1)
        host = host + bias[np.array(G.HOST_VERBS)][:, None]
        pair = pair + bias[np.array(G.PAIR_VERBS)][:, None]
        logits = jnp.concatenate([host.reshape(-1), pair.reshape(-1), tail + bias[np.array(_TAIL_VERBS)]])
        value = MLP((self.cfg.head_hidden, 1))(latent)[0]
        return logits, value


class ACDZeroNet(nn.Module):
    """Container so one parameter pytree holds h, g, R and f."""

    cfg: NetworkConfig

    def setup(self):
        rep = {"gnn": HierarchicalGNN, "gcn": PlainGCN, "mlp": FlatMLP}[self.cfg.representation]
        self.representation = rep(self.cfg)
        self.dynamics_net = Dynamics(self.cfg)
        self.prediction = Prediction(self.cfg)
        if self.cfg.host_head:
            self.host_logit = nn.Dense(1)
        if self.cfg.host_head_latent:
            self.host_query = nn.Dense(self.cfg.key)
        if self.cfg.truth_critic:
            self.truth_critic = MLP((self.cfg.head_hidden, self.cfg.head_hidden, 1))

    def __call__(self, obs):  # used for init: touches every submodule
        root = self.representation(obs)
        logits, value = self.prediction(root.latent, root.keys)
        nxt, reward = self.dynamics_net(root.latent, root.keys, jnp.int32(0))
        if self.cfg.host_head:
            self.host_heads(root.keys, root.latent)
        if self.cfg.truth_critic:
            self.truth_value(root.latent, jnp.zeros(N_TRUTH_FEATURES))
        return logits, value, nxt, reward

    def truth_value(self, latent, truth):
        return self.truth_critic(jnp.concatenate([latent, truth]))[0]

    def host_heads(self, keys, latent):
        _check_key_rows(keys)
        if keys.shape[0] != N_TARGETS:
            raise ValueError("the host head reads target-layout keys (one per host node)")
        hosts = keys[:G.N_HOST]
        logits = self.host_logit(hosts)[:, 0]
        if self.cfg.host_head_latent:
            logits = logits + hosts @ self.host_query(latent) / jnp.sqrt(hosts.shape[-1])
        return logits

    def represent(self, obs):
        return self.representation(obs)

    def predict(self, latent, keys):
        return self.prediction(latent, keys)

    def dynamics(self, latent, keys, action):
        return self.dynamics_net(latent, keys, action)


def example_observation_spec(kind: str):
    """Shapes and dtypes (``jax.ShapeDtypeStruct``) of one agent's observation of the given kind.

    The environment is traced (``jax.eval_shape``), not run.
    """
    from acdzero_jax.envs.cc4 import CC4Env
    from acdzero_jax.envs.cc4.obs_flat import flat_observation

    def build():
        _, ts = CC4Env().reset(jax.random.key(0))
        if kind == "flat":
            return flat_observation(ts.observation)[0]
        return jax.tree.map(lambda x: x[0], G.graph_observation(ts.observation))

    return jax.eval_shape(build)


def make_networks(cfg: NetworkConfig) -> AgentNetworks:
    """The default ACDZero networks for a config (any representation)."""
    net = ACDZeroNet(cfg)
    kind = "flat" if cfg.representation == "mlp" else "graph"
    spec = example_observation_spec(kind)

    @jax.jit  # one compile instead of op-by-op initialisation (~10x faster outside jit)
    def init(key):
        # zeros made inside the trace rather than closed-over arrays, which XLA would receive as
        # literal constants (free to constant-fold the forward pass over them at compile time)
        example = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), spec)
        return net.init(key, example)

    return AgentNetworks(
        observation=kind,
        init=init,
        represent=lambda p, obs: net.apply(p, obs, method=ACDZeroNet.represent),
        predict=lambda p, latent, keys: net.apply(p, latent, keys, method=ACDZeroNet.predict),
        dynamics=lambda p, latent, keys, a: net.apply(p, latent, keys, a, method=ACDZeroNet.dynamics),
        config=cfg,
        compact_graphs=kind == "graph" and cfg.compact_graphs,
        obs_version=cfg.obs_version,
        host_head=(lambda p, keys, latent: net.apply(p, keys, latent, method=ACDZeroNet.host_heads))
        if cfg.host_head else None,
        truth_value=(lambda p, latent, truth: net.apply(p, latent, truth, method=ACDZeroNet.truth_value))
        if cfg.truth_critic else None,
    )


def agent_observations(obs, kind: str, version: int = G.OBS_VERSION):
    """Per-agent observations ``[5, ...]`` of the requested kind from a BlueObservation (graphs in
    observation ``version``)."""
    from acdzero_jax.envs.cc4.obs_flat import flat_observation

    if kind == "flat":
        return flat_observation(obs).astype(jnp.float32)
    if kind == "graph":
        return G.graph_observation(obs, version)
    raise ValueError(f"unknown observation kind {kind!r} (expected 'graph' or 'flat')")


assert FLAT_SIZE == 210
