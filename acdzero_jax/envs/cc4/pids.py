"""Process IDs: creation, the defenders' suspicious-PID lists and reuse (spec §9.2's correction).

In the original a new process on a host gets ``max(PIDs of the host's live processes) + U{1..9}``
(``Host.create_pid``; uniform on 1..9). Killing the process with the highest PID (Remove) or a
Restore (back to the host's initial processes) lowers that maximum, so a later process can get
a PID that a killed one had -- possibly one on the monitoring agent's suspicious-PID list, which
Remove reads and which is never cleared. A later Remove then kills the new process although its
creation was never detected (a phishing foothold, an SQL-injection shell that raised no event, a
decoy).

What is modelled, exactly:

* PIDs are stored as *offsets* above the host's initial maximum (its last initial session
  process; the initial processes are never killed: every PID on a list is a shell's, created
  above all of them), so offset 0 is that maximum and a new process gets
  ``max(0, live offsets) + U{1..9}``.
* Live processes above the initial ones are red sessions' processes (exploit shells, phishing
  footholds; a re-assigned session keeps its process, PrivilegeEscalate makes its owner root) --
  the PID is part of the session record -- and decoy processes, a bitmask per host
  (``HostState.decoy_pids``) with each decoy service's current process
  (``HostState.decoy_svc_pid``; a re-deployed Vsftpd leaves the old process running without its
  service).
* The suspicious-PID list of the agent monitoring a host (``HostState.sus_pids``, a bitmask per
  host: each host is monitored by exactly one blue agent, so it is that agent's list for the
  host) gains the PID of every exploit shell whose creation raised a process event
  (SSHBruteForce always, the other exploits with p = 0.95). No other event carries a PID.
* Remove kills every live process on the host whose PID is listed and whose owner is not root:
  unprivileged red sessions (deleted with it) and decoy processes. A killed decoy *service*
  process is restarted at once with a new PID (``kill_process`` re-creates a service's process);
  its service stays as it was. Restore deletes every process created after reset.

Documented choices where the original cannot be reproduced literally:

* Offsets are capped at ``MAX_OFFSET`` (1023); a creation that would go higher gets the cap
  and is counted in ``StepInfo.pid_overflow`` (a host needs ~200 live processes above its initial
  ones for that).
* Within one Remove, the original walks its list in detection order and restarts a killed
  decoy service before it kills the next listed process; here the red sessions are killed first
  and the restarts follow in increasing PID order. Only the restarted decoys' new PIDs can
  differ (by the increments of the processes killed later), and a restarted decoy whose new
  PID is listed further down the list is not killed again in the same Remove.
* New red sessions of one step get their PIDs in the order phishing footholds, then exploit
  shells by attacking agent (the original creates footholds in the green phase and shells in the
  red phase, agent by agent); a RandomSelect Withdraw executed in the same step is applied first.

Cost (issue 32): a step reads and writes only the masks of the hosts it touches -- the rows of
blue's (at most 5, distinct) targets, gathered once and written back once, and the (at most 18)
hosts of new processes -- never all 137 hosts'. A host's live top is taken from the sessions of
the one red agent that can hold sessions there (every session lies in its own agent's zone:
exploit shells in the attacker's, foreign shells and phishing footholds re-assigned to the zone's
agent; blue agent b defends red agent b + 1's zone), a static slice or one row of the session
table instead of a scatter of all 288 records. Exactly the same PIDs as the scatter forms
(:func:`live_top`, :func:`sequential`, kept for tests and hand-built states).
"""
from __future__ import annotations

import jax.numpy as jnp
from jax import lax

from acdzero_jax.envs.cc4 import constants as C

N_WORDS = 32  # bitmask words per host: offsets 0..1023
MAX_OFFSET = 32 * N_WORDS - 1


def increment(u):
    """``U{1..9}`` from uniforms ``u`` in [0, 1) (numpy's ``integers(1, 10)``)."""
    return 1 + jnp.minimum((u * 9).astype(jnp.int32), 8)


def empty_masks():
    return jnp.zeros((C.N_HOSTS, N_WORDS), jnp.uint32)


def _word_bit(pid):
    pid = jnp.clip(pid, 0, MAX_OFFSET)
    return pid >> 5, (pid & 31).astype(jnp.uint32)


def test_bits(masks, host, pid):
    """bool[...]: ``pid`` (offsets, any shape) is set in ``masks[host]`` (``masks``: uint32[H, W])."""
    word, bit = _word_bit(pid)
    return ((masks[host, word] >> bit) & 1) == 1


def set_bits(masks, host, pid, on):
    """``masks`` with ``pid`` set in ``masks[host]`` where ``on`` (1-d requests; repeats allowed)."""
    word, bit = _word_bit(pid)
    h = jnp.clip(host, 0, C.N_HOSTS - 1)
    key = h * (MAX_OFFSET + 1) + jnp.clip(pid, 0, MAX_OFFSET)
    m = key.shape[0]
    dup = ((key[:, None] == key[None, :]) & on[None, :] & (jnp.arange(m)[None, :] < jnp.arange(m)[:, None])).any(1)
    new = on & ~dup & ~test_bits(masks, h, pid)  # an OR as an add of bits not set yet
    flag = jnp.where(new, jnp.uint32(1) << bit, jnp.uint32(0))
    return masks.at[jnp.where(new, h, C.N_HOSTS), word].add(flag, mode="drop")


# Row forms: the few hosts a step touches (blue's targets) are gathered as rows ``uint32[..., W]``
# once, updated there and written back with one row scatter (blue.apply), so no step works on all
# 137 hosts' masks.
def row_test(rows, pid):
    """bool[..., K]: ``pid[..., K]`` is set in ``rows[..., W]`` (a one-hot select per word, no gather)."""
    word, bit = _word_bit(pid)
    sel = jnp.where(jnp.arange(N_WORDS) == word[..., None], rows[..., None, :], jnp.uint32(0)).max(-1)
    return ((sel >> bit) & 1) == 1


def row_set(rows, pid, on):
    """``rows[..., W]`` with ``pid[...]`` set where ``on[...]``."""
    word, bit = _word_bit(pid)
    flag = jnp.where(on[..., None] & (jnp.arange(N_WORDS) == word[..., None]), (jnp.uint32(1) << bit)[..., None], jnp.uint32(0))
    return rows | flag


def highest(masks):
    """int32[...]: the highest set offset of each mask ``uint32[..., W]``, -1 if none."""
    nonzero = masks != 0
    top_bit = 31 - lax.clz(masks).astype(jnp.int32)  # per word; -1 for an empty word
    per_word = jnp.where(nonzero, jnp.arange(N_WORDS) * 32 + top_bit, -1)
    return per_word.max(-1)


def live_top(sess_host, sess_alive, sess_pid, decoy_pids):
    """int32[H]: the highest live offset of each host (0: only its initial processes)."""
    red_top = jnp.zeros(C.N_HOSTS, jnp.int32).at[sess_host].max(jnp.where(sess_alive, sess_pid, 0))
    return jnp.maximum(red_top, jnp.maximum(highest(decoy_pids), 0))


def sequential(top, host, mask, u):
    """PIDs of creation requests ``[M]`` on ``host`` (in request order) above each host's ``top``
    (int32[H]). Returns ``(pid[M], overflow_count)``."""
    return sequential_at(top[jnp.clip(host, 0, C.N_HOSTS - 1)], host, mask, u)


def sequential_at(top, host, mask, u):
    """:func:`sequential` with ``top[M]`` the live top of each request's host.

    A request's PID is the host's top plus its own increment and the increments of the earlier
    masked requests on the same host. Returns ``(pid[M], overflow_count)``.
    """
    inc = jnp.where(mask, increment(u), 0)
    m = host.shape[0]
    earlier = jnp.arange(m)[None, :] <= jnp.arange(m)[:, None]  # [m, m']: m' <= m
    same = (host[:, None] == host[None, :]) & earlier
    pid = top + (same * inc[None, :]).sum(1)
    over = mask & (pid > MAX_OFFSET)
    return jnp.minimum(pid, MAX_OFFSET), over.sum().astype(jnp.int32)
