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
  observation)``, as ``PUNCH-Cyber/cage-4-submissions``' "Analyse Restore" entries do, or the raw
  observation as the observation itself:
* ``"fixed"``: BlueFixedActionWrapper or a subclass of it, such as ``siljakluge/ExplainabilityCC4``'s
  ``HeuristicWrapper``: ``observation`` is the raw observation and ``action_space`` the size of the
  fixed action space (an ``int``); its agents return CybORG action objects.

  For both:

  - the fixed action space is BlueFixedActionWrapper's dict: ``"actions"`` (CybORG action objects
    where CybORG is importable, else stand-ins whose ``str()`` is CybORG's, e.g. ``"Analyse
    <hostname>"``; an action on a host absent this episode is a Sleep), ``"labels"`` (``"[Invalid]
    Analyse <hostname>"`` for those) and ``"mask"``, in our (= the original's) index layout;
  - the raw observation is ``CybORG.get_observation(agent)``'s dict. At reset: ``"success"``
    (``UNKNOWN``) and one entry per host of the agent's subnets that exists this episode, routers
    included, in CybORG's order (per subnet: router, user hosts, server hosts; agent 4: public
    access, admin, office), each ``{"System info": {"Hostname": name}}``. After a step:
    ``"success"`` (``IN_PROGRESS`` while the agent's action runs, ``TRUE`` when it completed),
    ``"action"`` (the completed action, a CybORG action object), ``"message"`` (the other four
    agents' 8-bit messages) and a host entry for every host of the agent's zone that raised an
    alert this step (``"Processes"``: ``{}`` per process-creation event, ``{"Connections": [{}]}``
    for connection events, with ``"Interface"`` and ``"System info"``), for the host its Analyse
    completed on when it found malware (``"Files"``: ``{"Path": "/tmp/", "File Name": "cmd.sh" |
    "escalate.sh", "Density": 0.9}``; an Analyse that finds nothing lists no file, so no entry),
    and for the host its DeployDecoy completed on (``"Processes"``: the decoy's ``service_name``,
    ``username`` and ``Properties``). Entries merge as CybORG merges them. ``success`` is CybORG's
    ``TernaryEnum`` where CybORG is importable (agents compare it with ``TernaryEnum`` members),
    else a stand-in enum with the same members and ``str()``.
  - What our blue view does not hold is left out of the entries: PIDs, IP addresses, ports and the
    initial sessions / users / interfaces of each host (no entry we know reads them for its
    decisions; ``Heuristic_Agent_v0_3``'s port-25 check reads ``Connections`` as a dict, which
    CybORG's list never is, so it never fires on either engine).
  - Agents may return CybORG action objects instead of indices: they are mapped back to our index
    by class and host (or subnet pair). The original's wrapper passes objects straight to CybORG, so
    an agent can act on a **router** of its subnets, which the fixed action space leaves out and
    our simulator does not model as a target (red never targets routers, spec §5.6): such an
    Analyse, Remove or DeployDecoy runs as Sleeps for the verb's duration (submissions in between
    are discarded, as for any action in progress) and then reports completion, a DeployDecoy with a
    decoy entry of a kind drawn uniformly (a router has no services, so every kind fits). A Restore
    of a router (a cost of -1 in CybORG) is refused with an error.
  - The mission phase is ``SubmissionEnv.mission_phase`` (blue sees it, spec §8.2); a wrapper's
    own messages are not reproduced (the official loop sends none; ``Heuristic_Agent_v0_3`` reads
    none).

An agent is called once per executed step (499 per episode, as in the official loop, whose
``done`` ends the episode before a 500th call); a masked index executes Sleep, as in the original.
Messages are all zero, as the official loop sends none.
"""
from __future__ import annotations

import enum
import operator

import jax
import jax.numpy as jnp
import numpy as np

from acdzero_jax.envs.cc4 import actions as A
from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4.env import CC4Config, CC4Env
from acdzero_jax.envs.cc4.obs_flat import FLAT_SIZES, flat_observation
from acdzero_jax.envs.cc4.scoring import episode_score

AGENTS = C.BLUE_AGENT_NAMES
HANDINGS = ("mae", "raw", "fixed")
_FILES = {0: "cmd.sh", 1: "escalate.sh"}
# decoy kinds in ``BlueObservation.decoys`` order: (CybORG service name, process properties)
_DECOYS = (("apache2", ["rfi"]), ("tomcat", ["rfi"]), ("haraka", []), ("vsftpd", ["rfi"]))
# CybORG's order of an agent's subnets in its initial observation (agent 4: public access, admin, office)
_OBS_SUBNETS = tuple(tuple(sorted(ss, key=lambda s: (s != C.PAZ, s))) for ss in C.BLUE_SUBNETS)
_HOST_VERBS = (C.B_ANALYSE, C.B_REMOVE, C.B_RESTORE, C.B_DECOY)


class ActionLabel:
    """Stands for a CybORG Action object where CybORG is not importable (its ``str()`` is CybORG's)."""

    def __init__(self, text: str, **fields):
        self.text = text
        self.__dict__.update(fields)

    def __str__(self):
        return self.text

    __repr__ = __str__


class _TernaryStandIn(enum.Enum):
    """CybORG's ``TernaryEnum`` members and ``str()``, for agents run without CybORG."""
    TRUE = enum.auto()
    UNKNOWN = enum.auto()
    FALSE = enum.auto()
    IN_PROGRESS = enum.auto()

    def __str__(self):
        return self.name


def _cyborg_classes():
    """(TernaryEnum, {verb: action class}) from CybORG where it is importable, else stand-ins (None)."""
    try:
        from CybORG.Shared.Enums import TernaryEnum
        from CybORG.Simulator.Actions import Analyse, DeployDecoy, Monitor, Remove, Restore, Sleep
        from CybORG.Simulator.Actions.ConcreteActions.ControlTraffic import AllowTrafficZone, BlockTrafficZone
    except ImportError:
        return _TernaryStandIn, None
    return TernaryEnum, {C.B_SLEEP: Sleep, C.B_MONITOR: Monitor, C.B_ANALYSE: Analyse, C.B_REMOVE: Remove,
                         C.B_RESTORE: Restore, C.B_DECOY: DeployDecoy, C.B_BLOCK: BlockTrafficZone,
                         C.B_ALLOW: AllowTrafficZone}


def _make_action(classes, agent: int, verb: int, host: int = -1, to: int = -1, frm: int = -1):
    """The CybORG action object (or its stand-in) of a verb for ``blue_agent_<agent>``."""
    name, text = AGENTS[agent], C.BLUE_VERB_NAMES[verb]
    if host >= 0:
        fields, text = {"hostname": C.host_name(host)}, f"{text} {C.host_name(host)}"
    elif to >= 0:
        fields = {"from_subnet": C.SUBNET_NAMES[frm], "to_subnet": C.SUBNET_NAMES[to]}
    else:
        fields = {}
    if classes is None:
        return ActionLabel(text, **fields)
    cls = classes[verb]
    if verb == C.B_SLEEP:
        return cls()
    if verb == C.B_DECOY:
        return cls(session=0, agent=name, **fields)
    return cls(0, name, **fields)


def _index_action(classes, agent: int, index: int):
    verb, host, to, frm = (int(A.ACTION_VERB[agent, index]), int(A.ACTION_HOST[agent, index]),
                           int(A.ACTION_PAIR_TO[agent, index]), int(A.ACTION_PAIR_FROM[agent, index]))
    return _make_action(classes, agent, verb, host, to, frm)


def _fixed_action_space(classes, agent: int, mask: np.ndarray) -> dict:
    """BlueFixedActionWrapper's ``_action_space[agent]`` for this episode's mask."""
    n = int(A.N_ACTIONS[agent])
    labels, actions = [], []
    for idx in range(n):
        label = A.action_label(agent, idx)
        if A.ACTION_HOST[agent, idx] >= 0 and not mask[idx]:
            labels.append(f"[Invalid] {label}")
            actions.append(_make_action(classes, agent, C.B_SLEEP))
        else:
            labels.append(label)
            actions.append(_index_action(classes, agent, idx))
    return {"actions": actions, "labels": labels, "mask": [bool(m) for m in mask[:n]]}


def _object_keys(agent: int) -> dict:
    """(verb name, hostname) / (verb name, from, to) / (verb name,) -> our index, for ``agent``'s actions."""
    keys = {}
    for idx in range(int(A.N_ACTIONS[agent])):
        if A.ACTION_IS_PADDING[agent, idx]:
            continue
        verb, host, to, frm = A.decode(agent, idx)
        key = (verb, C.host_name(host)) if host >= 0 else (verb, C.SUBNET_NAMES[frm], C.SUBNET_NAMES[to]) \
            if to >= 0 else (verb,)
        keys.setdefault(key, idx)
    return keys


_OBJECT_KEYS = [_object_keys(i) for i in range(C.N_BLUE)]
_ROUTERS = {C.host_name(int(s)): int(s) for s in np.where(C.HOST_IS_ROUTER)[0]}


class SubmissionEnv:
    """One simulator episode at a time, stepped for a submission's agents (see the module docstring)."""

    def __init__(self, handing: str = "raw", seed: int = 0, config: CC4Config | None = None):
        if handing not in HANDINGS:
            raise ValueError(f"unknown handing {handing!r} (one of {HANDINGS})")
        self.handing = handing
        self.env = CC4Env(config or CC4Config())
        self._key = jax.random.key(seed)
        self._rng = np.random.default_rng(seed)  # the decoy kind of a router's decoy (a host's is the simulator's)
        self._reset = jax.jit(self.env.reset)
        self._step = jax.jit(self.env.step)
        self._flat = jax.jit(flat_observation)
        self.ternary, self._classes = _cyborg_classes()

    def reset(self, key=None):
        if key is None:
            self._key, key = jax.random.split(self._key)
        self.state, ts = self._reset(key)
        self.obs = jax.device_get(ts.observation)
        self.mask = np.asarray(self.obs.action_mask)
        self.spaces = [_fixed_action_space(self._classes, i, self.mask[i]) for i in range(C.N_BLUE)]
        self.hosts = [self._agent_hosts(i) for i in range(C.N_BLUE)]
        self.router_action = [None] * C.N_BLUE  # [remaining ticks, verb, router slot] of an emulated action
        self.raw = [dict({"success": self.ternary.UNKNOWN}, **{C.host_name(h): {"System info": {"Hostname": C.host_name(h)}}
                                                             for h in self.hosts[i]}) for i in range(C.N_BLUE)]
        self.rewards, self.extras = [], []
        return self.observations()

    @property
    def mission_phase(self) -> int:
        return int(self.obs.phase)

    def _agent_hosts(self, i: int) -> list:
        """Slots of agent ``i``'s initial observation, in CybORG's order: per subnet its router, users, servers."""
        out = []
        for s in _OBS_SUBNETS[i]:
            b = int(np.where(C.BLOCK_SUBNET == s)[0][0])
            base = b * C.SLOTS_PER_SUBNET
            users = [base + k for k in range(C.MAX_SERVERS, C.SLOTS_PER_SUBNET) if self.obs.host_exists[base + k]]
            servers = [base + k for k in range(C.MAX_SERVERS) if self.obs.host_exists[base + k]]
            out += [C.ROUTER_SLOT0 + b] + users + servers
        return out

    def observations(self) -> dict:
        if self.handing == "fixed":
            return {a: self.raw[i] for i, a in enumerate(AGENTS)}
        flat = np.asarray(self._flat(self.obs), np.int64)
        return {a: flat[i, : FLAT_SIZES[i]] for i, a in enumerate(AGENTS)}

    def action_space(self, agent: str):
        i = AGENTS.index(agent)
        if self.handing == "raw":
            return self.spaces[i], self.raw[i]
        return int(A.N_ACTIONS[i])

    def _to_index(self, i: int, action):
        """Our index of what agent ``i`` returned (an index or a CybORG action object), or ``("router", verb,
        slot)`` for a host action on a router."""
        a = AGENTS[i]
        try:
            idx = operator.index(action)
        except TypeError:
            verb = type(action).__name__ if self._classes is not None or not isinstance(action, ActionLabel) \
                else str(action).split(" ")[0]
            host = getattr(action, "hostname", None)
            if host is not None:
                if host in _ROUTERS and verb in ("Analyse", "Remove", "DeployDecoy", "Restore"):
                    if verb == "Restore":
                        raise ValueError(f"{a} returned {action}: a Restore of a router is not modelled by the "
                                         "simulator (red never targets routers; CybORG charges -1 for it)") from None
                    return ("router", C.BLUE_VERB_NAMES.index(verb), _ROUTERS[host])
                key = (verb, str(host))
            elif hasattr(action, "from_subnet"):
                key = (verb, str(action.from_subnet), str(action.to_subnet))
            else:
                key = (verb,)
            if key not in _OBJECT_KEYS[i]:
                raise ValueError(f"{a} returned {action!r} ({type(action).__name__}): not an action of its space "
                                 "(an index, or a CybORG action on a host or subnet pair of its zone)") from None
            return _OBJECT_KEYS[i][key]
        if not 0 <= idx < A.N_ACTIONS[i]:
            raise ValueError(f"{a} returned action {idx}, outside 0..{int(A.N_ACTIONS[i]) - 1}")
        return idx

    def step(self, actions: dict, key=None):
        acts = np.array(A.SLEEP_INDEX)
        self.submitted = [None] * C.N_BLUE  # what each agent's submission became (None: discarded or none)
        for i, a in enumerate(AGENTS):
            if a not in actions:
                continue
            idx = self._to_index(i, actions[a])
            if self.router_action[i] is not None or self.obs.busy[i]:
                continue  # an action in progress (emulated router ones too): the submission is discarded
            self.submitted[i] = idx
            if isinstance(idx, tuple):
                self.router_action[i] = [int(C.BLUE_DURATION[idx[1]]), idx[1], idx[2]]
            else:
                acts[i] = idx
        if key is None:
            self._key, key = jax.random.split(self._key)
        decoys_before = np.asarray(self.obs.decoys)
        self.state, ts = self._step(self.state, jnp.asarray(acts, jnp.int32),
                                    jnp.zeros((C.N_BLUE, C.MESSAGE_BITS), bool), key)
        self.obs = jax.device_get(ts.observation)
        self.rewards.append(float(ts.reward))
        self.extras.append(jax.device_get(ts.extras))
        self._update_raw(decoys_before)
        return self.observations(), float(ts.reward), bool(ts.last())

    def _messages(self, i: int) -> list:
        return [np.asarray(self.obs.messages[j], bool) for j in range(C.N_BLUE) if j != i]

    def _decoy_entry(self, kind: int) -> dict:
        service, props = _DECOYS[kind]
        proc = {"service_name": service, "username": "ubuntu"}
        if props:
            proc["Properties"] = list(props)
        return {"Processes": [proc]}

    def _update_raw(self, decoys_before: np.ndarray):
        """Each agent's raw observation after the step, from what it submitted and what it got back."""
        o = self.obs
        for i in range(C.N_BLUE):
            raw = {"message": self._messages(i)}
            entries = {}

            def entry(slot):
                return entries.setdefault(C.host_name(slot), {})

            for h in self.hosts[i]:  # the agent's Monitor: alerts on its zone's hosts
                if C.HOST_IS_ROUTER[h] or not (o.proc_event[h] or o.net_event[h]):
                    continue
                e = entry(h)
                e["Processes"] = [{}] * int(o.proc_event[h]) + [{"Connections": [{}]}] * int(o.net_event[h])
                if o.net_event[h]:
                    e["Interface"] = [{}]
                e["System info"] = {"Hostname": C.host_name(h)}
            router = self.router_action[i]
            if router is not None:
                router[0] -= 1
                if router[0] > 0:
                    raw["success"] = self.ternary.IN_PROGRESS
                else:
                    _, verb, slot = router
                    raw["success"], raw["action"] = self.ternary.TRUE, _make_action(self._classes, i, verb, slot)
                    if verb == C.B_DECOY:
                        entry(slot).setdefault("Processes", []).extend(
                            self._decoy_entry(int(self._rng.integers(C.N_DECOY_KINDS)))["Processes"])
                    self.router_action[i] = None
            elif o.remaining[i] > 0:
                raw["success"] = self.ternary.IN_PROGRESS
            else:  # the agent's action (its last submission) completed this step
                idx = int(o.action[i])
                raw["success"], raw["action"] = self.ternary.TRUE, _index_action(self._classes, i, idx)
                host, verb = int(A.ACTION_HOST[i, idx]), int(A.ACTION_VERB[i, idx])
                if host >= 0 and not self.mask[i, idx]:
                    raw["action"] = _make_action(self._classes, i, C.B_SLEEP)
                elif verb == C.B_ANALYSE and host >= 0:
                    found = [bool(o.found_cmd[host]), bool(o.found_esc[host])]
                    files = [{"Path": "/tmp/", "File Name": _FILES[k], "Density": 0.9} for k in (0, 1) if found[k]]
                    if files:
                        entry(host)["Files"] = files
                elif verb == C.B_DECOY and host >= 0:
                    new = np.where(o.decoys[host] & ~decoys_before[host])[0]
                    kinds = new if len(new) else np.where(o.decoys[host])[0]
                    if len(kinds):
                        entry(host).setdefault("Processes", []).extend(self._decoy_entry(int(kinds[0]))["Processes"])
            raw.update(entries)
            self.raw[i] = raw

    def score(self) -> float:
        """The official score: all but the last executed step's reward (``steps - 2`` of them)."""
        return float(episode_score(jnp.asarray(self.rewards), self.env.config.steps - 2))


def play_submission(agents: dict, episodes: int, seed: int, handing: str = "raw", log=print,
                    config: CC4Config | None = None, batch: int = 50, on_step=None) -> list[dict]:
    """The official protocol on the simulator with a submission's ``agents``; per episode its score
    and the per-step ``StepInfo`` (for reports). The episodes and every step's environment key are
    those of ``rollout.run_episodes_chunked(..., seed, episodes, batch)`` (``cc4_eval``'s), so a
    submission and a policy of ours that act alike play the very same episodes. ``on_step(obs,
    submitted)``, if given, sees each step's blue observation before the agents act and what their
    submissions became (``SubmissionEnv.submitted``)."""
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
            before = env.obs
            obs, _, done = env.step(actions, jax.random.split(k)[1])  # (policy key, environment key)
            if on_step is not None:
                on_step(before, env.submitted)
            if done:
                break
        extras = jax.tree.map(lambda *x: np.stack(x), *env.extras)
        results.append({"score": env.score(), "rewards": list(env.rewards), "extras": extras, "episode": ep,
                        "seconds": time.time() - t0})
        if log:
            log(f"  [{ep + 1}/{episodes} episodes] score {results[-1]['score']:.0f} ({results[-1]['seconds']:.1f}s)")
    return results
