"""The original's other red teams (DiscoveryFSRed, SleepAgent) and red-team mixtures (red.py)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acdzero_jax.envs.cc4 import CC4Config, CC4Env, constants as C
from acdzero_jax.envs.cc4 import red as red_mod
from acdzero_jax.envs.cc4.state import red_team_mixture

from .helpers import NO_MSG, SLEEP, full_topology, local, reset, set_host_state, slot_of

_G = (jnp.arange(80) + 0.5) / 80  # uniforms spread evenly over [0, 1)
GRID_A, GRID_B = (g.ravel() for g in jnp.meshgrid(_G, _G))  # every pair: independent draws


def _agent0_with(states: dict, team: int, named=()):
    """Agent 0 active, every other agent idle; its local hosts in ``states`` {slot: host state}."""
    s = full_topology(reset(0)[0])
    red = s.red.replace(host_state=jnp.zeros_like(s.red.host_state), team=jnp.int32(team),
                        hostname_known=jnp.zeros_like(s.red.hostname_known))
    s = s.replace(red=red)
    for slot, hs in states.items():
        s = set_host_state(s, 0, slot, hs)
    for slot in named:
        s = s.replace(red=s.red.replace(hostname_known=s.red.hostname_known.at[0, local(0, slot)].set(True)))
    return s


def _host_frequencies(s, u_team_col):
    """How often each local host is chosen by agent 0 over a grid of (team draw, host draw)."""
    options = (s.red.host_state != C.H_UNKNOWN) & (s.red.host_state != C.H_F)

    def one(u_a, u_h):
        u_team = jnp.full((C.N_RED, 2), 0.5).at[:, u_team_col].set(u_a)
        host, _ = red_mod._choose_host(s.red, options, jnp.full(C.N_RED, u_h), u_team)
        return host[0]

    hosts = np.asarray(jax.vmap(one)(GRID_A, GRID_B))
    return {int(h): float((hosts == h).mean()) for h in np.unique(hosts)}


CN = C.CN
SRV = slot_of(CN, "server", 0)
USR1, USR2 = slot_of(CN, "user", 0), slot_of(CN, "user", 1)


def test_discovery_fsred_draws_the_state_by_priority():
    # K has priority 20, U 10: the K host is chosen 2/3 of the time
    s = _agent0_with({USR1: C.H_K, USR2: C.H_U}, C.RT_DISCOVERY)
    freq = _host_frequencies(s, 0)
    assert freq[local(0, USR1)] == pytest.approx(2 / 3, abs=0.01)
    # R and RD have priority 0: chosen only when nothing else is available, then uniformly by state
    s = _agent0_with({USR1: C.H_K, USR2: C.H_R}, C.RT_DISCOVERY)
    freq = _host_frequencies(s, 0)
    assert freq == {local(0, USR1): 1.0}
    s = _agent0_with({USR1: C.H_R, USR2: C.H_RD, SRV: C.H_RD}, C.RT_DISCOVERY)
    freq = _host_frequencies(s, 0)
    assert freq[local(0, USR1)] == pytest.approx(0.5, abs=0.01)  # state R drawn half of the time


def test_discovery_fsred_prefers_servers_whose_name_it_knows():
    states = {SRV: C.H_K, USR1: C.H_K, USR2: C.H_K}
    s = _agent0_with(states, C.RT_DISCOVERY, named=[SRV])
    freq = _host_frequencies(s, 1)
    assert freq[local(0, SRV)] == pytest.approx(0.75, abs=0.01)
    assert freq[local(0, USR1)] == pytest.approx(0.125, abs=0.01)
    # a server known by IP only (no hostname: e.g. found by a ping sweep) gets no preference
    s = _agent0_with(states, C.RT_DISCOVERY)
    freq = _host_frequencies(s, 1)
    assert all(f == pytest.approx(1 / 3, abs=0.01) for f in freq.values())
    # the FiniteStateRedAgent has neither priorities nor a server preference: uniform over hosts
    s = _agent0_with({SRV: C.H_K, USR1: C.H_U, USR2: C.H_R}, C.RT_FSM, named=[SRV])
    freq = _host_frequencies(s, 1)
    assert all(f == pytest.approx(1 / 3, abs=0.01) for f in freq.values())


def test_discovery_fsred_action_table():
    table = C.RED_ACTION_PROBS[C.RT_DISCOVERY]
    np.testing.assert_allclose(table[C.H_K, [C.R_DRS, C.R_ASD, C.R_SSD]], [.25, .75, 0])
    np.testing.assert_allclose(table[C.H_R, C.R_DRS], 1.0)
    np.testing.assert_allclose(table[C.H_RD, [C.R_IMP, C.R_DEG]], [.5, .5])
    np.testing.assert_allclose(table[C.H_K:C.H_F].sum(1), 1.0)  # every reachable state has a full row
    np.testing.assert_array_equal(C.RED_ACTION_PROBS[C.RT_FSM], C.FSM_ACTION_PROBS)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_general_decision_path_reproduces_the_fsm_fast_path(seed):
    """decide() with the FSM team through the red-team path == the fast path (same uniforms)."""
    s, _ = reset(seed)
    env = CC4Env()
    step = jax.jit(env.step)
    for k in range(40):  # reach a state where several agents know several hosts
        s, _ = step(s, SLEEP, NO_MSG, jax.random.key(100 + k))
    u = jax.random.uniform(jax.random.key(seed), (C.N_RED, red_mod.N_RED_UNIFORMS))
    u_team = jax.random.uniform(jax.random.key(seed + 50), (C.N_RED, 2))
    fast = red_mod.decide(s.red, u)
    general = red_mod.decide(s.red, u, u_team)
    chex_equal = jax.tree.map(lambda a, b: bool(jnp.array_equal(a, b)), fast, general)
    assert all(jax.tree.leaves(chex_equal))


def _run_episodes(cfg: CC4Config, n: int, steps: int, seed: int = 0):
    env = CC4Env(cfg)

    def run(key):
        s, _ = env.reset(key)

        def body(s, k):
            s2, ts = env.step(s, SLEEP, NO_MSG, k)
            mono = (s2.red.hostname_known | ~s.red.hostname_known).all()
            listed = (~red_mod.local_presence(s2.red) | s2.red.hostname_known | ~s2.red.active[:, None]).all()
            return s2, (ts.extras.impacts_executed, s2.red.act_verb, s2.red.sess_alive.sum(), mono & listed)
        s, out = jax.lax.scan(body, s, jax.random.split(key, steps))
        return s.red.team, out

    return jax.jit(jax.vmap(run))(jax.random.split(jax.random.key(seed), n))


def test_sleep_red_never_acts_but_phishing_still_seeds_it():
    team, (impacts, verbs, sessions, _) = _run_episodes(CC4Config(red_team="sleep"), 4, 200)
    assert (np.asarray(team) == C.RT_SLEEP).all()
    assert int(impacts.sum()) == 0 and (np.asarray(verbs) == C.R_SLEEP).all()
    assert int(sessions[:, -1].min()) >= 1  # red_agent_0's foothold, plus phished footholds


def test_discovery_red_knows_the_hostnames_of_its_session_hosts():
    team, (_, verbs, _, invariant) = _run_episodes(CC4Config(red_team="discovery_fsm"), 4, 150)
    assert (np.asarray(team) == C.RT_DISCOVERY).all()
    assert bool(invariant.all())  # monotone, and every host it holds a session on is named
    assert (np.asarray(verbs) != C.R_SLEEP).any()


def test_a_mixture_draws_each_episodes_team_with_its_weight():
    cfg = CC4Config(red_team="fsm:0.25,sleep:0.75")
    assert cfg.red_team == (("fsm", 0.25), ("sleep", 0.75)) and not cfg.fsm_only
    env = CC4Env(cfg)
    teams = np.asarray(jax.jit(jax.vmap(lambda k: env.reset(k)[0].red.team))(jax.random.split(jax.random.key(0), 4000)))
    assert set(np.unique(teams)) == {C.RT_FSM, C.RT_SLEEP}
    assert (teams == C.RT_SLEEP).mean() == pytest.approx(0.75, abs=0.03)
    # a single team leaves every other draw of reset unchanged (the FSM default is the old stream)
    s_default, _ = CC4Env().reset(jax.random.key(3))
    s_disc, _ = CC4Env(CC4Config(red_team="discovery_fsm")).reset(jax.random.key(3))
    assert int(s_disc.red.team) == C.RT_DISCOVERY
    same = jax.tree.map(lambda a, b: bool(jnp.array_equal(a, b)), s_disc.red.replace(team=s_default.red.team),
                        s_default.red)
    assert all(jax.tree.leaves(same))


@pytest.mark.parametrize("spec,msg", [
    ("apt", "unknown red team"), ("fsm:0", "positive"), ("fsm:x", "NAME:WEIGHT"), ({"fsm": 1, "sleep": -1}, "positive"),
    ([("fsm", 1), ("fsm", 2)], "twice"), (3, "a name"),
])
def test_bad_red_teams_are_refused_by_name(spec, msg):
    with pytest.raises(ValueError, match=msg):
        red_team_mixture(spec)


def test_mixture_forms_agree():
    want = (("fsm", 0.5), ("discovery_fsm", 0.5))
    assert red_team_mixture("fsm:1,discovery_fsm:1") == want
    assert red_team_mixture({"fsm": 2, "discovery_fsm": 2}) == want
    assert red_team_mixture([("fsm", 0.5), ("discovery_fsm", 0.5)]) == want
    assert CC4Config().fsm_only and CC4Config(red_team="fsm:3").fsm_only


# ---------------------------------------------------------------------------------------------
# RandomSelectRedAgent
# ---------------------------------------------------------------------------------------------
def _random_select_choices(red):
    """(verb, local target) of agent 0's RandomSelect decision over a grid of its three draws."""
    g_cmd, g = (jnp.arange(120) + 0.5) / 120, (jnp.arange(6) + 0.5) / 6  # 120: exact for 6 or 10 commands
    a, b, c = (x.ravel() for x in jnp.meshgrid(g_cmd, g, g, indexing="ij"))
    verbs, hosts = jax.vmap(lambda x, y, z: red_mod._random_select(red, jnp.stack([x, y, z])[None].repeat(C.N_RED, 0)))(a, b, c)
    return np.asarray(verbs[:, 0]), np.asarray(hosts[:, 0])


def test_random_select_draws_a_command_whose_parameters_are_all_known():
    s = _agent0_with({USR1: C.H_K, SRV: C.H_F}, C.RT_RANDOM)
    red = s.red.replace(known_ids=s.red.known_ids.at[0, 0].set(True), known_subnets=s.red.known_subnets.at[0, CN].set(True))
    verbs, hosts = _random_select_choices(red)
    # no hostname known: PE / Impact / Degrade / Withdraw are not valid; the other 6 are uniform
    assert set(np.unique(verbs)) == {C.R_DRS, C.R_ASD, C.R_SSD, C.R_DD, C.R_ERS, C.R_SLEEP}
    assert all(abs((verbs == v).mean() - 1 / 6) < 0.02 for v in np.unique(verbs))
    ip_verbs = np.isin(verbs, [C.R_ASD, C.R_SSD, C.R_DD, C.R_ERS])
    assert set(np.unique(hosts[ip_verbs])) == {local(0, USR1), local(0, SRV)}  # any known IP, F included
    # with a hostname, all 10; the hostname verbs target the named host
    red = red.replace(hostname_known=red.hostname_known.at[0, local(0, USR2)].set(True))
    verbs, hosts = _random_select_choices(red)
    assert len(np.unique(verbs)) == 10 and abs((verbs == C.R_WD).mean() - 0.1) < 0.02
    assert set(np.unique(hosts[np.isin(verbs, [C.R_PE, C.R_IMP, C.R_DEG, C.R_WD])])) == {local(0, USR2)}


def test_withdraw_removes_the_agents_sessions_on_the_host():
    from .helpers import add_session, force_red_action, quiet_red, step

    RZA_U2, RZA_U3 = slot_of(C.RZA, "user", 2), slot_of(C.RZA, "user", 3)
    s, _ = reset(0)
    s = quiet_red(full_topology(s))
    s, s0 = add_session(s, 1, RZA_U2, abstract=True)   # id 0, the source
    s, s1 = add_session(s, 1, RZA_U3, abstract=False)  # a plain shell
    s, s2 = add_session(s, 1, RZA_U3, abstract=True)   # another abstract session
    assert (s0, s1, s2) == (0, 1, 2)
    out, _ = step(force_red_action(s, 1, C.R_WD, slot=RZA_U3, session=0), quiet=True)
    assert np.asarray(out.red.sess_alive[1, :3]).tolist() == [True, False, False]
    # the source session itself goes when it is on the host (RedSessionCheck then renumbers a
    # survivor to id 0)
    out, _ = step(force_red_action(s, 1, C.R_WD, slot=RZA_U2, session=0), quiet=True)
    alive = np.asarray(out.red.sess_alive[1])
    assert alive.sum() == 2 and alive[0] and RZA_U2 not in np.asarray(out.red.sess_host[1])[alive]
    # nothing of the agent on the host: the Withdraw fails and removes nothing
    out, _ = step(force_red_action(s, 1, C.R_WD, slot=slot_of(C.RZA, "server", 0), session=0), quiet=True)
    assert int(out.red.sess_alive[1].sum()) == 3


def test_random_select_knows_its_osint_host_from_the_start():
    env = CC4Env(CC4Config(red_team="random_select"))
    s, _ = env.reset(jax.random.key(4))
    known = np.asarray(s.red.host_state != C.H_UNKNOWN)
    named = np.asarray(s.red.hostname_known)
    assert known.sum(1).tolist() == [1] * C.N_RED and (named == known).all()
    prior = np.asarray(s.red.known_subnets)
    for r in range(1, C.N_RED):  # agents 1-5: a host of their prior-knowledge subnet
        slot = C.RED_LOCAL_SLOTS[r, np.flatnonzero(known[r])[0]]
        assert prior[r, C.HOST_SUBNET[slot]] and C.HOST_K[slot] >= 0
    s_fsm, _ = CC4Env().reset(jax.random.key(4))  # the FSM agents never read that observation
    assert int((s_fsm.red.host_state != C.H_UNKNOWN).sum()) == 1


def test_random_select_episodes_run_and_withdraw():
    team, (impacts, verbs, sessions, invariant) = _run_episodes(CC4Config(red_team="random_select"), 4, 200)
    assert (np.asarray(team) == C.RT_RANDOM).all() and bool(invariant.all())
    assert int(impacts.sum()) > 0  # it Impacts named hosts at random, executed (and scored) or not
