"""The blue action layout: one flat index space per agent, exactly the original's (spec §8.3).

Agents 0-3 have 82 actions, agent 4 has 242; everything is padded to ``MAX_ACTIONS = 242`` so the
five agents share one array. This module is the single place that maps an index to
``(verb, target host slot, block pair)``; the simulator, observation builders, policies and the
CybORG adapter all import it.

Layout for an agent with ``n`` subnets (``n = 1`` or ``3``), ``m = 16 n`` host slots and
``q = 8 n`` (to, from) subnet pairs::

    [0, m)                      Analyse(slot)
    m                           Monitor
    [m+1, 2m+1)                 Remove(slot)
    [2m+1, 3m+1)                Restore(slot)
    3m+1                        Sleep
    [3m+2, 3m+2+q)              AllowTrafficZone(to=own subnet, from=other)
    [3m+2+q, 3m+2+2q)           BlockTrafficZone(to=own subnet, from=other)
    [3m+2+2q, 4m+2+2q)          DeployDecoy(slot)
    [4m+2+2q, 242)              padding (agents 0-3): executes Sleep, always masked

Within a verb, host slots run over the agent's subnets in sorted order (agent 4: ADM, OFF, PAZ),
16 slots each (server_host_0..5, user_host_0..9); pairs run over the agent's subnets ("to"), then
the 8 other subnets ("from") in sorted order, internet included.

Action mask (``action_mask``): False exactly for host actions on slots whose host does not exist
this episode, and for padding; these indices execute Sleep, as in the original. The mask does not
depend on whether the agent is busy: a submission while an earlier action is still running is
accepted and silently discarded by the simulator (spec §3.2), exactly as CybORG does.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from acdzero_jax.envs.cc4 import constants as C

MAX_ACTIONS = 242


def n_actions(agent: int) -> int:
    n = len(C.BLUE_SUBNETS[agent])
    return 4 * 16 * n + 2 + 2 * 8 * n


N_ACTIONS = np.array([n_actions(i) for i in range(C.N_BLUE)], dtype=np.int32)  # [82,82,82,82,242]
MAX_AGENT_SLOTS = 48  # host slots of agent 4


def agent_slots(agent: int) -> np.ndarray:
    """Global host slots of the agent's subnets, in its action order."""
    return np.concatenate([C.SERVER0_SLOT[s] + np.arange(16) for s in C.BLUE_SUBNETS[agent]]).astype(np.int32)


def agent_pairs(agent: int) -> np.ndarray:
    """(to, from) subnet pairs of the agent's Block/Allow actions, in action order. [q, 2]."""
    pairs = []
    for to in C.BLUE_SUBNETS[agent]:
        for frm in range(C.N_SUBNETS):
            if frm != to:
                pairs.append((to, frm))
    return np.array(pairs, dtype=np.int32)


def _build_tables():
    verb = np.full((C.N_BLUE, MAX_ACTIONS), C.B_SLEEP, dtype=np.int32)
    host = np.full((C.N_BLUE, MAX_ACTIONS), -1, dtype=np.int32)
    pair_to = np.full((C.N_BLUE, MAX_ACTIONS), -1, dtype=np.int32)
    pair_from = np.full((C.N_BLUE, MAX_ACTIONS), -1, dtype=np.int32)
    local = np.full((C.N_BLUE, MAX_ACTIONS), -1, dtype=np.int32)  # slot / pair index within the verb
    padding = np.ones((C.N_BLUE, MAX_ACTIONS), dtype=bool)
    for a in range(C.N_BLUE):
        slots, pairs = agent_slots(a), agent_pairs(a)
        m, q = len(slots), len(pairs)
        i = 0

        def put_hosts(v):
            nonlocal i
            verb[a, i:i + m], host[a, i:i + m], local[a, i:i + m] = v, slots, np.arange(m)
            i += m

        def put_one(v):
            nonlocal i
            verb[a, i] = v
            i += 1

        def put_pairs(v):
            nonlocal i
            verb[a, i:i + q], pair_to[a, i:i + q], pair_from[a, i:i + q] = v, pairs[:, 0], pairs[:, 1]
            local[a, i:i + q] = np.arange(q)
            i += q

        put_hosts(C.B_ANALYSE)
        put_one(C.B_MONITOR)
        put_hosts(C.B_REMOVE)
        put_hosts(C.B_RESTORE)
        put_one(C.B_SLEEP)
        put_pairs(C.B_ALLOW)
        put_pairs(C.B_BLOCK)
        put_hosts(C.B_DECOY)
        assert i == N_ACTIONS[a]
        padding[a, :i] = False
    return verb, host, pair_to, pair_from, local, padding


ACTION_VERB, ACTION_HOST, ACTION_PAIR_TO, ACTION_PAIR_FROM, ACTION_LOCAL, ACTION_IS_PADDING = _build_tables()
SLEEP_INDEX = np.array([int(np.where((ACTION_VERB[a] == C.B_SLEEP) & ~ACTION_IS_PADDING[a])[0][0])
                        for a in range(C.N_BLUE)], dtype=np.int32)  # [49, 49, 49, 49, 145]
MONITOR_INDEX = np.array([int(np.where(ACTION_VERB[a] == C.B_MONITOR)[0][0]) for a in range(C.N_BLUE)],
                         dtype=np.int32)
ACTION_HOST_OR_0 = np.maximum(ACTION_HOST, 0)  # [5, A]: an index into per-host arrays (0 for non-host actions)
ACTION_ON_SERVER = C.HOST_IS_SERVER[ACTION_HOST_OR_0] & (ACTION_HOST >= 0)  # [5, A]: a host action on a server


def verb_mask(verb: int) -> np.ndarray:
    """bool[5, A]: the agents' (non-padding) actions of ``verb`` -- the tables rule sets gather with."""
    return (ACTION_VERB == verb) & ~ACTION_IS_PADDING


def first_index(agent: int, verb: int) -> int:
    """Index of the first action of ``verb`` for ``agent`` (e.g. Restore of the agent's slot 0)."""
    return int(np.where((ACTION_VERB[agent] == verb) & ~ACTION_IS_PADDING[agent])[0][0])


def action_index(agent: int, verb: int, slot: int | None = None, pair: tuple[int, int] | None = None) -> int:
    """Flat index of (verb, global host slot) or (verb, (to, from) subnet pair) for ``agent``."""
    ok = (ACTION_VERB[agent] == verb) & ~ACTION_IS_PADDING[agent]
    if slot is not None:
        ok &= ACTION_HOST[agent] == slot
    if pair is not None:
        ok &= (ACTION_PAIR_TO[agent] == pair[0]) & (ACTION_PAIR_FROM[agent] == pair[1])
    idx = np.where(ok)[0]
    if len(idx) != 1:
        raise ValueError(f"no unique action for agent {agent}, verb {C.BLUE_VERB_NAMES[verb]}, "
                         f"slot {slot}, pair {pair}")
    return int(idx[0])


def decode(agent: int, index: int) -> tuple[str, int, int, int]:
    """(verb name, host slot or -1, to-subnet or -1, from-subnet or -1) of an index (host-side)."""
    if not 0 <= index < MAX_ACTIONS:
        raise ValueError(f"action index {index} out of range [0, {MAX_ACTIONS})")
    if ACTION_IS_PADDING[agent, index]:
        return ("Sleep(padding)", -1, -1, -1)
    return (C.BLUE_VERB_NAMES[ACTION_VERB[agent, index]], int(ACTION_HOST[agent, index]),
            int(ACTION_PAIR_TO[agent, index]), int(ACTION_PAIR_FROM[agent, index]))


def action_label(agent: int, index: int) -> str:
    """Human-readable label in the style of CybORG's ``action_labels``."""
    verb, host, to, frm = decode(agent, index)
    if host >= 0:
        return f"{verb} {C.host_name(host)}"
    if to >= 0:
        return f"{verb} {C.SUBNET_NAMES[to]} <- {C.SUBNET_NAMES[frm]}"
    return verb


def action_mask(host_exists: jnp.ndarray) -> jnp.ndarray:
    """bool[5, 242] valid-action mask for one episode, from ``host_exists`` (bool[137])."""
    host_ok = jnp.where(jnp.asarray(ACTION_HOST) >= 0, host_exists[jnp.maximum(jnp.asarray(ACTION_HOST), 0)], True)
    return host_ok & ~jnp.asarray(ACTION_IS_PADDING)


def one_of_each_verb(mask: jnp.ndarray, verbs, key) -> tuple[jnp.ndarray, jnp.ndarray]:
    """``(actions int32[5, V], has bool[5, V])``: for each agent and each verb of ``verbs`` (blue
    verb ids, ``C.B_*``), one of the agent's valid actions of that verb (``mask`` bool[5, 242])
    drawn uniformly with ``key``; ``has`` is False where the agent has none (its entry is then 0)."""
    import jax

    verbs = jnp.asarray(verbs, jnp.int32)
    of_verb = (jnp.asarray(ACTION_VERB)[:, None, :] == verbs[None, :, None]) & mask[:, None, :]  # [5, V, 242]
    u = jax.random.uniform(key, of_verb.shape)
    pick = jnp.argmax(jnp.where(of_verb, u, -1.0), axis=-1).astype(jnp.int32)
    return pick, of_verb.any(-1)


def explore_classes(actions: jnp.ndarray, mask: jnp.ndarray, key, epsilon) -> jnp.ndarray:
    """Epsilon-exploration over the action classes: each agent's action (int32[5], flat) is, with
    probability ``epsilon``, replaced by a valid action of a class (blue verb) drawn uniformly among
    the classes it has a valid action of, the action drawn uniformly within that class. A busy
    agent's submission is discarded by the simulator anyway, so no agent is treated apart."""
    import jax

    k_coin, k_verb, k_act = jax.random.split(key, 3)
    picks, has = one_of_each_verb(mask, np.arange(C.N_BLUE_VERBS), k_act)  # [5, 8]
    verb = jax.random.categorical(k_verb, jnp.where(has, 0.0, -jnp.inf), axis=-1)  # uniform over the classes
    drawn = jnp.take_along_axis(picks, verb[:, None], axis=1)[:, 0]
    return jnp.where(jax.random.uniform(k_coin, actions.shape) < epsilon, drawn, actions).astype(actions.dtype)
