"""Training: returns over decision points, loss pieces, the fused update (compiles once, finite,
learns a fixed batch, vmap over agents == per agent), swappable representations."""
import dataclasses
import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from acdzero_jax.config import TRAIN_PRESETS, AuxConfig, CapacityConfig, PPOConfig
from acdzero_jax.agent.networks import NETWORK_PRESETS
from acdzero_jax.training.ppo import (TrainConfig, distill_kl, learning_rate, make_train, map_batch, ppo_clip_loss,
                                      semi_mdp_gae, unroll_targets)


class TestLossPieces(chex.TestCase):
    """Returns over decision points and the loss terms, hand-computed, under jit and without it."""

    def _gae_case(self, done=None):
        T = 4
        r = jnp.array([1.0, 2.0, 3.0, 4.0])[:, None]  # [T, E=1]
        d = jnp.zeros((T, 1), bool) if done is None else done
        dec = jnp.broadcast_to(jnp.array([True, False, True, True])[:, None, None], (T, 1, 5))
        v = jnp.broadcast_to(jnp.array([10.0, 99.0, 20.0, 30.0])[:, None, None], (T, 1, 5))
        last = jnp.full((1, 5), 40.0)
        gae = self.variant(functools.partial(semi_mdp_gae, gamma=0.5, lam=1.0))
        return gae(r, d, dec, v, last), dec

    @chex.variants(with_jit=True, without_jit=True)
    def test_semi_mdp_gae_hand_computed(self):
        (adv, tgt, g, nxt), _ = self._gae_case()
        # t=3: 4 + .5*40 - 30 = -6; t=2: 3 + .5*30 - 20 + .5*(-6) = -5; t=1 busy: 0;
        # t=0: G = 1 + .5*2 = 2, discount .25 to the decision at t=2: 2 + .25*20 - 10 + .25*(-5) = -4.25
        np.testing.assert_allclose(np.asarray(adv[:, 0, 0]), [-4.25, 0.0, -5.0, -6.0])
        np.testing.assert_allclose(np.asarray(g[:, 0, 0]), [2.0, 2.0, 3.0, 4.0])
        np.testing.assert_array_equal(np.asarray(nxt[:, 0, 0]), [2, 2, 3, 4])
        np.testing.assert_allclose(np.asarray(tgt[[0, 2, 3], 0, 0]), [5.75, 15.0, 24.0])
        # an episode ending at t=2 cuts the bootstrap there
        (adv2, _, g2, nxt2), _ = self._gae_case(done=jnp.array([False, False, True, False])[:, None])
        np.testing.assert_allclose(float(adv2[2, 0, 0]), 3.0 - 20.0)
        assert int(nxt2[2, 0, 0]) == 4

    @chex.variants(with_jit=True, without_jit=True)
    def test_unroll_targets_follow_the_decision_chain(self):
        (adv, tgt, g, nxt), dec = self._gae_case()
        action = jnp.broadcast_to(jnp.array([7, 0, 8, 9])[:, None, None], (4, 1, 5))
        unroll = self.variant(functools.partial(unroll_targets, k_steps=2))
        chain = unroll(action, g, tgt, nxt, dec)
        acts, rews, vals, oks = chain.action, chain.reward, chain.value, chain.valid
        chex.assert_shape(tuple(chain), (2, 4, 1, 5))
        chex.assert_type((acts, rews, oks, chain.next_t), (jnp.int32, jnp.float32, bool, jnp.int32))
        np.testing.assert_array_equal(np.asarray(chain.next_t[:, 0, 0, 0]), [2, 3])
        np.testing.assert_array_equal(np.asarray(chain.next_t[:, 2, 0, 0]), [3, 4])  # none: T
        np.testing.assert_array_equal(np.asarray(acts[:, 0, 0, 0]), [7, 8])  # t=0: decisions 0 -> 2 -> 3
        np.testing.assert_allclose(np.asarray(rews[:, 0, 0, 0]), [2.0, 3.0])
        np.testing.assert_allclose(np.asarray(vals[:, 0, 0, 0]), [float(tgt[2, 0, 0]), float(tgt[3, 0, 0])])
        np.testing.assert_array_equal(np.asarray(oks[:, 2, 0, 0]), [True, False])  # t=2: 3, then outside
        assert not bool(oks[:, 1, 0, 0].any())  # not a decision point

    @chex.variants(with_jit=True, without_jit=True)
    def test_ppo_and_distillation_losses_hand_computed(self):
        ppo = self.variant(functools.partial(ppo_clip_loss, eps=0.2))
        kl = self.variant(distill_kl)
        w = jnp.ones(1)
        lp, lp_old = jnp.log(jnp.array([0.5])), jnp.log(jnp.array([0.25]))  # ratio 2
        np.testing.assert_allclose(float(ppo(lp, lp_old, jnp.array([1.0]), w)), -1.2, rtol=1e-6)
        np.testing.assert_allclose(float(ppo(lp, lp_old, jnp.array([-1.0]), w)), 2.0, rtol=1e-6)
        np.testing.assert_allclose(float(ppo(lp_old, lp, jnp.array([1.0]), w)), -0.5, rtol=1e-6)
        pi = jnp.array([[0.5, 0.5, 0.0]])
        logq = jnp.log(jnp.array([[0.25, 0.25, 0.5]]))
        np.testing.assert_allclose(float(kl(pi, logq, w)), np.log(2.0), rtol=1e-6)
        np.testing.assert_allclose(float(kl(pi, jnp.log(jnp.array([[0.5, 0.5, 1e-9]])), w)), 0.0, atol=1e-6)


def _plain_clip_loss(logp, logp_old, adv, w, eps):
    """The textbook form, the reference :func:`ppo_clip_loss` must equal wherever it is finite."""
    ratio = jnp.exp(logp - logp_old)
    pg = -jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - eps, 1 + eps) * adv)
    return (pg * w).sum() / jnp.maximum(w.sum(), 1.0)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), scale=st.sampled_from([0.01, 0.3, 3.0]))
def test_the_clipped_surrogate_is_the_plain_one_bit_for_bit_and_survives_an_overflowing_ratio(seed, scale):
    k1, k2, k3, k4 = jax.random.split(jax.random.key(seed), 4)
    logp_old = (-5.0 * jax.random.uniform(k1, (64,))).at[:3].set(0.0)
    edges = jnp.log(jnp.array([1.2, 0.8, 1.0], jnp.float32))  # ties at the clip's edges and at r = 1
    logp = (logp_old + scale * jax.random.normal(k2, (64,))).at[:3].set(logp_old[:3] + edges)
    adv = jax.random.normal(k3, (64,)).at[3].set(0.0)
    w = (jax.random.uniform(k4, (64,)) > 0.2).astype(jnp.float32)
    grad = jax.jit(jax.value_and_grad(ppo_clip_loss, argnums=(0, 1)), static_argnums=4)
    plain = jax.jit(jax.value_and_grad(_plain_clip_loss, argnums=(0, 1)), static_argnums=4)
    for x, y in zip(jax.tree.leaves(grad(logp, logp_old, adv, w, 0.2)), jax.tree.leaves(plain(logp, logp_old, adv, w, 0.2))):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # the sample that stopped acdzero_muzero-fixed_c1-s1: log-ratio 329, positive advantage
    value, g = jax.value_and_grad(ppo_clip_loss)(jnp.array([-1695.7]), jnp.array([-2024.8]), jnp.array([0.85]),
                                                 jnp.ones(1), 0.2)
    assert float(value) == pytest.approx(-1.2 * 0.85) and float(g[0]) == 0.0
    assert not np.isfinite(float(jax.grad(_plain_clip_loss)(jnp.array([-1695.7]), jnp.array([-2024.8]),
                                                          jnp.array([0.85]), jnp.ones(1), 0.2)[0]))


# the CLI's smoke preset exactly, so tests/test_cli.py's smoke runs reuse these compilations (persistent cache)
SMOKE = TRAIN_PRESETS["smoke"]
TRAIN = make_train(SMOKE)
INIT, UPDATE = TRAIN.init, TRAIN.update
UPDATE_J = jax.jit(chex.assert_max_traces(UPDATE, n=1))


def test_update_compiles_once_and_stays_finite():
    runner = jax.jit(INIT)(jax.random.key(0))
    for _ in range(2):
        runner, metrics = UPDATE_J(runner)
    chex.assert_tree_all_finite(runner.params)
    assert int(runner.update) == 2 and int(runner.env_steps) == 2 * SMOKE.steps_per_update
    assert np.isfinite(float(metrics["loss"]))
    # parameters stacked over the 5 agents, and the agents differ (independent initialisations)
    leaf = jax.tree.leaves(runner.params)[0]
    assert leaf.shape[0] == 5 and not np.allclose(leaf[0], leaf[1])


def test_optimisation_lowers_the_loss_on_a_fixed_batch():
    runner = jax.jit(INIT)(jax.random.key(1))
    runner, batch, _ = jax.jit(TRAIN.collect)(runner)
    opt = jax.jit(TRAIN.optimise)
    params, opt_state = runner.params, runner.opt_state
    losses = []
    for _ in range(8):  # the same minibatch split every time, so the losses are comparable
        params, opt_state, m = opt(params, opt_state, batch, jax.random.key(0))
        losses.append(float(m["loss"]))
    assert np.all(np.diff(losses) < 0), losses


def test_linear_learning_rate_reaches_zero_at_the_end_of_the_run():
    """``lr_schedule="linear"``: the step size falls from ``lr`` to 0 over the run's optimiser
    steps (here 1 update x 1 epoch x 2 minibatches); past them the parameters stop moving, while
    the constant schedule keeps moving them."""
    cfg = dataclasses.replace(SMOKE, lr_schedule="linear", total_env_steps=SMOKE.steps_per_update)
    sched = learning_rate(cfg)
    assert float(sched(0)) == pytest.approx(cfg.lr) and float(sched(1)) == pytest.approx(cfg.lr / 2)
    assert float(sched(2)) == 0.0 and learning_rate(SMOKE) == SMOKE.lr
    runner = jax.jit(INIT)(jax.random.key(3))
    runner, batch, _ = jax.jit(TRAIN.collect)(runner)

    def moved_after_the_run(config):
        train = make_train(config)
        params = runner.params
        opt_state = jax.vmap(train.tx.init)(params)
        opt = jax.jit(train.optimise)
        params, opt_state, _ = opt(params, opt_state, batch, jax.random.key(0))  # the run's 2 steps
        before = params
        params, _, _ = opt(params, opt_state, batch, jax.random.key(1))
        return max(float(jnp.abs(a - b).max()) for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(before)))

    assert moved_after_the_run(cfg) == 0.0
    assert moved_after_the_run(dataclasses.replace(cfg, lr_schedule="constant")) > 0.0
    with pytest.raises(ValueError, match="lr_schedule"):
        TrainConfig(lr_schedule="cosine")


def test_vmap_over_agents_equals_each_agent_alone():
    runner = jax.jit(INIT)(jax.random.key(2))
    runner, batch, _ = jax.jit(TRAIN.collect)(runner)
    mb = map_batch(batch, obs=lambda x: x.reshape((-1,) + x.shape[2:]),
                   per_agent=lambda x: x.reshape(x.shape[:1] + (-1,) + x.shape[3:]),
                   unroll=lambda x: x.reshape(x.shape[:2] + (-1,)))
    # with compact graphs, the gradient splits agents 0..3 (compact) from agent 4 (full graph)
    compact = make_train(dataclasses.replace(SMOKE, net=dataclasses.replace(SMOKE.net, compact_graphs=True)))
    grads, _ = jax.jit(compact.grad_fn)(runner.params, mb)
    one = jax.jit(jax.grad(TRAIN.loss_fn, has_aux=True), static_argnums=1)
    for i in (0, 4):
        mb_i = map_batch(mb, per_agent=lambda x: x[i], unroll=lambda x: x[i])
        g_i, _ = one(jax.tree.map(lambda x: x[i], runner.params), i, mb_i)
        jax.tree.map(lambda a, b: np.testing.assert_allclose(np.asarray(a[i]), np.asarray(b), rtol=2e-4, atol=1e-6),
                     grads, g_i)


def test_capacity_updates_against_the_full_batch_update():
    # one epoch, one minibatch: leaving out only busy (zero-weight) samples changes nothing
    full_cfg = dataclasses.replace(SMOKE, ppo=PPOConfig(n_epochs=1, n_minibatches=1))
    full = make_train(full_cfg)
    runner = jax.jit(INIT)(jax.random.key(5))
    runner, batch, _ = jax.jit(full.collect)(runner)
    dec = np.asarray(batch.decision).reshape(5, -1)  # [5, T * E]
    most, n = int(dec.sum(1).max()), dec.shape[1]
    assert most < n, "every sample is a decision: nothing to compact (choose another seed)"
    compact = make_train(dataclasses.replace(full_cfg, capacity=CapacityConfig(update=(most + 0.5) / n)))
    key = jax.random.key(6)
    full_opt = jax.jit(full.optimise)
    p1, _, m1 = full_opt(runner.params, runner.opt_state, batch, key)
    p2, _, m2 = jax.jit(compact.optimise)(runner.params, runner.opt_state, batch, key)
    assert float(m2["update_dropped_frac"]) == 0.0
    np.testing.assert_allclose(float(m2["loss"]), float(m1["loss"]), rtol=1e-4)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-3, atol=1e-6), p1, p2)
    # below the decision count, some decisions are left out of the epoch (and reported)
    small = make_train(dataclasses.replace(SMOKE, capacity=CapacityConfig(update=0.25)))
    p3, _, m3 = jax.jit(small.optimise)(runner.params, runner.opt_state, batch, key)
    expected = np.maximum(dec.sum(1) - int(np.ceil(0.25 * n / 2) * 2), 0).sum() / dec.sum()
    np.testing.assert_allclose(float(m3["update_dropped_frac"]), expected, rtol=1e-6)
    chex.assert_tree_all_finite(p3)
    # update_overflow="full": decisions-only minibatches when every agent's decisions fit, the whole
    # minibatch otherwise (here: agent 0 deciding at every step); either way the full update
    exact = make_train(dataclasses.replace(full_cfg, capacity=CapacityConfig(update=(most + 0.5) / n,
                                                                          update_overflow="full")))
    exact_opt = jax.jit(exact.optimise)
    overflowing = batch._replace(decision=batch.decision.at[0].set(True))
    for b, full_frac in ((batch, 0.0), (overflowing, 1.0)):
        p_full, _, m_full = (p1, None, m1) if full_frac == 0.0 else full_opt(runner.params, runner.opt_state, b, key)
        p4, _, m4 = exact_opt(runner.params, runner.opt_state, b, key)
        assert float(m4["update_full_frac"]) == full_frac
        np.testing.assert_allclose(float(m4["loss"]), float(m_full["loss"]), rtol=1e-4)
        jax.tree.map(lambda a, c: np.testing.assert_allclose(np.asarray(a), np.asarray(c), rtol=1e-3, atol=1e-6),
                     p_full, p4)


def test_overflow_modes_are_validated():
    with pytest.raises(ValueError, match="update_overflow"):
        CapacityConfig(update_overflow="skip")
    with pytest.raises(ValueError, match="search_overflow"):
        CapacityConfig(search_overflow="skip")


@pytest.mark.parametrize("algo", ["ppo_flat", "gcn_ppo"])
def test_baselines_pick_their_representation(algo):
    assert TrainConfig(algo=algo).resolved().net.representation == {"ppo_flat": "mlp", "gcn_ppo": "gcn"}[algo]


@pytest.mark.slow  # end-to-end baseline training through the CLI: tests/test_cli.py (gcn_ppo there is slow too)
@pytest.mark.parametrize("algo", ["ppo_flat", "gcn_ppo"])
def test_swapping_the_representation_trains(algo):
    cfg = dataclasses.replace(SMOKE, algo=algo)
    tr = make_train(cfg)
    runner = jax.jit(tr.init)(jax.random.key(3))
    runner, m = jax.jit(tr.update)(runner)
    chex.assert_tree_all_finite(runner.params)
    assert cfg.resolved().net.representation == {"ppo_flat": "mlp", "gcn_ppo": "gcn"}[algo]


def test_custom_networks_can_be_passed_in():
    # a fork's networks: reuse the default functions but wrap represent (e.g. a different GNN)
    from acdzero_jax.agent.networks import AgentNetworks, make_networks

    base = make_networks(NETWORK_PRESETS["smoke"])
    calls = []

    def represent(params, obs):
        calls.append(1)
        return base.represent(params, obs)

    custom = AgentNetworks(observation=base.observation, init=base.init, represent=represent, predict=base.predict,
                           dynamics=base.dynamics, config=base.config)
    tr = make_train(SMOKE, networks=custom)
    runner = jax.eval_shape(tr.init, jax.random.key(4))  # tracing is enough to see which functions run
    jax.eval_shape(tr.update, runner)
    assert calls  # the training code went through the fork's function


def test_config_validation():
    with pytest.raises(ValueError, match="algo"):
        TrainConfig(algo="sac")
    with pytest.raises(ValueError, match="divisible"):
        TrainConfig(n_envs=5, ppo=PPOConfig(n_minibatches=2))
    with pytest.raises(ValueError, match="CapacityConfig.update"):
        CapacityConfig(update=0.0)
    with pytest.raises(ValueError, match="n_epochs"):
        PPOConfig(n_epochs=0)
    with pytest.raises(ValueError, match="ablations"):
        TrainConfig(algo="ppo_flat", ablate="no_distill")
    r = TrainConfig(ablate="fixed_c1").resolved()
    assert r.search.pb_c_base is None
    assert TrainConfig(ablate="no_dirichlet").resolved().search.dirichlet_fraction == 0.0
    assert TrainConfig(ablate="no_distill").resolved().distill_coef == 0.0
    assert not TrainConfig(ablate="no_mcts").uses_search


def test_red_probe_loss_hand_computed_and_labels_follow_the_agent_slots():
    from acdzero_jax.envs.cc4 import obs_graph as G
    from acdzero_jax.training.ppo import red_labels, red_probe_loss

    logits = jnp.array([[0.0, 2.0, -1.0], [1.0, 1.0, 1.0]])
    label = jnp.array([[True, True, False], [False, True, True]])
    exists = jnp.array([[True, True, False], [True, True, True]])
    w = jnp.array([1.0, 0.0])  # the second sample is a busy step: no weight
    loss, acc = red_probe_loss(logits, label, exists, w)
    expect = (np.log(2.0) + np.log1p(np.exp(-2.0))) / 2
    np.testing.assert_allclose(float(loss), expect, rtol=1e-6)
    assert float(acc) == 0.5  # logit 0 -> "no red" against a red host; logit 2 right
    host_red = jnp.zeros(137, bool).at[int(G.AGENT_SLOTS[2, 3])].set(True)
    lab = np.asarray(red_labels(host_red))
    assert lab.shape == (5, G.N_HOST) and lab.sum() == 1 and lab[2, 3]


def _metric_over_steps(train, runner, batch, name, n=6):
    """``name``'s value over ``n`` optimisation passes on one fixed batch (the same minibatch split)."""
    opt = jax.jit(train.optimise)
    params, opt_state, out = runner.params, runner.opt_state, []
    for _ in range(n):
        params, opt_state, m = opt(params, opt_state, batch, jax.random.key(0))
        out.append(float(m[name]))
    return out, m


def test_red_probe_coef_trains_the_host_head_and_leaves_the_default_networks_alone():
    assert not SMOKE.resolved().net.host_head
    cfg = dataclasses.replace(SMOKE, aux=AuxConfig(red_probe_coef=1.0))
    assert cfg.resolved().net.host_head
    train = make_train(cfg)
    runner = jax.jit(train.init)(jax.random.key(2))
    runner, batch, _ = jax.jit(train.collect)(runner)
    assert batch.red_label.shape == (5, SMOKE.rollout_steps, SMOKE.n_envs, 48)
    probe, _ = _metric_over_steps(train, runner, batch, "red_probe")
    assert probe[-1] < probe[0], probe
    with pytest.raises(ValueError, match="red_probe_coef"):
        TrainConfig(algo="ppo_flat", aux=AuxConfig(red_probe_coef=1.0))
    with pytest.raises(ValueError, match="host_head"):
        NETWORK_PRESETS["smoke"].__class__(representation="mlp", host_head=True)


def test_teacher_coef_distils_the_analyse_restore_loop_and_anneals_to_zero():
    """``teacher_coef``: optimising on a fixed batch moves the actor towards
    ``policies.analyse_restore_target`` at the decision points, and the term's weight falls linearly
    from 1 to 0 (or ``teacher_floor``) over ``teacher_anneal`` of the updates."""
    from acdzero_jax.training.ppo import teacher_target

    cfg = dataclasses.replace(SMOKE, aux=AuxConfig(teacher_coef=5.0, teacher_anneal=0.5),
                              total_env_steps=SMOKE.steps_per_update * 4)
    train = make_train(cfg)
    runner = jax.jit(train.init)(jax.random.key(3))
    runner, batch, _ = jax.jit(train.collect)(runner)
    assert float(batch.teacher_scale) == 1.0
    kl, _ = _metric_over_steps(train, runner, batch, "kl_teacher")
    assert kl[-1] < kl[0] - 0.05, kl
    _, later, _ = jax.jit(train.collect)(runner.replace(update=jnp.int32(1)))
    assert float(later.teacher_scale) == pytest.approx(0.5)
    _, done, _ = jax.jit(train.collect)(runner.replace(update=jnp.int32(2)))
    assert float(done.teacher_scale) == 0.0
    floored = dataclasses.replace(cfg, aux=AuxConfig(teacher_coef=5.0, teacher_anneal=0.5, teacher_floor=0.25))
    _, kept, _ = jax.jit(make_train(floored).collect)(runner.replace(update=jnp.int32(3)))
    assert float(kept.teacher_scale) == pytest.approx(0.25)
    # the target is a distribution over the agent's valid graph actions
    tgt = np.asarray(teacher_target(jax.tree.map(lambda x: x[0], batch.obs), 4))  # [E, 242]
    np.testing.assert_allclose(tgt.sum(-1), 1.0, rtol=1e-6)
    assert not (tgt > 0)[~np.asarray(batch.valid[4, 0])].any()
    with pytest.raises(ValueError, match="teacher_coef"):
        AuxConfig(teacher_coef=-1.0)
    with pytest.raises(ValueError, match="teacher_floor"):
        AuxConfig(teacher_floor=1.5)


def test_teacher_truth_collects_the_ceiling_s_recovery_where_red_is_and_the_blue_teacher_elsewhere():
    """``aux.teacher_truth``: the rollout's teacher targets are distributions over the valid graph
    actions; where a deciding agent holds red on its hosts they are Restores / Removes only, elsewhere
    they are the blue-view teacher's (``teacher_target``); the observations stay blue's view."""
    from acdzero_jax.envs.cc4 import constants as C
    from acdzero_jax.envs.cc4 import obs_graph as G
    from acdzero_jax.training.ppo import teacher_target

    aux = AuxConfig(teacher_coef=1.0, teacher="alert_triage", teacher_truth="perfect_detection")
    train = make_train(dataclasses.replace(SMOKE, aux=aux, rollout_steps=24))
    runner = jax.jit(train.init)(jax.random.key(4))
    runner, batch, _ = jax.jit(train.collect)(jax.jit(train.collect)(runner)[0])
    tgt, dec = np.asarray(batch.teacher), np.asarray(batch.decision)  # [5, T, E, 242], [5, T, E]
    np.testing.assert_allclose(tgt.sum(-1), 1.0, rtol=1e-5)
    assert not (tgt > 0)[~np.asarray(batch.valid)].any()
    red = np.asarray(batch.red_label).any(-1) & dec  # a deciding agent with red on its hosts
    recover = np.isin(G.GRAPH_ACTION_VERB, [C.B_RESTORE, C.B_REMOVE])
    assert red.any(), "no red in the rollout: the test needs a longer one"
    np.testing.assert_allclose(tgt[red][:, recover].sum(-1), 1.0, rtol=1e-5)
    blue = np.stack([np.asarray(jax.vmap(lambda o, g=g: teacher_target(o, g, "alert_triage"))(batch.obs))
                     for g in range(C.N_BLUE)])
    np.testing.assert_allclose(tgt[~red & dec], blue[~red & dec], rtol=1e-6)
    assert isinstance(batch.obs, type(runner.timestep.observation)), "the actor's input is blue's view"
    with pytest.raises(ValueError, match="teacher_truth"):
        AuxConfig(teacher_truth="perfect_detection")
    with pytest.raises(ValueError, match="teacher_truth"):
        AuxConfig(teacher_coef=1.0, teacher_truth="oracle")


def test_red_probe_unroll_trains_the_dynamics_on_where_red_is_next():
    """``aux.red_probe_unroll``: the host head reads the latent (``net.host_head_latent``), and the
    red-presence loss on the unrolled latents (the true red hosts at each chain decision k + 1, found
    in the minibatch) adds a gradient on ``g``; it needs the root term, ACDZero and an unroll."""
    import optax

    from acdzero_jax.agent.networks import N_TARGETS
    from acdzero_jax.config import from_dict, to_dict
    from acdzero_jax.training import ppo

    with pytest.raises(ValueError, match="red_probe_unroll"):
        dataclasses.replace(SMOKE, aux=AuxConfig(red_probe_unroll=True))
    with pytest.raises(ValueError, match="red_probe_unroll"):
        dataclasses.replace(SMOKE, aux=AuxConfig(red_probe_coef=1.0, red_probe_unroll=True), unroll_steps=0)
    base = dataclasses.replace(SMOKE, aux=AuxConfig(red_probe_coef=1.0))
    cfg = dataclasses.replace(SMOKE, aux=AuxConfig(red_probe_coef=1.0, red_probe_unroll=True))
    assert cfg.resolved().net.host_head_latent and not base.resolved().net.host_head_latent
    assert from_dict(to_dict(cfg)).aux.red_probe_unroll  # saved and read back (also the flat name of 2026-12-19)
    assert from_dict({**to_dict(base), "red_probe_unroll": True}).aux.red_probe_unroll
    s = ppo.make_setup(cfg)
    runner = jax.jit(functools.partial(ppo.init_runner, s))(jax.random.key(5))
    _, batch, _ = jax.jit(functools.partial(ppo.collect, s))(runner)
    mb = ppo.map_batch(batch, obs=lambda x: x.reshape((-1,) + x.shape[2:]),
                       per_agent=lambda x: x[0].reshape((-1,) + x.shape[3:]),
                       unroll=lambda x: x[0].reshape(x.shape[1:2] + (-1,)))
    one = jax.tree.map(lambda x: x[0], runner.params)
    # the head now reads the latent
    keys = jnp.ones((N_TARGETS, s.cfg.net.key))
    lat = jnp.zeros(s.cfg.net.latent)
    assert not np.allclose(np.asarray(s.nets.host_head(one, keys, lat)), np.asarray(s.nets.host_head(one, keys, lat + 1)))
    _, info = ppo.loss(s, False, one, 0, mb)
    assert float(info["red_probe_unroll"]) > 0 and 0 < float(info["red_probe_unroll_coverage"]) <= 1
    root_only = s._replace(cfg=dataclasses.replace(s.cfg, aux=AuxConfig(red_probe_coef=1.0)))
    g_with = jax.grad(lambda p: ppo.loss(s, False, p, 0, mb)[0])(one)["params"]
    g_without = jax.grad(lambda p: ppo.loss(root_only, False, p, 0, mb)[0])(one)["params"]
    diff = jax.tree.map(lambda a, b: a - b, g_with["dynamics_net"], g_without["dynamics_net"])
    assert float(optax.tree.norm(diff)) > 0


def test_truth_critic_feeds_the_targets_never_the_acting_nor_the_latent():
    """``aux.truth_critic``: the asymmetric critic's values make the advantages and value targets (other
    critic parameters, other targets) but not the rollout (the same actions, log-probabilities and
    search policies); its loss trains its own head and leaves ``h``'s gradients as they are."""
    import optax

    from acdzero_jax.training import ppo

    cfg = dataclasses.replace(SMOKE, aux=AuxConfig(truth_critic=True))
    assert cfg.resolved().net.truth_critic and not SMOKE.resolved().net.truth_critic
    s = ppo.make_setup(cfg)
    runner = jax.jit(functools.partial(ppo.init_runner, s))(jax.random.key(5))
    collect = jax.jit(functools.partial(ppo.collect, s))
    _, batch, stats = collect(runner)
    assert batch.truth.shape == (5, SMOKE.rollout_steps, SMOKE.n_envs, 144)
    assert "truth_value_ev" in stats
    head = "truth_critic"
    other = jax.tree.map(lambda x: x + 0.5, runner.params["params"][head])
    params2 = {"params": {**runner.params["params"], head: other}}
    _, batch2, _ = collect(runner.replace(params=params2))
    for f in ("action", "logp", "pi", "decision"):
        np.testing.assert_array_equal(np.asarray(getattr(batch, f)), np.asarray(getattr(batch2, f)))
    assert not np.allclose(np.asarray(batch.target), np.asarray(batch2.target))
    # its loss: a gradient on its head only (h, g, R and f are those of the loss without it)
    mb = ppo.map_batch(batch, obs=lambda x: x.reshape((-1,) + x.shape[2:]),
                       per_agent=lambda x: x[0].reshape((-1,) + x.shape[3:]),
                       unroll=lambda x: x[0].reshape(x.shape[1:2] + (-1,)))
    one = jax.tree.map(lambda x: x[0], runner.params)
    without = s._replace(cfg=dataclasses.replace(s.cfg, aux=AuxConfig()))
    g_with = jax.grad(lambda p: ppo.loss(s, False, p, 0, mb)[0])(one)["params"]
    g_without = jax.grad(lambda p: ppo.loss(without, False, p, 0, mb)[0])(one)["params"]
    assert float(optax.tree.norm(g_with[head])) > 0
    for name in g_with:
        if name != head:
            chex.assert_trees_all_close(g_with[name], g_without[name], rtol=1e-5, atol=1e-7)
