"""experiments/bench/guard.py: the verdict on paired rounds, its interval, the revisions it checks
out, and the command in miniature. No timing is asserted (CONTRIBUTING: numbers belong in the
benchmark scripts)."""
import json
import os
import subprocess
import sys

import pytest
from hypothesis import given, settings, strategies as st

from experiments.bench.guard import baseline_commit, checkout, judge, median_ci, resolve

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_a_fake_20_percent_slower_candidate_fails_and_an_equal_one_passes():
    slower = [0.80, 0.78, 0.83, 0.79, 0.81, 0.82, 0.77, 0.80, 0.84, 0.79]
    passed, message, summary = judge(slower)
    assert not passed and "REGRESSION" in message and summary["ci_high"] < 1.0
    equal = [1.02, 0.97, 1.0, 0.99, 1.03, 0.98, 1.01, 1.0, 0.96, 1.04]
    passed, message, _ = judge(equal)
    assert passed and message.startswith("ok")


def test_an_interval_straddling_the_line_takes_more_rounds_then_passes_as_inconclusive():
    noisy = [0.70, 0.75, 0.80, 0.82, 1.20, 1.30, 0.78, 0.81, 1.25, 0.79]
    passed, message, summary = judge(noisy, final=False)
    assert passed is None and message.startswith("undecided") and not summary["decided"]
    passed, message, summary = judge(noisy)
    assert summary["ratio"] < 0.85 and summary["ci_high"] >= 1.0
    assert passed and message.startswith("inconclusive")


def test_the_tolerance_is_the_line():
    assert judge([0.86] * 10)[0] and not judge([0.84] * 10)[0]
    assert judge([0.84] * 10, tolerance=0.2)[0]


@pytest.mark.parametrize("true_ratio,verdict", [(0.81, False), (1.0, True), (0.95, True)])
def test_the_verdict_is_the_same_run_after_run(monkeypatch, true_ratio, verdict):
    """A candidate 0.81x the baseline with +-4 % noise per process, against the 0.85 line: rounds
    are taken until the interval clears the line (or 30 were taken), so 40 runs of the guard agree (the old fixed
    10 rounds gave REGRESSION in 3 of 5); unchanged or 5 % slower code passes at the first chance."""
    import random

    from experiments.bench import guard

    rng = random.Random(0)
    monkeypatch.setattr(guard, "_run_worker", lambda tree, *a, **k: {
        "rate": (true_ratio if tree == "cand" else 1.0) * rng.gauss(1.0, 0.04), "cpu_rate": 1.0})
    verdicts, lengths, decided = [], [], 0
    for _ in range(40):
        rounds = guard.measure({"tree": "cand"}, {"tree": "base"}, 1, 1, 6, 1, max_rounds=30,
                               progress=lambda *a, **k: None)
        passed, _, summary = judge([r["ratio"] for r in rounds])
        verdicts.append(passed)
        lengths.append(len(rounds))
        decided += summary["decided"]
    assert set(verdicts) == {verdict} and decided >= 36  # the rest undecided at 30 rounds, the same verdict
    assert min(lengths) >= 6 and max(lengths) <= 30


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.1, 10.0), min_size=1, max_size=40))
def test_median_ci_brackets_the_median_with_its_stated_coverage(values):
    import statistics

    low, high, coverage = median_ci(values, 0.95)
    assert low <= statistics.median(values) <= high and 0.0 <= coverage <= 1.0
    if len(values) >= 9:  # enough rounds for a 95 % interval inside [min, max]
        assert coverage >= 0.95
    else:
        assert (low, high) == (min(values), max(values))


def test_revisions_resolve_and_check_out_outside_the_work_tree():
    head = resolve("HEAD")
    assert len(head) == 40
    with pytest.raises(ValueError, match="not a commit"):
        resolve("no-such-revision-xyz")
    folder = checkout(head)
    assert not os.path.realpath(folder).startswith(os.path.realpath(ROOT) + os.sep)
    assert os.path.exists(os.path.join(folder, "acdzero_jax", "envs", "cc4", "env.py"))


def test_the_committed_baseline_names_a_commit_of_this_clone():
    commit = baseline_commit(os.path.join(ROOT, "results", "bench_guard.json"))
    assert resolve(commit) == commit


def test_baseline_file_errors_are_clear(tmp_path):
    with pytest.raises(ValueError, match="no baseline file"):
        baseline_commit(str(tmp_path / "missing.json"))
    old = tmp_path / "old.json"
    old.write_text(json.dumps({"ratio": 0.28}))  # the ratio files of before
    with pytest.raises(ValueError, match="names no baseline_commit"):
        baseline_commit(str(old))


def test_guard_in_miniature_times_both_sides_and_writes_json(tmp_path):
    out = tmp_path / "out.json"
    cmd = [sys.executable, "-m", "experiments.bench.guard", "--against", "HEAD", "--batch", "2", "--steps", "3",
           "--calls", "1", "--rounds", "2", "--max-rounds", "2", "--out", str(out)]
    run = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert run.returncode in (0, 1), run.stdout + run.stderr
    res = json.loads(out.read_text())
    assert res["passed"] == (run.returncode == 0)
    assert res["baseline"]["commit"] == resolve("HEAD") and res["candidate"]["label"] == "working tree"
    assert len(res["rounds"]) == 2 and [r["first"] for r in res["rounds"]] == ["candidate", "baseline"]
    assert all(r["candidate"] > 0 and r["baseline"] > 0 for r in res["rounds"])
    assert res["ci_low"] <= res["ratio"] <= res["ci_high"] and "machine" in res
    bad = subprocess.run(cmd[:3] + ["--against", "no-such-revision-xyz"], cwd=ROOT, capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 2 and "not a commit" in bad.stderr
