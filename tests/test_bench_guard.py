"""experiments/bench_guard.py: the verdict on paired rounds, its interval, the revisions it checks
out, and the command in miniature. No timing is asserted (CONTRIBUTING: numbers belong in the
benchmark scripts)."""
import json
import os
import subprocess
import sys

import pytest
from hypothesis import given, settings, strategies as st

from experiments.bench_guard import baseline_commit, checkout, judge, median_ci, resolve

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_a_fake_20_percent_slower_candidate_fails_and_an_equal_one_passes():
    slower = [0.80, 0.78, 0.83, 0.79, 0.81, 0.82, 0.77, 0.80, 0.84, 0.79]
    passed, message, summary = judge(slower)
    assert not passed and "REGRESSION" in message and summary["ci_high"] < 1.0
    equal = [1.02, 0.97, 1.0, 0.99, 1.03, 0.98, 1.01, 1.0, 0.96, 1.04]
    passed, message, _ = judge(equal)
    assert passed and message.startswith("ok")


def test_a_slow_median_whose_interval_reaches_1_is_inconclusive_and_passes():
    noisy = [0.70, 0.75, 0.80, 0.82, 1.20, 1.30, 0.78, 0.81, 1.25, 0.79]
    passed, message, summary = judge(noisy)
    assert summary["ratio"] < 0.85 and summary["ci_high"] >= 1.0
    assert passed and message.startswith("inconclusive")


def test_the_tolerance_is_the_line():
    assert judge([0.86] * 10)[0] and not judge([0.84] * 10)[0]
    assert judge([0.84] * 10, tolerance=0.2)[0]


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
    cmd = [sys.executable, "-m", "experiments.bench_guard", "--against", "HEAD", "--batch", "2", "--steps", "3",
           "--calls", "1", "--rounds", "2", "--out", str(out)]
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
