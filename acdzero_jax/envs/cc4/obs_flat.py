"""Flat observations in the original's BlueFlatWrapper layout (spec §8.2).

Per agent: ``[phase]``, then one block of 59 values per subnet of the agent (sorted order; agent 4:
ADM, OFF, PAZ) -- subnet one-hot (9), blocked-from bits (9: bit j = pair (j -> subnet) blocked),
comms-policy "should be blocked" row (9), process-event bit per host slot (16), network-event bit
per host slot (16) -- then the 4 x 8 message bits received from the other agents in increasing
index. 92 values for agents 0-3, 210 for agent 4; padded with zeros to 210 for batching.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4.state import BlueObservation

OBS_VERSION = 1  # the original's vector, unchanged since the first release (checkpoints record it)
BLOCK = 59
FLAT_SIZE = 210
FLAT_SIZES = np.array([1 + BLOCK * len(s) + 4 * C.MESSAGE_BITS for s in C.BLUE_SUBNETS], dtype=np.int32)  # 92 / 210

# Every agent's vector is a gather from a common source vector of 210 values:
# [phase] + blocks of its subnets (up to 3) + messages; agents with one subnet skip blocks 2-3.
_MAX_SUBNETS = 3
_AGENT_SUBNETS = np.array([list(s) + [s[0]] * (_MAX_SUBNETS - len(s)) for s in C.BLUE_SUBNETS], dtype=np.int32)


def _gather_index():
    idx = np.full((C.N_BLUE, FLAT_SIZE), -1, dtype=np.int32)
    msg0 = 1 + _MAX_SUBNETS * BLOCK
    for a, subnets in enumerate(C.BLUE_SUBNETS):
        n = 1 + BLOCK * len(subnets)
        idx[a, :n] = np.arange(n)
        idx[a, n:n + 4 * C.MESSAGE_BITS] = msg0 + np.arange(4 * C.MESSAGE_BITS)
    return idx


_GATHER = _gather_index()
_SLOT_OF = C.SERVER0_SLOT[_AGENT_SUBNETS][:, :, None] + np.arange(C.SLOTS_PER_SUBNET)  # [B, 3, 16]
_POLICY = C.POLICY_SHOULD_BLOCK  # [phase, subnet, subnet]


def flat_observation(obs: BlueObservation) -> jnp.ndarray:
    """int32[5, 210]: every agent's BlueFlatWrapper vector, zero-padded to 210."""
    subnets = jnp.asarray(_AGENT_SUBNETS)  # [B, 3]
    onehot = jnp.asarray(np.eye(C.N_SUBNETS, dtype=bool))[subnets]
    blocked_from = obs.blocks.T[subnets]  # bit j: (j -> subnet)
    policy = jnp.asarray(_POLICY)[obs.phase][subnets]
    slots = jnp.asarray(_SLOT_OF)
    blocks = jnp.concatenate([onehot, blocked_from, policy, obs.proc_event[slots], obs.net_event[slots]], axis=-1)
    received = obs.messages[jnp.asarray(C.RECEIVED_FROM)].reshape(C.N_BLUE, -1)  # [B, 32]
    source = jnp.concatenate([jnp.broadcast_to(obs.phase, (C.N_BLUE, 1)).astype(jnp.int32),
                              blocks.reshape(C.N_BLUE, -1).astype(jnp.int32), received.astype(jnp.int32)], axis=1)
    idx = jnp.asarray(_GATHER)
    return jnp.where(idx >= 0, jnp.take_along_axis(source, jnp.maximum(idx, 0), axis=1), 0)
