"""End-to-end entry points: train (smoke), exact resume, baselines -> eval, clear errors."""
import json
import os
import numpy as np
import shutil

import pytest

from experiments import cc4_eval, cc4_train

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _train(out, *extra):
    return cc4_train.main(["--preset", "smoke", "--out", str(out), "--no-progress", *extra])


def test_smoke_train_writes_a_run_and_resume_is_exact(tmp_path):
    full, part = tmp_path / "full", tmp_path / "part"
    assert _train(full, "--total-steps", "64") == 0
    for name in ("config.json", "metrics.jsonl", "policy.msgpack", "policy.json", "learning_curve.png",
                 "checkpoint/state.msgpack.gz"):
        assert (full / name).exists(), name
    assert _train(part, "--total-steps", "32") == 0
    # a checkpoint in the older plain-msgpack file, from before a diagnostic StepInfo field and the
    # red-team fields existed, still resumes, exactly (and is rewritten gzipped)
    from flax import serialization

    from acdzero_jax import checkpoint as ckpt

    raw = ckpt.read_state_dict(part)
    del raw["timestep"]["extras"]["host_exists"]
    del raw["env_state"]["red"]["team"], raw["env_state"]["red"]["hostname_known"]
    (part / "checkpoint" / ckpt.STATE_FILE).unlink()
    (part / "checkpoint" / ckpt.OLD_STATE_FILE).write_bytes(serialization.msgpack_serialize(raw))
    assert _train(part, "--total-steps", "64", "--resume") == 0
    assert ckpt.state_file(part).name == ckpt.STATE_FILE
    assert (full / "policy.msgpack").read_bytes() == (part / "policy.msgpack").read_bytes()
    rows = [json.loads(l) for l in (part / "metrics.jsonl").read_text().splitlines()]
    assert [r["update"] for r in rows] == [1, 2]
    for r in rows:  # the search's per-update diagnostics
        assert 0.0 <= r["search_differs_frac"] <= 1.0 and r["root_value_ev"] <= 1.0
    # a finished run folder is not silently overwritten
    assert _train(full) == 2


def test_a_run_that_meets_a_non_finite_value_stops_and_records_where(tmp_path, capsys):
    from acdzero_jax import checkpoint as ckpt

    out = tmp_path / "nan"
    assert _train(out, "--total-steps", "64", "--set", "lr=1e30") == 3
    d = ckpt.read_diverged(out)
    assert d["update"] >= 1 and d["last_checkpoint"] < d["update"] and d["train_seconds"] >= 0
    assert f"non-finite {d['what']} at update {d['update']}" in capsys.readouterr().err
    assert not (out / "policy.msgpack").exists()  # nothing from the bad update is saved
    assert (out / "learning_curve.png").exists() or d["update"] == 1  # the curve up to the last good update


def test_a_checkpoint_from_before_pids_resumes(tmp_path):
    from acdzero_jax import checkpoint as ckpt

    old = tmp_path / "old"
    assert _train(old, "--total-steps", "32") == 0
    raw = ckpt.read_state_dict(old)
    for k in ("decoy_pids", "decoy_svc_pid", "sus_pids"):
        del raw["env_state"]["hosts"][k]
    ckpt.write_state_dict(old, raw)
    assert _train(old, "--total-steps", "64", "--resume") == 0


@pytest.fixture(scope="module")
def trained_baseline(tmp_path_factory):
    """``trained_baseline(algo)``: a smoke run of ``algo``, trained once per module (several tests read it)."""
    runs = {}

    def get(algo):
        if algo not in runs:
            out = tmp_path_factory.mktemp("runs") / algo
            extra = ["--set", "dqn.learning_starts=8"] if algo == "dqn_flat" else []
            assert _train(out, "--algo", algo, "--total-steps", "32", *extra) == 0
            runs[algo] = out
        return runs[algo]

    return get


# gcn_ppo is PPO (covered by ppo_flat) on the GCN representation (tests/agent/test_networks.py): its own
# end-to-end run is a slow check, to keep the default suite under 10 minutes
@pytest.mark.parametrize("algo", ["ppo_flat", pytest.param("gcn_ppo", marks=pytest.mark.slow), "dqn_flat"])
def test_baselines_train_and_evaluate(tmp_path, trained_baseline, algo):
    out = trained_baseline(algo)
    rep = tmp_path / "eval.json"
    assert cc4_eval.main(["--checkpoint", str(out), "--episodes", "1", "--batch", "1", "--out", str(rep)]) == 0
    data = json.loads(rep.read_text())
    assert data["algo"] == algo and data["episodes"] == 1 and "metrics" in data
    # evaluating it as another algorithm fails clearly
    assert cc4_eval.main(["--checkpoint", str(out), "--episodes", "1", "--expect-algo", "acdzero"]) == 2


def test_mismatched_checkpoint_fails_clearly(tmp_path, trained_baseline, capsys):
    out = tmp_path / "ppo"
    shutil.copytree(trained_baseline("ppo_flat"), out)
    cfg = json.loads((out / "config.json").read_text())
    cfg["train"]["net"]["hidden"] = 8  # the stored parameters no longer fit
    (out / "config.json").write_text(json.dumps(cfg))
    assert cc4_eval.main(["--checkpoint", str(out), "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert "does not match" in err or "shape mismatch" in err


def test_unknown_config_key_is_reported(tmp_path, capsys):
    assert _train(tmp_path / "x", "--set", "net.hiddne=3") == 2
    err = capsys.readouterr().err
    assert "unknown config key 'net.hiddne'" in err and "net.hidden" in err


def test_an_algo_switch_is_checked_with_the_overrides_it_needs(tmp_path, capsys):
    """The recipe's training signals that a baseline cannot take are switched off by ``--set`` in
    the same command: the configuration is checked once every flag is in."""
    def cfg(*extra):
        return cc4_train.build_config(cc4_train.parse_args(["--preset", "strong", "--out", "x", *extra]))

    flat = cfg("--algo", "ppo_flat", "--set", "aux.red_probe_coef=0")
    assert (flat.algo, flat.aux.red_probe_coef, flat.aux.teacher_coef) == ("ppo_flat", 0.0, 1.0)
    dqn = cfg("--set", "aux.teacher_coef=0", "--algo", "dqn_flat", "--set", "aux.red_probe_coef=0",
              "--set", "aux.truth_critic=false")
    assert (dqn.algo, dqn.aux.teacher_coef, dqn.aux.truth_critic) == ("dqn_flat", 0.0, False)
    assert _train(tmp_path / "x", "--preset", "strong", "--algo", "ppo_flat") == 2
    assert "aux.red_probe_coef needs a graph learner" in capsys.readouterr().err


@pytest.mark.parametrize("preset", sorted(__import__("acdzero_jax.config", fromlist=["x"]).TRAIN_PRESETS))
def test_search_switch_gives_a_valid_config_on_every_preset(preset):
    """``--search muzero`` is the paper's search on any preset (pUCT, Dirichlet 0.3/0.25, dynamic
    c1, no warm-up); ``--search gumbel`` the CPU presets' Gumbel search; ``--set`` still wins; and
    the pUCT-only ablations are refused under Gumbel search with a message naming the fix."""
    def cfg(*extra):
        return cc4_train.build_config(cc4_train.parse_args(["--preset", preset, "--out", "x", *extra]))

    mz = cfg("--search", "muzero").resolved()
    s = mz.search
    assert (s.policy, s.num_candidates, s.dirichlet_alpha, s.dirichlet_fraction, s.pb_c_base) == (
        "muzero", 0, 0.3, 0.25, 19652.0)
    assert mz.warmup == 0.0 and s.num_simulations == cfg().search.num_simulations
    assert cfg("--search", "gumbel").resolved().search.policy == "gumbel"
    assert cfg("--search", "muzero", "--set", "warmup=0.2").warmup == 0.2
    assert cfg("--search", "muzero", "--ablate", "fixed_c1").resolved().search.pb_c_base is None
    assert cfg("--search", "muzero", "--ablate", "no_dirichlet").resolved().search.dirichlet_fraction == 0.0
    with pytest.raises(ValueError, match="--search muzero"):
        cfg("--search", "gumbel", "--ablate", "no_dirichlet")


def test_eval_flag_combinations_are_checked(capsys):
    with pytest.raises(SystemExit):
        cc4_eval.parse_args(["--policy", "sleep", "--search-explore"])
    assert "--search-explore needs --search" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cc4_eval.parse_args(["--policy", "sleep", "--episodes", "0"])


def test_search_settings_for_an_evaluation(tmp_path, trained_baseline, capsys):
    """``--search-set`` changes the search's settings (not the networks) and is recorded; a wrong
    key, an invalid combination or a use without --search is a clear error."""
    from acdzero_jax.loading import load_run_config, with_search_settings

    run = trained_baseline("acdzero")
    cfg, _ = load_run_config(run)
    new = with_search_settings(cfg, ["num_simulations=3", "pb_c_init=2.0"])
    assert (new.search.num_simulations, new.search.pb_c_init) == (3, 2.0) and new.net == cfg.net
    with pytest.raises(ValueError, match="key one of"):
        with_search_settings(cfg, ["simulations=3"])
    with pytest.raises(ValueError, match="num_candidates"):  # a Gumbel-only field on the run's pUCT search
        with_search_settings(cfg, ["num_candidates=4"])
    out = tmp_path / "e.json"
    assert cc4_eval.main(["--checkpoint", str(run), "--search", "--search-set", "num_simulations=3",
                          "--episodes", "2", "--batch", "2", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["search_set"] == ["num_simulations=3"]
    assert cc4_eval.main(["--checkpoint", str(run), "--search", "--search-set", "bogus=1", "--episodes", "2"]) == 2
    assert "bogus=1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cc4_eval.parse_args(["--checkpoint", str(run), "--search-set", "num_simulations=3"])
    assert "--search-set needs --search" in capsys.readouterr().err


def test_multi_host_flags_must_come_together(tmp_path, capsys):
    assert cc4_train.main(["--preset", "smoke", "--out", str(tmp_path / "x"), "--coordinator", "127.0.0.1:1"]) == 2
    assert "--num-processes and --process-id" in capsys.readouterr().err


def test_snapshots_validation_and_time_to_score(tmp_path, capsys):
    """Snapshots, scored as they are written (``--validate``) exactly as ``time_to_score`` scores
    them afterwards; the evaluation seed is refused by both."""
    from experiments.tables import time_to_score

    run = tmp_path / "run"
    assert _train(run, "--total-steps", "64", "--snapshot-every", "1", "--validate", "1", "--validate-seed", "3") == 0
    assert "validation u000002" in capsys.readouterr().out
    snaps = sorted(p.name for p in (run / "snapshots").iterdir())
    assert snaps == ["u000001", "u000002"]
    info = json.loads((run / "snapshots" / "u000002" / "policy.json").read_text())
    assert info["env_steps"] == 64 and info["train_seconds"] > 0 and info["obs_version"] >= 1
    out = tmp_path / "tts.json"
    argv = ["--runs", str(run), "--episodes", "1", "--batch", "1", "--seeds", "3", "--thresholds", "-1000000000", "0",
            "--out", str(out)]
    assert time_to_score.main(argv) == 0
    rep = json.loads(out.read_text())
    points = rep["runs"]["run"]["points"]
    assert [p["snapshot"] for p in points] == snaps and all(p["score"] < 0 for p in points)
    val = [json.loads(line) for line in (run / "validation.jsonl").read_text().splitlines()]
    assert [v["snapshot"] for v in val] == snaps and [v["seed"] for v in val] == [3, 3]
    assert [v["score"] for v in val] == [p["score"] for p in points]  # the same protocol, the same episodes
    best = json.loads((run / "validation_best.json").read_text())
    assert best["score"] == max(v["score"] for v in val)
    assert json.loads((run / "config.json").read_text())["saving"]["validate"] == 1
    reach = rep["runs"]["run"]["first_reaching"]
    assert reach["-1000000000.0"]["snapshot"] == "u000001" and reach["0.0"] is None
    best = max(points, key=lambda p: p["score"])
    assert rep["runs"]["run"]["chosen"]["score"] == best["score"]
    first = (points[0]["train_seconds"] + points[1]["train_seconds"]) / 120  # a budget only the first snapshot fits
    assert time_to_score.main(argv[:-2] + ["--out", str(tmp_path / "tts1.json"), "--within-minutes", str(first)]) == 0
    within = json.loads((tmp_path / "tts1.json").read_text())["runs"]["run"]
    assert [p["snapshot"] for p in within["points"]] == ["u000001"] and within["chosen"]["snapshot"] == "u000001"
    assert out.with_suffix(".png").exists()
    with pytest.raises(SystemExit):  # the reported tables' evaluation seed is never a validation seed
        time_to_score.parse_args(["--runs", str(run), "--seeds", "12345", "--out", str(out)])
    assert _train(tmp_path / "v1", "--validate", "2", "--validate-seed", "12345", "--snapshot-every", "1") == 2
    assert "evaluation seed" in capsys.readouterr().err
    assert _train(tmp_path / "v2", "--validate", "2") == 2  # nothing to validate without snapshots
    assert "--snapshot-every" in capsys.readouterr().err


def test_resume_keeps_the_runs_snapshot_and_checkpoint_intervals(tmp_path, capsys):
    run = tmp_path / "run"
    assert _train(run, "--total-steps", "32", "--snapshot-every", "1", "--checkpoint-every", "5") == 0
    assert _train(run, "--total-steps", "64", "--resume") == 0  # no flags: the run's own
    assert sorted(p.name for p in (run / "snapshots").iterdir()) == ["u000001", "u000002"]
    saved = json.loads((run / "config.json").read_text())
    assert saved["saving"] == {"checkpoint_every": 5, "snapshot_every": 1}
    # a run from before the record that kept snapshots must say how often, not silently stop
    del saved["saving"]
    (run / "config.json").write_text(json.dumps(saved))
    assert _train(run, "--total-steps", "96", "--resume") == 2
    assert "--snapshot-every" in capsys.readouterr().err
    assert _train(run, "--total-steps", "96", "--resume", "--snapshot-every", "0") == 0
    assert not (run / "snapshots" / "u000003").exists()
    assert json.loads((run / "config.json").read_text())["saving"]["snapshot_every"] == 0
    assert _train(tmp_path / "bad", "--checkpoint-every", "0") == 2


def test_a_wall_clock_budget_stops_the_run_and_resume_keeps_it(tmp_path, capsys):
    """``--max-minutes``: the run stops at the first update past its budget of training time, saved
    there (policy and checkpoint); the budget is the run's own on ``--resume``, which then has
    nothing left to train; the archive counts such a run as finished."""
    from experiments.tables import archive_run

    run = tmp_path / "run"
    assert _train(run, "--total-steps", "96", "--max-minutes", "1e-6") == 0
    assert "stopping at update 1" in capsys.readouterr().out
    meta = json.loads((run / "checkpoint" / "meta.json").read_text())
    assert meta["update"] == 1 and (run / "policy.msgpack").exists()
    assert json.loads((run / "config.json").read_text())["saving"]["max_minutes"] == 1e-6
    assert json.loads((run / "policy.json").read_text())["update"] == 1
    assert _train(run, "--resume") == 0
    assert "nothing to train" in capsys.readouterr().out
    assert json.loads((run / "checkpoint" / "meta.json").read_text())["update"] == 1
    archive_run.main([str(run)])  # finished by its budget, though short of its planned updates
    assert not (run / "checkpoint").exists()
    assert _train(tmp_path / "bad", "--max-minutes", "0") == 2
    assert "--max-minutes must be > 0" in capsys.readouterr().err


def test_the_progress_line_counts_the_time_left_within_the_budget(tmp_path, capsys):
    """With ``--max-minutes`` the time left is the budget's rest when that comes first."""
    row = {"update": 1, "env_steps": 512, "episodes_total": 0, "score": float("nan"), "seconds": 60.0,
           "env_steps_per_s": 8.5}
    for budget, left in ((None, "left=16666h"), (31.0, "left=0h30m")):
        (tmp_path / "metrics.jsonl").unlink(missing_ok=True)
        log = cc4_train.Logger(tmp_path, 0, 10**6, progress=False, max_minutes=budget)
        log.log(row)
        log.close()
        assert left in capsys.readouterr().out


def test_archive_run_keeps_what_the_results_need(tmp_path, capsys):
    """A finished run folder made fit to commit: metrics gzipped (the same rows, floats to 6
    digits), resumable state and snapshots removed, the policy still evaluable; a run that could
    still be resumed is refused unless it was stopped on purpose."""
    from acdzero_jax.checkpoint import read_metrics
    from experiments.tables import archive_run

    run = tmp_path / "run"
    assert _train(run, "--total-steps", "64", "--snapshot-every", "1") == 0
    before = read_metrics(run)
    meta = run / "checkpoint" / "meta.json"
    info = json.loads(meta.read_text())
    meta.write_text(json.dumps({**info, "update": 1}))  # as if interrupted at update 1 of 2
    with pytest.raises(SystemExit, match="could still be resumed"):
        archive_run.main([str(run)])
    assert (run / "checkpoint").is_dir() and (run / "metrics.jsonl").exists()
    archive_run.main([str(run), "--stopped"])
    assert "removed checkpoint, snapshots" in capsys.readouterr().out
    assert not (run / "metrics.jsonl").exists() and not (run / "checkpoint").exists()
    assert not (run / "snapshots").exists() and (run / "policy.msgpack").exists()
    after = read_metrics(run)
    assert [r.keys() for r in after] == [r.keys() for r in before]
    for a, b in zip(after, before):
        for k, v in b.items():
            if isinstance(v, float) and np.isfinite(v):
                assert a[k] == pytest.approx(v, rel=1e-5), k
            else:
                assert a[k] == v or (v != v and a[k] != a[k]), k
    assert cc4_eval.main(["--checkpoint", str(run), "--episodes", "1", "--batch", "1", "--out",
                          str(tmp_path / "e.json")]) == 0
    with pytest.raises(SystemExit, match="not a run folder"):
        archive_run.main([str(tmp_path)])


def test_reference_policies_and_blinding_from_the_command_line(tmp_path):
    for extra in (["--policy", "blind_recover"], ["--policy", "alert_restore", "--blind"]):
        out = tmp_path / "x.json"
        assert cc4_eval.main([*extra, "--episodes", "1", "--batch", "1", "--out", str(out)]) == 0
        rep = json.loads(out.read_text())
        assert rep["algo"] == extra[1] and rep["blind"] == ("--blind" in extra) and rep["score_mean"] < 0
    with pytest.raises(SystemExit):
        cc4_eval.parse_args(["--policy", "sleep", "--blind", "--env", "cyborg"])
    # without what its Analyses found, the Analyse -> Restore loop never Restores
    out = tmp_path / "h.json"
    assert cc4_eval.main(["--policy", "analyse_restore", "--hide-analyse", "--episodes", "1", "--batch", "1",
                          "--out", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert rep["hide_analyse"] and rep["breakdown"]["restore_cost"] == 0.0
    with pytest.raises(SystemExit):
        cc4_eval.parse_args(["--policy", "sleep", "--hide-analyse", "--env", "cyborg"])


def test_other_red_teams_from_the_command_line(tmp_path, capsys):
    from experiments.studies import red_teams

    argv = ["--blue", "random", "--reds", "discovery_fsm", "--episodes", "1", "--out", str(tmp_path)]
    assert red_teams.main(argv) == 0  # cc4_eval --red discovery_fsm, then the table
    rep = json.loads((tmp_path / "ours" / "random--discovery_fsm.json").read_text())
    assert rep["red"] == "discovery_fsm" and rep["score_mean"] < 0 and "--red discovery_fsm" in rep["command"]
    assert "| random | " in (tmp_path / "robustness.md").read_text()
    capsys.readouterr()
    assert red_teams.main(argv) == 0 and "done earlier" in capsys.readouterr().out  # resumes, runs nothing
    with pytest.raises(SystemExit):
        red_teams.parse_args(["--blue", "no/such/run"])
    with pytest.raises(SystemExit):
        cc4_eval.parse_args(["--policy", "sleep", "--red", "apt"])
    # training against a mixture is a config key, checked before anything runs
    assert _train(tmp_path / "mix", "--set", "red_team=fsm:0.5,bogus:0.5") == 2
    assert "unknown red team 'bogus'" in capsys.readouterr().err


@pytest.mark.slow  # compiles a training update on the red-team path (~1 min on 2 cores)
def test_training_against_a_mixture_of_red_teams(tmp_path):
    out = tmp_path / "mix"
    assert _train(out, "--total-steps", "32", "--set", "red_team=fsm:0.5,random_select:0.5") == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["train"]["red_team"] == "fsm:0.5,random_select:0.5"


def test_episode_records_and_the_viewer_from_the_command_line(tmp_path, capsys):
    from experiments import cc4_view

    rec_dir = tmp_path / "episodes"
    assert cc4_eval.main(["--policy", "blind_recover", "--episodes", "2", "--batch", "2", "--seed", "5",
                          "--record", str(rec_dir), "--out", str(tmp_path / "eval.json")]) == 0
    scores = json.loads((tmp_path / "eval.json").read_text())["scores"]
    rec = json.loads((rec_dir / "episode_0001.json").read_text())
    assert rec["score"] == scores[1] and rec["source"] == "blind_recover"
    assert "records" not in json.loads((tmp_path / "eval.json").read_text())
    out = tmp_path / "view.html"
    assert cc4_view.main(["--record", str(rec_dir / "episode_0001.json"), "--out", str(out),
                          "--png", str(tmp_path / "view.png")]) == 0
    assert out.stat().st_size > 50_000 and (tmp_path / "view.png").exists()
    assert cc4_view.main(["--record", str(tmp_path / "missing.json"), "--out", str(out)]) == 2
    assert "not found" in capsys.readouterr().err


@pytest.mark.slow  # a smoke ACDZero run and two search compilations (~3 min on 2 cores)
def test_search_advantage_pairs_the_search_and_the_actor(tmp_path, trained_baseline):
    from experiments.studies import search_advantage

    run = trained_baseline("acdzero")
    out = tmp_path / "sa.json"
    assert search_advantage.main(["--checkpoint", str(run), "--episodes", "2", "--starts", "490", "494",
                                  "--horizons", "3", "--out", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert set(rep["summary"]) == {"3", "to_end"} and rep["summary"]["3"]["n"] == 4
    row = next(r for r in rep["rows"] if r["start"] == 494 and r["horizon"] == "to_end")
    assert row["steps"] == 4  # only the scored steps (the first 498) count to the end
    with pytest.raises(SystemExit):
        search_advantage.parse_args(["--checkpoint", str(run), "--seed", "12345", "--out", str(out)])


def test_model_consistency_measures_the_latent_unroll(tmp_path, trained_baseline, capsys):
    from experiments.studies import model_consistency

    run = trained_baseline("acdzero")
    out = tmp_path / "mc.json"
    assert model_consistency.main(["--checkpoint", str(run), "--rollouts", "1", "--out", str(out)]) == 0
    rep = json.loads(out.read_text())
    rows = rep["unroll"]
    assert [r["k"] for r in rows] == [1, 2] and rows[0]["decisions"] > 0 and "d_other_action" in rows[0]
    for r in rows:
        for name in ("d_model", "d_copy", "d_shuffled"):
            assert 0.0 <= r[name] <= 2.0
        assert r["reward_ev"] <= 1.0 and r["value_ev"] <= 1.0
    assert rep["searching"] and rep["env_steps"] == 32
    assert model_consistency.main(["--checkpoint", str(trained_baseline("ppo_flat")), "--out", str(out)]) == 2
    assert "graph networks" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        model_consistency.parse_args(["--checkpoint", str(run), "--seed", "12345", "--out", str(out)])


def test_init_from_fine_tunes_from_another_runs_parameters(tmp_path, trained_baseline, capsys):
    """``--init-from``: the new run starts from the source's parameters (a head it adds from its own
    initialisation); the wrong algo, a missing source and --resume together are clear errors."""
    import jax
    import numpy as np

    from acdzero_jax import checkpoint as ckpt

    src = trained_baseline("acdzero")
    out = tmp_path / "ft"
    assert _train(out, "--init-from", str(src), "--total-steps", "32", "--set", "aux.red_probe_coef=1.0",
                  "--set", "lr=1e-12") == 0
    assert "new parameters" in capsys.readouterr().out
    assert json.loads((out / "config.json").read_text())["init_from"] == str(src)
    a = ckpt.serialization.msgpack_restore((src / "policy.msgpack").read_bytes())
    b = ckpt.serialization.msgpack_restore((out / "policy.msgpack").read_bytes())
    # lr ~ 0: every parameter of the source is where it was
    jax.tree.map(lambda x, y: np.testing.assert_allclose(x, y, atol=1e-6), a["params"]["representation"],
                 b["params"]["representation"])
    assert "host_logit" in b["params"] and "host_logit" not in a["params"]
    assert _train(tmp_path / "bad", "--init-from", str(trained_baseline("ppo_flat")), "--total-steps", "32") == 2
    assert "algo" in capsys.readouterr().err
    assert _train(tmp_path / "bad2", "--init-from", str(tmp_path / "nothing"), "--total-steps", "32") == 2
    assert "no policy.msgpack" in capsys.readouterr().err
    assert _train(out, "--init-from", str(src), "--resume") == 2
    assert "--init-from starts a new run" in capsys.readouterr().err


def test_oracle_bound_cross_fits_the_best_candidate(tmp_path, trained_baseline):
    """The oracle bound in miniature: the actor's top candidates at each idle agent's decision,
    paired rollouts to the end in two sets; the gain is cross-fitted and the cost reported."""
    from experiments.studies import oracle_bound

    # the best of one set scored on the other: 1.0 (in-sample best, optimistic: 3.0)
    assert oracle_bound.cross_fit_gain(np.array([[0.0, 3.0, 1.0], [0.0, 1.0, 5.0]])) == (1.0, 3.0, 2)
    run = trained_baseline("ppo_flat")
    out = tmp_path / "ob.json"
    assert oracle_bound.main(["--checkpoint", str(run), "--episodes", "2", "--starts", "490", "494",
                              "--candidates", "2", "--rollouts", "2", "--agents", "0", "4", "--out", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert rep["decisions"] == len(rep["rows"]) >= 1 and rep["cost"]["env_steps"] > 0
    assert all(len(r["candidates"]) == 2 and np.asarray(r["q"]).shape == (2, 3) for r in rep["rows"])
    with pytest.raises(SystemExit):
        oracle_bound.parse_args(["--checkpoint", str(run), "--seed", "12345", "--out", str(out)])
    with pytest.raises(SystemExit):
        oracle_bound.parse_args(["--checkpoint", str(run), "--candidates", "0", "--out", str(out)])


def test_oracle_play_with_no_candidates_replays_the_actors_episodes(tmp_path, trained_baseline):
    """``--play``: whole episodes decided by look-ahead, paired with the actor's own on the same
    keys. With no candidates beyond the actor's own sample nothing can change: the two plays agree
    step for step, so the gain is exactly 0 (the pairing is exact)."""
    from experiments.studies import oracle_bound

    out = tmp_path / "play.json"
    assert oracle_bound.main(["--checkpoint", str(trained_baseline("ppo_flat")), "--play", "2", "--candidates", "0",
                              "--rollouts", "1", "--horizon", "2", "--out", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert rep["scores"] == rep["actor_scores"] and rep["changed_frac"] == 0.0 and rep["gain"]["mean"] == 0.0
    assert rep["decisions"] > 0 and rep["cost"]["env_steps"] > 0


def test_oracle_play_over_a_base_policy(tmp_path, trained_baseline):
    """``--play --base``: the reference policy's episodes improved by rollouts to the end; only the
    decisions from ``--from-step`` on are looked ahead (the pairing of the two plays is the actor
    mode's loop, whose exact replay the test above checks); bad flags are refused."""
    from experiments.studies import oracle_bound

    run, out = str(trained_baseline("ppo_flat")), tmp_path / "base.json"
    assert oracle_bound.main(["--checkpoint", run, "--play", "2", "--base", "analyse_alerted_restore",
                              "--rollouts", "1", "--from-step", "494", "--candidates", "2", "--out", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert rep["mode"] == "play_over_base" and 0 < rep["decisions"] <= 2 * 5 * (499 - 494)
    assert 0.0 <= rep["changed_frac"] <= 1.0 and len(rep["scores"]) == len(rep["base_scores"]) == 2
    assert rep["cost"]["env_steps"] == 2 * 2 * 499 + 2 * 5 * 3 * sum(499 - t for t in range(494, 499))
    for bad in (["--base", "sleep"], ["--play", "1", "--base", "nope"], ["--play", "1", "--from-step", "3"]):
        with pytest.raises(SystemExit):
            oracle_bound.parse_args(["--checkpoint", run, "--out", str(out), *bad])


def test_oracle_play_over_a_base_with_a_candidate_of_every_class(tmp_path):
    """``--candidates-from classes``: at each decision, one valid action of every class (Analyse,
    Remove, Restore, DeployDecoy, Block, Allow) beside the base's own; no checkpoint involved."""
    import jax
    import jax.numpy as jnp

    from acdzero_jax.envs.cc4 import CC4Env
    from acdzero_jax.envs.cc4 import actions as A
    from acdzero_jax.envs.cc4 import constants as C
    from experiments.studies import oracle_bound

    _, ts = CC4Env().reset(jax.random.key(0))
    mask = ts.observation.action_mask
    own = jnp.asarray(A.SLEEP_INDEX)
    cands = np.asarray(oracle_bound.class_candidates(mask, own, jax.random.key(1)))
    assert cands.shape == (5, 1 + len(oracle_bound.CANDIDATE_CLASSES)) and (cands[:, 0] == A.SLEEP_INDEX).all()
    verbs = [[C.BLUE_VERB_NAMES[A.ACTION_VERB[i, c]] for c in cands[i, 1:]] for i in range(5)]
    assert all(v == list(oracle_bound.CANDIDATE_CLASSES) for v in verbs)
    assert np.asarray(mask)[np.arange(5)[:, None], cands].all()
    out = tmp_path / "classes.json"
    assert oracle_bound.main(["--play", "2", "--base", "alert_triage", "--candidates-from", "classes", "--rollouts", "1",
                              "--from-step", "495", "--out", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert rep["candidates_from"] == "classes" and rep["checkpoint"] is None and rep["decisions"] > 0
    assert rep["cost"]["env_steps"] == 2 * 2 * 499 + 2 * 5 * 7 * sum(499 - t for t in range(495, 499))
    with pytest.raises(SystemExit):
        oracle_bound.parse_args(["--play", "1", "--out", str(out)])  # the actor's candidates need a checkpoint


def test_oracle_play_in_parts_merges_to_the_whole(tmp_path):
    """``--episode-range``: a part plays its episodes of the N with the keys of the whole run, so the
    parts merged (``--merge``) are the whole study, episode for episode."""
    from experiments.studies import oracle_bound

    common = ["--play", "3", "--base", "alert_triage", "--candidates-from", "classes", "--rollouts", "1",
              "--from-step", "497"]
    whole, a, b, merged = (tmp_path / f"{n}.json" for n in ("whole", "a", "b", "merged"))
    assert oracle_bound.main(common + ["--out", str(whole)]) == 0
    assert oracle_bound.main(common + ["--episode-range", "0", "2", "--out", str(a)]) == 0
    assert oracle_bound.main(common + ["--episode-range", "2", "3", "--out", str(b)]) == 0
    assert oracle_bound.main(["--merge", str(b), str(a), "--out", str(merged)]) == 0
    w, m = json.loads(whole.read_text()), json.loads(merged.read_text())
    assert m["scores"] == w["scores"] and m["base_scores"] == w["base_scores"] and m["episodes"] == 3
    assert m["cost"]["env_steps"] == w["cost"]["env_steps"] and m["gain"]["mean"] == pytest.approx(w["gain"]["mean"])
    assert oracle_bound.main(["--merge", str(a), str(whole), "--out", str(merged)]) == 2  # episodes 0-1 twice
    with pytest.raises(SystemExit):
        oracle_bound.parse_args(["--play", "2", "--base", "alert_triage", "--candidates-from", "classes",
                                 "--episode-range", "1", "3", "--out", str(a)])


def test_cyborg_official_names_bad_input(tmp_path, capsys):
    """The official loop's wrapper: a folder without submission.py, or too few episodes for the
    loop's standard deviation, are named before CybORG is touched (its run: the cyborg marker)."""
    from experiments import cyborg_official

    assert cyborg_official.main([str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "no submission.py" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cyborg_official.parse_args([str(tmp_path), "--max-eps", "1", "--out", str(tmp_path / "o")])


@pytest.mark.cyborg
def test_cyborg_official_runs_the_original_loop_on_a_submission(tmp_path):
    """Two episodes of CybORG's own loop on a minimal submission (Sleep agents, no wrapper): the
    scores are the loop's, two of them, their mean the reported one."""
    from acdzero_jax.envs.cyborg_bridge import CybORGUnavailable, import_cyborg

    try:
        import_cyborg()
    except CybORGUnavailable as e:
        pytest.skip(f"CybORG is not installed ({e})")
    from experiments import cyborg_official

    sub = tmp_path / "sub"
    sub.mkdir()
    (sub / "submission.py").write_text(
        "from CybORG.Agents import SleepAgent\n"
        "from CybORG.Agents.Wrappers import EnterpriseMAE\n"
        "class Submission:\n"
        "    NAME, TEAM, TECHNIQUE = 'sleep', 'test', 'none'\n"
        "    AGENTS = {f'blue_agent_{i}': SleepAgent() for i in range(5)}\n"
        "    def wrap(env):\n"
        "        return EnterpriseMAE(env)\n")
    out = tmp_path / "out"
    assert cyborg_official.main([str(sub), "--max-eps", "2", "--seed", "1", "--out", str(out)]) == 0
    rep = json.loads((out / "summary.json").read_text())
    assert len(rep["scores"]) == 2 and rep["reward"]["mean"] == pytest.approx(np.mean(rep["scores"]))
    assert rep["parameters"]["seed"] == 1 and rep["write_to_file"] is False


def test_build_submission_writes_a_reference_policy_or_a_run_and_loads_either(tmp_path, capsys):
    """``--policy NAME`` writes policy/reference.json (and the submission's code beside it), which
    ``load_submission_act`` turns into that reference policy; ``--checkpoint`` replaces it with the
    run's files; an unknown name is a clear error."""
    import jax

    from acdzero_jax.envs.cc4 import CC4Env
    from acdzero_jax.loading import load_submission_act
    from experiments import build_submission

    out = tmp_path / "sub"
    assert build_submission.main(["--policy", "alert_triage", "--out", str(out)]) == 0
    assert (out / "submission.py").exists() and json.loads((out / "policy" / "reference.json").read_text()) == {
        "policy": "alert_triage"}
    act, info = load_submission_act(out / "policy")
    assert info == {"policy": "alert_triage"}
    _, ts = CC4Env().reset(jax.random.key(0))
    actions, messages = act(ts.observation, jax.random.key(1))
    assert actions.shape == (5,) and messages.shape == (5, 8)
    assert build_submission.main(["--checkpoint", os.path.join(ROOT, "results", "checkpoints", "strong-seed0"),
                                  "--out", str(out)]) == 0
    assert not (out / "policy" / "reference.json").exists() and (out / "policy" / "policy.msgpack").exists()
    assert load_submission_act(out / "policy")[1]["search"] is False
    assert build_submission.main(["--policy", "no_such_policy", "--out", str(out)]) == 2
    assert "not a reference policy" in capsys.readouterr().err
    assert build_submission.main(["--policy", "alert_triage", "--search", "--out", str(out)]) == 2
    assert "--search needs --checkpoint" in capsys.readouterr().err


def test_build_submission_search_deploys_the_mcts_and_a_bad_deploy_file_is_a_clear_error(tmp_path):
    """``--search`` writes policy/deploy.json ``{"search": true}``, which ``load_submission_act`` turns
    into the search over the run's networks; a deploy.json that does not say true or false is named."""
    from acdzero_jax.checkpoint import CheckpointError
    from acdzero_jax.loading import load_submission_act
    from experiments import build_submission

    out = tmp_path / "sub"
    assert build_submission.main(["--checkpoint", os.path.join(ROOT, "results", "checkpoints", "strong-seed0"),
                                  "--search", "--out", str(out)]) == 0
    assert json.loads((out / "policy" / "deploy.json").read_text()) == {"search": True}
    assert load_submission_act(out / "policy")[1]["search"] is True
    (out / "policy" / "deploy.json").write_text('{"search": "yes"}')
    with pytest.raises(CheckpointError, match="deploy.json.*true or false"):
        load_submission_act(out / "policy")
