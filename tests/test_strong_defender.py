"""The committed strong-defender checkpoints read the network: blinded they lose clearly, and seeing
they beat the observation-blind floor (issue "A strong defender": blinding is a test of every
recipe). Slow: 30 episodes per policy (100 paired ones for the recipe's blinded check) on validation
seed 777 (never the evaluation seed 12345)."""
import glob
import os

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PROBE = sorted(glob.glob(os.path.join(ROOT, "results", "checkpoints", "cpu_long_probe-seed*")))
TEACHER = sorted(glob.glob(os.path.join(ROOT, "results", "checkpoints", "strong-seed*")))
EPISODES, PAIRED_EPISODES, SEED = 30, 100, 777


def _scores(act, episodes: int = EPISODES) -> np.ndarray:
    from acdzero_jax.evaluation.protocol import evaluate_jax

    return np.asarray(evaluate_jax(act, episodes, SEED, min(episodes, 50))["scores"], np.float64)


def _margin(a: np.ndarray, b: np.ndarray) -> float:
    """(mean a - mean b) in standard errors of the difference."""
    se = np.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b))
    return float((a.mean() - b.mean()) / se)


@pytest.fixture(scope="module")
def blind_floor():
    from acdzero_jax.envs.cc4.policies import get_policy
    from acdzero_jax.envs.cc4.rollout import policy_from_reference

    return _scores(policy_from_reference(get_policy("blind_recover")))


@pytest.mark.slow
@pytest.mark.parametrize("run", PROBE, ids=os.path.basename)
def test_a_strong_defender_reads_the_alerts(run, blind_floor):
    """The previous recipe's defenders read their alerts, by a wide margin (-249 seeing against -876
    blinded on seed 12345)."""
    from acdzero_jax.envs.cc4.rollout import blinded
    from acdzero_jax.loading import load_act

    act, info = load_act(run)
    assert info["algo"] == "acdzero"
    seeing, blind = _scores(act), _scores(blinded(act))
    assert _margin(seeing, blind) > 2.0, (seeing.mean(), blind.mean())
    assert _margin(seeing, blind_floor) > 2.0, (seeing.mean(), blind_floor.mean())


def _paired_margin(a: np.ndarray, b: np.ndarray) -> float:
    """mean(a - b) in standard errors of the paired difference (the same episodes' keys)."""
    d = a - b
    return float(d.mean() / (d.std(ddof=1) / np.sqrt(len(d))))


@pytest.mark.slow
@pytest.mark.parametrize("run", TEACHER, ids=os.path.basename)
def test_the_recipes_defender_reads_the_alerts_and_its_own_analyses(run):
    """The recipe's defender reads the network: blinded (its alerts removed) it loses clearly, paired
    on the same episodes; without what its own Analyses found (the File nodes) it loses far more. It
    learned the alerts from a teacher that reads them, so the blinded loss is small beside the spread
    of scores (7.8 +- 2.7 points on seed 12345, RESULTS.md): 100 paired episodes tell it apart."""
    from acdzero_jax.envs.cc4.rollout import blinded, unanalysed
    from acdzero_jax.loading import load_act

    act, _ = load_act(run)
    seeing, blind, hidden = (_scores(f, PAIRED_EPISODES) for f in (act, blinded(act), unanalysed(act)))
    assert _paired_margin(seeing, blind) > 2.0, (seeing.mean(), blind.mean())
    assert _margin(seeing, hidden) > 2.0, (seeing.mean(), hidden.mean())


def test_the_strong_checkpoints_are_committed():
    assert len(PROBE) >= 3, "results/checkpoints/cpu_long_probe-seed* (the previous recipe's seeds) are missing"
    assert os.path.isdir(os.path.join(ROOT, "results", "checkpoints", "strong-seed0")), \
        "results/checkpoints/strong-seed0 (the recipe's best seed) is missing"
