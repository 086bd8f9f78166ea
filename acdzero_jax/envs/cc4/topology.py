"""Per-episode scenario generation (spec §1) and the initial state of every agent.

Choices where the spec leaves room (documented here, tested in ``tests/cc4/test_topology.py``):

* Per subnet, ``N_user ~ U{3..10}`` and ``N_server ~ U{1..6}`` independently; hosts take the first
  slots of their kind (``server_host_0..N-1``, ``user_host_0..N-1``), as names do in the original.
* Add-on services: ``k ~ U{0..3}``, then a uniformly random k-subset of {apache2, mysqld, smtp}
  (drawn as the ``k`` smallest of three uniform keys). sshd everywhere, OTService on every OZA/OZB
  host. IP addresses and PIDs are not modelled: no rule depends on them beyond identity.
* red_agent_0 starts with one abstract (scan-capable) session on a uniform non-router CN host,
  already in FSM state U (its first decision reads the initial observation with step counter 0);
  agents 1-5 start inactive and only know one uniformly chosen subnet of their zone.
* Blue sessions exist on every host of an agent's zone for the whole episode and are implicit.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from acdzero_jax.envs.cc4 import actions as A
from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4 import pids
from acdzero_jax.envs.cc4.state import (
    BlueState, CC4Config, CC4State, HostState, RedState, Topology, pack_session,
)


def sample_topology(key: jax.Array) -> Topology:
    k_users, k_servers, k_addons, k_order = jax.random.split(key, 4)
    n_users = jax.random.randint(k_users, (C.N_BLOCKS,), C.MIN_USERS, C.MAX_USERS + 1)
    n_servers = jax.random.randint(k_servers, (C.N_BLOCKS,), C.MIN_SERVERS, C.MAX_SERVERS + 1)

    slot_k = jnp.asarray(C.HOST_K)
    block = jnp.clip(jnp.arange(C.N_HOSTS) // C.SLOTS_PER_SUBNET, 0, C.N_BLOCKS - 1)
    is_host = slot_k >= 0
    exists = jnp.where(
        is_host,
        jnp.where(slot_k < C.MAX_SERVERS, slot_k < n_servers[block], (slot_k - C.MAX_SERVERS) < n_users[block]),
        True,  # routers and the internet host always exist
    )

    n_addons = jax.random.randint(k_addons, (C.N_HOSTS,), 0, C.MAX_ADDONS + 1)
    keys = jax.random.uniform(k_order, (C.N_HOSTS, C.MAX_ADDONS))
    rank = jnp.argsort(jnp.argsort(keys, axis=1), axis=1)  # rank of each add-on's key
    addon = rank < n_addons[:, None]  # a uniformly random k-subset

    base = jnp.zeros((C.N_HOSTS, C.N_SERVICES), dtype=bool)
    base = base.at[:, C.SVC_SSHD].set(is_host)
    base = base.at[:, C.SVC_OT].set(jnp.asarray(C.HOST_IS_OT))
    base = base.at[:, C.SVC_APACHE].set(is_host & addon[:, 0])
    base = base.at[:, C.SVC_MYSQL].set(is_host & addon[:, 1])
    base = base.at[:, C.SVC_SMTP].set(is_host & addon[:, 2])
    base = base & exists[:, None]

    # Green destinations: all existing servers of the destination subnets, per (phase, source).
    server = exists & jnp.asarray(C.HOST_IS_SERVER)
    cand = jnp.asarray(C.GREEN_DEST)[:, :, jnp.asarray(C.HOST_SUBNET)] & server  # [3, 9, H]
    order = jnp.argsort(~cand, axis=-1, stable=True)[..., : C.MAX_GREEN_DEST_SERVERS]
    count = cand.sum(-1).astype(jnp.int32)
    local_exists = exists[jnp.maximum(jnp.asarray(C.RED_LOCAL_SLOTS), 0)] & jnp.asarray(C.RED_LOCAL_VALID)
    return Topology(host_exists=exists, base_services=base, action_mask=A.action_mask(exists),
                    red_local_exists=local_exists,
                    green_dest=order.astype(jnp.int32),
                    green_dest_count=count, n_servers=n_servers.astype(jnp.int32),
                    n_users=n_users.astype(jnp.int32))


def snapshot_services(topo: Topology) -> jax.Array:
    """int8[H, 9]: the hosts' services as in the initial snapshot (what Restore brings back)."""
    return jnp.where(topo.base_services, 100, -1).astype(jnp.int8)


def _draw_team(key: jax.Array, cfg: CC4Config) -> jax.Array:
    """This episode's red team: drawn from ``cfg.red_team`` (from a key of its own, so that a
    single-team config leaves every other draw of the episode unchanged)."""
    index = jnp.asarray(cfg.team_indices, jnp.int32)
    if len(cfg.red_team) == 1:
        return index[0]
    p = jnp.asarray([w for _, w in cfg.red_team], jnp.float32)
    return index[jax.random.choice(jax.random.fold_in(key, 0x7ED), len(cfg.red_team), p=p)]


def initial_state(key: jax.Array, topo: Topology, cfg: CC4Config) -> CC4State:
    k_start, k_prior = jax.random.split(key)
    S, P = cfg.max_sessions, cfg.max_port_memories
    H, NR = C.N_HOSTS, C.N_RED

    hosts = HostState(
        svc=snapshot_services(topo),
        cmd_file=jnp.zeros(H, bool), esc_file=jnp.zeros(H, bool),
        proc_event=jnp.zeros(H, bool), net_event=jnp.zeros(H, bool),
        decoy_pids=pids.empty_masks(), decoy_svc_pid=jnp.full((H, 4), -1, jnp.int32), sus_pids=pids.empty_masks(),
    )
    blue = BlueState(
        blocks=jnp.zeros((C.N_SUBNETS, C.N_SUBNETS), bool),
        action=jnp.asarray(A.SLEEP_INDEX), remaining=jnp.zeros(C.N_BLUE, jnp.int32),
        found_cmd=jnp.zeros(H, bool), found_esc=jnp.zeros(H, bool), analysed=jnp.zeros(H, bool),
        last_analysed=jnp.full(H, -1, jnp.int32), last_removed=jnp.full(H, -1, jnp.int32), last_proc=jnp.full(H, -1, jnp.int32), last_net=jnp.full(H, -1, jnp.int32),
        messages=jnp.zeros((C.N_BLUE, C.MESSAGE_BITS), bool),
    )

    # red_agent_0's foothold: a uniform existing non-router host of the contractor network.
    cn_hosts = topo.host_exists & (jnp.asarray(C.HOST_SUBNET) == C.CN) & (jnp.asarray(C.HOST_K) >= 0)
    start = jax.random.choice(k_start, H, p=cn_hosts / cn_hosts.sum())
    # Prior knowledge of agents 1-5: one uniformly chosen subnet of their zone.
    zone_keys = jax.random.uniform(k_prior, (NR, C.N_SUBNETS))
    allowed = jnp.asarray(C.RED_ALLOWED)
    prior = jnp.argmax(jnp.where(allowed, zone_keys, -1.0), axis=1)
    known_subnets = jax.nn.one_hot(prior, C.N_SUBNETS, dtype=bool)

    red = RedState(
        active=jnp.zeros(NR, bool).at[0].set(True),
        called=jnp.zeros(NR, bool),
        host_state=jnp.zeros((NR, C.RED_LOCAL), jnp.int32).at[0, jnp.asarray(C.RED_G2L)[0, start]].set(C.H_U),
        known_subnets=known_subnets,
        known_ids=jnp.zeros((NR, S), bool).at[0, 0].set(True),
        sess=jnp.zeros((NR, S), jnp.int32).at[0, 0].set(
            pack_session(start, alive=True, abstract=True, root=False, pm_slot=0)),
        pm_used=jnp.zeros(NR, jnp.uint32).at[0].set(1),
        pm_birth=jnp.zeros((NR, P), jnp.int32),
        pm_scan=jnp.zeros((NR, P, C.RED_LOCAL), jnp.int16),
        act_verb=jnp.full(NR, C.R_SLEEP, jnp.int32),
        act_host=jnp.zeros(NR, jnp.int32), act_subnet=jnp.zeros(NR, jnp.int32),
        act_session=jnp.zeros(NR, jnp.int32), act_remaining=jnp.zeros(NR, jnp.int32),
        team=_draw_team(key, cfg),
        hostname_known=jnp.zeros((NR, C.RED_LOCAL), bool).at[0, jnp.asarray(C.RED_G2L)[0, start]].set(True),
    )
    if C.RT_RANDOM in cfg.team_indices:
        red = _osint_knowledge(red, jax.random.fold_in(key, 0x051), topo, prior)
    return CC4State(topo=topo, t=jnp.zeros((), jnp.int32), hosts=hosts, blue=blue, red=red)


def _osint_knowledge(red, key, topo: Topology, prior):
    """RandomSelectRedAgent draws its parameters from its action space, which the scenario's OSINT
    fills at reset: each agent's starting host (agents 1-5: a uniform non-router host of its
    prior-knowledge subnet; agent 0: its foothold), IP and hostname. The FSM agents never read that
    first observation (they are first called a step later), so only this team knows them."""
    slots = jnp.arange(C.N_HOSTS)
    cand = (topo.host_exists[None, :] & (jnp.asarray(C.HOST_K) >= 0)[None, :]
            & (jnp.asarray(C.HOST_SUBNET)[None, :] == prior[:, None]))  # [R, H]
    pick = jax.vmap(lambda k, c: jax.random.choice(k, slots, p=c / jnp.maximum(c.sum(), 1)))(
        jax.random.split(key, C.N_RED), cand)
    local = jnp.take_along_axis(jnp.asarray(C.RED_G2L), pick[:, None], axis=1)[:, 0]
    osint = (jnp.arange(C.RED_LOCAL)[None, :] == local[:, None]) & (jnp.arange(C.N_RED) > 0)[:, None]
    osint = osint & (red.team == C.RT_RANDOM)
    return red.replace(host_state=jnp.where(osint & (red.host_state == C.H_UNKNOWN), C.H_K, red.host_state),
                       hostname_known=red.hostname_known | osint)
