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
from acdzero_jax.envs.cc4.state import (
    SESS_ALIVE, SESS_HOST_MASK, SESS_PID_MASK, SESS_PID_SHIFT, SESS_ROOT, BlueState, HostState, RedState, Topology,
)

_VERB = jnp.asarray(A.ACTION_VERB)
_HOST = jnp.asarray(A.ACTION_HOST)
_PAIR_TO = jnp.asarray(A.ACTION_PAIR_TO)
_PAIR_FROM = jnp.asarray(A.ACTION_PAIR_FROM)
_DURATION = jnp.asarray(C.BLUE_DURATION)
_SLEEP = jnp.asarray(A.SLEEP_INDEX)
_AGENTS = jnp.arange(C.N_BLUE)
assert C.BLUE_SUBNETS == C.RED_SUBNETS[1:]  # blue agent b defends red agent b + 1's zone (apply)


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

    # Host actions. Each agent acts inside its own zone, so the (at most 5) targets are distinct:
    # their rows are gathered once, updated and written back with one row scatter per array,
    # and [H] masks are one-hot comparisons.
    H = C.N_HOSTS
    tgt = jnp.where(host >= 0, host, H)
    on_tgt = jnp.arange(H)[None, :] == host[:, None]  # [B, H] (no row for host -1)

    def mask_of(v):
        return (on_tgt & (verb == v)[:, None]).any(0)

    restore, analyse = mask_of(C.B_RESTORE), mask_of(C.B_ANALYSE)
    is_restore, is_remove, deploy = verb == C.B_RESTORE, verb == C.B_REMOVE, verb == C.B_DECOY
    safe = jnp.maximum(host, 0)

    # Sessions on the targets: every red session lies in its own agent's zone (exploit shells in
    # the attacker's zone, foreign shells and phishing footholds re-assigned to the zone's agent),
    # and blue agent b defends exactly red agent b + 1's zone, so only that agent's sessions
    # (a static slice of the table) can be on b's target: [B, S] instead of every session.
    sess = red.sess[1:]  # [B, S]: red agent b + 1
    alive = (sess & SESS_ALIVE) != 0
    on = alive & ((sess & SESS_HOST_MASK) == host[:, None])  # host -1 matches nothing
    had_red = on.any(1)
    sus = hosts.sus_pids[safe]  # [B, W]: the target's suspicious-PID list
    pid = (sess >> SESS_PID_SHIFT) & SESS_PID_MASK
    listed = ((jnp.take_along_axis(sus, pid >> 5, axis=1) >> (pid & 31).astype(jnp.uint32)) & 1) == 1
    kill = on & (is_restore[:, None] | (is_remove[:, None] & listed & ((sess & SESS_ROOT) == 0)))
    red = delete_sessions(red, jnp.concatenate([jnp.zeros_like(kill[:1]), kill]))
    red_on_host = any_red_on_host(red)
    left = on & ~kill
    red_left = left.any(1)

    # Processes of decoys: Restore removes them all; Remove kills the listed ones (none is root's)
    # and restarts a killed service's process with a new PID, in increasing PID order.
    dp = hosts.decoy_pids[safe]  # [B, W]
    dp = jnp.where(is_restore[:, None], jnp.uint32(0), jnp.where(is_remove[:, None], dp & ~sus, dp))
    svc_pid = hosts.decoy_svc_pid[safe]  # [B, 4]
    svc_pid = jnp.where(is_restore[:, None], -1, svc_pid)
    restart = is_remove[:, None] & (svc_pid >= 0) & pids.row_test(sus, svc_pid)
    red_top = jnp.where(left, pid, 0).max(1)
    top = jnp.maximum(red_top, jnp.maximum(pids.highest(dp), 0))  # after the kills
    # restart j comes before restart k iff its PID is lower (ties: kind order, a stable sort)
    key = jnp.where(restart, svc_pid, pids.MAX_OFFSET + 1)
    kinds = jnp.arange(4)
    before = (key[:, :, None] < key[:, None, :]) | ((key[:, :, None] == key[:, None, :])
                                                    & (kinds[:, None] <= kinds[None, :]))  # [B, j, k]
    inc = jnp.where(restart, pids.increment(u_pid[:, 1:]), 0)
    new_pid = top[:, None] + jnp.where(before, inc[:, :, None], 0).sum(1)
    top = top + inc.sum(1)
    decoy_pid = top + pids.increment(u_pid[:, 0])
    over = ((restart & (new_pid > pids.MAX_OFFSET)).sum() + (deploy & (decoy_pid > pids.MAX_OFFSET)).sum())
    new_pid, decoy_pid = jnp.minimum(new_pid, pids.MAX_OFFSET), jnp.minimum(decoy_pid, pids.MAX_OFFSET)
    svc_pid = jnp.where(restart, new_pid, svc_pid)
    for k in range(4):  # at most 4 restarts per agent: one bit each
        dp = pids.row_set(dp, new_pid[:, k], restart[:, k] & (host >= 0))

    snapshot = jnp.where(topo.base_services[safe], 100, -1).astype(jnp.int8)  # [B, 9]
    svc_rows = jnp.where(is_restore[:, None], snapshot, hosts.svc[safe])

    # DeployDecoy: uniform among compatible kinds (Apache, Tomcat, Haraka, Vsftpd).
    row = svc_rows >= 0  # [B, 9]
    compatible = jnp.stack([
        ~(row[:, C.SVC_APACHE] | row[:, C.SVC_D_APACHE] | row[:, C.SVC_D_VSFTPD]),
        ~row[:, C.SVC_D_TOMCAT],
        ~(row[:, C.SVC_SMTP] | row[:, C.SVC_D_HARAKA]),
        jnp.ones(C.N_BLUE, bool),
    ], axis=1)
    kind, _ = choose_uniform(compatible, u)
    new_decoy = deploy[:, None] & (kinds[None, :] == kind[:, None])  # [B, 4]
    svc_rows = svc_rows.at[:, C.SVC_D_APACHE:].set(jnp.where(new_decoy, jnp.int8(100), svc_rows[:, C.SVC_D_APACHE:]))
    svc = hosts.svc.at[tgt].set(svc_rows, mode="drop")
    svc_pid = jnp.where(new_decoy, decoy_pid[:, None], svc_pid)
    dp = pids.row_set(dp, decoy_pid, deploy)

    hosts = hosts.replace(
        svc=svc,
        cmd_file=hosts.cmd_file & ~restore, esc_file=hosts.esc_file & ~restore,
        decoy_pids=hosts.decoy_pids.at[tgt].set(dp, mode="drop"),
        decoy_svc_pid=hosts.decoy_svc_pid.at[tgt].set(svc_pid, mode="drop"),
    )
    blue = blue.replace(
        blocks=blocks,
        found_cmd=jnp.where(analyse, hosts.cmd_file, blue.found_cmd & ~restore),
        found_esc=jnp.where(analyse, hosts.esc_file, blue.found_esc & ~restore),
        analysed=(blue.analysed | analyse) & ~restore,
        last_proc=jnp.where(restore, -1, blue.last_proc), last_net=jnp.where(restore, -1, blue.last_net),
    )
    return blue, hosts, red, verb, host, had_red, red_left, red_on_host, over.astype(jnp.int32)
