"""The CC4 environment: a Jumanji-style functional API over pure JAX arrays.

>>> env = CC4Env()
>>> state, ts = env.reset(jax.random.key(0))
>>> state, ts = env.step(state, actions, messages, jax.random.key(1))   # int32[5], bool[5, 8]

``reset`` draws a fresh topology; ``step`` executes one step of the original's loop (spec §3.2):

1. mission phase from ``t``; 2. action intake (blue from ``actions``, red from its FSM); 3. ticks;
4. execution: blue Block/Allow, other blue actions, green users, red agents; 5. red session
re-assignment and (de)activation; 6. end-of-turn Monitor (events of this step become the
observation bits) and RedSessionCheck; 7. ``t += 1``, reward, messages delivered.

An episode executes ``cfg.steps - 1`` (= 499) steps; the last timestep has ``step_type == LAST``
and ``discount == 0``. The official score sums the rewards of the first 498 steps
(:func:`acdzero_jax.envs.cc4.scoring.episode_score`). Both functions are pure and jit/vmap-able;
state shapes never depend on the topology.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from acdzero_jax.envs.cc4 import actions as A
from acdzero_jax.envs.cc4 import blue as blue_mod
from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4 import green as green_mod
from acdzero_jax.envs.cc4 import red as red_mod
from acdzero_jax.envs.cc4.state import (
    FIRST, LAST, MID, BlueObservation, CC4Config, CC4State, StepInfo, TimeStep, phase_of,
)
from acdzero_jax.envs.cc4.sampling import uniforms16
from acdzero_jax.envs.cc4.topology import initial_state, sample_topology

_REWARD = jnp.asarray(C.REWARD_TABLE)
_HOST_SUBNET = jnp.asarray(C.HOST_SUBNET)


def _check(name, x, shape, kinds):
    x = jnp.asarray(x)
    if x.shape != shape:
        raise ValueError(f"CC4Env.step: `{name}` must have shape {shape}, got {x.shape}")
    if x.dtype.kind not in kinds:
        raise TypeError(f"CC4Env.step: `{name}` must have dtype kind {kinds!r}, got {x.dtype}")
    return x


class CC4Env:
    """CAGE Challenge 4 with 5 blue agents, red agents (``config.red_team``) and green users, in pure JAX.

    The object only holds static configuration; all state is in :class:`CC4State`.
    """

    n_agents = C.N_BLUE
    n_actions = A.MAX_ACTIONS
    message_bits = C.MESSAGE_BITS

    def __init__(self, config: CC4Config | None = None):
        self.config = config or CC4Config()

    def __repr__(self):
        return f"CC4Env({self.config})"

    # -----------------------------------------------------------------------------------------
    def reset(self, key: jax.Array) -> tuple[CC4State, TimeStep]:
        k_topo, k_init = jax.random.split(key)
        topo = sample_topology(k_topo)
        state = initial_state(k_init, topo, self.config)
        info = self._empty_info(state)
        ts = TimeStep(step_type=jnp.int32(FIRST), reward=jnp.float32(0.0), discount=jnp.float32(1.0),
                      observation=self.observe(state), extras=info)
        return state, ts

    def action_mask(self, state: CC4State) -> jax.Array:
        """bool[5, 242]: valid actions this episode (False: absent host slots and padding)."""
        return state.topo.action_mask

    def observe(self, state: CC4State) -> BlueObservation:
        return BlueObservation(
            phase=phase_of(jnp.maximum(state.t - 1, 0), self.config.steps),
            t=state.t, blocks=state.blue.blocks,
            proc_event=state.hosts.proc_event, net_event=state.hosts.net_event,
            messages=state.blue.messages, action_mask=self.action_mask(state),
            busy=state.blue.remaining > 0, action=state.blue.action, remaining=state.blue.remaining,
            host_exists=state.topo.host_exists & jnp.asarray(C.HOST_BLUE_KNOWN),
            decoys=state.hosts.svc[:, C.SVC_D_APACHE:] >= 0,
            found_cmd=state.blue.found_cmd, found_esc=state.blue.found_esc, analysed=state.blue.analysed,
            last_analysed=state.blue.last_analysed, last_removed=state.blue.last_removed,
            last_proc=state.blue.last_proc, last_net=state.blue.last_net,
        )

    # -----------------------------------------------------------------------------------------
    def step(self, state: CC4State, actions: jax.Array, messages: jax.Array, key: jax.Array):
        cfg = self.config
        actions = _check("actions", actions, (C.N_BLUE,), "iu").astype(jnp.int32)
        messages = _check("messages", messages, (C.N_BLUE, C.MESSAGE_BITS), "bui").astype(bool)
        t = state.t
        phase = phase_of(t, cfg.steps)
        n_red, n_green = C.N_RED * red_mod.N_RED_UNIFORMS, C.N_USER_SLOTS * green_mod.N_GREEN_UNIFORMS
        u = uniforms16(key, n_red + n_green + C.N_BLUE)
        u_red = u[:n_red].reshape(C.N_RED, red_mod.N_RED_UNIFORMS)
        u_green = u[n_red:n_red + n_green].reshape(C.N_USER_SLOTS, green_mod.N_GREEN_UNIFORMS)
        u_blue = u[n_red + n_green:]
        # PID increments (pids.py) from a key of their own, so the other draws keep their stream
        n_pid_red = red_mod.N_PID_UNIFORMS
        u_pid = uniforms16(jax.random.fold_in(key, 2), blue_mod.N_PID_UNIFORMS + n_pid_red)
        u_pid_blue, u_pid_red = u_pid[n_pid_red:].reshape(C.N_BLUE, 5), u_pid[:n_pid_red]

        # Action intake and ticks.
        with jax.named_scope("blue_intake"):
            blue, executing, index, invalid, discarded, restore_cost = blue_mod.intake(
                state.blue, actions, self.action_mask(state))
        red = state.red
        if cfg.red:
            with jax.named_scope("red_decide"):
                u_team = None if cfg.fsm_only else uniforms16(jax.random.fold_in(key, 1), 3 * C.N_RED).reshape(C.N_RED, 3)
                red = red_mod.decide(red, u_red, u_team, cfg.team_indices)
        alive_at_start = red.sess_alive

        # Execution: blue (Block/Allow first), green, red.
        hosts = state.hosts.replace(proc_event=jnp.zeros_like(state.hosts.proc_event),
                                    net_event=jnp.zeros_like(state.hosts.net_event))
        with jax.named_scope("blue_apply"):
            blue, hosts, red, exec_verb, exec_host, had_red, red_left, red_on_host, pid_overflow = blue_mod.apply(
                blue, hosts, red, state.topo, executing, index, u_blue, u_pid_blue)

        overflow = jnp.int32(0)
        lwf = asf = jnp.zeros(C.N_SUBNETS, jnp.int32)
        phished = jnp.zeros(C.N_USER_SLOTS, bool)
        if cfg.green:
            with jax.named_scope("green"):
                hosts, g = green_mod.step(hosts, red_on_host, state.topo, blue.blocks, phase, u_green)
            lwf, asf, phished = g.lwf, g.asf, g.phished

        impact_exec = impact_ok = dropped = jnp.zeros(C.N_RED, bool)
        ria = jnp.zeros(C.N_SUBNETS, jnp.int32)
        if cfg.red:
            with jax.named_scope("red_execute"):
                red, hosts, ex = red_mod.execute(red, hosts, state.topo, blue.blocks, alive_at_start, u_red, t)
            with jax.named_scope("red_end_of_step"):
                red, hosts, overflow, pid_over_red = red_mod.end_of_step(red, hosts, ex, state.topo, phished, u_red,
                                                                         u_pid_red, t, cfg)
            pid_overflow = pid_overflow + pid_over_red
            # Every executed Impact is scored (whatever its success) if its agent still has a session.
            impact_exec = ex.impact_executed & red.active
            impact_ok = ex.impact_success
            dropped = ex.dropped
            ria = jnp.zeros(C.N_SUBNETS, jnp.int32).at[_HOST_SUBNET[ex.host]].add(impact_exec.astype(jnp.int32))

        on_host = jnp.arange(C.N_HOSTS)[None] == exec_host[:, None]  # [B, H]
        analysed_now = ((exec_verb == C.B_ANALYSE)[:, None] & on_host).any(0)
        removed_now = ((exec_verb == C.B_REMOVE)[:, None] & on_host).any(0)
        restored_now = ((exec_verb == C.B_RESTORE)[:, None] & on_host).any(0)
        blue = blue.replace(messages=messages, last_proc=jnp.where(hosts.proc_event, t, blue.last_proc),
                            last_analysed=jnp.where(analysed_now, t, jnp.where(blue.analysed, blue.last_analysed, -1)),
                            last_removed=jnp.where(removed_now, t, jnp.where(restored_now, -1, blue.last_removed)),
                            last_net=jnp.where(hosts.net_event, t, blue.last_net))
        t_next = t + 1
        events = jnp.stack([lwf, asf, ria]).astype(jnp.int32)  # [3, 9]
        by_type = events.astype(jnp.float32) * _REWARD[phase].T
        reward = by_type.sum() + restore_cost.sum()

        new_state = state.replace(t=t_next, hosts=hosts, blue=blue, red=red)
        done = t_next >= cfg.episode_length
        red_user, red_root = red_mod.red_host_summary(red)
        info = StepInfo(
            phase=phase, reward_by_type=by_type, events_by_type=events, restore_cost=restore_cost.sum(),
            restore_cost_by_agent=restore_cost,
            impacts_executed=impact_exec.sum().astype(jnp.int32),
            impacts_success=impact_ok.sum().astype(jnp.int32),
            invalid_actions=invalid, discarded=discarded,
            blue_exec_verb=exec_verb, blue_exec_host=exec_host,
            blue_exec_had_red=had_red, blue_exec_red_left=red_left,
            host_red_user=red_user, host_red_root=red_root,
            host_impacted=state.topo.base_services[:, C.SVC_OT] & (hosts.svc[:, C.SVC_OT] < 0),
            host_degraded=((hosts.svc >= 0) & (hosts.svc < 100)).any(1),
            host_exists=state.topo.host_exists,
            red_sessions=red.sess_alive.sum(1).astype(jnp.int32), red_active=red.active,
            red_actions_dropped=dropped.sum().astype(jnp.int32), session_overflow=overflow,
            pid_overflow=pid_overflow,
        )
        ts = TimeStep(
            step_type=jnp.where(done, LAST, MID).astype(jnp.int32),
            reward=reward.astype(jnp.float32),
            discount=jnp.where(done, 0.0, 1.0).astype(jnp.float32),
            observation=self.observe(new_state), extras=info,
        )
        return new_state, ts

    # -----------------------------------------------------------------------------------------
    def _empty_info(self, state: CC4State) -> StepInfo:
        zb, zr, zh = jnp.zeros(C.N_BLUE, bool), jnp.zeros(C.N_RED, bool), jnp.zeros(C.N_HOSTS, bool)
        return StepInfo(
            phase=jnp.int32(0), reward_by_type=jnp.zeros((3, C.N_SUBNETS), jnp.float32),
            events_by_type=jnp.zeros((3, C.N_SUBNETS), jnp.int32), restore_cost=jnp.float32(0.0),
            restore_cost_by_agent=jnp.zeros(C.N_BLUE, jnp.float32),
            impacts_executed=jnp.int32(0), impacts_success=jnp.int32(0), invalid_actions=zb, discarded=zb,
            blue_exec_verb=jnp.zeros(C.N_BLUE, jnp.int32), blue_exec_host=jnp.full(C.N_BLUE, -1, jnp.int32),
            blue_exec_had_red=zb, blue_exec_red_left=zb,
            host_red_user=zh, host_red_root=zh, host_impacted=zh, host_degraded=zh,
            host_exists=state.topo.host_exists,
            red_sessions=state.red.sess_alive.sum(1).astype(jnp.int32), red_active=state.red.active,
            red_actions_dropped=jnp.int32(0), session_overflow=jnp.int32(0), pid_overflow=jnp.int32(0),
        )
