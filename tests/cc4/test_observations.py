"""Blue observations: flat layout (spec §8.2), graph schema, graph-edit actions, no red leaks."""
import collections

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from acdzero_jax.envs.cc4 import actions as A, constants as C
from acdzero_jax.envs.cc4 import obs_graph as G
from acdzero_jax.envs.cc4.obs_flat import FLAT_SIZE, FLAT_SIZES, flat_observation

from .helpers import ENV, RESET, add_session, slot_of

FLAT = jax.jit(flat_observation)
GRAPH = jax.jit(G.graph_observation)


def _obs(seed=0):
    state, ts = RESET(jax.random.key(seed))
    return state, ts.observation


def test_shapes_fixed_across_topologies_one_trace():
    @jax.jit
    @chex.assert_max_traces(n=1)
    def build(obs):
        return flat_observation(obs), G.graph_observation(obs), G.graph_action_mask(obs)

    shapes = None
    for seed in range(8):
        _, obs = _obs(seed)
        out = build(obs)
        s = jax.tree.map(lambda x: (x.shape, x.dtype), out)
        shapes = shapes or s
        assert s == shapes
    flat, graph, mask = out
    chex.assert_shape(flat, (5, FLAT_SIZE))
    chex.assert_shape(graph.nodes["x"], (5, G.N_NODES, G.N_FEATURES))
    chex.assert_shape(graph.edges["x"], (5, G.N_EDGES, G.N_EDGE_FEATURES))
    chex.assert_shape(graph.globals, (5, 1, G.N_GLOBALS))
    chex.assert_shape(mask, (5, G.N_GRAPH_ACTIONS))
    chex.clear_trace_counter()


def test_flat_layout_on_a_constructed_observation():
    state, obs = _obs(1)
    rza_s0, rza_u3 = slot_of(C.RZA, "server", 0), slot_of(C.RZA, "user", 3)
    off_s1 = slot_of(C.OFF, "server", 1)
    blocks = jnp.zeros((9, 9), bool).at[C.CN, C.RZA].set(True).at[C.INET, C.OFF].set(True)
    msgs = jnp.zeros((5, 8), bool).at[1, 0].set(True).at[4, 7].set(True).at[0, 3].set(True)
    obs = obs.replace(phase=jnp.int32(1), blocks=blocks, messages=msgs,
                      proc_event=obs.proc_event.at[rza_s0].set(True).at[off_s1].set(True),
                      net_event=obs.net_event.at[rza_u3].set(True))
    f = np.asarray(FLAT(obs))
    assert f.dtype == np.int32 and FLAT_SIZES.tolist() == [92, 92, 92, 92, 210]
    a0 = f[0]
    assert a0[0] == 1  # phase
    block = a0[1:60]
    assert block[:9].tolist() == [int(s == C.RZA) for s in range(9)]
    assert block[9:18].tolist() == [int(s == C.CN) for s in range(9)]  # blocked from CN
    assert "".join(map(str, block[18:27])) == "011011011"  # RZA's phase-1 policy row
    assert block[27:43].tolist() == [1] + [0] * 15  # process event on server_host_0
    assert block[43:59].tolist() == [0] * 9 + [1] + [0] * 6  # network event on user_host_3
    # messages from agents 1, 2, 3, 4 in order
    assert a0[60:68].tolist() == [1, 0, 0, 0, 0, 0, 0, 0]
    assert a0[84:92].tolist() == [0] * 7 + [1] and (a0[92:] == 0).all()
    a4 = f[4]
    assert a4[1:10].tolist() == [int(s == C.ADM) for s in range(9)]  # ADM, OFF, PAZ blocks
    off = a4[60:119]
    assert off[9:18].tolist() == [int(s == C.INET) for s in range(9)]
    assert off[27:43].tolist() == [0, 1] + [0] * 14
    assert a4[178:186].tolist() == [0, 0, 0, 1, 0, 0, 0, 0]  # message of agent 0 first
    # reset observation: phase 0, one-hot, no blocks, phase-0 policy, no events, no messages
    _, obs0 = _obs(2)
    f0 = np.asarray(FLAT(obs0))
    assert f0[0, 0] == 0 and f0[0, 10:19].sum() == 0 and "".join(map(str, f0[0, 19:28])) == "000001010"
    assert f0[0, 28:92].sum() == 0


def test_graph_action_mapping_round_trips():
    for agent in range(5):
        for g in range(G.N_GRAPH_ACTIONS):
            flat = G.GRAPH_TO_FLAT[agent, g]
            if flat >= 0:
                assert G.FLAT_TO_GRAPH[agent, flat] == g
        for flat in range(A.N_ACTIONS[agent]):
            g = G.FLAT_TO_GRAPH[agent, flat]
            assert g >= 0 and G.GRAPH_TO_FLAT[agent, g] == flat
            verb, host, to, frm = A.decode(agent, flat)
            assert C.BLUE_VERB_NAMES[G.GRAPH_ACTION_VERB[g]] == verb
            if host >= 0:
                assert G.AGENT_SLOTS[agent, G.GRAPH_ACTION_HOST[g]] == host
            if to >= 0:
                assert tuple(G.AGENT_PAIRS[agent, G.GRAPH_ACTION_PAIR[g]]) == (to, frm)
    a = jnp.array([G.SLEEP_ACTION, G.MONITOR_ACTION, 0, 192, 100])
    np.testing.assert_array_equal(G.graph_to_flat(a), [49, 16, 0, 58, 101])  # agent 4: Restore of host 4
    np.testing.assert_array_equal(G.flat_to_graph(G.graph_to_flat(a)), a)


def test_masks_are_exactly_the_absent_slots_and_padding():
    state, obs = _obs(3)
    gm = np.asarray(G.graph_action_mask(obs))
    exists = np.asarray(state.topo.host_exists)
    for agent in range(5):
        for g in range(G.N_GRAPH_ACTIONS):
            h, p = G.GRAPH_ACTION_HOST[g], G.GRAPH_ACTION_PAIR[g]
            if h >= 0:
                slot = G.AGENT_SLOTS[agent, h]
                want = slot >= 0 and exists[slot]
            elif p >= 0:
                want = bool(G.PAIR_VALID[agent, p])
            else:
                want = True
            assert gm[agent, g] == want
        flat_mask = np.asarray(obs.action_mask[agent])
        assert flat_mask[A.N_ACTIONS[agent]:].sum() == 0
        host = A.ACTION_HOST[agent]
        np.testing.assert_array_equal(flat_mask[:A.N_ACTIONS[agent]],
                                      np.where(host >= 0, exists[np.maximum(host, 0)], True)[:A.N_ACTIONS[agent]])


def test_no_red_leak():
    state, _ = _obs(4)
    leaky, _ = add_session(state, 1, slot_of(C.RZA, "server", 0), abstract=True)
    leaky, _ = add_session(leaky, 5, slot_of(C.PAZ, "user", 0), root=True)
    leaky = leaky.replace(red=leaky.red.replace(
        host_state=leaky.red.host_state.at[1, 3].set(C.H_R), known_ids=leaky.red.known_ids.at[2, 5].set(True)))
    for f in (lambda s: FLAT(ENV.observe(s)), lambda s: GRAPH(ENV.observe(s))):
        jax.tree.map(np.testing.assert_array_equal, f(state), f(leaky))


def test_what_blue_cannot_see_never_changes_an_observation():
    """Spec §8.3b: services (the initial layout, reliabilities, OTService stopped), red's sessions
    and privileges, process IDs (of red's and the decoys' processes, and the suspicious-PID lists,
    which only Remove reads) and which contractor-network hosts exist are invisible; states
    differing only there observe identically (the whole BlueObservation, and both builders' outputs)."""
    state, _ = _obs(3)
    rng = np.random.default_rng(0)
    real = slice(0, C.SVC_D_APACHE)  # the real services; decoy columns are blue's own knowledge
    svc = np.asarray(state.hosts.svc).copy()
    base = np.asarray(state.topo.base_services).copy()
    flip = rng.random(base[:, real].shape) < 0.5
    base[:, real] ^= flip
    svc[:, real] = np.where(base[:, real], rng.integers(0, 101, svc[:, real].shape), -1)
    svc[np.nonzero(C.HOST_IS_OT)[0], C.SVC_OT] = -1  # every OTService stopped
    exists = np.asarray(state.topo.host_exists).copy()
    cn = np.nonzero((C.HOST_SUBNET == C.CN) & (C.HOST_K >= 0))[0]
    exists[cn] ^= True
    other = state.replace(topo=state.topo.replace(base_services=jnp.asarray(base), host_exists=jnp.asarray(exists)),
                          hosts=state.hosts.replace(svc=jnp.asarray(svc, state.hosts.svc.dtype)))
    other, _ = add_session(other, 1, slot_of(C.RZA, "server", 2), root=True)
    other, _ = add_session(other, 2, slot_of(C.OZA, "user", 1), root=False, detected=True, pid=17)
    words = jnp.asarray(rng.integers(0, 2 ** 32, other.hosts.sus_pids.shape, dtype=np.uint64).astype(np.uint32))
    other = other.replace(hosts=other.hosts.replace(sus_pids=words, decoy_svc_pid=other.hosts.decoy_svc_pid + 5))
    assert not np.array_equal(np.asarray(other.hosts.svc), np.asarray(state.hosts.svc))
    for f in (ENV.observe, lambda s: FLAT(ENV.observe(s)), lambda s: GRAPH(ENV.observe(s))):
        jax.tree.map(np.testing.assert_array_equal, f(state), f(other))


def _permute_hosts(obs, perm):
    """Apply a permutation of global host slots to every per-host field of an observation."""
    p = jnp.asarray(perm)
    per_host = ["proc_event", "net_event", "host_exists", "decoys", "found_cmd", "found_esc",
                "analysed", "last_proc", "last_net"]
    obs = obs.replace(**{k: getattr(obs, k)[p] for k in per_host})
    # the action mask and running actions move with the hosts they name
    inv = np.argsort(perm)
    mask = np.asarray(obs.action_mask).copy()
    new_mask = mask.copy()
    for agent in range(5):
        for idx in range(A.N_ACTIONS[agent]):
            h = A.ACTION_HOST[agent, idx]
            if h >= 0:
                new_mask[agent, A.action_index(agent, A.ACTION_VERB[agent, idx], slot=int(inv[h]))] = mask[agent, idx]
    return obs.replace(action_mask=jnp.asarray(new_mask))


def _multiset(graph, agent):
    x = np.asarray(graph.nodes["x"][agent])
    m = np.asarray(graph.nodes["mask"][agent])
    nodes = collections.Counter(tuple(np.round(r, 5)) for r, k in zip(x, m) if k)
    ex, em = np.asarray(graph.edges["x"][agent]), np.asarray(graph.edges["mask"][agent])
    s, r = np.asarray(graph.senders[agent]), np.asarray(graph.receivers[agent])
    edges = collections.Counter((tuple(np.round(x[a], 5)), tuple(np.round(x[b], 5)), tuple(e))
                                for a, b, e, k in zip(s, r, ex, em) if k)
    return nodes, edges


@settings(max_examples=15, deadline=None)
@given(subnet=st.sampled_from([C.RZA, C.OZB, C.PAZ, C.ADM]), seed=st.integers(0, 50),
       servers=st.permutations(range(6)), users=st.permutations(range(10)))
def test_permuting_hosts_within_a_subnet_permutes_nodes_consistently(subnet, seed, servers, users):
    state, obs = _obs(seed % 5)
    # some dynamic content on the subnet's hosts
    rng = np.random.default_rng(seed)
    base = int(C.SERVER0_SLOT[subnet])
    hot = base + rng.choice(16, 4, replace=False)
    obs = obs.replace(proc_event=obs.proc_event.at[hot[0]].set(True), net_event=obs.net_event.at[hot[1]].set(True),
                      decoys=obs.decoys.at[hot[2], 3].set(True), found_cmd=obs.found_cmd.at[hot[3]].set(True),
                      last_net=obs.last_net.at[hot[1]].set(0), t=jnp.int32(3))
    perm = np.arange(C.N_HOSTS)
    perm[base:base + 6] = base + np.asarray(servers)
    perm[base + 6:base + 16] = base + 6 + np.asarray(users)
    g1, g2 = GRAPH(obs), GRAPH(_permute_hosts(obs, perm))
    agent = int(C.SUBNET_BLUE[subnet])
    assert _multiset(g1, agent) == _multiset(g2, agent)
    # host node features move with the host: node of slot perm[s] in g2 == node of slot s in g1
    slots = list(G.AGENT_SLOTS[agent])
    x1, x2 = np.asarray(g1.nodes["x"][agent]), np.asarray(g2.nodes["x"][agent])
    for h, slot in enumerate(slots):
        if slot < 0:
            continue
        src = int(perm[slot])  # g2's slot `slot` holds g1's slot perm[slot]
        np.testing.assert_array_equal(x2[h], x1[slots.index(src)])


def test_onehot_view_and_kinds():
    _, obs = _obs(5)
    g = GRAPH(obs)
    x = np.asarray(G.onehot_node_features(g))
    mask = np.asarray(g.nodes["mask"])
    assert x.shape == (5, G.N_NODES, 4 + G.N_KINDS + G.N_FEATURES)
    # every existing node: one type bit, one kind bit; padding nodes: all zero
    assert (x[mask][:, :4].sum(1) == 1).all() and (x[mask][:, 4:4 + G.N_KINDS].sum(1) == 1).all()
    assert (x[~mask] == 0).all()
    kinds = np.asarray(g.nodes["kind"])
    assert (kinds[:, G.SUBNET0:G.PORT0] == np.arange(9)).all()
    host_kind = kinds[:, :G.N_HOST][mask[:, :G.N_HOST]]
    assert set(np.unique(host_kind)) <= {0, 1}  # server / user, from the hostname
    servers = C.HOST_IS_SERVER[np.maximum(G.AGENT_SLOTS, 0)]
    np.testing.assert_array_equal(kinds[:, :G.N_HOST][mask[:, :G.N_HOST]], np.where(servers, 0, 1)[mask[:, :G.N_HOST]])


def test_graph_version_3_adds_the_analyse_recency_and_version_2_is_still_built():
    from acdzero_jax.envs.cc4 import CC4Env

    _, ts = CC4Env().reset(jax.random.key(0))
    obs = ts.observation
    slots = G.AGENT_SLOTS[2]
    h = int(slots[np.asarray(obs.host_exists)[np.maximum(slots, 0)] & (slots >= 0)][4])
    node = int(np.where(slots == h)[0][0])
    o = obs.replace(t=jnp.int32(101), last_analysed=obs.last_analysed.at[h].set(50), analysed=obs.analysed.at[h].set(True))
    v3, v2 = G.agent_graph(o, 2, version=3), G.agent_graph(o, 2, version=2)
    np.testing.assert_allclose(float(v3.nodes["x"][node, 9]), 1.0 - 50.0 / G.ANALYSE_AGE, rtol=1e-6)
    assert float(jnp.abs(v3.nodes["x"][:G.N_HOST, 9]).sum()) == pytest.approx(1.0 - 50.0 / G.ANALYSE_AGE)
    assert not np.asarray(v2.nodes["x"][:G.N_HOST, 9]).any()  # version 2: the tenth host feature is zero
    same = v3.nodes["x"].at[:G.N_HOST, 9].set(0.0)  # and nothing else differs
    np.testing.assert_array_equal(np.asarray(v2.nodes["x"]), np.asarray(same))
    for a, b in zip(jax.tree.leaves(v2._replace(nodes={**v2.nodes, "x": 0})),
                    jax.tree.leaves(v3._replace(nodes={**v3.nodes, "x": 0}))):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="version 7"):
        G.agent_graph(o, 2, version=7)


def test_graph_version_4_marks_a_found_cmd_file_removed_since_its_analyse():
    """Version 4: a cmd.sh File node's second feature is 1 once a Remove ran on the host after the
    Analyse that found the file (alert_triage's Remove rule), 0 before; version 3 never sets it."""
    from acdzero_jax.envs.cc4 import CC4Env

    _, ts = CC4Env().reset(jax.random.key(0))
    obs = ts.observation
    slots = G.AGENT_SLOTS[1]
    h = int(slots[np.asarray(obs.host_exists)[np.maximum(slots, 0)] & (slots >= 0)][3])
    found = obs.replace(t=jnp.int32(60), found_cmd=obs.found_cmd.at[h].set(True),
                        analysed=obs.analysed.at[h].set(True), last_analysed=obs.last_analysed.at[h].set(40))
    file_node = G.N_HOST + G.N_SUBNET + G.N_PORT + 2 * int(np.where(slots == h)[0][0])  # its cmd.sh node

    def feature(o, version):
        g = G.agent_graph(o, 1, version=version)
        assert bool(g.nodes["mask"][file_node]) and float(g.nodes["x"][file_node, 0]) == pytest.approx(0.9)
        return float(g.nodes["x"][file_node, 1])

    before = found.replace(last_removed=found.last_removed.at[h].set(30))  # a Remove before that Analyse
    after = found.replace(last_removed=found.last_removed.at[h].set(45))
    assert (feature(found, 4), feature(before, 4), feature(after, 4)) == (0.0, 0.0, 1.0)
    assert feature(after, 3) == 0.0
    g4, g3 = G.agent_graph(after, 1, version=4), G.agent_graph(after, 1, version=3)
    np.testing.assert_array_equal(np.asarray(g4.nodes["x"].at[file_node, 1].set(0.0)), np.asarray(g3.nodes["x"]))
