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
from flax import struct

from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4.state import HostState, Topology

_HOST_SUBNET = jnp.asarray(C.HOST_SUBNET)
_USERS = jnp.asarray(C.USER_SLOTS)
_USER_SUBNET = jnp.asarray(C.HOST_SUBNET[C.USER_SLOTS])
_BLOCK_SUBNET = jnp.asarray(C.BLOCK_SUBNET)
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
    green = topo.host_exists[_USERS]
    access = green & (u[:, 0] < 1.0 / 3.0)
    local = green & (u[:, 0] >= 1.0 / 3.0) & (u[:, 0] < 2.0 / 3.0)

    # GreenLocalWork.
    svc = hosts.svc[_USERS].astype(jnp.int32)
    n_on = (svc >= 0).sum(1)
    loss = jnp.where(svc >= 0, 100 - svc, 0).sum(1)
    p_fail = jnp.where(n_on > 0, loss / (100.0 * jnp.maximum(n_on, 1)), 1.0)
    lw_fail = local & (u[:, 1] < p_fail)
    lw_ok = local & ~lw_fail
    fp_proc = lw_ok & (u[:, 2] < C.P_GREEN_FP)
    phished = lw_ok & (u[:, 3] < C.P_PHISHING) & ~red_on_host[_USERS] & red_on_host.any()

    # GreenAccessService.
    src = _USER_SUBNET
    count = topo.green_dest_count[phase, src]
    pick = jnp.minimum((u[:, 1] * count).astype(jnp.int32), jnp.maximum(count - 1, 0))
    dest = topo.green_dest[phase, src, pick]
    dsub = _HOST_SUBNET[dest]
    as_fail = access & (blocks[src, dsub] | blocks[dsub, src])
    fp_net = access & ~as_fail & (u[:, 2] < C.P_GREEN_FP)
    dest_event = jnp.where(as_fail | fp_net, dest, C.N_HOSTS)
    net = hosts.net_event.at[dest_event].set(True, mode="drop")
    proc = hosts.proc_event.at[_USERS].max(fp_proc)

    def per_zone(x):  # user slots come in blocks of 10 per subnet (sorted, internet excluded)
        per_block = x.reshape(C.N_BLOCKS, C.MAX_USERS).sum(1).astype(jnp.int32)
        return jnp.zeros(C.N_SUBNETS, jnp.int32).at[_BLOCK_SUBNET].set(per_block)

    out = GreenOutcome(lwf=per_zone(lw_fail), asf=per_zone(as_fail), phished=phished)
    return hosts.replace(net_event=net, proc_event=proc), out
