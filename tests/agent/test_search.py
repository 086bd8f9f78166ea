"""Search: masking at the root and inside the tree, noise and temperature by mode, both policies."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acdzero_jax.envs.cc4 import CC4Env
from acdzero_jax.envs.cc4 import obs_graph as G
from acdzero_jax.agent.networks import NETWORK_PRESETS, make_networks
from acdzero_jax.agent.search import SearchConfig, actor_policy, make_search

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
    """At temperature 0.1 the action is drawn with p ~ visits ** 10: the most visited action (ties
    count as greedy) is chosen as often as that law says, far more often than at temperature 1."""
    greedy, expect, var, expect_t1 = 0, 0.0, 0.0, 0.0
    for i in range(10):
        out = run("muzero", False, jax.random.key(100 + i))
        w = np.asarray(out.action_weights, np.float64)
        top = np.isclose(w, w.max(1, keepdims=True))
        chosen = w[np.arange(B), np.asarray(out.action)]
        greedy += (chosen == w.max(1)).sum()
        p10 = w ** 10 / (w ** 10).sum(1, keepdims=True)
        p_top = (p10 * top).sum(1)  # probability of a greedy choice at temperature 0.1
        expect, var, expect_t1 = expect + p_top.sum(), var + (p_top * (1 - p_top)).sum(), expect_t1 + (w * top).sum()
    n = 10 * B
    assert abs(greedy - expect) <= 4 * np.sqrt(var) + 1, (greedy, expect)
    assert expect / n > 0.75 and expect > expect_t1 + 4 * np.sqrt(var) + 1, (expect, expect_t1)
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
    from acdzero_jax.agent.agents import ACDZeroAgents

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


_TREE_FIELDS = ("node_visits", "raw_values", "node_values", "parents", "action_from_parent", "children_index",
                "children_prior_logits", "children_values", "children_visits", "children_rewards",
                "children_discounts", "embeddings", "root_invalid_actions")


def _tree_fields(tree):
    return {f: np.asarray(getattr(tree, f)) for f in _TREE_FIELDS}


@pytest.mark.parametrize("train", [True, False])
def test_batched_root_expansion_writes_mctx_tree(train):
    """When every simulation expands a new root child, the tree written from one batched evaluation
    of the root's children (root_children_tree) is the one mctx.search builds, field by field."""
    base = dict(num_simulations=8, max_num_considered_actions=8, num_candidates=12, gumbel_value_scale=0.05)
    for i in range(2):
        key = jax.random.key(60 + i)
        fast = run("gumbel", train, key, batched_root_expansion=True, **base)
        slow = run("gumbel", train, key, batched_root_expansion=False, **base)
        assert int(np.asarray(slow.tree.parents)[:, 1:].max()) == 0  # (the precondition: depth one)
        f, s = _tree_fields(fast.tree), _tree_fields(slow.tree)
        for name in f:
            np.testing.assert_allclose(f[name], s[name], rtol=1e-5, atol=1e-6, err_msg=name)
        np.testing.assert_array_equal(np.asarray(fast.action), np.asarray(slow.action))
        np.testing.assert_allclose(np.asarray(fast.action_weights), np.asarray(slow.action_weights), atol=1e-6)


def test_batched_root_expansion_falls_back_to_mctx_search():
    """A root with fewer valid candidates than simulations revisits children: the whole batch then
    takes mctx.search, also when the search is vmapped (over agents) with an axis name."""
    from acdzero_jax.agent.search import root_outputs

    cfg = SearchConfig(policy="gumbel", num_simulations=8, max_num_considered_actions=8, num_candidates=12)
    search, ref = (make_search(NETS, dataclasses.replace(cfg, batched_root_expansion=b)) for b in (True, False))
    few = MASK.at[0].set(False).at[0, :3].set(True)  # root 0: 3 valid actions < 8 simulations
    masks = jnp.stack([MASK, few])
    keys = jax.random.split(jax.random.key(70), 2)

    def one(m, k):
        tree = search.from_root(PARAMS, *root_outputs(NETS, PARAMS, OBS, m), m, k, True, axis_name="agent").tree
        return tree.parents, tree.node_values

    parents, values = jax.jit(jax.vmap(one, axis_name="agent"))(masks, keys)
    assert int(parents[1, 0, 1:].max()) > 0  # root 0 of the second batch goes below depth one ...
    ref_tree = jax.jit(lambda m, k: ref(PARAMS, OBS, m, k, True).tree)
    for a in range(2):  # ... and each batch equals its own mctx search
        r = ref_tree(masks[a], keys[a])
        np.testing.assert_array_equal(np.asarray(parents[a]), np.asarray(r.parents))
        np.testing.assert_allclose(np.asarray(values[a]), np.asarray(r.node_values), rtol=1e-5, atol=1e-6)


@pytest.mark.slow  # compiles a 5-agent decide and search (~1 min on 2 cores)
def test_decide_acts_with_the_search_or_samples_the_actor():
    """``act_with_search`` (traced): deciding agents take the search's action, or else a sample of
    the actor's prior drawn with the actor's key (the draw is skipped when acting with the search)."""
    from acdzero_jax.agent.agents import ACDZeroAgents

    params5 = jax.vmap(NETS.init)(jax.random.split(jax.random.key(0), 5))
    agents = ACDZeroAgents(NETS, SearchConfig(policy="gumbel"))
    obs = TS.observation
    key = jax.random.key(9)
    decide = jax.jit(lambda p, act: agents.decide(p, obs, key, search=True, train=True, act_with_search=act))
    k_search, k_actor = jax.random.split(key)
    views, valid, decision = agents.views(obs)
    pa = lambda x: jnp.swapaxes(x, 0, 1)  # noqa: E731
    out = jax.jit(lambda p: agents._search(p, jax.tree.map(pa, views), pa(valid), pa(decision),
                                           jax.random.split(k_search, 5), True))(params5)
    dec = np.asarray(decision)
    assert dec.any()
    with_search, with_actor = decide(params5, True), decide(params5, False)
    np.testing.assert_array_equal(np.asarray(with_search.action)[dec], np.asarray(pa(out.action))[dec])
    sampled = jax.random.categorical(k_actor, out.prior_logits, -1)
    np.testing.assert_array_equal(np.asarray(with_actor.action)[dec], np.asarray(pa(sampled))[dec])
    assert (np.asarray(with_search.action)[~dec] == G.SLEEP_ACTION).all()
    # the diagnostics: the search's root value and whether it overruled the actor's argmax
    differs = np.asarray(pa(out.action != jnp.argmax(out.prior_logits, -1))) & dec
    np.testing.assert_array_equal(np.asarray(with_search.search_differs), differs)
    np.testing.assert_array_equal(np.asarray(with_actor.search_differs), differs)  # the search's choice either way
    np.testing.assert_allclose(np.asarray(with_search.root_value), np.asarray(pa(out.root_value)), rtol=1e-6)
