"""Run a CC4 submission's own agents on the simulator: what a CybORG wrapper hands them, from blue's view.

A CAGE Challenge 4 submission (the format of CybORG's ``Evaluation/evaluation.py``) is a folder
whose ``submission.py`` defines ``Submission.AGENTS`` (``{"blue_agent_i": agent}``, each agent
with ``get_action(observation, action_space) -> int``) and ``Submission.wrap(env)``, its
wrapper over the CybORG environment. On the original the wrapper decides what the agents get;
:class:`SubmissionEnv` hands them the same from the simulator, built only from the blue view
(:class:`~acdzero_jax.envs.cc4.state.BlueObservation`, spec §8.3b), for the wrapper kind named in
``handing``:

* ``"mae"``: EnterpriseMAE unchanged: ``observation`` is the agent's BlueFlatWrapper vector (92 /
  210 values) and ``action_space`` the gymnasium ``Discrete`` space's size (an ``int`` here).
* ``"raw"``: an EnterpriseMAE whose ``action_space(agent)`` returns ``(fixed action space, raw
  observation)``, as ``PUNCH-Cyber/cage-4-submissions``' "Analyse Restore" entries do:

  - the fixed action space is BlueFixedActionWrapper's dict: ``"actions"`` (objects whose
    ``str()`` is CybORG's, e.g. ``"Analyse <hostname>"``; an action on a host absent this episode
    is a Sleep, ``str() == "Sleep"``), ``"labels"`` (``"[Invalid] Analyse <hostname>"`` for
    those) and ``"mask"``, in our (= the original's) index layout;
  - the raw observation is ``CybORG.get_observation(agent)``'s dict, with the fields such agents
    parse: ``"success"`` (``"IN_PROGRESS"`` while the agent's action runs), ``"action"`` (the
    label of the action that completed this step), ``"message"`` (the other four agents' 8-bit
    messages) and, when the agent's Analyse completed this step on a host with malware, the host's
    entry ``{"Files": [{"Path": "/tmp/", "File Name": "cmd.sh" | "escalate.sh", "Density":
    0.9}]}`` (an Analyse that finds nothing lists no file, so no host entry).

An agent is called once per executed step (499 per episode, as in the official loop, whose
``done`` ends the episode before a 500th call); actions must be integer indices (a masked one
executes Sleep, as in the original). Messages are all zero, as the official loop sends none.
"""
from __future__ import annotations

import operator

import jax
import jax.numpy as jnp
import numpy as np

from acdzero_jax.envs.cc4 import actions as A
from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4.env import CC4Config, CC4Env
from acdzero_jax.envs.cc4.obs_flat import FLAT_SIZES, flat_observation
from acdzero_jax.envs.cc4.scoring import episode_score

AGENTS = tuple(f"blue_agent_{i}" for i in range(C.N_BLUE))
HANDINGS = ("mae", "raw")
_FILES = {0: "cmd.sh", 1: "escalate.sh"}


class ActionLabel:
    """Stands for a CybORG Action object where an agent only reads its ``str()``."""

    def __init__(self, text: str):
        self.text = text

    def __str__(self):
        return self.text

    __repr__ = __str__


def _fixed_action_space(agent: int, mask: np.ndarray) -> dict:
    """BlueFixedActionWrapper's ``_action_space[agent]`` for this episode's mask."""
    n = int(A.N_ACTIONS[agent])
    labels, actions = [], []
    for idx in range(n):
        label = A.action_label(agent, idx)
        if A.ACTION_HOST[agent, idx] >= 0 and not mask[idx]:
            labels.append(f"[Invalid] {label}")
            actions.append(ActionLabel("Sleep"))
        else:
            labels.append(label)
            actions.append(ActionLabel(label))
    return {"actions": actions, "labels": labels, "mask": [bool(m) for m in mask[:n]]}


class SubmissionEnv:
    """One simulator episode at a time, stepped for a submission's agents (see the module docstring)."""

    def __init__(self, handing: str = "raw", seed: int = 0, config: CC4Config | None = None):
        if handing not in HANDINGS:
            raise ValueError(f"unknown handing {handing!r} (one of {HANDINGS})")
        self.handing = handing
        self.env = CC4Env(config or CC4Config())
        self._key = jax.random.key(seed)
        self._reset = jax.jit(self.env.reset)
        self._step = jax.jit(self.env.step)
        self._flat = jax.jit(flat_observation)

    def reset(self, key=None):
        if key is None:
            self._key, key = jax.random.split(self._key)
        self.state, ts = self._reset(key)
        self.obs = jax.device_get(ts.observation)
        self.mask = np.asarray(self.obs.action_mask)
        self.spaces = [_fixed_action_space(i, self.mask[i]) for i in range(C.N_BLUE)]
        self.raw = [{"success": "UNKNOWN", "message": self._messages(i)} for i in range(C.N_BLUE)]
        self.rewards, self.extras = [], []
        return self.observations()

    def observations(self) -> dict:
        flat = np.asarray(self._flat(self.obs), np.int64)
        return {a: flat[i, : FLAT_SIZES[i]] for i, a in enumerate(AGENTS)}

    def action_space(self, agent: str):
        i = AGENTS.index(agent)
        if self.handing == "raw":
            return self.spaces[i], self.raw[i]
        return int(A.N_ACTIONS[i])

    def step(self, actions: dict, key=None):
        acts = np.array(A.SLEEP_INDEX)
        for i, a in enumerate(AGENTS):
            if a in actions:
                try:
                    acts[i] = operator.index(actions[a])
                except TypeError:
                    raise TypeError(f"{a} returned {actions[a]!r}: an action must be an integer index") from None
                if not 0 <= acts[i] < A.N_ACTIONS[i]:
                    raise ValueError(f"{a} returned action {acts[i]}, outside 0..{int(A.N_ACTIONS[i]) - 1}")
        if key is None:
            self._key, key = jax.random.split(self._key)
        self.state, ts = self._step(self.state, jnp.asarray(acts, jnp.int32),
                                    jnp.zeros((C.N_BLUE, C.MESSAGE_BITS), bool), key)
        self.obs = jax.device_get(ts.observation)
        self.rewards.append(float(ts.reward))
        self.extras.append(jax.device_get(ts.extras))
        self._update_raw()
        return self.observations(), float(ts.reward), bool(ts.last())

    def _messages(self, i: int) -> list:
        return [np.asarray(self.obs.messages[j], bool) for j in range(C.N_BLUE) if j != i]

    def _update_raw(self):
        """Each agent's raw observation after the step, from what it submitted and what it got back."""
        o = self.obs
        for i in range(C.N_BLUE):
            raw = {"message": self._messages(i)}
            if o.remaining[i] > 0:
                raw["success"] = "IN_PROGRESS"
            else:  # the agent's action (its last submission) completed this step
                idx = int(o.action[i])
                raw["success"], raw["action"] = "TRUE", ActionLabel(A.action_label(i, idx))
                host = int(A.ACTION_HOST[i, idx])
                if A.ACTION_VERB[i, idx] == C.B_ANALYSE and host >= 0 and self.mask[i, idx]:
                    found = [bool(o.found_cmd[host]), bool(o.found_esc[host])]
                    files = [{"Path": "/tmp/", "File Name": _FILES[k], "Density": 0.9} for k in (0, 1) if found[k]]
                    if files:
                        raw[C.host_name(host)] = {"Files": files}
            self.raw[i] = raw

    def score(self) -> float:
        """The official score: all but the last executed step's reward (``steps - 2`` of them)."""
        return float(episode_score(jnp.asarray(self.rewards), self.env.config.steps - 2))


def play_submission(agents: dict, episodes: int, seed: int, handing: str = "raw", log=print,
                    config: CC4Config | None = None, batch: int = 50) -> list[dict]:
    """The official protocol on the simulator with a submission's ``agents``; per episode its score
    and the per-step ``StepInfo`` (for reports). The episodes and every step's environment key are
    those of ``rollout.run_episodes_chunked(..., seed, episodes, batch)`` (``cc4_eval``'s), so a
    submission and a policy of ours that act alike play the very same episodes."""
    import time

    env = SubmissionEnv(handing, seed, config)
    T = env.env.config.episode_length
    keys = []
    for k in jax.random.split(jax.random.key(seed), (episodes + batch - 1) // batch):
        keys += list(jax.random.split(k, min(batch, episodes - len(keys))))
    results = []
    for ep, key in enumerate(keys):
        t0 = time.time()
        k_reset, k_run = jax.random.split(key)
        obs = env.reset(k_reset)
        for k in jax.random.split(k_run, T):
            actions = {a: agents[a].get_action(obs[a], env.action_space(a)) for a in AGENTS if a in agents}
            obs, _, done = env.step(actions, jax.random.split(k)[1])  # (policy key, environment key)
            if done:
                break
        extras = jax.tree.map(lambda *x: np.stack(x), *env.extras)
        results.append({"score": env.score(), "rewards": list(env.rewards), "extras": extras, "episode": ep,
                        "seconds": time.time() - t0})
        if log:
            log(f"  [{ep + 1}/{episodes} episodes] score {results[-1]['score']:.0f} ({results[-1]['seconds']:.1f}s)")
    return results
