"""Blue action intake and effects (spec §3.2, §4).

Intake: an index that is out of range or masked executes Sleep (counted in ``info``). A
submission made while the agent's previous action is still running is discarded; a submitted
Restore costs -1 even then (spec §7, §10.2). Durations: Analyse 2, Remove 3, Restore 5,
DeployDecoy 2, everything else 1; the effect happens at the execution tick.

Effects, executed before green and red in the step (Block/Allow first):

* Block/Allow add/remove the ordered pair (from -> own subnet) in the block table.
* Remove kills every process on the host whose PID is on the monitoring agent's suspicious-PID
  list and whose owner is not root (pids.py): unprivileged red sessions -- their creation was
  detected, or they reuse the PID of a shell that was -- and decoy processes; a killed decoy
  service's process is restarted at once with a new PID.
* Restore resets the host to its snapshot: services (OTService on, reliability 100), no decoys
  (and none of their processes), no files, and deletes every red session on it.
* DeployDecoy adds a decoy chosen uniformly among the compatible kinds: Apache (nothing on 80),
  Tomcat (nothing on 443), Haraka (nothing on 25), Vsftpd (always; listens on 80; re-deploying
  it resets its service's reliability; the older process keeps running without its service).
  The decoy's process gets a new PID.
* Analyse reports the host's red files (cmd.sh, escalate.sh). The original's flat wrapper does not
  show it; the graph observation keeps the last result per host (cleared by the agent's Restore).
* Monitor (explicit) is a no-op: the end-of-turn Monitor already collects every event.
"""
from __future__ import annotations

import jax.numpy as jnp

from acdzero_jax.envs.cc4 import actions as A
from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4 import pids
from acdzero_jax.envs.cc4.red import any_red_on_host, delete_sessions
from acdzero_jax.envs.cc4.sampling import choose_uniform
from acdzero_jax.envs.cc4.state import BlueState, HostState, RedState, Topology

_VERB = jnp.asarray(A.ACTION_VERB)
_HOST = jnp.asarray(A.ACTION_HOST)
_PAIR_TO = jnp.asarray(A.ACTION_PAIR_TO)
_PAIR_FROM = jnp.asarray(A.ACTION_PAIR_FROM)
_DURATION = jnp.asarray(C.BLUE_DURATION)
_SLEEP = jnp.asarray(A.SLEEP_INDEX)
_AGENTS = jnp.arange(C.N_BLUE)


def intake(blue: BlueState, actions, action_mask):
    """Returns ``(blue, executing[B], exec_index[B], invalid[B], discarded[B], restore_cost[B])``
    (``restore_cost``: each agent's charge for a submitted Restore, spec §7)."""
    in_range = (actions >= 0) & (actions < A.MAX_ACTIONS)
    safe = jnp.clip(actions, 0, A.MAX_ACTIONS - 1)
    valid = in_range & action_mask[_AGENTS, safe]
    submitted = jnp.where(valid, safe, _SLEEP)
    verb = _VERB[_AGENTS, submitted]
    restore_cost = C.RESTORE_COST * (verb == C.B_RESTORE).astype(jnp.float32)

    idle = blue.remaining <= 0
    action = jnp.where(idle, submitted, blue.action)
    remaining = jnp.where(idle, _DURATION[verb], blue.remaining) - 1
    executing = remaining < 1
    blue = blue.replace(action=action, remaining=jnp.maximum(remaining, 0))
    return blue, executing, action, ~valid, ~idle, restore_cost


N_PID_UNIFORMS = C.N_BLUE * 5  # per agent: its decoy's PID, or up to 4 restarted decoy services


def apply(blue: BlueState, hosts: HostState, red: RedState, topo: Topology, executing, index, u, u_pid):
    """Execute the blue actions of this tick. ``u``: float[B] uniforms (decoy choice); ``u_pid``:
    float[B, 5] (PID increments of the agent's new decoy process or restarted decoy services).

    Returns ``(blue, hosts, red, exec_verb, exec_host, had_red, red_left, red_on_host, pid_overflow)``.
    """
    verb = jnp.where(executing, _VERB[_AGENTS, index], C.B_SLEEP)
    host = jnp.where(executing, _HOST[_AGENTS, index], -1)
    to, frm = _PAIR_TO[_AGENTS, index], _PAIR_FROM[_AGENTS, index]

    # Block / Allow (priority 1).
    nine = jnp.arange(C.N_SUBNETS)
    pair = (frm[:, None, None] == nine[None, :, None]) & (to[:, None, None] == nine[None, None, :])
    block_set = ((verb == C.B_BLOCK)[:, None, None] & pair).any(0)
    allow_set = ((verb == C.B_ALLOW)[:, None, None] & pair).any(0)
    blocks = (blue.blocks | block_set) & ~allow_set

    # Host actions: masks over host slots (each agent acts inside its own zone).
    H = C.N_HOSTS
    tgt = jnp.where(host >= 0, host, H)

    def mask_of(v):
        return jnp.zeros(H, bool).at[tgt].set(verb == v, mode="drop")

    restore, remove, decoy, analyse = (mask_of(v) for v in (C.B_RESTORE, C.B_REMOVE, C.B_DECOY, C.B_ANALYSE))
    safe = jnp.maximum(host, 0)
    had_red = any_red_on_host(red)[safe] & (host >= 0)

    # Sessions on the (at most 5) targets, by comparison rather than a gather per session.
    sess_host = red.sess_host[:, :, None]  # [R, S, 1]
    on_restore = (sess_host == jnp.where(verb == C.B_RESTORE, host, -1)[None, None, :]).any(-1)
    on_remove = (sess_host == jnp.where(verb == C.B_REMOVE, host, -1)[None, None, :]).any(-1)
    listed = pids.test_bits(hosts.sus_pids, red.sess_host, red.sess_pid)
    kill = on_restore | (on_remove & listed & ~red.sess_root)
    red = delete_sessions(red, kill)
    red_on_host = any_red_on_host(red)
    red_left = red_on_host[safe] & (host >= 0)

    # Processes of decoys: Restore removes them all; Remove kills the listed ones (none is root's)
    # and restarts a killed service's process with a new PID, in increasing PID order.
    is_remove = (verb == C.B_REMOVE)[:, None]
    dp = hosts.decoy_pids[safe]  # [B, W]
    sus = hosts.sus_pids[safe]
    dp = jnp.where((verb == C.B_RESTORE)[:, None], jnp.uint32(0), jnp.where(is_remove, dp & ~sus, dp))
    svc_pid = hosts.decoy_svc_pid[safe]  # [B, 4]
    svc_pid = jnp.where((verb == C.B_RESTORE)[:, None], -1, svc_pid)
    restart = is_remove & (svc_pid >= 0) & pids.test_bits(hosts.sus_pids, safe[:, None], svc_pid)
    decoy_pids = hosts.decoy_pids.at[jnp.where(host >= 0, host, H)].set(dp, mode="drop")
    top = pids.live_top(red.sess_host, red.sess_alive, red.sess_pid, decoy_pids)[safe]  # after the kills
    order = jnp.argsort(jnp.where(restart, svc_pid, pids.MAX_OFFSET + 1), axis=1)  # restarts first, by PID
    rank = jnp.argsort(order, axis=1)
    inc = jnp.where(restart, pids.increment(u_pid[:, 1:]), 0)
    inc_sorted = jnp.take_along_axis(inc, order, axis=1)
    new_pid = top[:, None] + jnp.take_along_axis(jnp.cumsum(inc_sorted, axis=1), rank, axis=1)
    top = top + inc.sum(1)
    deploy = verb == C.B_DECOY
    decoy_pid = top + pids.increment(u_pid[:, 0])
    over = ((restart & (new_pid > pids.MAX_OFFSET)).sum() + (deploy & (decoy_pid > pids.MAX_OFFSET)).sum())
    new_pid, decoy_pid = jnp.minimum(new_pid, pids.MAX_OFFSET), jnp.minimum(decoy_pid, pids.MAX_OFFSET)
    svc_pid = jnp.where(restart, new_pid, svc_pid)
    for k in range(4):  # at most 4 restarts per agent: one bit each
        decoy_pids = pids.set_bits(decoy_pids, safe, new_pid[:, k], restart[:, k] & (host >= 0))

    snapshot = jnp.where(topo.base_services[safe], 100, -1).astype(jnp.int8)  # [B, 9]
    svc = hosts.svc.at[jnp.where(verb == C.B_RESTORE, host, H)].set(snapshot, mode="drop")

    # DeployDecoy: uniform among compatible kinds (Apache, Tomcat, Haraka, Vsftpd).
    row = svc[safe] >= 0  # [B, 9]
    compatible = jnp.stack([
        ~(row[:, C.SVC_APACHE] | row[:, C.SVC_D_APACHE] | row[:, C.SVC_D_VSFTPD]),
        ~row[:, C.SVC_D_TOMCAT],
        ~(row[:, C.SVC_SMTP] | row[:, C.SVC_D_HARAKA]),
        jnp.ones(C.N_BLUE, bool),
    ], axis=1)
    kind, _ = choose_uniform(compatible, u)
    dtgt = jnp.where(deploy, host, H)
    svc = svc.at[dtgt, C.SVC_D_APACHE + kind].set(jnp.int8(100), mode="drop")
    svc_pid = jnp.where(deploy[:, None] & (jnp.arange(4)[None, :] == kind[:, None]), decoy_pid[:, None], svc_pid)
    decoy_pids = pids.set_bits(decoy_pids, safe, decoy_pid, deploy)

    hosts = hosts.replace(
        svc=svc,
        cmd_file=hosts.cmd_file & ~restore, esc_file=hosts.esc_file & ~restore,
        decoy_pids=decoy_pids,
        decoy_svc_pid=hosts.decoy_svc_pid.at[jnp.where(host >= 0, host, H)].set(svc_pid, mode="drop"),
    )
    blue = blue.replace(
        blocks=blocks,
        found_cmd=jnp.where(analyse, hosts.cmd_file, blue.found_cmd & ~restore),
        found_esc=jnp.where(analyse, hosts.esc_file, blue.found_esc & ~restore),
        analysed=(blue.analysed | analyse) & ~restore,
        last_proc=jnp.where(restore, -1, blue.last_proc), last_net=jnp.where(restore, -1, blue.last_net),
    )
    return blue, hosts, red, verb, host, had_red, red_left, red_on_host, over.astype(jnp.int32)
