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
import time
from statistics import mean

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
AGENTS = [f"blue_agent_{i}" for i in range(C.N_BLUE)]
DECOY_BY_NAME = {"apache2": 0, "tomcat.exe": 1, "tomcat": 1, "haraka": 2, "vsftpd": 3}  # service / process names


def _name(x) -> str:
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


def _state(mae):
    return mae.env.environment_controller.state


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
                names = {_name(f.get("File Name")) for f in entry.get("Files", [])}
                self.found[host] = ("cmd.sh" in names, "escalate.sh" in names)
                self.analysed[host] = True
            elif verb == C.B_DECOY:  # a success returns the decoy's new process and its service name
                for proc in entry.get("Processes", []):
                    k = DECOY_BY_NAME.get(_name(proc.get("service_name")))
                    if k is not None:
                        self.decoys[host, k] = True
            elif verb == C.B_RESTORE:  # the host is back to its snapshot: no files, no decoys
                self.found[host] = False
                self.analysed[host] = False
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
            last_proc=jnp.asarray(self.last[0]), last_net=jnp.asarray(self.last[1]))


def red_presence(mae) -> tuple[np.ndarray, np.ndarray]:
    """True state: (any red session, privileged red session) per host slot."""
    state = _state(mae)
    slot_of = {C.host_name(s): s for s in range(C.N_HOSTS)}
    any_, root = np.zeros(C.N_HOSTS, bool), np.zeros(C.N_HOSTS, bool)
    for agent in RED_AGENTS:
        for sess in state.sessions.get(agent, {}).values():
            s = slot_of.get(sess.hostname)
            if s is not None:
                any_[s] = True
                root[s] |= sess.username in ("root", "SYSTEM")
    return any_, root


def ot_stopped(mae) -> np.ndarray:
    state = _state(mae)
    out = np.zeros(C.N_HOSTS, bool)
    for s in np.nonzero(C.HOST_IS_OT)[0]:
        host = state.hosts.get(C.host_name(s))
        if host is not None:  # services are keyed by ProcessName enums (OTSERVICE)
            svc = next((v for k, v in host.services.items()
                        if str(getattr(k, "name", k)).upper() == "OTSERVICE"), None)
            out[s] = svc is not None and not svc.active
    return out


def host_existence(mae) -> np.ndarray:
    """True state: which host slots exist this episode (contractor hosts included; reports only)."""
    names = set(_state(mae).hosts)
    return np.array([C.host_name(s) in names for s in range(C.N_HOSTS)])


def run_cyborg_episodes(act, episodes: int, seed: int, log=print, record: bool = False, red: str = "fsm",
                        skip_key_splits: int = 0, first: int = 0, on_episode=None):
    """Official protocol on CybORG (the loop of its evaluation.py) with a policy
    ``act(obs: BlueObservation, key) -> (flat actions, messages)``; per-episode results. With
    ``record``, each result also carries ``"steps"``: the per-step fields of
    ``acdzero_jax.episode.collect_for_record`` (the reward by type is not computed on CybORG: zeros).

    Resuming: episodes ``first..episodes-1`` only, with the policy's key advanced by
    ``skip_key_splits`` (the sum of the earlier episodes' ``"key_splits"``), give exactly the
    episodes an uninterrupted run plays (each episode resets CybORG with its own seed).
    ``on_episode(result)`` is called after each episode (e.g. to save it)."""
    import jax

    env = make_cyborg_env(seed=seed, red=red)
    view = CybORGBlueView(env)
    act_j = jax.jit(act)
    key = jax.random.key(seed)
    for _ in range(skip_key_splits):
        key, _ = jax.random.split(key)
    results = []
    for ep in range(first, episodes):
        t0 = time.time()
        obs, info = env.reset(seed=seed + ep)
        bo = view.reset(obs, info)
        rewards, red_any, red_root, exists, impacts, rec = [], [], [], [], [], []
        prev_any = np.zeros(C.N_HOSTS, bool)
        steps, topology = [], host_existence(env) if record else None
        splits = 0
        for step in range(C.EPISODE_STEPS):
            key, k = jax.random.split(key)
            splits += 1
            actions, messages = jax.device_get(act_j(bo, k))
            sent, executing, executed = view.submit(actions)
            act_dict = {a: int(sent[i]) for i, a in enumerate(AGENTS)}
            msg_dict = {a: np.asarray(messages[i], dtype=bool) for i, a in enumerate(AGENTS)}
            obs, rew, term, trunc, info = env.step(act_dict, messages=msg_dict)
            done = all(term.get(a, False) or trunc.get(a, False) for a in env.agents) or not env.agents
            bo = view.after_step(obs, messages, executing, executed)
            now_any, now_root = red_presence(env)
            for i in np.nonzero(executing)[0]:
                v, h = A.ACTION_VERB[i, executed[i]], A.ACTION_HOST[i, executed[i]]
                if v in (C.B_REMOVE, C.B_RESTORE) and h >= 0:
                    rec.append((bool(prev_any[h]), bool(now_any[h])))
            prev_any = now_any
            red_any.append(now_any), red_root.append(now_root), exists.append(view.host_exists.copy())
            stopped = ot_stopped(env)
            impacts.append(int(stopped.sum()))
            if record:
                verbs = A.ACTION_VERB[np.arange(C.N_BLUE), executed]
                steps.append({
                    "reward": mean(rew.values()), "phase": view.phase,
                    "reward_by_type": np.zeros((3, C.N_SUBNETS)), "events_by_type": np.zeros((3, C.N_SUBNETS), int),
                    "restore_cost": 0.0, "red_user": now_any & ~now_root, "red_root": now_root, "impacted": stopped,
                    "topology": topology, "decoys": view.decoys.copy(), "blocks": view.blocks.copy(),
                    "proc_event": view.proc.copy(), "net_event": view.net.copy(), "action": view.action.copy(),
                    "remaining": view.remaining.copy(), "exec_verb": np.where(executing, verbs, C.B_SLEEP),
                    "exec_host": np.where(executing, A.ACTION_HOST[np.arange(C.N_BLUE), executed], -1)})
            if done:
                break
            rewards.append(mean(rew.values()))
        results.append({"score": float(sum(rewards)), "rewards": rewards, "red_any": np.array(red_any),
                        "red_root": np.array(red_root), "exists": np.array(exists), "recoveries": rec,
                        "ot_stopped": impacts, "seconds": time.time() - t0, "episode": ep, "key_splits": splits})
        if record:
            results[-1]["steps"] = {k: np.stack([np.asarray(st[k]) for st in steps]) for k in steps[0]}
        if on_episode:
            on_episode(results[-1])
        if log:
            log(f"  [{ep + 1}/{episodes} episodes] score {results[-1]['score']:.0f} ({results[-1]['seconds']:.0f}s)")
    return results


def cyborg_metrics(results) -> dict:
    """The evaluation metrics from CybORG's true state (recovery error approximates "left red in
    place" with the red presence at the end of the step)."""
    from acdzero_jax.evaluation import DEFENDED, compromise_intervals

    clean, non_esc, closed, still_open, rec = [], [], [], [], []
    impacts = []
    for r in results:
        hosts = r["exists"] & DEFENDED[None]
        n = np.maximum(hosts.sum(1), 1)
        clean.append(((~r["red_any"] & hosts).sum(1) / n).mean())
        non_esc.append(((~r["red_root"] & hosts).sum(1) / n).mean())
        c, o = compromise_intervals(r["red_any"], hosts[0])
        closed += c
        still_open += o
        rec += r["recoveries"]
        stopped = np.asarray(r["ot_stopped"])
        impacts.append(float(np.maximum(np.diff(np.concatenate([[0], stopped])), 0).sum()))
    allint = closed + still_open
    had = np.array([x[0] for x in rec], bool)
    left = np.array([x[1] for x in rec], bool)
    return {"clean_hosts": float(np.mean(clean)), "non_escalated": float(np.mean(non_esc)),
            "recovery_precision": float(had.mean()) if len(rec) else 1.0,
            "mean_ttr": float(np.mean(allint)) if allint else 0.0,
            "mean_ttr_recovered": float(np.mean(closed)) if closed else 0.0,
            "unrecovered_fraction": float(len(still_open) / len(allint)) if allint else 0.0,
            "impact_count": float(np.mean(impacts)),
            "recovery_error": float(100 * (~had | left).mean()) if len(rec) else 0.0,
            "recoveries_per_episode": len(rec) / max(len(results), 1)}


def evaluate_cyborg(act, episodes: int, seed: int, record: str = "", red: str = "fsm") -> dict:
    """``cc4_eval --env cyborg``: the same JSON as on the JAX simulator (no reward breakdown), for
    the policy ``act`` that ``cc4_eval`` loaded (the one loading path of both engines); with
    ``record`` (a label), the episodes' records under ``report["records"]``."""
    from acdzero_jax.evaluation import score_stats

    import_cyborg()
    t0 = time.time()
    results = run_cyborg_episodes(act, episodes, seed, log=lambda m: print(m, flush=True), record=bool(record), red=red)
    report = score_stats([r["score"] for r in results])
    report["breakdown"] = {"note": "per-type breakdown is not computed on CybORG"}
    report["metrics"] = cyborg_metrics(results)
    report["wall_seconds"] = time.time() - t0
    report["env_steps_per_s"] = sum(len(r["rewards"]) + 1 for r in results) / report["wall_seconds"]
    if record:
        from acdzero_jax.episode import make_record

        report["records"] = [make_record(r["steps"], n, r["score"], engine="cyborg", source=record, seed=seed)
                             for n, r in enumerate(results)]
    return report
