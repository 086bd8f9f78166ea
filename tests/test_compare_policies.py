"""``experiments.compare_policies``: paired differences of two evaluations of the same episodes,
and where the one acts differently from the other (executed actions per agent and host)."""
import json

import numpy as np
import pytest

from experiments import compare_policies


def _report(path, policy):
    from experiments import cc4_eval

    assert cc4_eval.main(["--policy", policy, "--episodes", "4", "--batch", "4", "--seed", "12345",
                          "--out", str(path)]) == 0
    return json.loads(path.read_text())


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    """The triage reference and the alerted Analyse -> Restore loop (which never Removes) on the same 4 episodes."""
    d = tmp_path_factory.mktemp("cmp")
    return d, _report(d / "a.json", "alert_triage"), _report(d / "b.json", "analyse_alerted_restore")


def test_a_policy_against_itself_differs_by_nothing_and_a_variant_where_it_acts(reports):
    """The same policy twice: every paired difference is 0. A policy that never Removes against
    the triage reference that does: its Remove counts differ, per agent and per host."""
    tmp_path, a, b = reports
    same = compare_policies.compare(a, a)
    assert same["diff"]["mean"] == 0.0 and all(r["zone_score"]["mean"] == 0.0 for r in same["agents"])
    assert all(v["diff"]["mean"] == 0.0 for r in same["agents"] for v in r["verbs"].values())
    c = compare_policies.compare(a, b)
    removes = [r["verbs"]["Remove"] for r in c["agents"]]
    assert sum(r["base"] for r in removes) > 0 and all(r["other"] == 0.0 for r in removes)
    # the agents' zones and the undefended ones (contractor network, internet) make the whole reward
    pa, pb = a["breakdown"]["per_episode"], b["breakdown"]["per_episode"]
    parts = lambda p, keys: np.sum([p[k] for k in keys], axis=0)  # noqa: E731
    whole = np.mean(parts(pb, ("LWF", "ASF", "RIA")) - parts(pa, ("LWF", "ASF", "RIA")))
    undefended = np.mean(parts(pb, ("zone CN", "zone INET")) - parts(pa, ("zone CN", "zone INET")))
    np.testing.assert_allclose(sum(r["zone_score"]["mean"] for r in c["agents"]), whole - undefended, atol=1e-4)
    assert any(h["verb"] == "Remove" and h["other"] == 0.0 < h["base"] for h in c["hosts"])
    out = tmp_path / "cmp.md"
    assert compare_policies.main(["--base", str(tmp_path / "a.json"), str(tmp_path / "b.json"), "--out", str(out)]) == 0
    text = out.read_text()
    assert "Where `" in text and "blue_agent_4 (ADM/OFF/PAZ)" in text and "Hosts whose counts differ most" in text
    assert json.loads(out.with_suffix(".json").read_text())["rows"]


def test_reports_of_other_episodes_or_without_counts(reports, tmp_path, capsys):
    _, a, _ = reports
    other = {**a, "seed": 7}
    with pytest.raises(ValueError, match="did not score the same episodes"):
        compare_policies.compare(a, other)
    old = {k: v for k, v in a.items() if k != "actions"}  # a report made before the counts
    assert "agents" not in compare_policies.compare(a, old)
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(SystemExit):
        compare_policies.main(["--base", str(reports[0] / "a.json"), str(tmp_path / "bad.json")])
    assert "no per-episode scores" in capsys.readouterr().err
