"""Green users (spec §6): one EnterpriseGreenAgent per user host, vectorised over host slots.

Each step every green picks GreenAccessService, GreenLocalWork or Sleep with probability 1/3.

* LocalWork uses a uniformly chosen active service of its host (decoys included) and fails with
  probability ``1 - reliability/100`` (or surely when no service is active). Drawing the service
  and then the failure is the same Bernoulli as failing with the mean of ``1 - rel/100`` over the
  active services, which is what is sampled. On success: a false-positive process event (p 0.01),
  then phishing (p 0.01): if no red session of any agent is on the host, a new abstract session
  of the zone's red agent appears there -- provided some red agent holds a session somewhere (the
  email has a sender: ``PhishingEmail`` picks one among the red agents with a session, and fails
  if there is none). The FiniteStateRedAgent never loses red_agent_0's foothold, so this matters
  only for a red team that can withdraw it (RandomSelectRedAgent): then red can die out.
* AccessService picks a uniform server among the destination subnets of the phase; it fails iff
  (src -> dst) or (dst -> src) is blocked, which puts a network event on the destination; on
  success a false-positive network event there with p 0.01. Red, degraded or stopped services
  never make it fail (spec §10.5).

Failures are charged to the green's own zone (LWF / ASF).
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import struct

from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4.state import HostState, Topology

_BLOCK_SUBNET = jnp.asarray(C.BLOCK_SUBNET)
# Static layout used to avoid gathers (user slots are the last 10 of each block of 16; the
# blocks are the sorted subnets without the internet; routers follow, then the internet host).
_INET = C.INET
assert (C.BLOCK_SUBNET == np.arange(C.N_BLOCKS) + (np.arange(C.N_BLOCKS) >= _INET)).all()
assert (C.USER_SLOTS == (np.arange(C.N_BLOCKS)[:, None] * C.SLOTS_PER_SUBNET
                         + np.arange(C.MAX_SERVERS, C.SLOTS_PER_SUBNET)[None, :]).reshape(-1)).all()
assert C.N_HOST_SLOTS == C.N_BLOCKS * C.SLOTS_PER_SUBNET and C.N_HOSTS == C.N_HOST_SLOTS + C.N_BLOCKS + 1


def _users(x):
    """``x[USER_SLOTS]`` for a per-host array (leading axis H), as a static reshape/slice: [8, 10, ...]."""
    blocks = x[: C.N_HOST_SLOTS].reshape((C.N_BLOCKS, C.SLOTS_PER_SUBNET) + x.shape[1:])
    return blocks[:, C.MAX_SERVERS:]


def _blocks_of(x):
    """``x[BLOCK_SUBNET]`` (leading axis: the 9 subnets) as static slices: [8, ...]."""
    return jnp.concatenate([x[:_INET], x[_INET + 1:]])


def _host_subnet(slot, xp=jnp):
    """``HOST_SUBNET[slot]`` arithmetically (server/user blocks, routers, the internet host)."""
    b = xp.where(slot < C.N_HOST_SLOTS, slot // C.SLOTS_PER_SUBNET, slot - C.N_HOST_SLOTS)
    return xp.where(slot == C.N_HOSTS - 1, _INET, b + (b >= _INET)).astype(xp.int32)


assert (_host_subnet(np.arange(C.N_HOSTS), np) == C.HOST_SUBNET).all()
N_GREEN_UNIFORMS = 4


@struct.dataclass
class GreenOutcome:
    lwf: jnp.ndarray  # int32[9]: failed local work per zone
    asf: jnp.ndarray  # int32[9]: failed access per zone
    phished: jnp.ndarray  # bool[80]: new red foothold requests, per user slot


def step(hosts: HostState, red_on_host, topo: Topology, blocks, phase, u):
    """One step of all green users.

    ``red_on_host``: bool[H], some red session on the host (phishing only lands on clean hosts);
    ``u``: float[80, 4], one row per user slot. Returns ``(hosts, GreenOutcome)``.
    """
    # Everything per user slot is laid out [8 blocks, 10 users] (``_users``): no gathers.
    u = u.reshape(C.N_BLOCKS, C.MAX_USERS, u.shape[-1])
    green = _users(topo.host_exists)
    access = green & (u[..., 0] < 1.0 / 3.0)
    local = green & (u[..., 0] >= 1.0 / 3.0) & (u[..., 0] < 2.0 / 3.0)

    # GreenLocalWork.
    svc = _users(hosts.svc).astype(jnp.int32)
    n_on = (svc >= 0).sum(-1)
    loss = jnp.where(svc >= 0, 100 - svc, 0).sum(-1)
    p_fail = jnp.where(n_on > 0, loss / (100.0 * jnp.maximum(n_on, 1)), 1.0)
    lw_fail = local & (u[..., 1] < p_fail)
    lw_ok = local & ~lw_fail
    fp_proc = lw_ok & (u[..., 2] < C.P_GREEN_FP)
    phished = lw_ok & (u[..., 3] < C.P_PHISHING) & ~_users(red_on_host) & red_on_host.any()

    # GreenAccessService: a uniform destination among the phase's list for the source subnet.
    src = _BLOCK_SUBNET[:, None]  # [8, 1]
    count = topo.green_dest_count[phase, src]
    pick = jnp.minimum((u[..., 1] * count).astype(jnp.int32), jnp.maximum(count - 1, 0))  # [8, 10]
    dest = topo.green_dest[phase, src, pick]
    dsub = _host_subnet(dest)
    either = _blocks_of(blocks | blocks.T)  # [8, 9]: (src -> d) or (d -> src) blocked
    blocked = (either[:, None, :] & (dsub[..., None] == jnp.arange(C.N_SUBNETS))).any(-1)
    as_fail = access & blocked
    fp_net = access & ~as_fail & (u[..., 2] < C.P_GREEN_FP)
    dest_event = jnp.where(as_fail | fp_net, dest, C.N_HOSTS).reshape(-1)
    net = hosts.net_event.at[dest_event].set(True, mode="drop")
    on_users = jnp.concatenate([jnp.zeros((C.N_BLOCKS, C.MAX_SERVERS), bool), fp_proc], 1).reshape(-1)
    proc = hosts.proc_event | jnp.pad(on_users, (0, C.N_HOSTS - C.N_HOST_SLOTS))

    def per_zone(x):  # failures per block, placed at the block's subnet (0 for the internet)
        per_block = x.sum(1).astype(jnp.int32)
        return jnp.concatenate([per_block[:_INET], jnp.zeros(1, jnp.int32), per_block[_INET:]])

    phished = phished.reshape(-1)
    out = GreenOutcome(lwf=per_zone(lw_fail), asf=per_zone(as_fail), phished=phished)
    return hosts.replace(net_event=net, proc_event=proc), out
