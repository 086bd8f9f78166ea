"""DQN baseline on the flat BlueFlatWrapper vectors ("DQN flat" of the paper's Table I).

Independent learners, one per blue agent, parameters (and replay buffers) stacked on a leading
agent axis and ``vmap``-ped. Double DQN with a target network (hard update every
``target_period`` env-steps), epsilon-greedy exploration linearly annealed from ``eps_start`` to
``eps_end`` over ``eps_fraction`` of training, masked invalid actions. Transitions are the agents'
decisions (semi-MDP, as in ``train.py``): a transition is stored when the agent reaches its next
decision, with the discounted reward collected in between and discount ``gamma^k``; an episode's
end closes pending transitions as terminal.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from acdzero_jax.agent.agents import summary_messages
from acdzero_jax.config import DQNConfig
from acdzero_jax.envs.cc4 import CC4Config, CC4Env
from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4 import obs_graph as G
from acdzero_jax.envs.cc4.obs_flat import FLAT_SIZE, flat_observation
from acdzero_jax.envs.cc4.wrappers import VecCC4
from acdzero_jax.agent.search import masked_logits
from acdzero_jax.training.trainer import Trainer, scan_updates

A = G.N_GRAPH_ACTIONS


class QNet(nn.Module):
    hidden: int

    @nn.compact
    def __call__(self, x):
        x = nn.relu(nn.Dense(self.hidden)(x.astype(jnp.float32)))
        x = nn.relu(nn.Dense(self.hidden)(x))
        return nn.Dense(A)(x)


class Buffer(NamedTuple):
    obs: jax.Array  # int8[N, 210]
    action: jax.Array  # int32[N]
    reward: jax.Array  # f32[N]
    discount: jax.Array  # f32[N]: gamma^k, 0 if terminal
    next_obs: jax.Array  # int8[N, 210]
    next_valid: jax.Array  # bool[N, A]
    size: jax.Array  # int32[]
    ptr: jax.Array  # int32[]


@struct.dataclass
class DQNState:
    params: Any  # [5, ...]
    target: Any
    opt_state: Any
    buffer: Buffer  # [5, ...]
    env_state: Any
    timestep: Any
    pending: Any  # per (env, agent): obs, action, reward acc, discount acc, active
    key: jax.Array
    update: jax.Array
    env_steps: jax.Array
    ep_score: jax.Array


def make_dqn_train(cfg, env: CC4Env | None = None):
    """DQN's :class:`Trainer` (``init``, ``update``, ``train``); ``cfg`` is a TrainConfig with ``algo == 'dqn_flat'``."""
    d: DQNConfig = cfg.dqn
    E, T = cfg.n_envs, cfg.rollout_steps
    vec = VecCC4(env or CC4Env(CC4Config(red_team=cfg.red_team)), E)
    net = QNet(d.hidden)
    tx = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(cfg.lr))
    total = cfg.total_env_steps

    def empty_buffer():
        N = d.buffer_size
        return Buffer(jnp.zeros((N, FLAT_SIZE), jnp.int8), jnp.zeros(N, jnp.int32), jnp.zeros(N), jnp.zeros(N),
                      jnp.zeros((N, FLAT_SIZE), jnp.int8), jnp.zeros((N, A), bool), jnp.int32(0), jnp.int32(0))

    def init(key):
        k_p, k_e, k_r = jax.random.split(key, 3)
        params = jax.vmap(lambda k: net.init(k, jnp.zeros(FLAT_SIZE)))(jax.random.split(k_p, C.N_BLUE))
        env_state, ts = vec.reset(k_e)
        pending = {"obs": jnp.zeros((E, C.N_BLUE, FLAT_SIZE), jnp.int8), "action": jnp.zeros((E, C.N_BLUE), jnp.int32),
                   "reward": jnp.zeros((E, C.N_BLUE)), "discount": jnp.ones((E, C.N_BLUE)),
                   "active": jnp.zeros((E, C.N_BLUE), bool)}
        return DQNState(params=params, target=params, opt_state=jax.vmap(tx.init)(params),
                        buffer=jax.vmap(lambda _: empty_buffer())(jnp.arange(C.N_BLUE)), env_state=env_state,
                        timestep=ts, pending=pending, key=k_r, update=jnp.int32(0), env_steps=jnp.int32(0),
                        ep_score=jnp.zeros(E))

    def push(buf: Buffer, mask, obs, action, reward, discount, next_obs, next_valid):
        """Insert the rows where ``mask`` (one agent's buffer, rows [E])."""
        N = buf.obs.shape[0]
        rank = jnp.cumsum(mask) - 1
        idx = jnp.where(mask, (buf.ptr + rank) % N, N)
        n = mask.sum()
        set_ = lambda a, v: a.at[idx].set(v, mode="drop")  # noqa: E731
        return Buffer(set_(buf.obs, obs), set_(buf.action, action), set_(buf.reward, reward),
                      set_(buf.discount, discount), set_(buf.next_obs, next_obs), set_(buf.next_valid, next_valid),
                      jnp.minimum(buf.size + n, N), (buf.ptr + n) % N)

    def q_values(params, flat, valid):
        return masked_logits(jax.vmap(lambda p, x: net.apply(p, x))(params, flat), valid)

    def env_step(carry, key):
        st, eps = carry
        k_eps, k_rand, k_env = jax.random.split(key, 3)
        obs = st.timestep.observation
        flat = jax.vmap(flat_observation)(obs).astype(jnp.int8)  # [E, 5, 210]
        valid = jax.vmap(G.graph_action_mask)(obs)  # [E, 5, A]
        decision = ~obs.busy
        q = jax.vmap(lambda f, v: q_values(st.params, f, v))(flat, valid)  # [E, 5, A]
        greedy = jnp.argmax(q, -1)
        rand = jax.random.categorical(k_rand, jnp.where(valid, 0.0, -jnp.inf))
        explore = jax.random.uniform(k_eps, greedy.shape) < eps
        action = jnp.where(decision, jnp.where(explore, rand, greedy), G.SLEEP_ACTION).astype(jnp.int32)
        msgs = jax.vmap(summary_messages)(obs)
        env_state, ts = vec.step(st.env_state, G.graph_to_flat(action), msgs, k_env)
        # close pending transitions of agents that decide now (their next decision point)
        p = st.pending
        close = p["active"] & decision
        buf = st.buffer
        buf = jax.vmap(push, in_axes=(0, 1, 1, 1, 1, 1, 1, 1))(
            buf, close, p["obs"], p["action"], p["reward"], p["discount"], flat, valid)
        # start new pending transitions at decisions, accumulate this step's reward
        r = ts.reward[:, None] * cfg.reward_scale
        reward = jnp.where(decision, r, p["reward"] + p["discount"] * r)
        discount = jnp.where(decision, cfg.gamma, p["discount"] * cfg.gamma)
        pending = {"obs": jnp.where(decision[..., None], flat, p["obs"]), "action": jnp.where(decision, action, p["action"]),
                   "reward": reward, "discount": discount, "active": p["active"] | decision}
        # episode end: pending transitions are terminal
        done = ts.last()
        term = pending["active"] & done[:, None]
        buf = jax.vmap(push, in_axes=(0, 1, 1, 1, 1, 1, 1, 1))(
            buf, term, pending["obs"], pending["action"], pending["reward"], jnp.zeros_like(pending["discount"]),
            pending["obs"], valid)
        pending["active"] = pending["active"] & ~done[:, None]
        scored = obs.t < C.SCORED_STEPS
        ep_score = st.ep_score + jnp.where(scored, ts.reward, 0.0)
        stats = (jnp.where(done, ep_score, 0.0).sum(), done.sum(), decision.sum())
        st = st.replace(buffer=buf, env_state=env_state, timestep=ts, pending=pending,
                        ep_score=jnp.where(done, 0.0, ep_score), env_steps=st.env_steps + E)
        return (st, eps), stats

    def loss_fn(params, target, batch):
        obs, action, reward, discount, next_obs, next_valid = batch
        q = net.apply(params, obs.astype(jnp.float32))
        q_a = jnp.take_along_axis(q, action[:, None], 1)[:, 0]
        q_next = masked_logits(net.apply(params, next_obs.astype(jnp.float32)), next_valid)
        a_star = jnp.argmax(q_next, -1)
        q_t = jnp.take_along_axis(net.apply(target, next_obs.astype(jnp.float32)), a_star[:, None], 1)[:, 0]
        y = jax.lax.stop_gradient(reward + discount * q_t)
        loss = optax.huber_loss(q_a, y).mean()
        return loss, {"loss": loss, "q_mean": q_a.mean()}

    def sample(buf: Buffer, key):
        idx = jax.random.randint(key, (d.batch_size,), 0, jnp.maximum(buf.size, 1))
        return (buf.obs[idx], buf.action[idx], buf.reward[idx], buf.discount[idx], buf.next_obs[idx],
                buf.next_valid[idx])

    grad_fn = jax.vmap(jax.grad(loss_fn, has_aux=True))

    def update(st: DQNState):
        key, k_roll, k_train = jax.random.split(st.key, 3)
        frac = st.env_steps / jnp.maximum(1.0, d.eps_fraction * total)
        eps = jnp.maximum(d.eps_end, d.eps_start + (d.eps_end - d.eps_start) * jnp.minimum(frac, 1.0))
        (st, _), (score_sum, n_done, n_dec) = jax.lax.scan(env_step, (st, eps), jax.random.split(k_roll, T))
        n_grad = max(1, T // d.train_every)

        def train_step(carry, key):
            params, opt_state = carry
            batch = jax.vmap(sample)(st.buffer, jax.random.split(key, C.N_BLUE))
            grads, info = grad_fn(params, st.target, batch)
            updates, opt_state = jax.vmap(tx.update)(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), info

        ready = st.env_steps >= d.learning_starts
        (params, opt_state), infos = jax.lax.scan(train_step, (st.params, st.opt_state), jax.random.split(k_train, n_grad))
        params = jax.tree.map(lambda new, old: jnp.where(ready, new, old), params, st.params)
        opt_state = jax.tree.map(lambda new, old: jnp.where(ready, new, old), opt_state, st.opt_state)
        sync = (st.env_steps // d.target_period) > ((st.env_steps - T * E) // d.target_period)
        target = jax.tree.map(lambda p, t: jnp.where(sync, p, t), params, st.target)
        metrics = {k: v.mean() for k, v in infos.items()}
        metrics.update({"episodes": n_done.sum(), "score_sum": score_sum.sum(), "decisions": n_dec.sum(),
                        "epsilon": eps, "buffer": st.buffer.size.mean()})
        return st.replace(params=params, opt_state=opt_state, target=target, key=key, update=st.update + 1), metrics

    return Trainer(config=cfg, init=init, update=update, train=scan_updates(init, update, cfg.n_updates), tx=tx)


def dqn_policy(cfg, params):
    """Greedy deployment policy ``act(obs, key) -> (flat actions, messages)`` for one environment."""
    net = QNet(cfg.dqn.hidden)

    def act(obs, key):
        del key
        flat = flat_observation(obs).astype(jnp.float32)
        q = masked_logits(jax.vmap(lambda p, x: net.apply(p, x))(params, flat), G.graph_action_mask(obs))
        a = jnp.where(obs.busy, G.SLEEP_ACTION, jnp.argmax(q, -1))
        return G.graph_to_flat(a), summary_messages(obs)

    return act
