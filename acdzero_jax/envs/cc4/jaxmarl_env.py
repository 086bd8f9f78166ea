"""The simulator as a JaxMARL ``MultiAgentEnv``: pure ``reset(key)`` / ``step(key, state, actions)``.

    from acdzero_jax.envs.cc4.jaxmarl_env import CC4MultiAgentEnv
    env = CC4MultiAgentEnv()                           # flat observations, padded to 210
    obs, state = env.reset(key)                        # {"blue_agent_i": f32[210]}, CC4MarlState
    obs, state, rewards, dones, infos = env.step(key, state, {a: act for a in env.agents})
    env.get_avail_actions(state)                       # {"blue_agent_i": bool[242]}

For trainers written against JaxMARL (``pip install acdzero-jax[jaxmarl]``), e.g. its IPPO and
MAPPO baselines, and for its wrappers (``jaxmarl.wrappers.baselines.LogWrapper``). Everything is
jit- and vmap-able; ``step`` resets an episode that ended (``MultiAgentEnv.step``'s auto-reset).

* Agents ``blue_agent_0..4`` (CybORG's names), one shared team reward per step (CC4's reward is
  the team's), ``dones[agent]`` and ``dones["__all__"]`` true after the episode's last step (the
  official loop's ``steps - 1`` executed steps, as ``CC4Env``'s ``TimeStep.last``).
* ``observation="flat"`` (default): each agent's BlueFlatWrapper vector (92 / 210 values,
  ``obs_flat``) as float32, zero-padded to 210 so that all five stack (BlueFlatWrapper's
  ``pad_spaces``); ``Box(0, 2, (210,))``. ``observation="graph"``: each agent's padded
  ``jraph.GraphsTuple`` (``obs_graph.agent_graph``, the graph ACDZero embeds), the same padded sizes
  for all five, so they stack too (``observation_space`` is then ``None``: a graph has no Box).
* Actions: ``Discrete(242)`` for every agent, our (= the original's) flat index layout; agents 0-3
  have 82 actions and the 160 padding indices above theirs execute Sleep (``pad_spaces``), and a
  masked index executes Sleep, as in the original. ``get_avail_actions`` is the episode's mask.
* Bad input gets the PettingZoo interface's errors: ``actions`` not a dict, an unknown or missing
  agent, or a value that is not one integer index raises ``ValueError`` / ``TypeError`` naming it,
  traced or not; a value outside ``[0, 242)`` raises when it is concrete (``step`` called outside
  ``jit``); inside a jitted trainer it executes Sleep and sets ``infos["invalid_action"]``.
* ``infos``: ``"invalid_action"`` bool[5] (a masked, padded or out-of-range index) and
  ``"episode_score"`` f32[5] (the official score of the episode just ended, 0 elsewhere).
"""
from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

try:
    from jaxmarl.environments import spaces
    from jaxmarl.environments.multi_agent_env import MultiAgentEnv
except ImportError as e:  # pragma: no cover - exercised by the import test without jaxmarl
    raise ImportError("acdzero_jax.envs.cc4.jaxmarl_env needs JaxMARL: pip install 'acdzero-jax[jaxmarl]' "
                      f"(or pip install jaxmarl) ({e})") from None

from acdzero_jax.envs.cc4 import actions as A
from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4.env import CC4Config, CC4Env
from acdzero_jax.envs.cc4.obs_flat import FLAT_SIZE, FLAT_SIZES, flat_observation
from acdzero_jax.envs.cc4.obs_graph import agent_graph
from acdzero_jax.envs.cc4.scoring import episode_score
from acdzero_jax.envs.cc4.state import BlueObservation, CC4State

AGENTS = C.BLUE_AGENT_NAMES
OBSERVATIONS = ("flat", "graph")
_FLAT_VALID = jnp.asarray(np.arange(FLAT_SIZE)[None] < np.asarray(FLAT_SIZES)[:, None])  # [5, 210]


@struct.dataclass
class CC4MarlState:
    """JaxMARL's ``State`` fields (``done``, ``step``) beside the simulator's state, its blue
    observation after the last step and the episode's rewards so far (for ``episode_score``)."""

    done: jax.Array  # bool[]
    step: jax.Array  # int32[]: steps executed this episode
    env_state: CC4State
    obs: BlueObservation
    rewards: jax.Array  # f32[T]: this episode's team rewards by step


class CC4MultiAgentEnv(MultiAgentEnv):
    """CC4's five blue agents as a JaxMARL environment (see the module docstring)."""

    def __init__(self, config: CC4Config | None = None, observation: str = "flat"):
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {OBSERVATIONS}, got {observation!r}")
        super().__init__(num_agents=C.N_BLUE)
        self.env = CC4Env(config or CC4Config())
        self.config = self.env.config
        self.observation = observation
        self.agents = list(AGENTS)
        self.action_spaces = {a: spaces.Discrete(A.MAX_ACTIONS) for a in AGENTS}
        self.observation_spaces = {a: spaces.Box(0.0, 2.0, (FLAT_SIZE,), jnp.float32) if observation == "flat" else None
                                   for a in AGENTS}

    @property
    def name(self) -> str:
        return "CC4"

    @property
    def agent_classes(self) -> dict:
        return {"blue": list(AGENTS)}

    # ------------------------------------------------------------------------------------------
    @partial(jax.jit, static_argnums=(0,))
    def reset(self, key):
        env_state, ts = self.env.reset(key)
        state = CC4MarlState(done=jnp.array(False), step=jnp.array(0, jnp.int32), env_state=env_state,
                             obs=ts.observation, rewards=jnp.zeros(self.config.episode_length, jnp.float32))
        return self.get_obs(state), state

    def step(self, key, state: CC4MarlState, actions, reset_state=None):
        """``MultiAgentEnv.step`` (jitted, auto-reset), after the checks that need no tracing."""
        self._actions(actions)  # traced or not: the dict, the agents, the dtypes; concrete values: the range
        return super().step(key, state, actions, reset_state)

    def executed_actions(self, state: CC4MarlState, actions) -> tuple[jax.Array, jax.Array]:
        """``(flat actions int32[5], valid bool[5])``: what the simulator executes for the per-agent
        ``actions`` (an out-of-range or masked action runs Sleep, as in the original)."""
        acts = self._actions(actions)
        valid = (acts >= 0) & (acts < A.MAX_ACTIONS)
        idx = jnp.where(valid, acts, jnp.asarray(A.SLEEP_INDEX))
        valid = valid & jnp.take_along_axis(state.obs.action_mask, idx[:, None], axis=1)[:, 0]
        return jnp.where(valid, idx, jnp.asarray(A.SLEEP_INDEX)), valid

    def step_env(self, key, state: CC4MarlState, actions):
        executed, valid = self.executed_actions(state, actions)
        env_state, ts = self.env.step(state.env_state, executed, jnp.zeros((C.N_BLUE, C.MESSAGE_BITS), bool), key)
        rewards = state.rewards.at[state.step].set(ts.reward)
        done = ts.last()
        score = jnp.where(done, episode_score(rewards, self.config.steps - 2), 0.0)
        state = CC4MarlState(done=done, step=state.step + 1, env_state=env_state, obs=ts.observation, rewards=rewards)
        reward = {a: ts.reward for a in AGENTS}
        dones = {a: done for a in AGENTS} | {"__all__": done}
        infos = {"invalid_action": ~valid, "episode_score": jnp.full((C.N_BLUE,), score)}
        return self.get_obs(state), state, reward, dones, infos

    def get_obs(self, state: CC4MarlState) -> dict:
        if self.observation == "graph":
            graphs = jax.vmap(lambda i: agent_graph(state.obs, i))(jnp.arange(C.N_BLUE))
            return {a: jax.tree.map(lambda x, i=i: x[i], graphs) for i, a in enumerate(AGENTS)}
        flat = jnp.where(_FLAT_VALID, flat_observation(state.obs), 0).astype(jnp.float32)
        return {a: flat[i] for i, a in enumerate(AGENTS)}

    @partial(jax.jit, static_argnums=(0,))
    def get_avail_actions(self, state: CC4MarlState) -> dict:
        mask = state.obs.action_mask
        return {a: mask[i] for i, a in enumerate(AGENTS)}

    # ------------------------------------------------------------------------------------------
    def _actions(self, actions) -> jax.Array:
        """int32[5] from the per-agent dict, or a clear error naming the problem."""
        if not isinstance(actions, dict):
            raise TypeError(f"actions must be a dict of agent name -> action index, got {type(actions).__name__}")
        unknown = [a for a in actions if a not in AGENTS]
        missing = [a for a in AGENTS if a not in actions]
        if unknown or missing:
            raise ValueError(f"actions must name every agent {list(AGENTS)}: "
                             + ", ".join(x for x in (f"unknown {unknown}" if unknown else "",
                                                     f"missing {missing}" if missing else "") if x))
        out = []
        for a in AGENTS:
            v = jnp.asarray(actions[a])
            if v.size != 1 or not jnp.issubdtype(v.dtype, jnp.integer):
                raise TypeError(f"action for {a} must be one integer index in [0, {A.MAX_ACTIONS}), got "
                                f"shape {tuple(v.shape)} of {v.dtype}")
            if not isinstance(v, jax.core.Tracer) and not 0 <= int(v.reshape(())) < A.MAX_ACTIONS:
                raise ValueError(f"action {int(v.reshape(()))} for {a} is out of range: valid indices are "
                                 f"0..{A.MAX_ACTIONS - 1}")
            out.append(v.reshape(()).astype(jnp.int32))
        return jnp.stack(out)
