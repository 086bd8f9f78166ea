"""Run our agents on the original CybORG CC4 (optional; CybORG is imported lazily).

CybORG 4.0 is not on PyPI. Install it from its public repository into the same environment::

    git clone https://github.com/cage-challenge/cage-challenge-4
    pip install --no-deps -e cage-challenge-4 --config-settings editable_mode=compat
    pip install gym==0.26.2 gymnasium pettingzoo networkx pyyaml prettytable pygame "ray[rllib]"

:class:`CybORGBlueView` turns an ``EnterpriseMAE`` environment into exactly the
:class:`~acdzero_jax.envs.cc4.state.BlueObservation` our simulator produces, only from what the
original hands the blue agents (spec §8.3b): the BlueFlatWrapper vectors (phase, blocks, events,
messages), the action masks (which hosts of their zones exist), each agent's raw observation
(``CybORG.get_observation``) for the results of its own actions -- the decoy process a DeployDecoy
created, the files an Analyse listed -- and its own action bookkeeping. It never reads the
engine's state (tested with the state made unreadable); the evaluation metrics below
(:func:`red_presence`, :func:`ot_stopped`) do, in their own path. Hosts outside the blue zones
(the contractor network) are unknown to blue and observed as absent, as in our simulator. The
flat and graph observation builders and the policies then run unchanged, and our action indices
are CybORG's (the layout is the same, spec §8.3; padding indices are sent as Sleep).
"""
from __future__ import annotations

import os

import numpy as np

from acdzero_jax.envs.cc4 import actions as A
from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4.obs_flat import BLOCK

INSTALL_HINT = (
    "CybORG (CAGE Challenge 4) is not installed. It is not on PyPI; install it from "
    "https://github.com/cage-challenge/cage-challenge-4 with `pip install --no-deps -e cage-challenge-4 "
    "--config-settings editable_mode=compat` plus gym==0.26.2, gymnasium, pettingzoo, networkx, pyyaml, "
    "prettytable, pygame and 'ray[rllib]' (see the README, section 'Running on the original CybORG')."
)
AGENTS = C.BLUE_AGENT_NAMES
DECOY_BY_NAME = {"apache2": 0, "tomcat.exe": 1, "tomcat": 1, "haraka": 2, "vsftpd": 3}  # service / process names


def name_of(x) -> str:
    """CybORG names are enums (ProcessName.SSHD) or strings; compare them lower-cased."""
    return str(getattr(x, "name", x)).lower()
RED_AGENTS = [f"red_agent_{i}" for i in range(C.N_RED)]


class CybORGUnavailable(ImportError):
    pass


def import_cyborg():
    """(CybORG, EnterpriseScenarioGenerator, EnterpriseMAE, agents module) or a clear error."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    try:
        import CybORG as cyborg_pkg  # noqa: N813
        from CybORG import CybORG
        from CybORG.Agents import (DiscoveryFSRed, EnterpriseGreenAgent, FiniteStateRedAgent, RandomSelectRedAgent,
                                   SleepAgent)
        from CybORG.Agents.Wrappers import EnterpriseMAE
        from CybORG.Simulator.Scenarios import EnterpriseScenarioGenerator
    except ImportError as e:
        raise CybORGUnavailable(f"{INSTALL_HINT} (import failed: {e})") from e
    version = getattr(cyborg_pkg, "CYBORG_VERSION", "?")
    if not str(version).startswith("4"):
        raise CybORGUnavailable(f"CybORG {version} found; CAGE Challenge 4 needs CybORG 4.x. {INSTALL_HINT}")
    reds = {"fsm": FiniteStateRedAgent, "discovery_fsm": DiscoveryFSRed, "sleep": SleepAgent,
            "random_select": RandomSelectRedAgent}
    assert set(reds) == set(C.RED_TEAMS), "every red team of the simulator has its CybORG class"
    return CybORG, EnterpriseScenarioGenerator, EnterpriseMAE, (SleepAgent, EnterpriseGreenAgent, reds)


def make_cyborg_env(seed: int | None = None, steps: int = C.EPISODE_STEPS, red: str = "fsm"):
    """The official evaluation setup: EnterpriseMAE over CybORG(EnterpriseScenarioGenerator(...)),
    with the red agent class ``red`` (a name of ``C.RED_TEAMS``; "fsm" is the official one)."""
    CybORG, ESG, EnterpriseMAE, (Sleep, Green, reds) = import_cyborg()
    if red not in reds:
        raise ValueError(f"unknown red team {red!r} for CybORG (known: {sorted(reds)}; a mixture is a "
                         "training option of the simulator, not of the CybORG adapter)")
    sg = ESG(blue_agent_class=Sleep, green_agent_class=Green, red_agent_class=reds[red], steps=steps)
    return EnterpriseMAE(CybORG(sg, "sim", seed=seed))


class CybORGBlueView:
    """Tracks what the blue team knows in a CybORG episode and exposes it as a BlueObservation."""

    def __init__(self, mae):
        # the agents' own observations (CybORG's public API); nothing else of ``mae`` is kept
        self._raw = mae.env.get_observation

    # -------------------------------------------------------------------------------------
    def reset(self, obs: dict, info: dict):
        self.t = 0
        mask = np.zeros((C.N_BLUE, A.MAX_ACTIONS), bool)
        for i, a in enumerate(AGENTS):
            m = np.asarray(info[a]["action_mask"], bool)
            mask[i, : len(m)] = m
        self.action_mask = mask
        exists = np.zeros(C.N_HOSTS, bool)
        exists[C.HOST_K < 0] = True  # routers and the internet host
        for i in range(C.N_BLUE):
            for idx in np.where(A.ACTION_VERB[i] == C.B_ANALYSE)[0]:
                exists[A.ACTION_HOST[i, idx]] |= mask[i, idx]
        self.host_exists = exists
        self.action = A.SLEEP_INDEX.copy()
        self.remaining = np.zeros(C.N_BLUE, np.int32)
        self.found = np.zeros((C.N_HOSTS, 2), bool)
        self.analysed = np.zeros(C.N_HOSTS, bool)
        self.last_analysed = np.full(C.N_HOSTS, -1, np.int32)
        self.last_removed = np.full(C.N_HOSTS, -1, np.int32)
        self.last = np.full((2, C.N_HOSTS), -1, np.int32)
        self.messages = np.zeros((C.N_BLUE, C.MESSAGE_BITS), bool)
        self.decoys = np.zeros((C.N_HOSTS, 4), bool)
        self._parse(obs)
        return self.observation()

    def submit(self, actions: np.ndarray):
        """Intake bookkeeping (spec §3.2) for the flat indices about to be sent to CybORG.

        Returns (indices to send to CybORG, which agents execute this step, what they execute).
        """
        actions = np.asarray(actions, np.int64)
        valid = (actions >= 0) & (actions < A.MAX_ACTIONS)
        valid &= self.action_mask[np.arange(C.N_BLUE), np.clip(actions, 0, A.MAX_ACTIONS - 1)]
        sent = np.where(valid, actions, A.SLEEP_INDEX)
        verbs = A.ACTION_VERB[np.arange(C.N_BLUE), sent]
        idle = self.remaining <= 0
        self.action = np.where(idle, sent, self.action)
        rem = np.where(idle, C.BLUE_DURATION[verbs], self.remaining) - 1
        executing = rem < 1
        self.remaining = np.maximum(rem, 0)
        return sent, executing, self.action.copy()

    def after_step(self, obs: dict, messages: np.ndarray, executing, executed):
        self.t += 1
        self.messages = np.asarray(messages, bool)
        for i in np.nonzero(executing)[0]:
            verb, host = A.ACTION_VERB[i, executed[i]], A.ACTION_HOST[i, executed[i]]
            if host < 0:
                continue
            if verb in (C.B_ANALYSE, C.B_DECOY):  # what the action returned to the agent
                entry = self._raw(AGENTS[i]).get(C.host_name(host), {})
                if not isinstance(entry, dict):
                    entry = {}
            if verb == C.B_ANALYSE:  # DensityScout + SigCheck list the host's files by name
                names = {name_of(f.get("File Name")) for f in entry.get("Files", [])}
                self.found[host] = ("cmd.sh" in names, "escalate.sh" in names)
                self.analysed[host] = True
                self.last_analysed[host] = self.t - 1  # the step it executed in
            elif verb == C.B_DECOY:  # a success returns the decoy's new process and its service name
                for proc in entry.get("Processes", []):
                    k = DECOY_BY_NAME.get(name_of(proc.get("service_name")))
                    if k is not None:
                        self.decoys[host, k] = True
            elif verb == C.B_REMOVE:  # what the agent did itself
                self.last_removed[host] = self.t - 1
            elif verb == C.B_RESTORE:  # the host is back to its snapshot: no files, no decoys
                self.found[host] = False
                self.analysed[host] = False
                self.last_analysed[host] = -1
                self.last_removed[host] = -1
                self.decoys[host] = False
                self.last[:, host] = -1
        self._parse(obs)
        return self.observation()

    # -------------------------------------------------------------------------------------
    def _parse(self, obs: dict):
        """Phase, blocks and events from the BlueFlatWrapper vectors."""
        self.phase = int(obs[AGENTS[0]][0])
        blocks = np.zeros((C.N_SUBNETS, C.N_SUBNETS), bool)
        proc = np.zeros(C.N_HOSTS, bool)
        net = np.zeros(C.N_HOSTS, bool)
        for i, a in enumerate(AGENTS):
            v = np.asarray(obs[a])
            for b, subnet in enumerate(C.BLUE_SUBNETS[i]):
                block = v[1 + BLOCK * b: 1 + BLOCK * (b + 1)]
                blocks[:, subnet] = block[9:18] > 0
                slots = C.SERVER0_SLOT[subnet] + np.arange(C.SLOTS_PER_SUBNET)
                proc[slots] = block[27:43] > 0
                net[slots] = block[43:59] > 0
        self.blocks, self.proc, self.net = blocks, proc, net
        step = self.t - 1
        self.last[0] = np.where(proc, step, self.last[0])
        self.last[1] = np.where(net, step, self.last[1])

    def observation(self):
        import jax.numpy as jnp

        from acdzero_jax.envs.cc4.state import BlueObservation

        return BlueObservation(
            phase=jnp.int32(self.phase), t=jnp.int32(self.t), blocks=jnp.asarray(self.blocks),
            proc_event=jnp.asarray(self.proc), net_event=jnp.asarray(self.net), messages=jnp.asarray(self.messages),
            action_mask=jnp.asarray(self.action_mask), busy=jnp.asarray(self.remaining > 0),
            action=jnp.asarray(self.action, jnp.int32), remaining=jnp.asarray(self.remaining, jnp.int32),
            host_exists=jnp.asarray(self.host_exists),
            decoys=jnp.asarray(self.decoys), found_cmd=jnp.asarray(self.found[:, 0]),
            found_esc=jnp.asarray(self.found[:, 1]), analysed=jnp.asarray(self.analysed),
            last_analysed=jnp.asarray(self.last_analysed, jnp.int32),
            last_removed=jnp.asarray(self.last_removed, jnp.int32),
            last_proc=jnp.asarray(self.last[0]), last_net=jnp.asarray(self.last[1]))
