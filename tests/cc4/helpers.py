"""Builders for hand-constructed CC4 states used by the rule tests."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from acdzero_jax.envs.cc4 import CC4Config, CC4Env, constants as C
from acdzero_jax.envs.cc4 import actions as A
from acdzero_jax.envs.cc4 import red as red_mod

SLEEP = jnp.asarray(A.SLEEP_INDEX)
NO_MSG = jnp.zeros((C.N_BLUE, C.MESSAGE_BITS), bool)

# Compiled once per test session and shared by the rule tests (compiling a step costs seconds).
ENV = CC4Env()
RESET = jax.jit(ENV.reset)
STEP = jax.jit(ENV.step)
QUIET_ENV = CC4Env(CC4Config(green=False))  # red only: no green noise in events/rewards
QUIET_STEP = jax.jit(QUIET_ENV.step)


QUIET_STEP_MANY = jax.jit(jax.vmap(QUIET_ENV.step, in_axes=(None, None, None, 0)))
STEP_MANY = jax.jit(jax.vmap(ENV.step, in_axes=(None, None, None, 0)))


def step_many(state, n, actions=None, seed=0, green=False):
    """The same step from one state under ``n`` different keys (red only unless ``green``)."""
    actions = SLEEP if actions is None else actions
    f = STEP_MANY if green else QUIET_STEP_MANY
    return f(state, actions, NO_MSG, jax.random.split(jax.random.key(seed), n))


def step(state, actions=None, key=0, quiet=False):
    actions = SLEEP if actions is None else actions
    return (QUIET_STEP if quiet else STEP)(state, actions, NO_MSG, jax.random.key(key))


def env(red=True, green=True) -> CC4Env:
    return CC4Env(CC4Config(red=red, green=green))


def reset(seed: int = 0):
    return RESET(jax.random.key(seed))


def full_topology(state):
    """Make every host slot exist (6 servers, 10 users per subnet); keeps services as drawn."""
    topo = state.topo
    exists = jnp.ones(C.N_HOSTS, bool)
    base = topo.base_services.at[:, C.SVC_SSHD].set(jnp.asarray(C.HOST_K >= 0))
    base = base.at[:, C.SVC_OT].set(jnp.asarray(C.HOST_IS_OT))
    from acdzero_jax.envs.cc4.topology import snapshot_services
    topo = topo.replace(host_exists=exists, base_services=base, action_mask=A.action_mask(exists),
                        red_local_exists=jnp.asarray(C.RED_LOCAL_VALID))
    return state.replace(topo=topo, hosts=state.hosts.replace(svc=snapshot_services(topo)))


def set_services(state, slot, services):
    """Set the snapshot + current services of a host (list of service indices)."""
    row = np.zeros(C.N_SERVICES, bool)
    row[list(services)] = True
    base = state.topo.base_services.at[slot].set(jnp.asarray(row))
    svc = state.hosts.svc.at[slot].set(jnp.where(jnp.asarray(row), 100, -1).astype(jnp.int8))
    return state.replace(topo=state.topo.replace(base_services=base), hosts=state.hosts.replace(svc=svc))


def add_session(state, agent, slot, abstract=False, root=False, detected=False, t=0, pid=None):
    """A red session of ``agent`` on host ``slot``; its process gets ``pid`` (default: one above
    the host's live top, as a new process would, with increment 1) and, if ``detected``, the PID
    goes on the monitoring agent's suspicious-PID list."""
    from acdzero_jax.envs.cc4 import pids

    if pid is None:
        pid = int(pids.live_top(state.red.sess_host, state.red.sess_alive, state.red.sess_pid,
                                state.hosts.decoy_pids)[slot]) + 1
    red, ov = red_mod.allocate(state.red, jnp.array([agent]), jnp.array([slot]), jnp.array([True]),
                               jnp.array([abstract]), jnp.array([pid]), jnp.int32(t), CC4Config())
    assert int(ov) == 0
    if detected:
        state = list_pid(state, slot, pid)
    sid = int(jnp.max(jnp.where(red.sess_alive[agent], jnp.arange(red.sess.shape[1]), -1)))
    if root:
        red = red.replace(sess=red.sess.at[agent, sid].set(red.sess[agent, sid] | (1 << 10)))
    red = red.replace(active=red.active.at[agent].set(True),
                      known_ids=red.known_ids.at[agent, sid].set(red.known_ids[agent, sid] | abstract))
    return state.replace(red=red), sid


def list_pid(state, slot, pid):
    """``state`` with ``pid`` on the suspicious-PID list of host ``slot``."""
    from acdzero_jax.envs.cc4 import pids

    sus = pids.set_bits(state.hosts.sus_pids, jnp.array([slot]), jnp.array([pid]), jnp.array([True]))
    return state.replace(hosts=state.hosts.replace(sus_pids=sus))


def local(agent, slot) -> int:
    l = int(C.RED_G2L[agent, slot])
    assert l >= 0, f"slot {slot} not reachable by red_agent_{agent}"
    return l


def set_host_state(state, agent, slot, hs):
    return state.replace(red=state.red.replace(host_state=state.red.host_state.at[agent, local(agent, slot)].set(hs)))


def force_red_action(state, agent, verb, slot=None, session=0, subnet=0, remaining=1):
    """Make red agent ``agent`` execute ``verb`` this step (its tick comes after the intake)."""
    red = state.red
    red = red.replace(
        act_verb=red.act_verb.at[agent].set(verb),
        act_host=red.act_host.at[agent].set(local(agent, slot) if slot is not None else 0),
        act_subnet=red.act_subnet.at[agent].set(subnet),
        act_session=red.act_session.at[agent].set(session),
        act_remaining=red.act_remaining.at[agent].set(remaining),  # decide() ticks once: 1 -> executes now
    )
    return state.replace(red=red)


def quiet_red(state):
    """Deactivate every red agent and remove all sessions (for blue/green tests)."""
    red = state.red
    return state.replace(red=red.replace(active=jnp.zeros_like(red.active), sess=jnp.zeros_like(red.sess),
                                         pm_used=jnp.zeros_like(red.pm_used),
                                         act_verb=jnp.full_like(red.act_verb, C.R_SLEEP),
                                         act_remaining=jnp.zeros_like(red.act_remaining)))


def blue_action(agent, verb, slot=None, pair=None):
    a = np.array(A.SLEEP_INDEX)
    a[agent] = A.action_index(agent, verb, slot=slot, pair=pair)
    return jnp.asarray(a)


def slot_of(subnet, kind, k):
    """Global slot of ``server_host_k`` (kind='server') or ``user_host_k`` of a subnet."""
    base = int(C.SERVER0_SLOT[subnet])
    return base + (k if kind == "server" else C.MAX_SERVERS + k)


def random_play(fields, policy, seed, n_envs, steps=499):
    """``fields(state, ts)`` after every step of ``n_envs`` episodes of ``policy`` (a reference
    policy ``(obs, mask, key) -> actions``), stacked ``[n_envs, steps, ...]`` on the host."""
    def one(key):
        k0, k1 = jax.random.split(key)
        state, ts = ENV.reset(k0)

        def body(carry, k):
            state, ts = carry
            ka, ks = jax.random.split(k)
            state, ts = ENV.step(state, policy(ts.observation, ts.observation.action_mask, ka), NO_MSG, ks)
            return (state, ts), fields(state, ts)

        return jax.lax.scan(body, (state, ts), jax.random.split(k1, steps))[1]

    return jax.device_get(jax.jit(jax.vmap(one))(jax.random.split(jax.random.key(seed), n_envs)))
