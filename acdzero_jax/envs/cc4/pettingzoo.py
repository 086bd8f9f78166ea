"""Drop-in host-side interfaces to the simulator for code written against CybORG's wrappers.

* :func:`parallel_env` -- a PettingZoo ``ParallelEnv`` that behaves like the original's
  ``EnterpriseMAE`` / ``BlueFlatWrapper``: agents ``blue_agent_0..4``; MultiDiscrete observations
  of 92 / 210 values in BlueFlatWrapper's layout (``obs_flat``; all 210 with ``pad_spaces``);
  Discrete(82) / Discrete(242) actions (all 242 with ``pad_spaces``); ``reset() -> (obs, infos)``
  with ``infos[agent]["action_mask"]``; ``step(actions, messages=None) -> (obs, rewards,
  terminations, truncations, infos)`` with the team reward for every agent and every agent
  truncated after the episode's last step, as the original's loop ends. Messages are 8-bit
  arrays per agent (zeros when omitted, as in the original). An agent's ``infos`` also carries
  ``"episode_score"`` (the official score, the sum of the first 498 rewards) at the end.
* :class:`HostVecEnv` -- ``n_envs`` environments stepped in one jitted call with numpy arrays
  ``[N, ...]`` in and out (auto-reset, action masks, the same layouts), for PyTorch-style trainers.

Both take ``red``: the red team (``"fsm"``, the official FiniteStateRedAgent; ``"discovery_fsm"``;
``"sleep"``; ``"random_select"``; or a mixture ``"fsm:0.7,discovery_fsm:0.3"`` drawn per episode; ``CC4Config.red_team``).
Both need only numpy on the caller's side; :func:`parallel_env` needs ``pettingzoo`` and
``gymnasium`` (``pip install acdzero-jax[interop]``).
"""
from __future__ import annotations

import operator

import jax
import jax.numpy as jnp
import numpy as np

from acdzero_jax.envs.cc4 import actions as A
from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4.env import CC4Config, CC4Env
from acdzero_jax.envs.cc4.obs_flat import FLAT_SIZE, FLAT_SIZES, flat_observation
from acdzero_jax.envs.cc4.wrappers import VecCC4

AGENTS = C.BLUE_AGENT_NAMES
REDS = C.RED_TEAMS  # fsm (FiniteStateRedAgent, official), discovery_fsm, sleep, random_select


def _action_index(agent: str, value, n: int) -> int:
    """``value`` as an action index of ``agent`` in ``[0, n)``, or a clear error naming both.

    Integers (Python, numpy, 0-d integer arrays) only: the original indexes its action list with
    the value, so a float or a string is no action there either, and a negative index is no
    action of ours (in the original it would silently pick an action from the end of the list).
    """
    try:
        if isinstance(value, (bool, np.bool_)):
            raise TypeError
        v = operator.index(value)
    except TypeError:
        raise TypeError(f"action for {agent} must be an integer index in [0, {n}), got {value!r} "
                        f"({type(value).__name__})") from None
    if not 0 <= v < n:
        raise ValueError(f"action {v} for {agent} is out of range: valid indices are 0..{n - 1}")
    return v


def _config(red, config: CC4Config | None) -> CC4Config:
    """``config`` (default ``CC4Config()``) playing the red team ``red`` (a name or a mixture)."""
    import dataclasses

    return dataclasses.replace(config or CC4Config(), red_team=red)  # validated by CC4Config


class HostVecEnv:
    """``n_envs`` CC4 environments, one jitted call per step, numpy in and out (auto-reset).

    ``reset() -> (obs int64[N, 5, 210], mask bool[N, 5, 242])``;
    ``step(actions int[N, 5], messages bool[N, 5, 8] | None) -> (obs, reward float32[N],
    done bool[N], mask, info)``. On the step that ends an episode, ``obs`` and ``mask`` already
    belong to the next one and ``info["episode_score"][n]`` holds the finished episode's official
    score (NaN elsewhere). Agents 0-3 use the first 92 observation values and 82 actions:
    ``actions[:, i]`` must be integers in ``[0, n_actions(i))`` (82 or 242), anything else is a
    ``ValueError`` naming the environment, the agent, the value and the range. An index that is in
    range but masked (a host absent this episode) executes Sleep, as in the original.
    """

    def __init__(self, n_envs: int = 1, seed: int = 0, red: str = "fsm", config: CC4Config | None = None):
        self.n_envs = n_envs
        self.vec = VecCC4(CC4Env(_config(red, config)), n_envs)
        self._key = jax.random.key(seed)
        flat = jax.vmap(flat_observation)
        self._reset = jax.jit(lambda k: self._out(*self.vec.reset(k), flat))
        self._step = jax.jit(lambda s, a, m, k: self._out(*self.vec.step(s, a, m, k), flat))
        self._state = None

    @staticmethod
    def _out(state, ts, flat):
        return state, flat(ts.observation), ts.observation.action_mask, ts.reward, ts.last()

    def _next_key(self):
        self._key, k = jax.random.split(self._key)
        return k

    def reset(self):
        self._state, obs, mask, _, _ = self._reset(self._next_key())
        self._steps = np.zeros(self.n_envs, np.int64)
        self._score = np.zeros(self.n_envs, np.float64)
        return np.asarray(obs, np.int64), np.asarray(mask)

    def step(self, actions, messages=None):
        if self._state is None:
            raise RuntimeError("HostVecEnv.step before reset()")
        actions = np.asarray(actions)
        if actions.shape != (self.n_envs, C.N_BLUE) or actions.dtype.kind not in "iu":
            raise ValueError(f"actions must be integers of shape {(self.n_envs, C.N_BLUE)}, got {actions.dtype} "
                             f"{actions.shape}")
        bad = (actions < 0) | (actions >= A.N_ACTIONS[None])
        if bad.any():
            n, i = (int(x) for x in np.argwhere(bad)[0])
            raise ValueError(f"actions[{n}, {i}] = {int(actions[n, i])} for {AGENTS[i]} (environment {n}) is out of "
                             f"range: valid indices are 0..{int(A.N_ACTIONS[i]) - 1}")
        if messages is None:
            messages = np.zeros((self.n_envs, C.N_BLUE, C.MESSAGE_BITS), bool)
        messages = np.asarray(messages)
        if messages.shape != (self.n_envs, C.N_BLUE, C.MESSAGE_BITS):
            raise ValueError(f"messages must have shape {(self.n_envs, C.N_BLUE, C.MESSAGE_BITS)}, got "
                             f"{messages.shape}")
        self._state, obs, mask, reward, done = self._step(self._state, jnp.asarray(actions, jnp.int32),
                                                          jnp.asarray(messages, bool), self._next_key())
        reward, done = np.asarray(reward), np.asarray(done)
        self._score += np.where(self._steps < C.SCORED_STEPS, reward, 0.0)
        self._steps += 1
        score = np.where(done, self._score, np.nan)
        self._score[done], self._steps[done] = 0.0, 0
        return np.asarray(obs, np.int64), reward, done, np.asarray(mask), {"episode_score": score}


def parallel_env(seed: int | None = None, pad_spaces: bool = False, red: str = "fsm"):
    """A PettingZoo ``ParallelEnv`` over the simulator, in the original wrapper's conventions
    (module docstring). ``seed``: the first ``reset()``'s default seed.

    ``step(actions, messages=None)``: ``actions`` maps agent names to integer indices in
    ``[0, action_space(agent).n)``; an out-of-range, negative or non-integer value is an error
    that names the agent, the value and the range, and an unknown agent name is an error. An
    in-range but masked index executes Sleep, and an agent missing from ``actions`` Sleeps, as in
    the original (its blue agent class, a SleepAgent in the official setup, acts for it).
    """
    try:
        from gymnasium import spaces
        from pettingzoo import ParallelEnv
    except ImportError as e:
        raise ImportError("parallel_env needs pettingzoo and gymnasium: pip install 'acdzero-jax[interop]'") from e
    _config(red, None)  # a bad red team fails here, before any compilation

    class CC4ParallelEnv(ParallelEnv):
        metadata = {"name": "cc4_acdzero_jax", "render_modes": []}

        def __init__(self):
            self.possible_agents = list(AGENTS)
            self.agents = []
            self._n_obs = {a: int(FLAT_SIZE if pad_spaces else FLAT_SIZES[i]) for i, a in enumerate(AGENTS)}
            self._n_act = {a: int(A.MAX_ACTIONS if pad_spaces else A.N_ACTIONS[i]) for i, a in enumerate(AGENTS)}
            self._obs_spaces = {a: spaces.MultiDiscrete([3] + [2] * (n - 1)) for a, n in self._n_obs.items()}
            self._act_spaces = {a: spaces.Discrete(n) for a, n in self._n_act.items()}
            self._env = HostVecEnv(1, seed=0 if seed is None else seed, red=red)
            self._seed = seed

        def observation_space(self, agent):
            return self._obs_spaces[agent]

        def action_space(self, agent):
            return self._act_spaces[agent]

        def _split(self, obs, mask):
            o = {a: obs[0, i, :self._n_obs[a]].copy() for i, a in enumerate(AGENTS)}
            # int8 0/1 (what gymnasium's ``Discrete.sample(mask=...)`` takes; the original gives a list of
            # bools: both index and convert alike)
            info = {a: {"action_mask": mask[0, i, :self._n_act[a]].astype(np.int8)} for i, a in enumerate(AGENTS)}
            return o, info

        def reset(self, seed=None, options=None):
            if seed is not None:
                self._env._key = jax.random.key(seed)
            self.agents = list(AGENTS)
            return self._split(*self._env.reset())

        def step(self, actions, messages=None):
            if not self.agents:
                raise RuntimeError("step() after the episode ended: call reset()")
            if not isinstance(actions, dict):
                raise TypeError(f"actions must be a dict of agent name -> action index, got {type(actions).__name__}")
            unknown = [a for a in actions if a not in AGENTS]
            if unknown:
                raise ValueError(f"unknown agents {unknown} (agents are {list(AGENTS)})")
            acts = np.array([[_action_index(a, actions[a], self._n_act[a]) if a in actions else A.SLEEP_INDEX[i]
                              for i, a in enumerate(AGENTS)]])
            msgs = None
            if messages is not None:
                msgs = np.zeros((1, C.N_BLUE, C.MESSAGE_BITS), bool)
                for i, a in enumerate(AGENTS):
                    if a in messages:
                        msgs[0, i] = np.asarray(messages[a], bool).reshape(C.MESSAGE_BITS)
            obs, reward, done, mask, info = self._env.step(acts, msgs)
            o, infos = self._split(obs, mask)
            r = {a: float(reward[0]) for a in AGENTS}
            ended = bool(done[0])
            terminations = {a: False for a in AGENTS}
            truncations = {a: ended for a in AGENTS}
            if ended:
                for a in AGENTS:
                    infos[a]["episode_score"] = float(info["episode_score"][0])
                self.agents = []
            return o, r, terminations, truncations, infos

    return CC4ParallelEnv()
