"""experiments.tables.critic_ev: the critics' explained variance, averaged over windows of a run's updates."""
from __future__ import annotations

import json

import pytest

from experiments.tables import critic_ev


def _run(tmp_path, name, rows):
    d = tmp_path / name
    d.mkdir()
    (d / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    return d


def test_windows_average_each_critic(tmp_path):
    rows = [{"update": u, "value_ev": 0.1 * u, "truth_value_ev": 0.5, "root_value_ev": float("nan")} for u in range(1, 5)]
    report = critic_ev.summarise(rows, windows=2)
    assert [w["updates"] for w in report] == [[1, 2], [3, 4]]
    assert report[0]["value_ev"]["mean"] == pytest.approx(0.15)
    assert report[1]["value_ev"]["mean"] == pytest.approx(0.35)
    assert report[1]["truth_value_ev"] == {"mean": 0.5, "sd": 0.0}
    assert "root_value_ev" not in report[0]  # only non-finite values: no figure, not a NaN


def test_runs_without_the_asymmetric_critic_leave_its_column_empty(tmp_path):
    a = _run(tmp_path, "plain", [{"update": u, "value_ev": 0.8} for u in range(1, 7)])
    b = _run(tmp_path, "asym", [{"update": u, "value_ev": 0.2, "truth_value_ev": 0.7} for u in range(1, 7)])
    out = tmp_path / "ev.md"
    critic_ev.main(["--runs", str(a), str(b), "--windows", "3", "--out", str(out)])
    report = json.loads(out.with_suffix(".json").read_text())
    assert len(report["runs"]["plain"]) == 3 and all("truth_value_ev" not in w for w in report["runs"]["plain"])
    assert all(w["truth_value_ev"]["mean"] == pytest.approx(0.7) for w in report["runs"]["asym"])
    table = out.read_text()
    assert "| `asym` | 1-2 | 0.200 +- 0.000 | 0.700 +- 0.000 |" in table


def test_bad_input_names_the_problem(tmp_path, capsys):
    with pytest.raises(SystemExit):
        critic_ev.main(["--runs", str(tmp_path / "missing"), "--out", str(tmp_path / "x.md")])
    assert "no such run folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit, match="has no metrics"):
        critic_ev.main(["--runs", str(tmp_path / "empty"), "--out", str(tmp_path / "x.md")])
    with pytest.raises(SystemExit):
        critic_ev.main(["--runs", str(tmp_path / "empty"), "--windows", "0", "--out", str(tmp_path / "x.md")])
