"""experiments/bench_guard.py in miniature: it writes its JSON and fails against a committed ratio
it cannot reach. No timing is asserted (CONTRIBUTING: numbers belong in the benchmark scripts)."""
import json
import os
import subprocess
import sys

from experiments.bench_guard import judge

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_judge_allows_the_tolerance_and_no_more():
    assert judge(0.86, 1.0, 0.15)[0] and judge(5.0, 1.0, 0.15)[0]
    passed, message = judge(0.84, 1.0, 0.15)
    assert not passed and "REGRESSION" in message
    assert judge(0.1, None, 0.15)[0]  # no baseline yet: nothing to compare with


def test_guard_in_miniature_writes_json_and_fails_on_an_unreachable_baseline(tmp_path):
    baseline, out = tmp_path / "baseline.json", tmp_path / "out.json"
    baseline.write_text(json.dumps({"ratio": 1e9, "batch": 2, "steps": 3}))  # a ratio no run reaches
    cmd = [sys.executable, "-m", "experiments.bench_guard", "--batch", "2", "--steps", "3", "--rounds", "2",
           "--baseline", str(baseline), "--out", str(out)]
    run = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert run.returncode == 1, run.stdout + run.stderr
    res = json.loads(out.read_text())
    assert res["passed"] is False and res["committed_ratio"] == 1e9 and "REGRESSION" in res["message"]
    assert res["ratio"] > 0 and len(res["ratios"]) == 2 and res["batch"] == 2 and res["steps"] == 3
    # --update makes this run the baseline; the same run then passes against it
    upd = subprocess.run(cmd + ["--update"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert upd.returncode == 0, upd.stdout + upd.stderr
    assert json.loads(baseline.read_text())["ratio"] == json.loads(out.read_text())["ratio"]
