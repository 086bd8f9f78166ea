"""Training signals beside the team reward (red-presence shaping), the reward's decomposition, the reference
policies that bound a defender (the blind floor, the alert heuristic) and the blinding used to
check that a defender reads its alerts."""
import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acdzero_jax.envs.cc4 import CC4Env, actions as A, constants as C, policies
from acdzero_jax.envs.cc4.rollout import blind_observation, blinded, policy_from_reference, unanalysed_observation
from acdzero_jax.config import TEACHERS, AuxConfig
from acdzero_jax.training.ppo import red_potential

UNDEFENDED = ~C.BLUE_ZONE.any(0)  # contractor network, internet


@pytest.fixture(scope="module")
def random_play():
    """Timesteps of 60 steps of one environment under the masked random policy (stacked)."""
    env = CC4Env()

    def run(key):
        state, ts = env.reset(key)

        def step(carry, k):
            state, ts = carry
            k_act, k_env = jax.random.split(k)
            act = policies.random(ts.observation, ts.observation.action_mask, k_act)
            state, ts2 = env.step(state, act, jnp.zeros((5, 8), bool), k_env)
            return (state, ts2), (ts, ts2)

        return jax.lax.scan(step, (state, ts), jax.random.split(jax.random.key(1), 60))[1]

    return jax.jit(run)(jax.random.key(3))


def test_zone_rewards_and_undefended_penalties_add_up_to_the_team_reward(random_play):
    _, ts = random_play
    # each agent's share: the penalties of its own subnets plus its own Restore costs
    zone = np.asarray(ts.extras.reward_by_type.sum(-2)) @ C.BLUE_ZONE.T + np.asarray(ts.extras.restore_cost_by_agent)
    rest = np.asarray(ts.extras.reward_by_type.sum(-2))[:, UNDEFENDED].sum(-1)
    np.testing.assert_allclose(zone.sum(-1) + rest, np.asarray(ts.reward), atol=1e-5)
    assert float(np.asarray(ts.extras.restore_cost_by_agent).sum()) < 0  # random play restores
    np.testing.assert_allclose(np.asarray(ts.extras.restore_cost_by_agent).sum(-1), np.asarray(ts.extras.restore_cost))


def test_red_potential_counts_each_agents_red_hosts(random_play):
    prev, ts = random_play
    phi = np.asarray(red_potential(ts))  # [T, 5]
    user, root = np.asarray(ts.extras.host_red_user), np.asarray(ts.extras.host_red_root)
    degraded = np.asarray(ts.extras.host_degraded)
    for agent in range(C.N_BLUE):
        own = C.HOST_BLUE == agent
        expect = -((user | root)[:, own].sum(-1) + root[:, own].sum(-1) + degraded[:, own].sum(-1))
        np.testing.assert_array_equal(phi[:, agent], expect)
    assert (phi < 0).any(), "60 steps of random play leave red on some defended host"
    assert not np.asarray(red_potential(prev))[0].any(), "no red on defended hosts at reset"
    last = jax.tree.map(lambda x: x[-1], ts).replace(step_type=jnp.int32(2))
    assert not np.asarray(red_potential(last)).any(), "terminal potential is 0"


def test_bad_shaping_settings_are_rejected():
    with pytest.raises(ValueError, match="red_shaping"):
        AuxConfig(red_shaping=-1.0)
    with pytest.raises(ValueError, match="team_credit"):
        AuxConfig(team_credit=1.5)


def test_zone_credit_mixes_the_team_reward_and_each_agents_zone_share(random_play):
    from acdzero_jax.config import from_dict, removed_options, to_dict, TrainConfig
    from acdzero_jax.training.ppo import credited_reward, zone_reward

    _, ts = random_play
    team = np.asarray(ts.reward)
    np.testing.assert_array_equal(np.asarray(credited_reward(ts.reward, ts.extras, 1.0)), np.repeat(team[:, None], 5, 1))
    zone = np.asarray(zone_reward(ts.extras))
    got = np.asarray(credited_reward(ts.reward, ts.extras, 0.25))
    np.testing.assert_allclose(got, 0.25 * team[:, None] + 0.75 * zone, atol=1e-5)
    # the option's runs before its removal (top-level ``team_credit``) load as they trained
    old = to_dict(TrainConfig())
    old["team_credit"] = 0.0
    del old["aux"]["team_credit"]
    assert from_dict(old).aux.team_credit == 0.0 and not removed_options(old)


def test_blind_recover_removes_or_restores_own_hosts_when_idle_only(random_play):
    _, ts = random_play
    obs = jax.tree.map(lambda x: x[10], ts.observation)
    acts = jax.vmap(lambda k: policies.blind_recover(obs, obs.action_mask, k))(jax.random.split(jax.random.key(0), 400))
    acts = np.asarray(acts)
    mask = np.asarray(obs.action_mask)
    busy = np.asarray(obs.busy)
    for agent in range(C.N_BLUE):
        verbs = A.ACTION_VERB[agent, acts[:, agent]]
        if busy[agent]:
            assert (acts[:, agent] == A.SLEEP_INDEX[agent]).all()
            continue
        assert mask[agent, acts[:, agent]].all()
        assert np.isin(verbs, [C.B_REMOVE, C.B_RESTORE]).all()
        assert 0.35 < (verbs == C.B_RESTORE).mean() < 0.65
        assert np.isin(A.ACTION_HOST[agent, acts[:, agent]], np.where(C.HOST_BLUE == agent)[0]).all()


def test_alert_restore_restores_the_alerted_host():
    env = CC4Env()
    _, ts = env.reset(jax.random.key(0))
    obs = ts.observation
    slot = int(np.where((C.HOST_BLUE == 1) & np.asarray(obs.host_exists))[0][3])
    obs = obs.replace(t=jnp.int32(20), last_proc=obs.last_proc.at[slot].set(19))
    act = np.asarray(policies.alert_restore(obs, obs.action_mask, jax.random.key(1)))
    assert act[1] == A.action_index(1, C.B_RESTORE, slot=slot)
    late = obs.replace(t=jnp.int32(20 + policies.ALERT_WINDOW))
    acts = np.asarray(jax.vmap(lambda k: policies.alert_restore(late, late.action_mask, k))(
        jax.random.split(jax.random.key(2), 200)))
    assert (acts[:, 1] != A.action_index(1, C.B_RESTORE, slot=slot)).mean() > 0.9  # alert expired


def test_analyse_restore_analyses_in_turn_and_restores_what_an_analyse_found():
    env = CC4Env()
    _, ts = env.reset(jax.random.key(0))
    obs = ts.observation
    pol = jax.jit(policies.analyse_restore)
    mine = [np.where((C.HOST_BLUE == i) & np.asarray(obs.host_exists))[0] for i in range(C.N_BLUE)]
    analyse = lambda i, h: A.action_index(i, C.B_ANALYSE, slot=int(h))  # noqa: E731
    # the first step: every agent Analyses its first existing host
    np.testing.assert_array_equal(np.asarray(pol(obs, obs.action_mask, None)),
                                  [min((analyse(i, h) for h in mine[i])) for i in range(C.N_BLUE)])
    # the turn: after Analyse(h) comes the next existing host of the agent, in the layout's order, and it wraps
    order = sorted(mine[1], key=lambda h: analyse(1, h))
    seq, o = [], obs
    for _ in range(len(order) + 1):
        a = np.asarray(pol(o, o.action_mask, None))
        seq.append(int(a[1]))
        o = o.replace(action=o.action.at[1].set(a[1]))
    assert seq == [analyse(1, h) for h in order + order[:1]]
    # a host whose last Analyse listed cmd.sh (or escalate.sh) is Restored; the turn resumes after it
    h = order[2]
    found = o.replace(found_esc=o.found_esc.at[h].set(True))
    restore = A.action_index(1, C.B_RESTORE, slot=int(h))
    assert int(pol(found, found.action_mask, None)[1]) == restore
    after = o.replace(action=o.action.at[1].set(restore))
    assert int(pol(after, after.action_mask, None)[1]) == analyse(1, order[3])
    # a busy agent Sleeps (its submission would be discarded)
    busy = found.replace(busy=found.busy.at[1].set(True))
    assert int(pol(busy, busy.action_mask, None)[1]) == A.SLEEP_INDEX[1]
    # it reads no alert: blinding changes nothing
    assert np.array_equal(pol(found, found.action_mask, None), pol(blind_observation(found), found.action_mask, None))


def test_blinding_removes_every_alert_and_nothing_else(random_play):
    _, ts = random_play
    obs = jax.tree.map(lambda x: x[30], ts.observation)
    obs = obs.replace(messages=jnp.ones_like(obs.messages), proc_event=jnp.ones_like(obs.proc_event))
    b = blind_observation(obs)
    assert not np.asarray(b.proc_event).any() and not np.asarray(b.net_event).any()
    assert not np.asarray(b.messages).any()
    assert (np.asarray(b.last_proc) == -1).all() and (np.asarray(b.last_net) == -1).all()
    for name in ("t", "phase", "blocks", "busy", "action", "remaining", "action_mask", "analysed"):
        np.testing.assert_array_equal(np.asarray(getattr(b, name)), np.asarray(getattr(obs, name)))
    seen = []
    act = blinded(lambda o, k: (seen.append(o) or A.SLEEP_INDEX, jnp.zeros((5, 8), bool)))
    act(obs, jax.random.key(0))
    assert not np.asarray(seen[0].proc_event).any()
    # the alert heuristic runs through the reference-policy adapter (one action per agent)
    ref = policy_from_reference(policies.alert_restore)
    chex.assert_shape(ref(obs, jax.random.key(0))[0], (5,))


def test_last_analysed_records_the_step_of_each_analyse_and_a_restore_clears_it():
    env = CC4Env()
    state, ts = env.reset(jax.random.key(0))
    obs = ts.observation
    h = int(np.where((C.HOST_BLUE == 1) & np.asarray(obs.host_exists))[0][2])
    sleep = jnp.asarray(A.SLEEP_INDEX)
    step = jax.jit(lambda s, a, k: env.step(s, a, jnp.zeros((5, 8), bool), k))
    assert (np.asarray(obs.last_analysed) == -1).all()
    analyse = sleep.at[1].set(A.action_index(1, C.B_ANALYSE, slot=h))
    for t in range(2):  # Analyse takes 2 ticks: it executes in step 1
        state, ts = step(state, analyse if t == 0 else sleep, jax.random.key(t))
    assert int(ts.observation.last_analysed[h]) == 1 and bool(ts.observation.analysed[h])
    assert (np.delete(np.asarray(ts.observation.last_analysed), h) == -1).all()
    restore = sleep.at[1].set(A.action_index(1, C.B_RESTORE, slot=h))
    for t in range(5):
        state, ts = step(state, restore if t == 0 else sleep, jax.random.key(10 + t))
    assert int(ts.observation.last_analysed[h]) == -1 and not bool(ts.observation.analysed[h])


def test_analyse_oldest_restore_is_analyse_restore_without_the_hosts_order():
    env = CC4Env()
    _, ts = env.reset(jax.random.key(0))
    obs = ts.observation
    mine = np.where((C.HOST_BLUE == 1) & np.asarray(obs.host_exists))[0]
    target = jax.jit(policies.analyse_restore_target)
    analyse = lambda h: A.action_index(1, C.B_ANALYSE, slot=int(h))  # noqa: E731
    # nothing analysed yet: uniform over the agent's Analyses
    p = np.asarray(target(obs, obs.action_mask))
    np.testing.assert_allclose(p.sum(-1), 1.0, rtol=1e-6)
    np.testing.assert_allclose(p[1, [analyse(h) for h in mine]], 1.0 / len(mine), rtol=1e-6)
    # every host analysed once: the one analysed longest ago (ties: all of them)
    last = obs.last_analysed.at[mine].set(jnp.arange(len(mine)) + 10).at[mine[5]].set(3).at[mine[7]].set(3)
    o = obs.replace(t=jnp.int32(40), last_analysed=last, analysed=obs.analysed.at[mine].set(True))
    p = np.asarray(target(o, o.action_mask))
    assert set(np.nonzero(p[1])[0]) == {analyse(mine[5]), analyse(mine[7])}
    # a host whose last Analyse found malware is Restored, as analyse_restore does
    found = o.replace(found_cmd=o.found_cmd.at[mine[2]].set(True))
    restore = A.action_index(1, C.B_RESTORE, slot=int(mine[2]))
    assert np.nonzero(np.asarray(target(found, found.action_mask))[1])[0].tolist() == [restore]
    assert int(policies.analyse_restore(found, found.action_mask, None)[1]) == restore
    assert int(policies.analyse_oldest_restore(found, found.action_mask, jax.random.key(0))[1]) == restore
    # a busy agent Sleeps; it reads no alert
    busy = found.replace(busy=found.busy.at[1].set(True))
    assert int(policies.analyse_oldest_restore(busy, busy.action_mask, jax.random.key(0))[1]) == A.SLEEP_INDEX[1]
    np.testing.assert_array_equal(target(found, found.action_mask),
                                  target(blind_observation(found), found.action_mask))


def test_analyse_alerted_restore_analyses_the_alerted_hosts_first():
    """``analyse_alerted_restore``: a found file is Restored first; else the hosts with an alert
    their last Analyse has not seen are Analysed; else it is ``analyse_oldest_restore``."""
    env = CC4Env()
    _, ts = env.reset(jax.random.key(0))
    obs = ts.observation
    mine = np.where((C.HOST_BLUE == 1) & np.asarray(obs.host_exists))[0]
    alerted = jax.jit(policies.analyse_alerted_restore_target)
    oldest = jax.jit(policies.analyse_restore_target)
    analyse = lambda h: A.action_index(1, C.B_ANALYSE, slot=int(h))  # noqa: E731
    last = obs.last_analysed.at[mine].set(jnp.arange(len(mine)) + 10)
    o = obs.replace(t=jnp.int32(40), last_analysed=last, analysed=obs.analysed.at[mine].set(True))
    # no alert: the loop itself
    np.testing.assert_array_equal(alerted(o, o.action_mask), oldest(o, o.action_mask))
    # a connection alert at step 30 on a host analysed at 12, a process alert at 5 on one analysed
    # at 15 (already seen): only the first is aimed at
    a = o.replace(last_net=o.last_net.at[mine[2]].set(30), last_proc=o.last_proc.at[mine[5]].set(5))
    p = np.asarray(alerted(a, a.action_mask))
    assert np.nonzero(p[1])[0].tolist() == [analyse(mine[2])]
    # a found file comes first; a busy agent Sleeps
    f = a.replace(found_esc=a.found_esc.at[mine[7]].set(True))
    assert np.nonzero(np.asarray(alerted(f, f.action_mask))[1])[0].tolist() == [
        A.action_index(1, C.B_RESTORE, slot=int(mine[7]))]
    b = a.replace(busy=a.busy.at[1].set(True))
    assert np.nonzero(np.asarray(alerted(b, b.action_mask))[1])[0].tolist() == [A.SLEEP_INDEX[1]]
    np.testing.assert_allclose(np.asarray(alerted(a, a.action_mask)).sum(-1), 1.0, rtol=1e-6)
    assert set(policies.TEACHER_TARGETS) == set(TEACHERS)

def test_hiding_the_analyse_results_removes_the_files_and_nothing_else(random_play):
    _, ts = random_play
    obs = jax.tree.map(lambda x: x[30], ts.observation)
    obs = obs.replace(found_cmd=jnp.ones_like(obs.found_cmd), found_esc=jnp.ones_like(obs.found_esc))
    h = unanalysed_observation(obs)
    assert not np.asarray(h.found_cmd).any() and not np.asarray(h.found_esc).any()
    for name in ("t", "busy", "action", "action_mask", "analysed", "last_analysed", "proc_event", "last_proc"):
        np.testing.assert_array_equal(np.asarray(getattr(h, name)), np.asarray(getattr(obs, name)))
