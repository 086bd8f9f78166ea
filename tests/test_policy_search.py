"""``experiments.policy_search`` in miniature: it runs, logs, resumes exactly, refuses what would
make its choice unsound, and its perfect-detection search goes through the ceilings' runner."""
from __future__ import annotations

import json

import pytest

from experiments import policy_search

TINY = ["--population", "4", "--elite", "2", "--episodes", "2", "--chunk", "4", "--val-episodes", "2"]


def _lines(path):
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


def test_it_runs_resumes_and_chooses_on_validation(tmp_path):
    out = tmp_path / "s"
    assert policy_search.main(["--generations", "1", "--out", str(out), *TINY]) == 0
    assert len(_lines(out / "log.jsonl")) == 1
    first = json.loads((out / "state.json").read_text())
    assert first["generation"] == 1
    assert policy_search.main(["--generations", "2", "--out", str(out), "--resume", *TINY]) == 0
    log = _lines(out / "log.jsonl")
    assert [x["generation"] for x in log] == [0, 1]
    assert {"best", "population_mean", "mean_minus_triage", "episodes_per_s"} <= set(log[0])
    best = json.loads((out / "best.json").read_text())
    assert best["val_seed"] == 777 and best["generations"] == 2 and best["candidates"]
    assert set(best["params"]) == set(policy_search.rules.NAMES)
    # an uninterrupted run gives the same generations
    other = tmp_path / "t"
    assert policy_search.main(["--generations", "2", "--out", str(other), *TINY]) == 0
    assert json.loads((other / "state.json").read_text())["mean"] == json.loads((out / "state.json").read_text())["mean"]


def test_it_refuses_what_would_spoil_the_run(tmp_path, capsys):
    out = tmp_path / "s"
    assert policy_search.main(["--generations", "1", "--out", str(out), *TINY]) == 0
    assert policy_search.main(["--generations", "1", "--out", str(out), *TINY]) == 2
    assert "already holds a search" in capsys.readouterr().err
    changed = [x if x != "4" else "5" for x in TINY]
    assert policy_search.main(["--generations", "2", "--out", str(out), "--resume", *changed]) == 2
    assert "other settings" in capsys.readouterr().err
    assert policy_search.main(["--generations", "2", "--out", str(tmp_path / "none"), "--resume", *TINY]) == 2
    with pytest.raises(SystemExit):
        policy_search.parse_args(["--out", str(out), "--val-seed", "12345"])


def test_perfect_detection_search(tmp_path):
    out = tmp_path / "p"
    assert policy_search.main(["--generations", "1", "--detection", "perfect", "--out", str(out), *TINY]) == 0
    assert json.loads((out / "best.json").read_text())["detection"] == "perfect"
