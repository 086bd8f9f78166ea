"""The training configuration: its groups, the presets, ``--set key=value`` overrides and saved configs.

One place for the run configurations. A :class:`TrainConfig` holds the run's own fields and five
groups: ``net`` (``NetworkConfig``), ``search`` (``SearchConfig``), ``ppo``, ``capacity`` and ``aux``
(the training-only signals), plus ``dqn`` for the DQN baseline. ``--set`` takes a field by its
dotted name (``ppo.ent_coef=0.01``, ``aux.red_probe_coef=1.0``); the flat names of the configs saved
before 2026-12-20 (``ent_coef``, ``red_probe_coef``) are still accepted and mean the same field.
"""
from __future__ import annotations

import dataclasses
import json
from typing import Any

from acdzero_jax.agent.networks import NETWORK_PRESETS, NetworkConfig
from acdzero_jax.agent.search import SearchConfig
from acdzero_jax.envs.cc4.state import red_team_mixture

ALGOS = ("acdzero", "gcn_ppo", "ppo_flat", "dqn_flat")
ABLATIONS = ("", "no_mcts", "no_distill", "no_dirichlet", "fixed_c1")


@dataclasses.dataclass(frozen=True)
class DQNConfig:
    """The DQN baseline (``training/dqn.py``)."""

    buffer_size: int = 50_000  # decisions per agent
    batch_size: int = 128
    learning_starts: int = 2_000  # env-steps before the first gradient step
    train_every: int = 1  # env-steps (x n_envs) between gradient steps
    target_period: int = 2_000  # env-steps between target-network copies
    eps_start: float = 1.0
    eps_end: float = 0.05
    eps_fraction: float = 0.3
    hidden: int = 128


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """The PPO update (Schulman et al. 2017; PureJaxRL's defaults where the paper is silent)."""

    n_epochs: int = 2  # passes over each rollout
    n_minibatches: int = 4  # per pass, of whole environments (n_envs must be divisible by it)
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    ent_coef: float = 0.03
    value_loss: str = "huber"  # huber (delta 1, in scaled units) | mse

    def __post_init__(self):
        for name in ("n_epochs", "n_minibatches"):
            if getattr(self, name) < 1:
                raise ValueError(f"PPOConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.value_loss not in ("huber", "mse"):
            raise ValueError(f"PPOConfig.value_loss must be 'huber' or 'mse', got {self.value_loss!r}")


@dataclasses.dataclass(frozen=True)
class CapacityConfig:
    """How much of each batch goes through the networks (speed; BENCHMARKS.md).

    Busy agents are no decision points (~55 % of agent-steps), so only decisions need the search and
    carry weight in the loss. ``search`` is the fraction of environments searched per agent and
    step (``agent.ACDZeroAgents.search_capacity``); beyond it, ``search_overflow`` "defer" makes
    the extra decisions wait a step, "full" searches every environment at that step (exact).
    ``update`` is the fraction of each agent's samples passed through the networks per optimiser
    step (1.0: all, in minibatches of whole environments); below 1, ``update_overflow`` says:

    * "full" (exact): the minibatches stay those of whole environments; each agent's decision
      points of a minibatch are gathered first, up to the capacity, and a minibatch in which some
      agent has more decisions than that is computed on all its samples instead (``lax.cond``).
      The gradients equal the full computation's (up to float summation order; tested);
    * "drop": per epoch, each agent's decision points first, in random order and spread evenly
      over the minibatches, busy steps filling up; decisions beyond the capacity are left out of
      that epoch (a fresh random subset each epoch; metric ``update_dropped_frac``).
    """

    search: float = 1.0
    search_overflow: str = "defer"  # defer | full
    update: float = 1.0
    update_overflow: str = "drop"  # drop | full

    def __post_init__(self):
        for name in ("search", "update"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f"CapacityConfig.{name} must be in (0, 1], got {getattr(self, name)}")
        if self.search_overflow not in ("defer", "full"):
            raise ValueError(f"CapacityConfig.search_overflow must be 'defer' or 'full', got {self.search_overflow!r}")
        if self.update_overflow not in ("drop", "full"):
            raise ValueError(f"CapacityConfig.update_overflow must be 'drop' or 'full', got {self.update_overflow!r}")


TEACHERS = ("analyse_oldest_restore", "analyse_alerted_restore", "alert_triage", "tuned_triage")  # policies.TEACHER_TARGETS
# the ceilings a teacher may be told the truth by (``envs.cc4.ceilings.CEILINGS``, tested equal)
TRUTH_TEACHERS = ("perfect_detection", "perfect_detection-no_decoys", "perfect_detection-decoys2",
                  "perfect_detection-decoys4", "perfect_detection-blue_timing", "perfect_detection-restore_survivors",
                  "restore_everywhere")


@dataclasses.dataclass(frozen=True)
class AuxConfig:
    """Training-only signals beyond the paper's loss. Each reads something blue does not see at
    deployment (the simulator's true state, or a hand-written teacher), only to shape learning; the
    deployed policy still sees only blue's view. All off by default."""

    # Potential-based shaping from the true state (as a centralised critic would use it): each
    # agent's potential is -red_shaping x (hosts of its zone holding red + hosts holding root red
    # + hosts with a degraded service), and gamma * phi(s') - phi(s) is added to its reward.
    # Telescoping over time, it leaves the optimal policy unchanged (Ng et al. 1999) but credits a
    # Remove / Restore that clears red at once.
    red_shaping: float = 0.0
    # Auxiliary red-presence loss: a linear head on each host node's key
    # (``NetworkConfig.host_head``, switched on by this) is trained with a binary cross-entropy to
    # predict whether the host holds red (the true state at the observation's step), averaged over
    # the agent's existing hosts at its decision points and weighted by this coefficient. The
    # policy scores a host action with the same keys, so the representation is pushed to carry what
    # the alerts say about compromise. The head is never used to act.
    red_probe_coef: float = 0.0
    # ... and on the dynamics' unrolled latents (issue 59's third lever): after each of the K
    # unroll steps the host head (then reading the latent too: ``NetworkConfig.host_head_latent``,
    # turned on by this) is trained on the true red labels of the chain's next decision (found in
    # the minibatch by ``Batch.sample_id``), so ``g`` must predict where red is after the actions
    # taken and the search's latents carry it. Weighted as the root term, averaged over the K steps.
    # Needs ``red_probe_coef`` > 0, algo "acdzero" and ``unroll_steps`` >= 1. (Measured on
    # 2026-12-19 without a teacher and removed on 2026-12-20; back for issue 59 beside the
    # asymmetric critic.)
    red_probe_unroll: bool = False
    # Teacher distillation (the paper's proposed next step, "pre-trained policies ... as priors"):
    # ``teacher_coef`` x KL(teacher || pi_theta) at the actor's decision points, on the states the
    # actor visits (DAgger-style), where the teacher is ``teacher``'s target distribution
    # (``policies.TEACHER_TARGETS``; read from blue's view only): "analyse_oldest_restore", the
    # Analyse -> Restore loop in a permutation-invariant form, or "analyse_alerted_restore", the
    # loop Analysing first the hosts with an alert its last Analyse has not seen, or "alert_triage",
    # the best public heuristic's triage (Restore root, Remove user shells, decoys). Its
    # weight falls linearly to ``teacher_floor`` over the first ``teacher_anneal`` of the updates,
    # so PPO and the search then improve past the teacher rather than copy it. A floor above 0
    # keeps a KL anchor to the teacher for the rest of the run (PPO regularised towards it).
    teacher_coef: float = 0.0
    teacher_anneal: float = 0.5
    teacher_floor: float = 0.0
    teacher: str = "analyse_oldest_restore"
    # The teacher told the truth (DAgger with a privileged expert; issue 59): "" (off) or a ceiling
    # name (``TRUTH_TEACHERS``). The teacher's target is then, per agent and step, that ceiling's
    # choice where it Restores or Removes -- red is on one of the agent's hosts, read from the true
    # state -- and ``teacher``'s (blue view) elsewhere (``training.privileged``). The actor never
    # sees the truth: it learns the blue-view action closest to acting on it. Needs ``teacher_coef``.
    teacher_truth: str = ""
    # The asymmetric critic (Pinto et al. 2018; MAPPO's centralised value): a value head reading the
    # latent (without shaping it) beside the true state of the agent's hosts -- red there, red root
    # there, a service degraded (``training.privileged.truth_features``). Its values replace the
    # actor's critic in PPO's advantages and in every value target (``f``'s value and the unroll's
    # learn its lambda-returns); it is trained on the same targets. The actor, the search and the
    # deployed policy never read it (``NetworkConfig.truth_critic``, turned on by this).
    truth_critic: bool = False
    # Zone credit: each agent is trained on ``team_credit`` x the team reward plus ``1 -
    # team_credit`` x its own zone's share of it (the penalties of its subnets' greens and Impacts,
    # and its own Restore costs: ``ppo.zone_reward``; the undefended subnets' go to no agent). 1.0 is
    # the team reward alone. Five agents share one team reward, so an agent's advantage is mostly
    # the other agents' noise; its zone's share is the part its own actions move. The official
    # score is always the team's. (Measured without a teacher at 300k env-steps and removed on
    # 2026-12-20 as ``team_credit``; back for issue 48's lever near the teacher.)
    team_credit: float = 1.0

    def __post_init__(self):
        for name in ("red_shaping", "red_probe_coef", "teacher_coef"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"AuxConfig.{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.team_credit <= 1.0:
            raise ValueError(f"AuxConfig.team_credit must be in [0, 1], got {self.team_credit}")
        if not 0.0 < self.teacher_anneal <= 1.0:
            raise ValueError(f"AuxConfig.teacher_anneal must be in (0, 1], got {self.teacher_anneal}")
        if self.teacher not in TEACHERS:
            raise ValueError(f"AuxConfig.teacher must be one of {TEACHERS}, got {self.teacher!r}")
        if not 0.0 <= self.teacher_floor <= 1.0:
            raise ValueError(f"AuxConfig.teacher_floor must be in [0, 1], got {self.teacher_floor}")
        if self.teacher_truth and self.teacher_truth not in TRUTH_TEACHERS:
            raise ValueError(f"AuxConfig.teacher_truth must be '' or one of {TRUTH_TEACHERS}, got {self.teacher_truth!r}")
        if self.teacher_truth and not self.teacher_coef:
            raise ValueError("AuxConfig.teacher_truth tells the teacher the truth: it needs aux.teacher_coef > 0")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run. Defaults are the library's (``acdzero``, PPO + search over the ``cpu``
    networks); the presets (``config.TRAIN_PRESETS``) set the rest, and ``--set group.key=value``
    any field (``config.apply_overrides``)."""

    algo: str = "acdzero"  # acdzero | gcn_ppo (plain GCN + PPO) | ppo_flat (MLP on flat vectors + PPO) | dqn_flat
    ablate: str = ""  # "" | no_mcts | no_distill | no_dirichlet | fixed_c1 (acdzero only)
    net: NetworkConfig = NETWORK_PRESETS["cpu"]
    search: SearchConfig = SearchConfig()
    ppo: PPOConfig = PPOConfig()
    capacity: CapacityConfig = CapacityConfig()
    aux: AuxConfig = AuxConfig()
    dqn: DQNConfig = DQNConfig()  # dqn_flat only
    # the run
    n_envs: int = 16
    rollout_steps: int = 32
    total_env_steps: int = 500_000
    red_team: str = "fsm"  # CC4Config.red_team: a name of C.RED_TEAMS, or a mixture "fsm:0.7,discovery_fsm:0.3"
    devices: int = 1  # data parallelism: shard the environments over this many devices (0 = all)
    messages: str = "summary"  # summary | none
    # optimiser and returns (shared with DQN)
    lr: float = 3e-4
    # "constant", or "linear" from ``lr`` to 0 over the run's optimiser steps (PureJaxRL's
    # ``anneal_lr``). The step count lives in the optimiser state, so ``--resume`` continues the
    # schedule exactly (``--total-steps`` on resume changes the run's length, hence the schedule).
    lr_schedule: str = "constant"
    max_grad_norm: float = 1.0
    gamma: float = 0.99
    reward_scale: float = 0.01  # rewards and values are in these units of the team reward
    # the paper's fused loss: L = L_PPO + distill_coef KL(pi_mcts || pi_theta) + value_coef L_value
    distill_coef: float = 0.5
    value_coef: float = 0.5
    unroll_steps: int = 3  # K of the value and reward unroll
    warmup: float = 0.0  # fraction of updates acting with the actor while distill_coef ramps up from 0

    def __post_init__(self):
        if self.algo not in ALGOS:
            raise ValueError(f"TrainConfig.algo must be one of {ALGOS}, got {self.algo!r}")
        if self.ablate not in ABLATIONS:
            raise ValueError(f"TrainConfig.ablate must be one of {ABLATIONS}, got {self.ablate!r}")
        if self.ablate and self.algo != "acdzero":
            raise ValueError(f"ablations apply to algo 'acdzero' only (got algo {self.algo!r})")
        if self.ablate in ("no_dirichlet", "fixed_c1") and self.search.policy != "muzero":
            raise ValueError(f"ablation {self.ablate!r} changes nothing under {self.search.policy!r} search (it has "
                             "no Dirichlet noise and no c1); use the paper's search: --search muzero")
        for name in ("n_envs", "rollout_steps", "total_env_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"TrainConfig.{name} must be >= 1")
        if self.n_envs % self.ppo.n_minibatches:
            raise ValueError(f"n_envs ({self.n_envs}) must be divisible by ppo.n_minibatches ({self.ppo.n_minibatches})")
        if self.unroll_steps < 0:
            raise ValueError("TrainConfig.unroll_steps must be >= 0")
        red_team_mixture(self.red_team)  # a clear error for an unknown team or a bad weight
        if not 0.0 <= self.warmup < 1.0:
            raise ValueError(f"TrainConfig.warmup must be in [0, 1), got {self.warmup}")
        if self.lr_schedule not in ("constant", "linear"):
            raise ValueError(f"TrainConfig.lr_schedule must be 'constant' or 'linear', got {self.lr_schedule!r}")
        if self.messages not in ("summary", "none"):
            raise ValueError(f"TrainConfig.messages must be 'summary' or 'none', got {self.messages!r}")
        if self.aux.red_probe_coef and self.algo not in ("acdzero", "gcn_ppo"):
            raise ValueError(f"aux.red_probe_coef needs a graph learner with per-host keys (acdzero, gcn_ppo), "
                             f"got algo {self.algo!r}")
        if self.aux.red_probe_unroll and (not self.aux.red_probe_coef or self.algo != "acdzero"
                                          or self.unroll_steps < 1):
            raise ValueError("aux.red_probe_unroll trains the latent unroll with the red-presence loss: it needs "
                             f"aux.red_probe_coef > 0, algo 'acdzero' and unroll_steps >= 1 (got "
                             f"{self.aux.red_probe_coef}, {self.algo!r}, {self.unroll_steps})")
        if self.aux.truth_critic and self.algo == "dqn_flat":
            raise ValueError("aux.truth_critic is an actor-critic's value: it needs an actor-critic algo, not dqn_flat")
        if self.aux.teacher_coef and self.algo == "dqn_flat":
            raise ValueError("aux.teacher_coef distils into an actor: it needs an actor-critic algo, not dqn_flat")

    @property
    def uses_search(self) -> bool:
        return self.algo == "acdzero" and self.ablate != "no_mcts"

    @property
    def steps_per_update(self) -> int:
        return self.n_envs * self.rollout_steps

    @property
    def n_updates(self) -> int:
        return max(1, self.total_env_steps // self.steps_per_update)

    def resolved(self) -> "TrainConfig":
        """Apply the algorithm's and ablation's implications (idempotent)."""
        cfg = self
        rep = {"acdzero": "gnn", "gcn_ppo": "gcn", "ppo_flat": "mlp", "dqn_flat": "mlp"}[cfg.algo]
        if cfg.net.representation != rep and cfg.algo != "acdzero":
            cfg = dataclasses.replace(cfg, net=dataclasses.replace(cfg.net, representation=rep))
        if cfg.aux.truth_critic and not cfg.net.truth_critic:
            cfg = dataclasses.replace(cfg, net=dataclasses.replace(cfg.net, truth_critic=True))
        if cfg.aux.red_probe_coef and not cfg.net.host_head:
            cfg = dataclasses.replace(cfg, net=dataclasses.replace(cfg.net, host_head=True))
        if cfg.aux.red_probe_unroll and not cfg.net.host_head_latent:
            cfg = dataclasses.replace(cfg, net=dataclasses.replace(cfg.net, host_head_latent=True))
        if cfg.ablate == "no_distill" or not cfg.uses_search:
            cfg = dataclasses.replace(cfg, distill_coef=0.0)
        if cfg.ablate == "no_dirichlet":
            cfg = dataclasses.replace(cfg, search=dataclasses.replace(cfg.search, dirichlet_fraction=0.0))
        if cfg.ablate == "fixed_c1":
            cfg = dataclasses.replace(cfg, search=dataclasses.replace(cfg.search, pb_c_base=None))
        return cfg


# Presets. "smoke": a minute (mostly compilation); "demo": about 5 minutes on 2 CPU cores, the
# README's `make train`; "cpu": hours on 2 cores; "paper": the paper's network sizes.
#
# The CPU presets search with mctx.gumbel_muzero_policy (16 simulations) rather than the paper's
# muzero_policy, warm up with PPO for the first 30 % of updates (acting with the actor while the
# distillation weight ramps from 0 to 0.5) and soften the Gumbel policy target
# (gumbel_value_scale 0.02): measured on this machine, MuZero's pUCT with 16 simulations over
# ~100-240 actions puts ~0.9 of the visits on one action and runs 4x slower, and distilling a
# search over a still-untrained model from the first update collapsed the actor (see the issue
# notes). `--search muzero` restores the paper's search (``with_search_policy``: pUCT, Dirichlet, no warm-up).
#
# The Gumbel search's tree spans 24 root candidates (``num_candidates``): with 16 simulations and
# 16 considered actions this gives exactly the full search's action and policy, 1.9x faster
# (search.candidate_gumbel_policy). Busy agents are no decision points (~55 % of agent-steps), so
# "cpu" searches and optimises each agent's decisions only, in batches of 5/8 of the environments
# / minibatch samples, falling back to the whole batch at a step or minibatch where some agent
# has more decisions than that (``capacity.*_overflow="full"``: the same algorithm as capacity 1.0, tested;
# BENCHMARKS.md). "cpu-fast" trades fidelity for speed: one epoch instead of two, and at most half
# of each agent's batch with no fallback (~5 % of decisions wait a step and some are left out of
# an epoch: ``capacity``: ``CapacityConfig``).
_CPU_SEARCH = SearchConfig(policy="gumbel", gumbel_value_scale=0.02, num_candidates=24)
_EXACT_CAPACITY = CapacityConfig(search=0.625, search_overflow="full", update=0.625, update_overflow="full")
TRAIN_PRESETS: dict[str, TrainConfig] = {
    "smoke": TrainConfig(net=NETWORK_PRESETS["smoke"], n_envs=4, rollout_steps=8, total_env_steps=96,
                         ppo=PPOConfig(n_epochs=1, n_minibatches=2), unroll_steps=2),
    "demo": TrainConfig(net=NETWORK_PRESETS["cpu"], search=_CPU_SEARCH, warmup=0.3, n_envs=8, rollout_steps=32,
                        total_env_steps=65_536, ppo=PPOConfig(n_epochs=2, n_minibatches=2), unroll_steps=3),
    "cpu": TrainConfig(net=NETWORK_PRESETS["cpu"], search=_CPU_SEARCH, warmup=0.3, n_envs=16, rollout_steps=32,
                       total_env_steps=300_032, ppo=PPOConfig(n_epochs=2, n_minibatches=4), unroll_steps=3,
                       capacity=_EXACT_CAPACITY),
    "paper": TrainConfig(net=NETWORK_PRESETS["paper"], n_envs=32, rollout_steps=64, total_env_steps=10_000_000,
                         ppo=PPOConfig(n_epochs=4, n_minibatches=4), unroll_steps=5),
}
TRAIN_PRESETS["cpu-fast"] = dataclasses.replace(
    TRAIN_PRESETS["cpu"], ppo=PPOConfig(n_epochs=1, n_minibatches=4),
    capacity=CapacityConfig(search=0.5, search_overflow="defer", update=0.5, update_overflow="drop"))
# "cpu-long": `cpu` with the red-presence shaping potential (training only) for 10x the env-steps
# (~1 h on 2 cores alone; the 30 % PPO warm-up is then 900k env-steps).
TRAIN_PRESETS["cpu-long"] = dataclasses.replace(TRAIN_PRESETS["cpu"], aux=AuxConfig(red_shaping=1.0),
                                                total_env_steps=3_000_192)
# "cpu-long-probe": `cpu-long` with the auxiliary red-presence loss (``aux.red_probe_coef`` 1.0,
# training only); the recipe until 2026-12-20 (called "cpu-strong", then "strong"; its checkpoints
# `results/checkpoints/cpu_long_probe-*`): -247, -276 and -283 on eval seed 12345 for seeds 0, 1
# and 2, the snapshot chosen on validation seeds within 2 h of training (RESULTS.md).
TRAIN_PRESETS["cpu-long-probe"] = dataclasses.replace(TRAIN_PRESETS["cpu-long"],
                                                      aux=AuxConfig(red_shaping=1.0, red_probe_coef=1.0))
# "cpu-long-teacher": `cpu-long-probe` distilling the Analyse -> Restore loop (oldest host first) into
# the actor (``aux.teacher_coef`` 1.0, annealed to 0 over the first half); the recipe on
# 2026-12-20, then called "strong" (``PRESET_RENAMES``; its checkpoint
# `results/levers/v3-teacher-s0-u001050`). It reaches the loop's level within ~15 minutes on 2
# cores; once the teacher's weight falls below ~0.2 (~1.2M env-steps) PPO drifts away from it and
# the score collapses (RESULTS.md, levers a-c).
TRAIN_PRESETS["cpu-long-teacher"] = dataclasses.replace(
    TRAIN_PRESETS["cpu-long-probe"], aux=AuxConfig(red_shaping=1.0, red_probe_coef=1.0, teacher_coef=1.0))
# "alerted-teacher": lever e, the recipe `strong` from 2026-12-21 to 2026-12-25 (RESULTS.md; the
# paper's tables at the recipe's budget were trained with it, `experiments.tables.run_suite`):
# `cpu-long-teacher` with the teacher that reads the alerts (``aux.teacher``
# "analyse_alerted_restore": it Analyses first the hosts with an alert its last Analyse has not
# seen) and a floor of 0.25 under the teacher's weight, so that PPO stays anchored to it. Steady at
# the loop's level for the whole run (-147.1 over 3 seeds on 12345, graph observation version 3).
TRAIN_PRESETS["alerted-teacher"] = dataclasses.replace(
    TRAIN_PRESETS["cpu-long-probe"], aux=AuxConfig(red_shaping=1.0, red_probe_coef=1.0, teacher_coef=1.0,
                                                   teacher="analyse_alerted_restore", teacher_floor=0.25))
# "strong": the recipe (`make train`; RESULTS.md, issue 59's lever j): `alerted-teacher` with the
# policy search's rule set as its teacher (``aux.teacher`` "tuned_triage"), zone credit 0.5 and the
# asymmetric critic (``aux.truth_critic``: PPO's advantages and every value target, the search's
# `f` included, from a value head that reads the true state beside the latent; training only).
# Its policy is the snapshot chosen on a validation seed (``cc4_train --validate``,
# ``experiments.tables.time_to_score``), its best seed at `results/checkpoints/strong-seed0`.
TRAIN_PRESETS["strong"] = dataclasses.replace(
    TRAIN_PRESETS["alerted-teacher"], aux=AuxConfig(red_shaping=1.0, red_probe_coef=1.0, teacher_coef=1.0,
                                                    teacher="tuned_triage", teacher_floor=0.25, team_credit=0.5,
                                                    truth_critic=True))
# presets whose name has meant other configurations: name -> ((the name of what it meant, the date
# the name moved on), ...), oldest first. A run folder records the preset as typed ("preset" in
# config.json) beside every field of the configuration it trained ("train"), so it resumes and
# evaluates as it was; its command, retyped today, needs the name of what it ran.
PRESET_RENAMES = {"strong": (("cpu-long-teacher", "2026-12-21"), ("alerted-teacher", "2026-12-25"))}

GROUPS = ("net", "search", "ppo", "capacity", "aux", "dqn")
# the flat names of the fields before they were grouped (configs saved before 2026-12-20, and
# ``--set`` as the journal's commands write it): old name -> dotted name
LEGACY_KEYS = {
    **{k: f"ppo.{k}" for k in ("n_epochs", "n_minibatches", "gae_lambda", "clip_eps", "ent_coef", "value_loss")},
    "search_capacity": "capacity.search", "search_overflow": "capacity.search_overflow",
    "update_capacity": "capacity.update", "update_overflow": "capacity.update_overflow",
    **{k: f"aux.{k}" for k in ("red_shaping", "red_probe_coef", "red_probe_unroll", "teacher_coef", "teacher_anneal",
                               "team_credit")},
}
# options measured, rejected and removed on 2026-12-20 (results in RESULTS.md / results/JOURNAL.md),
# with the value at which they changed nothing; saved configs that set another value still load
# (``from_dict``: the option changed training only) but cannot be trained on (``removed_options``)
REMOVED = {"act_with": "search", "value_target": "critic", "consistency_coef": 0.0}


def with_search_policy(cfg: TrainConfig, policy: str) -> TrainConfig:
    """``cfg`` with its search switched to ``policy`` (``cc4_train --search``), valid on every preset.

    "muzero" is the paper's search: mctx's pUCT MuZero policy with the paper's settings
    (``SearchConfig`` defaults: Dirichlet 0.3 / 0.25, dynamic c1) and no PPO warm-up
    (``warmup=0``); "gumbel" is the CPU presets' Gumbel search (``_CPU_SEARCH``) with the preset's
    warm-up. Both keep the preset's number of simulations. A preset already on ``policy`` is
    returned unchanged; ``--set`` overrides are applied afterwards and may change anything.
    """
    if policy not in ("muzero", "gumbel"):
        raise ValueError(f"search policy must be 'muzero' or 'gumbel', got {policy!r}")
    if cfg.search.policy == policy:
        return cfg
    n = cfg.search.num_simulations
    if policy == "muzero":
        return dataclasses.replace(cfg, search=SearchConfig(policy="muzero", num_simulations=n), warmup=0.0)
    return dataclasses.replace(cfg, search=dataclasses.replace(_CPU_SEARCH, num_simulations=n))


def _fields(obj) -> dict[str, Any]:
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}


def flat_keys(cfg=TrainConfig()) -> list[str]:
    """Every field's ``--set`` name (the groups' fields dotted)."""
    out = []
    for name, value in _fields(cfg).items():
        if dataclasses.is_dataclass(value):
            out += [f"{name}.{k}" for k in _fields(value)]
        else:
            out.append(name)
    return out


def _parse(value: str, current: Any, key: str):
    if isinstance(current, bool):
        if value.lower() in ("1", "true", "yes", "on"):
            return True
        if value.lower() in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"--set {key}: expected a boolean, got {value!r}")
    if current is None:  # optional float (SearchConfig.pb_c_base)
        return None if value.lower() in ("none", "null") else float(value)
    try:
        return type(current)(value)
    except ValueError as e:
        raise ValueError(f"--set {key}: cannot parse {value!r} as {type(current).__name__}") from e


def _get(cfg: TrainConfig, key: str):
    for part in key.split("."):
        cfg = getattr(cfg, part)
    return cfg


def apply_overrides(cfg: TrainConfig, overrides: list[str]) -> TrainConfig:
    """Apply ``key=value`` strings (dotted keys like ``net.hidden=64``, ``ppo.ent_coef=0.01``; the
    flat names of ``LEGACY_KEYS`` too), all at once: the configuration is checked as a whole after
    every change is in (``algo=ppo_flat aux.red_probe_coef=0`` is valid in either order), each
    group as it changes."""
    changes: dict[str, Any] = {}
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"--set expects key=value, got {item!r}")
        key, value = item.split("=", 1)
        key = LEGACY_KEYS.get(key.strip(), key.strip())
        if key in REMOVED:
            raise ValueError(f"--set {key}: this option was measured, rejected and removed on 2026-12-20 "
                             "(its results: RESULTS.md, results/JOURNAL.md)")
        if key not in flat_keys(cfg):
            raise ValueError(f"unknown config key {key!r}; valid keys: {', '.join(flat_keys(cfg))}")
        changes[key] = _parse(value, _get(cfg, key), key)
    groups: dict[str, dict] = {}
    for key, value in changes.items():
        outer, _, inner = key.rpartition(".")
        groups.setdefault(outer, {})[inner] = value
    top = groups.pop("", {})
    top.update({outer: dataclasses.replace(getattr(cfg, outer), **inner) for outer, inner in groups.items()})
    return dataclasses.replace(cfg, **top) if top else cfg


def to_dict(cfg: TrainConfig) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def _grouped(d: dict) -> tuple[dict, dict]:
    """A saved config's dict in today's groups, and the removed options it set (name -> value)."""
    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in d.items()}
    removed = {}
    for old, value in list(d.items()):
        if old in LEGACY_KEYS:
            group, name = LEGACY_KEYS[old].split(".")
            d.setdefault(group, {})[name] = d.pop(old)
        elif old in REMOVED:
            d.pop(old)
            if value != REMOVED[old]:
                removed[old] = value
    net = d.setdefault("net", {})
    d["net"] = {"obs_version": 2, **net}  # saved before the field existed: version 2
    return d, removed


def removed_options(d: dict) -> dict:
    """The removed options (``REMOVED``) a saved config set to a value that changed training."""
    return _grouped(d)[1]


def from_dict(d: dict) -> TrainConfig:
    """A :class:`TrainConfig` from ``to_dict``'s output, or from a config saved by an earlier
    version (flat names, removed options). A removed option changed only how the run trained, so its
    policy loads; ``removed_options`` tells whether it can be trained on."""
    d, _ = _grouped(d)
    unknown = set(d) - {f.name for f in dataclasses.fields(TrainConfig)}
    if unknown:
        raise ValueError(f"config has unknown keys {sorted(unknown)}")
    groups = {"net": NetworkConfig, "search": SearchConfig, "ppo": PPOConfig, "capacity": CapacityConfig,
              "aux": AuxConfig, "dqn": DQNConfig}
    return TrainConfig(**{k: (groups[k](**v) if k in groups else v) for k, v in d.items()})
