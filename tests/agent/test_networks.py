"""Networks: shapes, swappable representations, permutation invariance of the GNN."""
import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from acdzero_jax.envs.cc4 import CC4Env, constants as C
from acdzero_jax.envs.cc4 import obs_graph as G
from acdzero_jax.agent.networks import (ACTION_TARGET, N_ACTIONS, N_TARGETS, NETWORK_PRESETS, NetworkConfig, action_keys,
                                  agent_observations, make_networks, typed_inputs)

from ..cc4.test_observations import _permute_hosts

_, TS = CC4Env().reset(jax.random.key(0))
OBS = TS.observation


@pytest.mark.parametrize("rep", ["gnn", "gcn", "mlp"])
def test_shapes_and_finite_outputs(rep):
    nets = make_networks(dataclasses.replace(NETWORK_PRESETS["smoke"], representation=rep))
    params = nets.init(jax.random.key(1))
    views = agent_observations(OBS, nets.observation)
    view = jax.tree.map(lambda x: x[4], views)
    root = jax.jit(nets.represent)(params, view)
    chex.assert_shape(root.latent, (nets.config.latent,))
    chex.assert_shape(root.keys, (N_ACTIONS if rep == "mlp" else N_TARGETS, nets.config.key))
    logits, value = nets.predict(params, root.latent, root.keys)
    chex.assert_shape(logits, (G.N_GRAPH_ACTIONS,))
    nxt, reward = nets.dynamics(params, root.latent, root.keys, jnp.int32(5))
    chex.assert_shape(nxt, root.latent.shape)
    chex.assert_tree_all_finite((logits, value, nxt, reward))


def test_bad_config_is_rejected():
    with pytest.raises(ValueError, match="representation"):
        NetworkConfig(representation="transformer")


def test_typed_pooling_equals_segment_sum_over_the_edges():
    import jraph

    slot = int(C.SERVER0_SLOT[C.ADM]) + 2
    obs = OBS.replace(decoys=OBS.decoys.at[slot, 0].set(True).at[slot, 2].set(True).at[slot + 1, 3].set(True))
    g = jax.tree.map(lambda x: x[4], G.graph_observation(obs))
    assert g.nodes["mask"][G.PORT0:G.FILE0].sum() >= 2  # some decoy ports exist
    host_in, _ = typed_inputs(g)
    lo, hi = G.EDGE_RANGES["port->host"]
    feat = jnp.concatenate([g.nodes["mask"][:, None].astype(jnp.float32), g.nodes["x"][:, :4]], -1)
    onehot = jax.nn.one_hot(g.nodes["kind"], G.PORTS_PER_HOST)  # port index of each port node
    msg = (onehot[:, :, None] * feat[:, None, :]).reshape(G.N_NODES, -1)[g.senders[lo:hi]] * g.edges["mask"][lo:hi, None]
    pooled = jraph.segment_sum(msg, g.receivers[lo:hi], G.N_HOST)
    n_kind = G.KIND_SIZES[G.T_HOST]
    start = n_kind + G.N_FEATURES
    np.testing.assert_allclose(np.asarray(host_in[:, start:start + pooled.shape[1]]), np.asarray(pooled), atol=1e-6)


NETS = make_networks(NETWORK_PRESETS["smoke"])
PARAMS = NETS.init(jax.random.key(2))
_REPRESENT = jax.jit(lambda o, a: NETS.represent(PARAMS, G.agent_graph(o, a)))


@settings(max_examples=10, deadline=None)
@given(servers=st.permutations(range(6)), users=st.permutations(range(10)), seed=st.integers(0, 20))
def test_gnn_is_invariant_to_host_permutations(servers, users, seed):
    rng = np.random.default_rng(seed)
    obs = OBS.replace(proc_event=OBS.proc_event.at[int(C.SERVER0_SLOT[C.PAZ]) + rng.integers(16)].set(True),
                      decoys=OBS.decoys.at[int(C.SERVER0_SLOT[C.PAZ]) + rng.integers(16), 1].set(True))
    base = int(C.SERVER0_SLOT[C.PAZ])
    perm = np.arange(C.N_HOSTS)
    perm[base:base + 6] = base + np.asarray(servers)
    perm[base + 6:base + 16] = base + 6 + np.asarray(users)
    r1 = _REPRESENT(obs, 4)
    r2 = _REPRESENT(_permute_hosts(obs, perm), 4)
    np.testing.assert_allclose(np.asarray(r1.latent), np.asarray(r2.latent), rtol=1e-4, atol=1e-5)
    # the keys of host actions permute with the hosts (PAZ is agent 4's third block: nodes 32..47)
    slots = list(G.AGENT_SLOTS[4])
    k1, k2 = np.asarray(action_keys(r1.keys)), np.asarray(action_keys(r2.keys))
    for h, slot in enumerate(slots):
        if OBS.host_exists[slot] and C.HOST_SUBNET[slot] == C.PAZ:
            src = slots.index(int(perm[slot]))
            np.testing.assert_allclose(k2[G.GRAPH_ACTION_HOST == h][0], k1[G.GRAPH_ACTION_HOST == src][0], atol=1e-5)


@pytest.mark.parametrize("rep", ["gnn", "mlp"])
def test_prediction_equals_the_per_action_bilinear_score(rep):
    nets = make_networks(dataclasses.replace(NETWORK_PRESETS["smoke"], representation=rep))
    params = nets.init(jax.random.key(3))
    view = jax.tree.map(lambda x: x[2], agent_observations(OBS, nets.observation))
    root = nets.represent(params, view)
    logits, _ = nets.predict(params, root.latent, root.keys)
    p = params["params"]["prediction"]
    K = root.keys.shape[-1]
    query = (root.latent @ p["Dense_0"]["kernel"] + p["Dense_0"]["bias"]).reshape(C.N_BLUE_VERBS, K)
    bias = root.latent @ p["Dense_1"]["kernel"] + p["Dense_1"]["bias"]
    verb = G.GRAPH_ACTION_VERB
    expected = (query[verb] * action_keys(root.keys)).sum(-1) / np.sqrt(K) + bias[verb]
    np.testing.assert_allclose(np.asarray(logits), np.asarray(expected), rtol=1e-5, atol=1e-5)
    if rep == "gnn":  # one key per target: each host / pair action reads its target's row
        assert root.keys.shape[0] == N_TARGETS
        np.testing.assert_array_equal(G.GRAPH_ACTION_HOST[ACTION_TARGET < G.N_HOST],
                                      ACTION_TARGET[ACTION_TARGET < G.N_HOST])
        pair = (ACTION_TARGET >= G.N_HOST) & (ACTION_TARGET < G.N_HOST + G.N_PAIRS)
        np.testing.assert_array_equal(G.GRAPH_ACTION_PAIR[pair], ACTION_TARGET[pair] - G.N_HOST)
        np.testing.assert_array_equal(np.asarray(root.keys[G.N_HOST + G.N_PAIRS:]), 0.0)  # Monitor, Sleep


def test_dynamics_reads_the_key_of_the_action_target():
    """Target-layout keys and their per-action expansion give the same embedding and outputs."""
    nets = make_networks(NETWORK_PRESETS["smoke"])
    params = nets.init(jax.random.key(4))
    root = nets.represent(params, jax.tree.map(lambda x: x[4], agent_observations(OBS, "graph")))
    wide = action_keys(root.keys)
    chex.assert_shape(wide, (N_ACTIONS, root.keys.shape[1]))
    for a in (0, G.N_HOST + 3, 4 * G.N_HOST + 5, N_ACTIONS - 1):
        n1, r1 = nets.dynamics(params, root.latent, root.keys, jnp.int32(a))
        n2, r2 = nets.dynamics(params, root.latent, wide, jnp.int32(a))
        np.testing.assert_allclose(np.asarray(n1), np.asarray(n2), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(float(r1), float(r2), rtol=1e-6, atol=1e-6)
    l1, _ = nets.predict(params, root.latent, root.keys)
    l2, _ = nets.predict(params, root.latent, wide)
    np.testing.assert_allclose(np.asarray(l1), np.asarray(l2), rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="N_TARGETS"):
        nets.predict(params, root.latent, root.keys[:10])


@pytest.mark.parametrize("rep", ["gnn", "gcn"])
def test_compact_graphs_give_the_same_root_as_full_graphs(rep):
    """Agents 0..3 defend one subnet: dropping their padding slots changes no output that matters."""
    from acdzero_jax.envs.cc4.wrappers import VecCC4

    nets = make_networks(dataclasses.replace(NETWORK_PRESETS["smoke"], representation=rep, compact_graphs=True))
    assert nets.compact_graphs
    params = nets.init(jax.random.key(5))
    _, ts = VecCC4(CC4Env(), 3).reset(jax.random.key(9))
    obs = jax.tree.map(lambda x: x[1], ts.observation)
    obs = obs.replace(proc_event=obs.proc_event.at[3].set(True), net_event=obs.net_event.at[20].set(True))
    valid = G.graph_action_mask(obs)
    for agent in G.COMPACT_AGENTS:
        full = G.agent_graph(obs, agent)
        small = G.compact_graph(full)
        layout = G.layout_of(small)
        assert (layout.n_host, layout.n_pairs) == (16, 8) and small.nodes["mask"].shape == (layout.n_nodes,)
        # every existing node and unmasked edge survives
        assert int(small.nodes["mask"].sum()) == int(full.nodes["mask"].sum())
        assert int(small.edges["mask"].sum()) == int(full.edges["mask"].sum())
        r1, r2 = nets.represent(params, full), nets.represent(params, small)
        np.testing.assert_allclose(np.asarray(r2.latent), np.asarray(r1.latent), rtol=1e-5, atol=1e-6)
        l1, v1 = nets.predict(params, r1.latent, r1.keys)
        l2, v2 = nets.predict(params, r2.latent, r2.keys)
        ok = np.asarray(valid[agent])
        np.testing.assert_allclose(np.asarray(l2)[ok], np.asarray(l1)[ok], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(float(v2), float(v1), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="layout"):
        G.layout_of(jax.tree.map(lambda x: x[..., :100] if x.ndim else x, G.agent_graph(obs, 4)))


def test_map_agents_equals_a_plain_vmap():
    from acdzero_jax.agent.agents import map_agents

    nets = make_networks(dataclasses.replace(NETWORK_PRESETS["smoke"], compact_graphs=True))
    assert nets.compact_graphs and not NETS.compact_graphs  # the "smoke" preset runs full graphs only
    params = jax.vmap(nets.init)(jax.random.split(jax.random.key(6), 5))
    views = jax.tree.map(lambda x: x[:, None], G.graph_observation(OBS))  # [5, 1, ...]

    def value(p, v):
        root = jax.vmap(nets.represent, in_axes=(None, 0))(p, v)
        return jax.vmap(nets.predict, in_axes=(None, 0, 0))(p, root.latent, root.keys)[1]

    mapped = jax.jit(lambda p, v: map_agents(nets, value, p, v))(params, views)
    np.testing.assert_allclose(np.asarray(mapped), np.asarray(jax.jit(jax.vmap(value))(params, views)),
                               rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("shape", [(32, 32), (16, 48), (48, 16)])
def test_orthogonal_init_equals_jax_orthogonal_without_lapack(shape):
    from acdzero_jax.agent.networks import orthogonal_init

    key = jax.random.key(7)
    ours = jax.jit(orthogonal_init(2.0), static_argnums=1)(key, shape)
    np.testing.assert_allclose(np.asarray(ours), np.asarray(jax.nn.initializers.orthogonal(2.0)(key, shape)),
                               atol=1e-5)
    small = min(shape)
    gram = ours.T @ ours if shape[0] >= shape[1] else ours @ ours.T
    np.testing.assert_allclose(np.asarray(gram), 4.0 * np.eye(small), atol=1e-4)
    with pytest.raises(ValueError, match="2-D"):
        orthogonal_init()(key, (3, 3, 3))


@pytest.mark.parametrize("rep", ["gnn", "gcn", "mlp"])
def test_init_program_has_no_lapack_custom_calls(rep):
    # LAPACK kernels (e.g. the QR of an orthogonal init) can deadlock XLA:CPU's 2-thread pool
    nets = make_networks(dataclasses.replace(NETWORK_PRESETS["smoke"], representation=rep))
    assert "custom_call" not in jax.jit(nets.init).lower(jax.random.key(0)).as_text()


def test_a_version_4_network_reads_the_remove_bit_of_a_file_node_and_a_version_3_one_does_not():
    """Graph observation version 4's cmd.sh bit (a Remove since its Analyse) reaches the host inputs
    of networks made for version 4 only; version 3 networks keep their input layout."""
    slot = int(C.SERVER0_SLOT[C.ADM]) + 1
    found = OBS.replace(t=jnp.int32(60), found_cmd=OBS.found_cmd.at[slot].set(True),
                        analysed=OBS.analysed.at[slot].set(True), last_analysed=OBS.last_analysed.at[slot].set(40))
    removed = found.replace(last_removed=found.last_removed.at[slot].set(45))
    g_found, g_removed = (jax.tree.map(lambda x: x[4], G.graph_observation(o, 4)) for o in (found, removed))
    a, b = typed_inputs(g_found, True)[0], typed_inputs(g_removed, True)[0]
    assert float(jnp.abs(a - b).sum()) == 1.0  # exactly the one bit
    np.testing.assert_array_equal(np.asarray(typed_inputs(g_found)[0]), np.asarray(typed_inputs(g_removed)[0]))
    assert typed_inputs(g_found, True)[0].shape[1] == typed_inputs(g_found)[0].shape[1] + G.FILES_PER_HOST
