"""The offline model (training.offline, experiments.studies.offline_model, experiments.studies.model_ranking):
exploration over the action classes, the learner never acting, the recipe's loss without its PPO
term, the model's one-step values, exact resume and the ranking statistics."""
import dataclasses
import json

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acdzero_jax.config import TRAIN_PRESETS
from acdzero_jax.envs.cc4 import CC4Env
from acdzero_jax.envs.cc4 import actions as A
from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4 import obs_graph as G
from acdzero_jax.envs.cc4.policies import get_policy
from acdzero_jax.envs.cc4.rollout import policy_from_reference
from acdzero_jax.training.offline import Behaviour, make_offline_train, offline_config, with_exploration


def _mask():
    _, ts = CC4Env().reset(jax.random.key(3))
    return ts.observation.action_mask


class TestExploration(chex.TestCase):
    @chex.variants(with_jit=True, without_jit=True)
    def test_one_of_each_verb_draws_a_valid_action_of_that_verb(self):
        mask = _mask()
        verbs = np.arange(C.N_BLUE_VERBS)
        pick, has = self.variant(lambda m, k: A.one_of_each_verb(m, verbs, k))(mask, jax.random.key(0))
        chex.assert_shape(pick, (C.N_BLUE, C.N_BLUE_VERBS))
        pick, has, m = np.asarray(pick), np.asarray(has), np.asarray(mask)
        for a in range(C.N_BLUE):
            for v in verbs:
                assert has[a, v] == bool((m[a] & (A.ACTION_VERB[a] == v)).any())
                if has[a, v]:
                    assert m[a, pick[a, v]] and A.ACTION_VERB[a, pick[a, v]] == v

    @chex.variants(with_jit=True, without_jit=True)
    def test_explore_classes_keeps_or_replaces_by_a_valid_action_of_a_uniform_class(self):
        mask = _mask()
        own = jnp.asarray(A.SLEEP_INDEX)
        explore = self.variant(lambda a, m, k, e: A.explore_classes(a, m, k, e))
        np.testing.assert_array_equal(np.asarray(explore(own, mask, jax.random.key(0), 0.0)), A.SLEEP_INDEX)
        draws = np.stack([np.asarray(explore(own, mask, k, 1.0)) for k in jax.random.split(jax.random.key(1), 400)])
        m = np.asarray(mask)
        assert all(m[a, draws[i, a]] for i in range(len(draws)) for a in range(C.N_BLUE))
        verbs = A.ACTION_VERB[0][draws[:, 0]]
        counts = np.bincount(verbs, minlength=C.N_BLUE_VERBS)
        # every class the agent has comes up about equally often (8 classes: 50 of 400 each)
        assert (counts > 20).all(), counts


def _behaviours():
    return [Behaviour("sleep", policy_from_reference(get_policy("sleep"))),
            with_exploration(Behaviour("alert_triage", policy_from_reference(get_policy("alert_triage"))), 0.3)]


def test_offline_config_keeps_the_recipe_but_its_targets_are_the_behaviours():
    cfg = offline_config(TRAIN_PRESETS["strong"])
    assert cfg.ppo.gae_lambda == 1.0 and cfg.ppo.ent_coef == 0.0 and cfg.aux.teacher_coef == 0.0
    assert cfg.aux.red_shaping == 0.0 and cfg.warmup == 0.0
    assert cfg.net == TRAIN_PRESETS["strong"].resolved().net and cfg.unroll_steps == TRAIN_PRESETS["strong"].unroll_steps
    with pytest.raises(ValueError, match="acdzero"):
        offline_config(dataclasses.replace(TRAIN_PRESETS["smoke"], algo="gcn_ppo"))
    with pytest.raises(ValueError, match="at least one behaviour"):
        make_offline_train(TRAIN_PRESETS["smoke"], [])
    with pytest.raises(ValueError, match="epsilon"):
        with_exploration(_behaviours()[0], 1.5)


def test_the_learner_never_acts_and_clones_its_behaviour():
    tr = make_offline_train(TRAIN_PRESETS["smoke"], _behaviours())
    update = jax.jit(tr.update)
    a = tr.init(jax.random.key(0))
    b = a.replace(params=tr.init(jax.random.key(1)).params)  # other parameters, the same data keys
    (a1, ma), (b1, mb) = update(a), update(b)
    # the trajectories do not depend on the model being trained
    chex.assert_trees_all_equal(a1.env_state, b1.env_state)
    assert float(np.abs(ma["ppo"]).max()) == 0.0 and int(ma["behaviour"]) == 0  # advantage 0: no PPO term
    # behaviour 0 (Sleep) taught again and again: the actor's Sleep probability rises at decisions
    obs = jax.tree.map(lambda x: x[0], a.timestep.observation)
    views = jax.vmap(lambda g: G.agent_graph(obs, g, tr.networks.obs_version))(jnp.arange(C.N_BLUE))

    def p_sleep(params):
        def one(p, v):
            root = tr.networks.represent(p, v)
            return jax.nn.softmax(tr.networks.predict(p, root.latent, root.keys)[0])[G.SLEEP_ACTION]
        return np.asarray(jax.vmap(one)(params, views))

    before, s = p_sleep(a.params), a
    for _ in range(6):
        s, _ = update(s.replace(update=s.update * 0))  # always behaviour 0
    assert (p_sleep(s.params) > before).all()


def test_one_step_values_are_what_the_search_scores_a_root_child_with():
    from acdzero_jax.agent.networks import make_networks
    from acdzero_jax.agent.search import _ACTION_DURATION, one_step_values

    cfg = TRAIN_PRESETS["smoke"]
    nets = make_networks(cfg.net)
    params = nets.init(jax.random.key(0))
    _, ts = CC4Env().reset(jax.random.key(2))
    view = G.agent_graph(ts.observation, 4, nets.obs_version)
    acts = jnp.array([[G.SLEEP_ACTION, 0, G.MONITOR_ACTION]])
    q = np.asarray(one_step_values(nets, 0.9, params, jax.tree.map(lambda x: x[None], view), acts))[0]
    root = nets.represent(params, view)
    for i, a in enumerate(np.asarray(acts[0])):
        nxt, r = nets.dynamics(params, root.latent, root.keys, jnp.int32(a))
        v = nets.predict(params, nxt, root.keys)[1]
        np.testing.assert_allclose(q[i], r + 0.9 ** int(_ACTION_DURATION[a]) * v, rtol=1e-5, atol=1e-6)


def test_offline_model_command_resumes_exactly_and_names_bad_input(tmp_path, capsys):
    from acdzero_jax.checkpoint import load_policy
    from experiments.studies import offline_model

    base = ["--preset", "smoke", "--behaviours", "sleep", "alert_triage", "--epsilons", "0", "0.3", "--no-progress"]
    straight, parts = tmp_path / "straight", tmp_path / "parts"
    assert offline_model.main(base + ["--total-steps", "128", "--out", str(straight)]) == 0
    assert offline_model.main(base + ["--total-steps", "64", "--checkpoint-every", "1", "--out", str(parts)]) == 0
    assert offline_model.main(["--out", str(parts), "--resume", "--total-steps", "128", "--no-progress"]) == 0
    meta = json.loads((straight / "config.json").read_text())
    assert meta["offline"] == {"policies": ["sleep", "alert_triage"], "actors": [], "epsilons": [0.0, 0.3],
                               "prior": None}
    rows = [json.loads(l) for l in (straight / "metrics.jsonl").read_text().splitlines()]
    assert [r["behaviour_name"] for r in rows] == ["sleep", "sleep+eps0.3", "alert_triage", "alert_triage+eps0.3"]
    tmpl = jax.tree.map(np.asarray, make_offline_train(TRAIN_PRESETS["smoke"], _behaviours()).init(
        jax.random.key(0)).params)
    p1, _ = load_policy(straight, tmpl)
    p2, _ = load_policy(parts, tmpl)
    chex.assert_trees_all_equal(p1, p2)
    # the run folder is an ACDZero run: its search over the learned model acts
    from acdzero_jax.loading import load_act

    act, _ = load_act(straight, search=True)
    _, ts = CC4Env().reset(jax.random.key(0))
    actions, _ = act(ts.observation, jax.random.key(1))
    chex.assert_shape(actions, (C.N_BLUE,))
    capsys.readouterr()
    assert offline_model.main(["--behaviours", "nope", "--out", str(tmp_path / "x")]) == 2
    assert "not reference policies" in capsys.readouterr().err
    assert offline_model.main(["--actors", str(tmp_path), "--out", str(tmp_path / "y")]) == 2
    assert "no policy.msgpack" in capsys.readouterr().err
    assert offline_model.main(["--prior", "sleep", "--out", str(tmp_path / "w")]) == 2
    assert "--prior 'sleep'" in capsys.readouterr().err
    assert offline_model.main(["--out", str(tmp_path / "z"), "--resume"]) == 2
    assert "nothing to resume" in capsys.readouterr().err
    assert offline_model.main(base + ["--out", str(straight)]) == 2
    assert "already holds a run" in capsys.readouterr().err


def test_rank_statistics_hand_computed():
    from experiments.studies.model_ranking import rank_stats, summarise

    s = rank_stats(np.array([3.0, 1.0, 2.0]), np.array([30.0, 10.0, 20.0]))
    assert s == {"spearman": 1.0, "top1": 1.0, "gain": 0.0, "n": 3}
    s = rank_stats(np.array([1.0, 3.0, 2.0]), np.array([30.0, 10.0, 20.0]))
    assert s["spearman"] == -1.0 and s["top1"] == 0.0 and s["gain"] == -20.0
    assert rank_stats(np.array([1.0, 2.0]), np.array([5.0, 5.0])) is None  # the truth ranks nothing
    rows = [{"episode": 0, "x": 1.0}, {"episode": 0, "x": 3.0}, {"episode": 1, "x": 0.0}, {"episode": 1, "x": None}]
    out = summarise(rows, "x")
    assert out["mean"] == 1.0 and out["decisions"] == 3  # episode means 2 and 0


def test_a_prior_teaches_f_that_heuristic_whichever_behaviour_acted():
    tr = make_offline_train(TRAIN_PRESETS["smoke"], _behaviours()[:1], prior="alert_triage")
    s = tr.init(jax.random.key(0))
    obs = jax.tree.map(lambda x: x[0], s.timestep.observation)
    views = jax.vmap(lambda g: G.agent_graph(obs, g, tr.networks.obs_version))(jnp.arange(C.N_BLUE))

    decoy = jnp.asarray(G.GRAPH_ACTION_VERB == C.B_DECOY)

    def p_decoy(params):  # alert_triage's first moves: decoys on its servers; Sleep acted all along
        def one(p, v):
            root = tr.networks.represent(p, v)
            return (jax.nn.softmax(tr.networks.predict(p, root.latent, root.keys)[0]) * decoy).sum()
        return np.asarray(jax.vmap(one)(params, views))

    before, update = p_decoy(s.params), jax.jit(tr.update)
    for _ in range(6):
        s, _ = update(s)
    assert (p_decoy(s.params) > before).all()
    with pytest.raises(ValueError, match="prior"):
        make_offline_train(TRAIN_PRESETS["smoke"], _behaviours(), prior="sleep")
