"""Search: masking at the root and inside the tree, noise and temperature by mode, both policies."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acdzero_jax.envs.cc4 import CC4Env
from acdzero_jax.envs.cc4 import obs_graph as G
from acdzero_jax.networks import NETWORK_PRESETS, make_networks
from acdzero_jax.search import SearchConfig, actor_policy, make_search

NETS = make_networks(NETWORK_PRESETS["smoke"])
PARAMS = NETS.init(jax.random.key(0))
B = 12
_, TS = jax.vmap(CC4Env().reset)(jax.random.split(jax.random.key(1), B))
OBS = jax.vmap(lambda o: G.agent_graph(o, 4))(TS.observation)
MASK = jax.vmap(G.graph_action_mask)(TS.observation)[:, 4]
# also mask a random half of the valid actions, so masks differ across the batch
MASK = MASK & (jax.random.uniform(jax.random.key(2), MASK.shape) < 0.5)
MASK = MASK.at[:, G.SLEEP_ACTION].set(True)

_SEARCH = {}


def run(policy, train, key, **kw):
    k = (policy, train, tuple(sorted(kw.items())))
    if k not in _SEARCH:
        s = make_search(NETS, SearchConfig(policy=policy, **kw))
        _SEARCH[k] = jax.jit(lambda p, o, m, key: s(p, o, m, key, train))
    return _SEARCH[k](PARAMS, OBS, MASK, key)


@pytest.mark.parametrize("policy", ["muzero", "gumbel"])
@pytest.mark.parametrize("train", [True, False])
def test_masked_actions_never_chosen_or_visited(policy, train):
    for i in range(3):
        out = run(policy, train, jax.random.key(10 + i))
        mask = np.asarray(MASK)
        assert mask[np.arange(B), np.asarray(out.action)].all()
        assert (np.asarray(out.action_weights)[~mask] == 0).all()
        np.testing.assert_allclose(np.asarray(out.action_weights).sum(1), 1.0, rtol=1e-5)
        # inside the tree: children of every node are only valid actions (mctx masks the root only;
        # our recurrent_fn masks the priors of the interior nodes)
        visits = np.asarray(out.tree.children_visits)  # [B, nodes, A]
        assert (visits * ~mask[:, None, :]).sum() == 0
        assert int(np.asarray(out.tree.node_visits)[:, 0].min()) >= 1


def test_dirichlet_noise_only_when_training():
    e1, e2 = run("muzero", False, jax.random.key(1)), run("muzero", False, jax.random.key(2))
    np.testing.assert_allclose(np.asarray(e1.action_weights), np.asarray(e2.action_weights), atol=1e-6)
    t1, t2 = run("muzero", True, jax.random.key(1)), run("muzero", True, jax.random.key(2))
    assert not np.allclose(np.asarray(t1.action_weights), np.asarray(t2.action_weights))
    # without Dirichlet noise the training-mode visit counts are deterministic too
    n1, n2 = (run("muzero", True, jax.random.key(k), dirichlet_fraction=0.0) for k in (1, 2))
    np.testing.assert_allclose(np.asarray(n1.action_weights), np.asarray(n2.action_weights), atol=1e-6)


def test_evaluation_temperature_is_nearly_greedy():
    greedy = 0
    for i in range(10):
        out = run("muzero", False, jax.random.key(100 + i))
        w = np.asarray(out.action_weights)
        chosen = w[np.arange(B), np.asarray(out.action)]
        greedy += (chosen == w.max(1)).sum()  # ties between equally visited actions count as greedy
    assert greedy / (10 * B) > 0.9  # temperature 0.1: p ~ visits ** 10
    assert SearchConfig().eval_temperature == 0.1 and SearchConfig().train_temperature == 1.0


def test_paper_defaults():
    c = SearchConfig()
    assert (c.policy, c.num_simulations, c.dirichlet_alpha, c.dirichlet_fraction, c.pb_c_init, c.pb_c_base) == \
        ("muzero", 16, 0.3, 0.25, 1.25, 19652.0)
    with pytest.raises(ValueError):
        SearchConfig(policy="alphazero")


def test_actor_policy_respects_the_mask():
    act = jax.jit(lambda p, o, m, k: actor_policy(NETS)(p, o, m, k, greedy=False))
    for i in range(5):
        a, logits, value = act(PARAMS, OBS, MASK, jax.random.key(i))
        assert np.asarray(MASK)[np.arange(B), np.asarray(a)].all()


@pytest.mark.slow  # compiles two 5-agent searches (~1 min on 2 cores)
def test_search_capacity_searches_deciding_environments_first():
    from acdzero_jax.agent import ACDZeroAgents

    params5 = jax.vmap(NETS.init)(jax.random.split(jax.random.key(0), 5))
    obs = TS.observation
    busy = jax.random.uniform(jax.random.key(7), obs.busy.shape) < 0.6  # [B, 5]
    obs = obs.replace(busy=busy)
    full = ACDZeroAgents(NETS, SearchConfig(policy="gumbel"))
    part = ACDZeroAgents(NETS, SearchConfig(policy="gumbel"), search_capacity=0.5)
    views, valid, decision = full.views(obs)
    pa = lambda x: jnp.swapaxes(x, 0, 1)  # noqa: E731
    keys = jax.random.split(jax.random.key(3), 5)
    a = jax.jit(lambda p: full._search(p, jax.tree.map(pa, views), pa(valid), pa(decision), keys, True))(params5)
    b = jax.jit(lambda p: part._search(p, jax.tree.map(pa, views), pa(valid), pa(decision), keys, True))(params5)
    assert bool(a.searched.all())
    searched = np.asarray(b.searched)
    dec = np.asarray(pa(decision))
    assert not (searched & ~dec).any()  # only decisions are searched ...
    # ... as many as fit: min(deciding, capacity) per agent, the others wait a step
    np.testing.assert_array_equal(searched.sum(1), np.minimum(dec.sum(1), B // 2))
    s = searched
    np.testing.assert_allclose(np.asarray(b.prior_logits)[s], np.asarray(a.prior_logits)[s], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(b.prior_value)[s], np.asarray(a.prior_value)[s], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(b.action_weights).sum(-1), 1.0, rtol=1e-5)
    w = np.asarray(b.action_weights)
    assert not (w[~np.asarray(pa(valid))] > 0).any()  # masked actions get no weight, searched or not
    # through decide(): deferred agents submit Sleep and are no decision points
    d = jax.jit(lambda p, k: part.decide(p, obs, k, search=True, train=True))(params5, jax.random.key(4))
    idle = ~np.asarray(obs.busy)
    np.testing.assert_array_equal(np.asarray(d.decision) | np.asarray(d.deferred), idle)
    # search_overflow="full": where every agent's decisions fit, exactly the capacity search; where
    # some agent has more, the search of every environment (no decision waits)
    for capacity in (1.0 / B, (dec.sum(1).max() + 0.5) / B):  # some agent overflows / all fit
        exact = ACDZeroAgents(NETS, SearchConfig(policy="gumbel"), search_capacity=capacity, search_overflow="full")
        c = jax.jit(lambda p: exact._search(p, jax.tree.map(pa, views), pa(valid), pa(decision), keys, True))(params5)
        fits = dec.sum(1).max() <= exact.search_batch(B)
        ref = dataclasses.replace(part, search_capacity=capacity) if fits else full
        r = jax.jit(lambda p: ref._search(p, jax.tree.map(pa, views), pa(valid), pa(decision), keys, True))(params5)
        jax.tree.map(lambda x, y: np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6), c, r)
        assert (np.asarray(c.searched) | ~dec).all()  # every decision searched
    assert not (np.asarray(d.decision) & np.asarray(d.deferred)).any()
    assert (np.asarray(d.action)[np.asarray(d.deferred)] == G.SLEEP_ACTION).all()
    np.testing.assert_array_equal(np.asarray(d.decision).sum(0), np.minimum(idle.sum(0), B // 2))


@pytest.mark.parametrize("train", [True, False])
def test_candidate_search_equals_full_gumbel_search(train):
    """With num_simulations <= max_num_considered_actions < num_candidates, restricting the tree to
    the candidates gives mctx.gumbel_muzero_policy's action and policy (candidate_gumbel_policy)."""
    base = dict(num_simulations=8, max_num_considered_actions=8, gumbel_value_scale=0.05)
    for i in range(3):
        key = jax.random.key(40 + i)
        full = run("gumbel", train, key, **base)
        cand = run("gumbel", train, key, num_candidates=12, **base)
        np.testing.assert_array_equal(np.asarray(cand.action), np.asarray(full.action))
        np.testing.assert_allclose(np.asarray(cand.action_weights), np.asarray(full.action_weights), atol=1e-6)
        np.testing.assert_allclose(np.asarray(cand.root_value), np.asarray(full.root_value), rtol=1e-5, atol=1e-6)
        assert np.asarray(cand.tree.children_visits).shape[-1] == 12


def test_candidate_search_with_deeper_trees_stays_valid():
    # more simulations than considered actions: trajectories below the root use candidates only
    out = run("gumbel", True, jax.random.key(5), num_simulations=24, max_num_considered_actions=4, num_candidates=8)
    mask = np.asarray(MASK)
    assert mask[np.arange(B), np.asarray(out.action)].all()
    assert (np.asarray(out.action_weights)[~mask] == 0).all()
    np.testing.assert_allclose(np.asarray(out.action_weights).sum(1), 1.0, rtol=1e-5)
    assert int(np.asarray(out.tree.node_visits)[:, 0].min()) == 25


def test_candidate_config_is_checked():
    with pytest.raises(ValueError, match="gumbel"):
        SearchConfig(policy="muzero", num_candidates=32)
    with pytest.raises(ValueError, match="exceed"):
        SearchConfig(policy="gumbel", num_candidates=16, max_num_considered_actions=16)
