"""CAGE Challenge 4 submission of an acdzero-jax policy (CybORG/Evaluation/README.md format).

    python -m CybORG.Evaluation.evaluation --max-eps 2 submission/ /tmp/out

Needs ``acdzero_jax`` importable in the CybORG environment (``pip install -e /path/to/acdzero-jax``).
The policy is loaded by relative path from ``policy/`` next to this file (built with
``python -m experiments.build_submission --checkpoint RUN_DIR`` -- its distilled actor, or with
``--search`` the MCTS over its learned model -- or ``--policy NAME`` for a reference policy such
as ``tuned_triage``). The wrapper turns CybORG's
observations into the blue team's view (``acdzero_jax.envs.cyborg_bridge``); each agent acts on
its own graph/flat observation, and the 8-bit messages follow the agents' summary protocol.
"""
from __future__ import annotations

import os

import numpy as np
from CybORG import CybORG
from CybORG.Agents import BaseAgent
from CybORG.Agents.Wrappers.EnterpriseMAE import EnterpriseMAE

POLICY_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "policy")


class _Team:
    """Runs the five agents' policy once per step (each agent uses only its own observation)."""

    def __init__(self, policy_dir: str):
        import jax

        from acdzero_jax.loading import load_submission_act

        act, self.info = load_submission_act(policy_dir)
        self._act = jax.jit(act)
        self._key = jax.random.key(0)
        self._cache = (None, None)

    def actions(self, view_obs):
        import jax

        t = int(view_obs.t)
        if self._cache[0] != t:
            self._key, k = jax.random.split(self._key)
            actions, _ = jax.device_get(self._act(view_obs, k))
            self._cache = (t, np.asarray(actions))
        return self._cache[1]


_TEAM = None


def team():
    global _TEAM
    if _TEAM is None:
        _TEAM = _Team(POLICY_DIR)
    return _TEAM


class ACDZeroAgent(BaseAgent):
    def __init__(self, index: int):
        super().__init__(name=f"blue_agent_{index}")
        self.index = index

    def get_action(self, observation, action_space):
        return int(team().actions(observation["view"])[self.index])

    def train(self, results):
        pass

    def end_episode(self):
        pass

    def set_initial_values(self, action_space, observation):
        pass


class ACDZeroWrapper(EnterpriseMAE):
    """EnterpriseMAE whose observations carry the blue team's view for our agents."""

    def reset(self, *args, **kwargs):
        from acdzero_jax.envs.cyborg_bridge import CybORGBlueView

        obs, info = super().reset(*args, **kwargs)
        self._view = CybORGBlueView(self)
        return self._wrap(obs, self._view.reset(obs, info)), info

    def step(self, action_dict=None, messages=None):
        from acdzero_jax.agent.agents import summary_messages
        from acdzero_jax.envs.cyborg_bridge import AGENTS
        from acdzero_jax.envs.cc4 import actions as A

        flat = np.array([action_dict.get(a, A.SLEEP_INDEX[i]) for i, a in enumerate(AGENTS)])
        sent, executing, executed = self._view.submit(flat)
        msgs = np.asarray(summary_messages(self._view.observation()))
        obs, rew, term, trunc, info = super().step(
            action_dict={a: int(sent[i]) for i, a in enumerate(AGENTS)},
            messages={a: msgs[i].astype(bool) for i, a in enumerate(AGENTS)})
        view = self._view.after_step(obs, msgs, executing, executed)
        return self._wrap(obs, view), rew, term, trunc, info

    @staticmethod
    def _wrap(obs, view):
        return {a: {"flat": obs[a], "view": view} for a in obs}


def _technique() -> str:
    """What this folder's policy is: a reference policy named in policy/reference.json, or the trained
    networks acting with the search (policy/deploy.json) or with the distilled actor alone."""
    import json

    ref = os.path.join(POLICY_DIR, "reference.json")
    if os.path.exists(ref):
        with open(ref) as f:
            return f"Reference policy {json.load(f)['policy']!r} of acdzero-jax: a rule set on blue's view (JAX)"
    from acdzero_jax.loading import deploys_search

    how = ("MuZero-style latent MCTS over the learned model" if deploys_search(POLICY_DIR)
           else "the distilled graph-network actor")
    return f"ACDZero: {how}; PPO + search distillation + a rule-set teacher (JAX)"


class Submission:
    NAME: str = "acdzero-jax"
    TEAM: str = "acdzero-jax"
    TECHNIQUE: str = _technique()
    AGENTS: dict[str, BaseAgent] = {f"blue_agent_{i}": ACDZeroAgent(i) for i in range(5)}

    def wrap(env: CybORG):
        return ACDZeroWrapper(env)
