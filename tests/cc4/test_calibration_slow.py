"""Slow: Sleep and Random scores within 5 % of the original's means (100+ episodes each)."""
import pytest

from acdzero_jax.envs.cc4 import reference

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("policy", ["sleep", "random_unmasked", "random"])
def test_mean_score_within_5_percent_of_the_original(policy):
    from experiments.studies.cc4_calibrate import run

    res = run(policy, episodes=120, seed=11, batch=60)
    ref = reference.policy_reference(policy)["eval_total"]["mean"]
    mean = float(res["score"].mean())
    assert abs(mean - ref) / abs(ref) < 0.05, (policy, mean, ref)
