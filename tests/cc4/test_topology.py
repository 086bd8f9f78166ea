"""Scenario generation statistics over many resets (spec §1)."""
import jax
import numpy as np

from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4.topology import initial_state, sample_topology
from acdzero_jax.envs.cc4.state import CC4Config

N = 3000


def _topos():
    return jax.device_get(jax.jit(jax.vmap(sample_topology))(jax.random.split(jax.random.key(0), N)))


def test_host_counts_are_uniform_in_range():
    t = _topos()
    assert t.n_servers.min() == 1 and t.n_servers.max() == 6
    assert t.n_users.min() == 3 and t.n_users.max() == 10
    for v in range(1, 7):  # uniform: each value ~ 1/6 of all draws
        assert abs((t.n_servers == v).mean() - 1 / 6) < 0.02
    for v in range(3, 11):
        assert abs((t.n_users == v).mean() - 1 / 8) < 0.02
    total = t.host_exists.sum(1)
    assert total.min() >= 41 and total.max() <= 137
    # reference: 89.2 +- 8.2 hosts per reset on the original
    assert abs(total.mean() - 89.2) < 1.0


def test_slots_fill_in_order_and_routers_exist():
    t = _topos()
    k = C.HOST_K
    for b in range(C.N_BLOCKS):
        slots = np.arange(16) + 16 * b
        np.testing.assert_array_equal(t.host_exists[:, slots[:6]], np.arange(6)[None] < t.n_servers[:, b:b + 1])
        np.testing.assert_array_equal(t.host_exists[:, slots[6:]], np.arange(10)[None] < t.n_users[:, b:b + 1])
    assert t.host_exists[:, k < 0].all()  # routers + internet host


def test_services():
    t = _topos()
    ex = t.host_exists
    host = ex & (C.HOST_K >= 0)
    svc = t.base_services
    np.testing.assert_array_equal(svc[..., C.SVC_SSHD], host)
    np.testing.assert_array_equal(svc[..., C.SVC_OT], host & C.HOST_IS_OT)
    assert not svc[:, C.HOST_K < 0].any()  # routers / internet: no services
    assert not svc[..., C.SVC_D_APACHE:].any()  # no decoys in the snapshot
    addons = svc[..., [C.SVC_APACHE, C.SVC_MYSQL, C.SVC_SMTP]][host]
    counts = addons.sum(1)
    for kk in range(4):  # k ~ U{0..3}
        assert abs((counts == kk).mean() - 0.25) < 0.02
    assert np.all(np.abs(addons.mean(0) - 0.5) < 0.02)  # uniform k-subset: each add-on w.p. 1/2


def test_green_destinations_are_the_servers_of_the_phase_sets():
    t = _topos()
    for i in range(5):
        for p in range(3):
            for src in range(9):
                want = np.where(C.GREEN_DEST[p, src][C.HOST_SUBNET] & t.host_exists[i] & C.HOST_IS_SERVER)[0]
                n = t.green_dest_count[i, p, src]
                assert n == len(want)
                np.testing.assert_array_equal(np.sort(t.green_dest[i, p, src, :n]), want)


def test_initial_agents():
    cfg = CC4Config()
    keys = jax.random.split(jax.random.key(1), 400)
    st = jax.device_get(jax.jit(jax.vmap(lambda k: initial_state(k, sample_topology(k), cfg)))(keys))
    red = st.red
    assert red.active[:, 0].all() and not red.active[:, 1:].any()
    host0 = red.sess[:, 0, 0] & 0xFF
    assert (C.HOST_SUBNET[host0] == C.CN).all() and (C.HOST_K[host0] >= 0).all()
    assert st.topo.host_exists[np.arange(400), host0].all()
    assert (red.sess[:, 1:] == 0).all()
    # prior knowledge: exactly one subnet of the agent's own zone
    assert (red.known_subnets.sum(2) == 1).all()
    assert (red.known_subnets & ~C.RED_ALLOWED[None]).sum() == 0
    # agent 5 draws its prior subnet uniformly among ADM/OFF/PAZ
    frac = red.known_subnets[:, 5][:, [C.ADM, C.OFF, C.PAZ]].mean(0)
    assert np.all(np.abs(frac - 1 / 3) < 0.08)
    # red_agent_0's start host is in state U; nothing else known
    assert (red.host_state[:, 0] > 0).sum(1).max() == 1
