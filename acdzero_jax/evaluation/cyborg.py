"""The official evaluation loop on the original CybORG and its report metrics.

The agents act on what :class:`~acdzero_jax.envs.cyborg_bridge.CybORGBlueView` makes of the blue
agents' observations; everything here that reads the engine's state (red presence, stopped OT
services, the topology, the reward breakdown) is for reports only and never reaches a policy.
"""
from __future__ import annotations

import time
from statistics import mean

import numpy as np

from acdzero_jax.envs.cc4 import actions as A
from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4.state import RedTruth
from acdzero_jax.envs.cyborg_bridge import AGENTS, RED_AGENTS, CybORGBlueView, import_cyborg, name_of, make_cyborg_env
from acdzero_jax.evaluation.protocol import DEFENDED, breakdown_dict, compromise_intervals, score_stats


def _state(mae):
    return mae.env.environment_controller.state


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


class RewardRecorder:
    """Report-only attribution of CybORG's team reward to (phase, type, zone), like the simulator's
    ``StepInfo.reward_by_type`` (reads the engine, in the metrics path; never seen by a policy).

    Each of the blue team's reward calculators is wrapped so that, besides its own total, it is
    asked once per acting agent with that agent's action alone: the calculator's own rules decide
    each contribution, the action's kind names the type (green local work -> LWF, green service
    access -> ASF, red Impact -> RIA) and its target host the zone. The per-step total of the
    attribution equals the calculator's (checked as ``unattributed``).
    """

    def __init__(self, mae):
        from CybORG.Simulator.Actions.AbstractActions.Impact import Impact
        from CybORG.Simulator.Actions.GreenActions import GreenAccessService, GreenLocalWork

        self._kinds = ((GreenLocalWork, 0), (GreenAccessService, 1), (Impact, 2))
        self._ctrl = mae.env.environment_controller
        self.start_episode()

    def start_episode(self):
        self.reward = np.zeros((3, 3, C.N_SUBNETS))  # [phase, type, zone], summed over the episode
        self.events = np.zeros((3, 3, C.N_SUBNETS), np.int64)
        self.restore_cost = np.zeros(3)
        self.unattributed = 0.0
        for team in self._ctrl.team_reward_calculators.values():
            for calc in team.values():
                if not getattr(calc, "_acdzero_recorded", False) and hasattr(calc, "calculate_reward"):
                    calc.calculate_reward = self._wrap(calc.calculate_reward)
                    calc._acdzero_recorded = True

    def _wrap(self, original):
        def calculate_reward(current_state, action_dict, agent_observations, done, state):
            total = original(current_state, action_dict, agent_observations, done, state)
            if not str(type(original.__self__).__name__).startswith("Blue"):
                return total
            phase, attributed = int(state.mission_phase), 0.0
            for agent, action in action_dict.items():
                if not action:
                    continue
                kind = next((k for cls, k in self._kinds if isinstance(action[0], cls)), None)
                if kind is None:
                    continue
                r = original(current_state, {agent: action}, agent_observations, done, state)
                if r:
                    a = action[0]
                    host = a.hostname if kind == 2 else state.ip_addresses[a.ip_address]
                    zone = C.SUBNET_NAMES.index(name_of(state.hostname_subnet_map[host].value))
                    self.reward[phase, kind, zone] += r
                    self.events[phase, kind, zone] += 1
                    attributed += r
            self.unattributed += float(total) - attributed
            return total
        return calculate_reward

    def after_step(self):
        """Adds this step's action cost (CybORG's ``action_cost``: -1 per Restore) to its phase."""
        blue = next((v for k, v in self._ctrl.reward.items() if str(k).lower().startswith("blue")), {})
        self.restore_cost[int(self._ctrl.state.mission_phase)] += float(blue.get("action_cost", 0.0))


def host_existence(mae) -> np.ndarray:
    """True state: which host slots exist this episode (contractor hosts included; reports only)."""
    names = set(_state(mae).hosts)
    return np.array([C.host_name(s) in names for s in range(C.N_HOSTS)])


def run_cyborg_episodes(act, episodes: int, seed: int, log=print, record: bool = False, red: str = "fsm",
                        skip_key_splits: int = 0, first: int = 0, on_episode=None, sees_truth: bool = False):
    """Official protocol on CybORG (the loop of its evaluation.py) with a policy
    ``act(obs: BlueObservation, key) -> (flat actions, messages)``; per-episode results. With
    ``record``, each result also carries ``"steps"``: the per-step fields of
    ``acdzero_jax.evaluation.episode.collect_for_record`` (the reward by type is not computed on CybORG: zeros).

    Resuming: episodes ``first..episodes-1`` only, with the policy's key advanced by
    ``skip_key_splits`` (the sum of the earlier episodes' ``"key_splits"``), give exactly the
    episodes an uninterrupted run plays (each episode resets CybORG with its own seed).
    ``on_episode(result)`` is called after each episode (e.g. to save it). ``sees_truth``: ``act(obs,
    truth, key)`` is a ceiling, told CybORG's true red sessions (:func:`red_presence`, this metrics
    path; the ceilings' runner only)."""
    import jax

    env = make_cyborg_env(seed=seed, red=red)
    view = CybORGBlueView(env)
    recorder = RewardRecorder(env)
    act_j = jax.jit(act)
    key = jax.random.key(seed)
    for _ in range(skip_key_splits):
        key, _ = jax.random.split(key)
    results = []
    for ep in range(first, episodes):
        t0 = time.time()
        obs, info = env.reset(seed=seed + ep)
        recorder.start_episode()
        bo = view.reset(obs, info)
        rewards, red_any, red_root, exists, impacts, rec = [], [], [], [], [], []
        prev_any = np.zeros(C.N_HOSTS, bool)
        truth = RedTruth(*red_presence(env))
        steps, topology = [], host_existence(env) if record else None
        splits = 0
        for step in range(C.EPISODE_STEPS):
            key, k = jax.random.split(key)
            splits += 1
            actions, messages = jax.device_get(act_j(bo, truth, k) if sees_truth else act_j(bo, k))
            sent, executing, executed = view.submit(actions)
            act_dict = {a: int(sent[i]) for i, a in enumerate(AGENTS)}
            msg_dict = {a: np.asarray(messages[i], dtype=bool) for i, a in enumerate(AGENTS)}
            obs, rew, term, trunc, info = env.step(act_dict, messages=msg_dict)
            recorder.after_step()
            done = all(term.get(a, False) or trunc.get(a, False) for a in env.agents) or not env.agents
            bo = view.after_step(obs, messages, executing, executed)
            now_any, now_root = red_presence(env)
            truth = RedTruth(now_any, now_root)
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
                        "ot_stopped": impacts, "seconds": time.time() - t0, "episode": ep, "key_splits": splits,
                        "reward_breakdown": recorder.reward.copy(), "event_breakdown": recorder.events.copy(),
                        "restore_cost": recorder.restore_cost.copy(), "unattributed": recorder.unattributed})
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


def evaluate_cyborg(act, episodes: int, seed: int, record: str = "", red: str = "fsm", sees_truth: bool = False) -> dict:
    """``cc4_eval --env cyborg``: the same JSON as on the JAX simulator (no reward breakdown), for
    the policy ``act`` that ``cc4_eval`` loaded (the one loading path of both engines); with
    ``record`` (a label), the episodes' records under ``report["records"]``."""
    import_cyborg()
    t0 = time.time()
    results = run_cyborg_episodes(act, episodes, seed, log=lambda m: print(m, flush=True), record=bool(record), red=red,
                                  sees_truth=sees_truth)
    report = score_stats([r["score"] for r in results])
    stack = lambda k: np.stack([r[k] for r in results])  # noqa: E731
    report["breakdown"] = breakdown_dict(stack("reward_breakdown"), stack("event_breakdown"), stack("restore_cost"))
    report["breakdown"]["unattributed"] = float(np.mean([r["unattributed"] for r in results]))
    report["metrics"] = cyborg_metrics(results)
    report["wall_seconds"] = time.time() - t0
    report["env_steps_per_s"] = sum(len(r["rewards"]) + 1 for r in results) / report["wall_seconds"]
    if record:
        from acdzero_jax.evaluation.episode import make_record

        report["records"] = [make_record(r["steps"], n, r["score"], engine="cyborg", source=record, seed=seed)
                             for n, r in enumerate(results)]
    return report


def run_submission_cyborg(submission, episodes: int, seed: int, red: str = "fsm", log=print) -> list[dict]:
    """A CC4 submission unmodified on CybORG: its own wrapper (``submission.wrap``) over the official
    setup, its own agents (``submission.AGENTS``), the official loop (each agent's ``get_action(obs,
    wrapped.action_space(agent))`` per step until ``done``; the score sums the mean reward over agents
    of every step but the last). Episode ``n`` resets with seed ``seed + n``, as :func:`run_cyborg_episodes`.
    Per episode: its score and the reward breakdown (:class:`RewardRecorder`)."""
    CybORG, ESG, _, (Sleep, Green, reds) = import_cyborg()
    sg = ESG(blue_agent_class=Sleep, green_agent_class=Green, red_agent_class=reds[red], steps=C.EPISODE_STEPS)
    wrapped = submission.wrap(CybORG(sg, "sim", seed=seed))
    recorder = RewardRecorder(wrapped)
    results = []
    for ep in range(episodes):
        t0 = time.time()
        obs, _ = wrapped.reset(seed=seed + ep)
        recorder.start_episode()
        rewards = []
        for _ in range(C.EPISODE_STEPS):
            actions = {a: agent.get_action(obs[a], wrapped.action_space(a))
                       for a, agent in submission.AGENTS.items() if a in wrapped.agents}
            obs, rew, term, trunc, _ = wrapped.step(actions)
            recorder.after_step()
            done = all(term.get(a, False) or trunc.get(a, False) for a in wrapped.agents) or not wrapped.agents
            if done:
                break
            rewards.append(mean(rew.values()))
        results.append({"score": float(sum(rewards)), "episode": ep, "seconds": time.time() - t0,
                        "reward_breakdown": recorder.reward.copy(), "event_breakdown": recorder.events.copy(),
                        "restore_cost": recorder.restore_cost.copy(), "unattributed": recorder.unattributed})
        if log:
            log(f"  [{ep + 1}/{episodes} episodes] score {results[-1]['score']:.0f} ({results[-1]['seconds']:.0f}s)")
    return results
