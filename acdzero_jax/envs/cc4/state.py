"""State, observation and info pytrees of the CC4 simulator (all fixed-shape arrays).

The state is split as Jumanji/jaxborg do: ``Topology`` holds what is drawn once per episode and
never changes (which host slots exist, their services, green destination lists); the other
dataclasses hold what a step changes. Shapes depend only on :class:`CC4Config` maxima, so one
compilation serves every topology.
"""
from __future__ import annotations

import dataclasses

import chex
import jax.numpy as jnp
from flax import struct

from acdzero_jax.envs.cc4 import constants as C

H = C.N_HOSTS  # 137 host slots
R = C.N_RED  # 6 red agents
B = C.N_BLUE  # 5 blue agents


@dataclasses.dataclass(frozen=True)
class CC4Config:
    """Static configuration of the simulator (hashable; changing it recompiles).

    Attributes:
      steps: the scenario's episode length; an episode executes ``steps - 1`` steps (spec §3.1).
      max_sessions: session-id slots per red agent. Ids are allocated as in the original
        (``max live id + 1``); a creation that would need an id ``>= max_sessions`` is dropped and
        counted in ``info.session_overflow``. The original reached id 26 in the 12 probe episodes (Sleep and Random blue).
      max_port_memories: abstract (scan-capable) sessions per red agent that can hold a port
        memory at once; an abstract session created when all are in use keeps no memory (its
        scans are not remembered) and is counted in ``info.session_overflow``.
      red / green: switch the red team or the green users off (for unit tests and ablations of
        the environment itself; both on in every reported number).
      red_team: which of the original's red agent classes plays red (``C.RED_TEAMS``: "fsm" =
        FiniteStateRedAgent, the official one; "discovery_fsm" = DiscoveryFSRed; "sleep" =
        SleepAgent; "random_select" = RandomSelectRedAgent), or a mixture: ``"fsm:0.7,discovery_fsm:0.3"``, ``(name, weight)`` pairs or a mapping, from
        which each episode draws its team at reset. Stored normalised: a tuple of
        ``(name, probability)`` pairs (:func:`red_team_mixture`).
    """

    steps: int = C.EPISODE_STEPS
    max_sessions: int = 48
    max_port_memories: int = 32
    red: bool = True
    green: bool = True
    red_team: object = "fsm"

    def __post_init__(self):
        object.__setattr__(self, "red_team", red_team_mixture(self.red_team))
        if self.steps < 4:
            raise ValueError(f"CC4Config.steps must be >= 4, got {self.steps}")
        if not 8 <= self.max_sessions <= 127:
            raise ValueError(f"CC4Config.max_sessions must be in [8, 127], got {self.max_sessions}")
        if not 2 <= self.max_port_memories <= min(32, self.max_sessions):
            raise ValueError("CC4Config.max_port_memories must be in [2, min(32, max_sessions)], "
                             f"got {self.max_port_memories}")

    @property
    def episode_length(self) -> int:
        """Executed steps per episode (499 for the official 500)."""
        return self.steps - 1

    @property
    def team_indices(self) -> tuple[int, ...]:
        """The red teams of ``red_team``, as indices into ``C.RED_TEAMS`` (static)."""
        return tuple(C.RED_TEAMS.index(n) for n, _ in self.red_team)

    @property
    def fsm_only(self) -> bool:
        """Red is the official FiniteStateRedAgent in every episode (the fast path of ``step``)."""
        return self.team_indices == (C.RT_FSM,)


def red_team_mixture(spec) -> tuple[tuple[str, float], ...]:
    """Normalise a red-team spec (a name, ``(name, weight)`` pairs or a mapping) to a tuple of
    ``(name, probability)`` pairs with known names, positive weights and probabilities summing to 1."""
    if isinstance(spec, str):  # "fsm" or "fsm:0.7,discovery_fsm:0.3" (``--set red_team=...``)
        try:
            pairs = [(p.split(":")[0].strip(), float(p.split(":")[1]) if ":" in p else 1.0) for p in spec.split(",")]
        except ValueError:
            raise ValueError(f"red_team {spec!r}: expected NAME or NAME:WEIGHT,NAME:WEIGHT,...") from None
    elif isinstance(spec, dict):
        pairs = list(spec.items())
    else:
        try:
            pairs = [tuple(p) for p in spec]
        except TypeError:
            pairs = None
        if pairs is None or not pairs or any(len(p) != 2 for p in pairs):
            raise ValueError(f"red_team must be a name, (name, weight) pairs or a mapping, got {spec!r}")
    names = [str(n) for n, _ in pairs]
    for n in names:
        if n not in C.RED_TEAMS:
            raise ValueError(f"unknown red team {n!r} (known: {list(C.RED_TEAMS)})")
    if len(set(names)) != len(names):
        raise ValueError(f"red_team lists a team twice: {names}")
    weights = [float(w) for _, w in pairs]
    if any(not w > 0 for w in weights):
        raise ValueError(f"red_team weights must be positive, got {weights}")
    total = sum(weights)
    return tuple((n, w / total) for n, w in zip(names, weights))


@struct.dataclass
class Topology:
    """Per-episode constants (drawn by ``reset``)."""

    host_exists: chex.Array  # bool[H]
    base_services: chex.Array  # bool[H, 9]: services of the initial snapshot (no decoys)
    action_mask: chex.Array  # bool[B, 242]: valid blue actions this episode
    red_local_exists: chex.Array  # bool[R, L]: host_exists in each red agent's local index
    green_dest: chex.Array  # int32[3, 9, 42]: destination server slots per (phase, source subnet)
    green_dest_count: chex.Array  # int32[3, 9]
    n_servers: chex.Array  # int32[8] per host block (sorted non-internet subnets)
    n_users: chex.Array  # int32[8]


@struct.dataclass
class HostState:
    """Dynamic per-host facts."""

    svc: chex.Array  # int8[H, 9]: -1 = service absent/stopped, else its reliability 0..100
    #                  (Impact stops OTService, DeployDecoy adds decoys, Degrade -20, Restore -> snapshot)
    cmd_file: chex.Array  # bool[H]: cmd.sh left by a successful exploit (until Restore)
    esc_file: chex.Array  # bool[H]: escalate.sh left by a privilege escalation (until Restore)
    proc_event: chex.Array  # bool[H]: >= 1 process-creation event during the last step
    net_event: chex.Array  # bool[H]: >= 1 network-connection event during the last step
    # PIDs (pids.py): offsets above each host's initial processes. Live decoy processes (bitmask),
    # each decoy kind's current service process (-1 none), and the suspicious-PID list of the blue
    # agent monitoring the host (bitmask; never cleared; read by Remove, not by the observation).
    decoy_pids: chex.Array  # uint32[H, pids.N_WORDS]
    decoy_svc_pid: chex.Array  # int32[H, 4]: Apache, Tomcat, Haraka, Vsftpd
    sus_pids: chex.Array  # uint32[H, pids.N_WORDS]


@struct.dataclass
class BlueState:
    """Blue agents' action bookkeeping and what they learnt from their own actions."""

    blocks: chex.Array  # bool[9, 9]: blocks[from, to] = pair (from -> to) in the block table
    action: chex.Array  # int32[B]: index of the action in progress (or last executed)
    remaining: chex.Array  # int32[B]: ticks left before the action executes (0 = idle)
    found_cmd: chex.Array  # bool[H]: last Analyse of the host reported cmd.sh
    found_esc: chex.Array  # bool[H]: last Analyse of the host reported escalate.sh
    analysed: chex.Array  # bool[H]: host analysed at least once since its last Restore
    last_analysed: chex.Array  # int32[H]: step of the host's last Analyse since its Restore (-1 = none)
    last_removed: chex.Array  # int32[H]: step of the host's last Remove since its Restore (-1 = none)
    last_proc: chex.Array  # int32[H]: last step with a process event on the host (-1 = none since Restore)
    last_net: chex.Array  # int32[H]: same for network events
    messages: chex.Array  # bool[B, 8]: messages sent at the last step (delivered to the others)


# Packed red session records (one int32 per session id): host slot in bits 0-7, then flags, the
# port-memory slot + 1 in bits 12-17 (0 = none) and the PID of the session's process (an offset,
# pids.py) in bits 18-27. One array keeps allocation/renumbering cheap.
SESS_HOST_MASK = 0xFF
SESS_ALIVE = 1 << 8  # a session with this id exists
SESS_ABSTRACT = 1 << 9  # RedAbstractSession (can be a scan/exploit source)
SESS_ROOT = 1 << 10  # privileged (escalated): its process belongs to root
SESS_PM_SHIFT = 12
SESS_PM_MASK = 0x3F
SESS_PID_SHIFT = 18
SESS_PID_MASK = 0x3FF


def pack_session(host, alive, abstract, root, pm_slot, pid=0):
    """Packed session record(s); ``pm_slot`` -1 = no port memory; ``pid``: offset (pids.py)."""
    flag = lambda b, bit: jnp.where(b, bit, 0)  # noqa: E731
    return (jnp.asarray(host, jnp.int32) | flag(alive, SESS_ALIVE) | flag(abstract, SESS_ABSTRACT)
            | flag(root, SESS_ROOT) | ((jnp.asarray(pm_slot, jnp.int32) + 1) << SESS_PM_SHIFT)
            | (jnp.asarray(pid, jnp.int32) << SESS_PID_SHIFT)).astype(jnp.int32)


@struct.dataclass
class RedState:
    """The six FiniteStateRedAgents: sessions (true state) and knowledge (their beliefs)."""

    active: chex.Array  # bool[R]
    called: chex.Array  # bool[R]: policy has been called at least once (decision counter > 0)
    host_state: chex.Array  # int32[R, L]: FSM state per reachable host (0 = unknown)
    known_subnets: chex.Array  # bool[R, 9]: DiscoverRemoteSystems targets
    known_ids: chex.Array  # bool[R, S]: source-session ids ever reported (never pruned)
    sess: chex.Array  # int32[R, S]: packed session records, indexed by session id; a live session's
    #                  host always lies in the agent's own zone (blue.apply and red.end_of_step rely on it)
    pm_used: chex.Array  # uint32[R]: bitmask of port-memory slots in use
    pm_birth: chex.Array  # int32[R, A]: step at which the slot's session was created
    pm_scan: chex.Array  # int16[R, A, L]: (scan step + 1) * 8 + decoy-port bits seen (0 = never)
    act_verb: chex.Array  # int32[R]: action in progress (R_SLEEP = none)
    act_host: chex.Array  # int32[R]: target (local index)
    act_subnet: chex.Array  # int32[R]
    act_session: chex.Array  # int32[R]
    act_remaining: chex.Array  # int32[R]
    team: chex.Array  # int32[]: this episode's red team (index into C.RED_TEAMS)
    hostname_known: chex.Array  # bool[R, L]: the agent knows the host's name (DiscoveryFSRed's server preference)

    @property
    def sess_alive(self):
        return (self.sess & SESS_ALIVE) != 0

    @property
    def sess_host(self):
        return self.sess & SESS_HOST_MASK

    @property
    def sess_abstract(self):
        return (self.sess & SESS_ABSTRACT) != 0

    @property
    def sess_root(self):
        return (self.sess & SESS_ROOT) != 0

    @property
    def sess_pm(self):
        return ((self.sess >> SESS_PM_SHIFT) & SESS_PM_MASK) - 1

    @property
    def sess_pid(self):
        return (self.sess >> SESS_PID_SHIFT) & SESS_PID_MASK


@struct.dataclass
class CC4State:
    """Full simulator state. ``t`` = number of steps completed in this episode."""

    topo: Topology
    t: chex.Array  # int32[]
    hosts: HostState
    blue: BlueState
    red: RedState


@struct.dataclass
class BlueObservation:
    """What the blue side observes after a step (before per-agent filtering by the builders).

    Everything here is information the original gives blue agents (spec §8-§9, §8.3b): the mission
    phase, the block table, this step's detection events on host slots, the messages just sent,
    the episode's action masks, each agent's own busy state (an agent knows what it submitted) and
    what its own actions returned (decoys deployed, files found). No services, no red state.
    """

    phase: chex.Array  # int32[]
    t: chex.Array  # int32[]: steps completed
    blocks: chex.Array  # bool[9, 9]
    proc_event: chex.Array  # bool[H]
    net_event: chex.Array  # bool[H]
    messages: chex.Array  # bool[B, 8] (sent this step; agent i receives the others')
    action_mask: chex.Array  # bool[B, 242]
    busy: chex.Array  # bool[B]: the agent's action is still running (submissions are discarded)
    action: chex.Array  # int32[B]: the agent's action in progress (or last executed), flat index
    remaining: chex.Array  # int32[B]: ticks before it executes (0 = idle)
    host_exists: chex.Array  # bool[H]: hosts of the blue zones (action masks), routers, internet; CN unknown (False)
    decoys: chex.Array  # bool[H, 4]: decoys the defenders deployed (DeployDecoy's result names the decoy)
    found_cmd: chex.Array  # bool[H]
    found_esc: chex.Array  # bool[H]
    analysed: chex.Array  # bool[H]
    last_analysed: chex.Array  # int32[H]: step of the agents' last Analyse of the host (-1: none since Restore)
    last_removed: chex.Array  # int32[H]: step of the agents' last Remove of the host (-1: none since Restore)
    last_proc: chex.Array  # int32[H]: the agents' memory of their own past observations
    last_net: chex.Array  # int32[H]


@struct.dataclass
class StepInfo:
    """Per-step diagnostics: reward breakdown and true-state summaries (not for the agents)."""

    phase: chex.Array  # int32[]
    reward_by_type: chex.Array  # float32[3, 9]: (LWF, ASF, RIA) x subnet, this step
    events_by_type: chex.Array  # int32[3, 9]: counts behind reward_by_type
    restore_cost: chex.Array  # float32[]: -1 per submitted Restore
    restore_cost_by_agent: chex.Array  # float32[B]: the same, per blue agent (sums to restore_cost)
    impacts_executed: chex.Array  # int32[]: red Impacts that reached execution (scored)
    impacts_success: chex.Array  # int32[]: OTService actually stopped
    invalid_actions: chex.Array  # bool[B]: out-of-range or masked index (executed as Sleep)
    discarded: chex.Array  # bool[B]: submission discarded because an action was in progress
    blue_exec_verb: chex.Array  # int32[B]: verb executed this step (Sleep if none)
    blue_exec_host: chex.Array  # int32[B]: its host slot (-1 if none)
    blue_exec_had_red: chex.Array  # bool[B]: target host had a red session at execution
    blue_exec_red_left: chex.Array  # bool[B]: target host still had a red session right after
    host_red_user: chex.Array  # bool[H]: >= 1 unprivileged red session (end of step)
    host_red_root: chex.Array  # bool[H]: >= 1 privileged red session
    host_impacted: chex.Array  # bool[H]: OTService present in the snapshot and stopped
    host_degraded: chex.Array  # bool[H]: some active service below 100 reliability
    host_exists: chex.Array  # bool[H]: the episode's true topology (contractor hosts included)
    red_sessions: chex.Array  # int32[R]: live sessions per red agent
    red_active: chex.Array  # bool[R]
    red_actions_dropped: chex.Array  # int32[]: red actions dropped (stale source session)
    session_overflow: chex.Array  # int32[]: session creations lost to the static maxima
    pid_overflow: chex.Array  # int32[]: processes whose PID offset hit pids.MAX_OFFSET


@struct.dataclass
class RedTruth:
    """Where red really is, per host slot, at the end of the last step: the true state a ceiling
    (``envs.cc4.ceilings``) is told beside blue's view. Never an input of a defender; the metrics
    and the ceilings' own runners make it (:func:`red_truth` here, the CybORG metrics path there)."""

    red_any: chex.Array  # bool[H]: >= 1 red session (any privilege)
    red_root: chex.Array  # bool[H]: >= 1 privileged red session


def red_truth(info: StepInfo) -> RedTruth:
    """The simulator's :class:`RedTruth` from a step's diagnostics."""
    return RedTruth(red_any=info.host_red_user | info.host_red_root, red_root=info.host_red_root)


@struct.dataclass
class TimeStep:
    """Jumanji-style timestep. ``reward`` is the team reward, identical for all five agents."""

    step_type: chex.Array  # int32[]: 0 first, 1 mid, 2 last
    reward: chex.Array  # float32[]
    discount: chex.Array  # float32[]
    observation: BlueObservation
    extras: StepInfo

    def first(self):
        return self.step_type == 0

    def last(self):
        return self.step_type == 2


FIRST, MID, LAST = 0, 1, 2


def phase_of(t: chex.Array, steps: int = C.EPISODE_STEPS) -> chex.Array:
    """Mission phase of the step that starts after ``t`` completed steps (spec §2.1)."""
    starts = C.phase_starts(steps)
    return (t >= starts[0]).astype(jnp.int32) + (t >= starts[1]).astype(jnp.int32)
