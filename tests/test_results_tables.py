"""The committed tables are what ``paper_tables`` makes from ``results/``, and README.md /
RESULTS.md show them as made (every table row appears verbatim)."""
import json
import os
from pathlib import Path

import pytest

from experiments.tables import paper_tables

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TABLES = ("table_main.md", "table_ablation.md", "table_levers.md")
RECIPE = ("tables/table_main.md", "tables/table_ablation.md", "tables/claims.md")


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    out = tmp_path_factory.mktemp("tables")
    cwd = os.getcwd()
    os.chdir(ROOT)  # the default folders are relative to the repository
    try:
        assert paper_tables.main(["--out", str(out)]) == 0
    finally:
        os.chdir(cwd)
    return out


@pytest.mark.parametrize("name", TABLES + RECIPE)
def test_committed_table_is_what_paper_tables_makes(made, name):
    with open(os.path.join(ROOT, "results", name)) as f, open(made / name) as g:
        assert f.read() == g.read(), f"results/{name} is stale: re-run python -m experiments.tables.paper_tables"


def test_committed_summary_is_what_summary_makes():
    from experiments.tables import summary

    with open(os.path.join(ROOT, "results", "tables", "summary.md")) as f:
        assert f.read() == summary.build(), "results/tables/summary.md is stale: re-run python -m experiments.tables.summary"


@pytest.mark.parametrize("doc,names", [("README.md", ("tables/summary.md",)), ("RESULTS.md", TABLES + RECIPE + ("tables/summary.md",))])
def test_documents_show_the_tables_as_made(made, doc, names):
    text = open(os.path.join(ROOT, doc)).read()
    for name in names:
        path = made / name if (made / name).exists() else Path(ROOT) / "results" / name  # summary: the committed one
        rows = [line for line in path.read_text().split("\n") if line.startswith("|")]
        missing = [r for r in rows if r not in text]
        assert not missing, f"{doc} differs from {name} in: {missing[:3]}"


def test_a_lever_command_is_retyped_under_a_moved_preset_name():
    """A run recorded under a preset name that now means another configuration shows the name that
    trains it today; a command that still trains its run is shown as typed."""
    from acdzero_jax.config import PRESET_RENAMES, TRAIN_PRESETS, to_dict

    old, moves = next(iter(PRESET_RENAMES.items()))
    assert len(moves) >= 2  # "strong" has meant two earlier recipes: each run finds the name of its own
    for new, _ in moves:
        saved = to_dict(TRAIN_PRESETS[new].resolved())
        assert paper_tables.retyped(f"--preset {old} --seed 0", saved) == f"--preset {new} --seed 0"
        ablated = to_dict(paper_tables.dataclasses.replace(TRAIN_PRESETS[new], ablate="no_mcts").resolved())
        assert paper_tables.retyped(f"--preset {old} --ablate no_mcts", ablated) == f"--preset {new} --ablate no_mcts"
    today = to_dict(TRAIN_PRESETS[old].resolved())
    assert paper_tables.retyped(f"--preset {old} --seed 0", today) == f"--preset {old} --seed 0"
    assert paper_tables.retyped("--preset cpu --seed 0", saved) == "--preset cpu --seed 0"  # not moved: as typed


def _found(rows):
    """``collect``'s shape from ``{(group, eval_file): {seed: score_mean}}``."""
    return {k: [(seed, {"score_mean": x}, None) for seed, x in v.items()] for k, v in rows.items()}


def test_differences_between_rows_carry_their_standard_errors():
    a, b = ("acdzero", "eval.json"), ("gcn_ppo", "eval.json")
    found = _found({a: {0: -140.0, 1: -150.0, 2: -145.0}, b: {0: -200.0, 1: -180.0}})
    d = paper_tables.difference(found, a, b)
    assert d["diff"] == pytest.approx(-145.0 + 190.0)
    assert d["se"] == pytest.approx((25.0 / 3 + 200.0 / 2) ** 0.5)  # var over seeds' means: 25 and 200
    assert d["seeds"] == (3, 2)
    s = ("acdzero", "eval_search.json")
    found = _found({a: {0: -140.0, 1: -150.0, 2: -145.0}, s: {0: -139.0, 1: -148.0, 2: -145.0}})
    d = paper_tables.difference(found, s, a, paired=True)  # over the seeds' differences 1, 2, 0
    assert d["diff"] == pytest.approx(1.0) and d["se"] == pytest.approx((1.0 / 3) ** 0.5)
    assert paper_tables.difference(found, a, ("gcn_ppo", "eval.json")) is None


def test_a_claim_holds_only_at_two_standard_errors():
    acd, gcn = ("acdzero", "eval.json"), ("gcn_ppo", "eval.json")
    clear = _found({acd: {0: -140.0, 1: -150.0, 2: -145.0}, gcn: {0: -200.0, 1: -190.0, 2: -195.0}})
    close = _found({acd: {0: -140.0, 1: -150.0, 2: -145.0}, gcn: {0: -150.0, 1: -140.0, 2: -155.0}})
    one_seed = _found({acd: {0: -140.0}, gcn: {0: -200.0}})
    verdict = {name: {r["claim"]: r["holds"] for r in paper_tables.claims(f)[1]}
               for name, f in (("clear", clear), ("close", close), ("one", one_seed))}
    claim = "ACDZero (actor) > GCN"
    assert verdict["clear"][claim] == "yes"
    assert verdict["close"][claim] == "no: within 2 SE"
    assert verdict["one"][claim] == "not testable (one seed)"
    assert verdict["clear"]["w/o MCTS = GCN"] is None  # a row not run is not a verdict
    md = paper_tables.claims(clear)[0]
    assert "- 1: +34%; the paper: +29%" in md  # GCN's loss relative to ACDZero's: 195 / 145 - 1


def test_a_row_short_of_seeds_is_in_the_table_and_says_so(tmp_path):
    run = tmp_path / "gcn_ppo-s0"
    run.mkdir()
    metrics = {k: 0.5 for k, _, _ in paper_tables.METRICS}
    (run / "eval.json").write_text(json.dumps({"score_mean": -190.0, "score_se": 4.0, "score_std": 40.0,
                                               "episodes": 100, "metrics": metrics}))
    (run / "policy.json").write_text(json.dumps({"env_steps": 1_500_000, "train_seconds": 1800.0}))
    md, rows = paper_tables.table(paper_tables.RECIPE_MAIN_ROWS, paper_tables.collect(tmp_path), paper=True,
                                   recipe=True)
    gcn = next(line for line in md.split("\n") if line.startswith("| GCN"))
    assert "-190.0 +- 4.0 (se over episodes)" in gcn and "| 1 of 3 |" in gcn and "| 30 |" in gcn and "1.50M" in gcn
    assert "| DQN (flat) | not run yet | 0 of 3 |" in md
    assert rows[0]["spread_kind"] == "se over episodes"


def test_a_run_whose_training_diverged_says_when_in_its_row(tmp_path):
    from acdzero_jax.checkpoint import DIVERGED_FILE

    metrics = {k: 0.5 for k, _, _ in paper_tables.METRICS}
    for seed, diverged in ((0, None), (1, 840.0)):
        run = tmp_path / f"acdzero_muzero-fixed_c1-s{seed}"
        run.mkdir()
        (run / "eval.json").write_text(json.dumps({"score_mean": -150.0 - seed, "score_se": 4.0, "score_std": 40.0,
                                                   "episodes": 100, "metrics": metrics}))
        (run / "policy.json").write_text(json.dumps({"env_steps": 100_000, "train_seconds": 600.0}))
        if diverged:
            (run / DIVERGED_FILE).write_text(json.dumps({"update": 126, "what": "metric(s) loss",
                                                         "last_checkpoint": 120, "train_seconds": diverged}))
    md, _ = paper_tables.table(paper_tables.RECIPE_ABLATION_ROWS, paper_tables.collect(tmp_path), paper=False,
                               recipe=True)
    row = next(line for line in md.split("\n") if line.startswith("| w/o dynamic c1"))
    assert "| 10 / 10 (training diverged at 14) |" in row and "| 2 of 3 |" in row


def test_the_suite_ends_a_diverged_run_where_it_diverged(tmp_path, capsys):
    """A run whose training stopped at a non-finite value is not trained again: the suite selects
    it among the snapshots it made, evaluates it and archives it (the plan's rule)."""
    from acdzero_jax import checkpoint as ckpt
    from experiments import cc4_train
    from experiments.tables import run_suite

    out = tmp_path / "ppo_flat-s0"
    assert cc4_train.main(["--preset", "smoke", "--total-steps", "32", "--algo", "ppo_flat", "--set",
                           "aux.red_probe_coef=0", "--seed", "0", "--snapshot-every", "1", "--out", str(out),
                           "--no-progress"]) == 0
    (out / ckpt.DIVERGED_FILE).write_text(json.dumps({"update": 2, "what": "metric(s) loss", "last_checkpoint": 1,
                                                      "train_seconds": 6.0}))
    (out / "checkpoint" / "meta.json").write_text(json.dumps(
        {**json.loads((out / "checkpoint" / "meta.json").read_text()), "update": 0}))  # short of its updates
    assert run_suite.main(["--root", str(tmp_path), "--smoke", "--only", "ppo_flat-s0"]) == 0
    said = capsys.readouterr().out
    assert "[train]" not in said and "training diverged at update 2 (0.1 min of training" in said
    assert "cc4_train" not in (out / "suite.log").read_text()  # not resumed
    assert json.loads((out / "policy.json").read_text())["update"] == 1 and (out / "eval.json").exists()
    assert run_suite.finished(out, run_suite.TABLES["ppo_flat-s0"], tables=True)
    ckpt.archive_run(out)  # ended by its divergence, so no longer resumable: archived without keep_state
    assert not (out / "checkpoint").exists()


def test_the_suite_runs_the_plans_jobs_in_the_plans_order():
    from experiments.tables import run_suite

    names = list(run_suite.TABLES)
    jobs = list(run_suite._TABLE_JOBS)
    assert names[:3] == ["acdzero-s0", "acdzero-s1", "acdzero-s2"]  # no training: selection and evaluation
    assert names[3:] == [f"{j}-s{s}" for s in (0, 1, 2) for j in jobs]  # seed 0 of every job in table order, ...
    for name, job in run_suite.TABLES.items():
        args = list(job.train)
        if job.source:  # trained before the plan, with no wall-clock budget; selected within the hour
            assert "--max-minutes" not in args
            continue
        assert args[args.index("--max-minutes") + 1] == "60"
        assert args[args.index("--snapshot-every") + 1] == ("50" if "muzero" in name else "150")


def test_the_committed_runs_were_trained_by_the_suites_commands():
    """Each run folder of the recipe's tables was trained by its job's command; the recipe's seeds,
    trained before the plan under the preset's former name, by a command that gives the same
    configuration as the job's today."""
    from acdzero_jax.config import PRESET_RENAMES, from_dict, to_dict
    from experiments import cc4_train
    from experiments.tables import run_suite

    def args_of(command):
        words = command.split()[3:]  # after python -m experiments.cc4_train
        return [w for i, w in enumerate(words) if w not in ("--out", "--no-progress", "--resume")
                and words[i - 1] != "--out"]

    checked = 0
    for name, job in run_suite.TABLES.items():
        cfg = Path(ROOT, job.source or Path("results", "tables", name), "config.json")
        if not cfg.exists():
            continue
        saved = json.loads(cfg.read_text())
        if job.source:  # the job's command today trains the run's configuration
            today = to_dict(cc4_train.build_config(cc4_train.parse_args(list(job.train) + ["--out", "x"])).resolved())
            assert today == to_dict(from_dict(saved["train"])), name  # fields added since: their defaults
        else:  # the command that ran, but for the observation version pinned since (the version it read)
            # and the preset's name, which has moved since (PRESET_RENAMES) to the one the job types
            assert saved["train"]["net"]["obs_version"] == int(run_suite.TABLE_OBS[1].split("=")[1]), name
            words = list(job.train)
            i = next(j for j in range(len(words)) if tuple(words[j:j + 2]) == run_suite.TABLE_OBS)
            ran = args_of(saved["command"])
            k = ran.index("--preset") + 1
            if ran[k] != words[words.index("--preset") + 1]:
                assert run_suite.TABLE_PRESET in [new for new, _ in PRESET_RENAMES[ran[k]]], name
                ran[k] = run_suite.TABLE_PRESET
            assert ran == words[:i] + words[i + 2:], name
        checked += 1
    assert checked >= 4  # ppo_flat-s0 and the recipe's three seeds at least


def test_a_job_held_by_a_living_worker_is_not_taken(tmp_path):
    import subprocess
    import sys

    from experiments.tables import run_suite

    out = tmp_path / "run-s0"
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        out.mkdir()
        (out / ".suite.pid").write_text(str(other.pid))
        assert not run_suite.take(out)  # another worker has it
    finally:
        other.kill()
        other.wait()
    assert run_suite.take(out)  # its worker is gone: a stale lock is taken over
    assert (out / ".suite.pid").read_text() == str(os.getpid())
    run_suite.release(out)
    assert not (out / ".suite.pid").exists()


def test_a_stop_file_keeps_workers_from_taking_a_job(tmp_path, capsys):
    from experiments.tables import run_suite

    (tmp_path / run_suite.STOP_FILE).touch()
    assert run_suite.main(["--root", str(tmp_path), "--smoke", "--only", "acdzero-s0"]) == 0
    assert "no new job taken" in capsys.readouterr().out
    assert not (tmp_path / "acdzero-s0").exists()  # nothing was started


def test_the_time_to_score_figure_shows_every_methods_mean_curve(tmp_path):
    def run(name, scores):
        (tmp_path / name).mkdir()
        points = [{"train_seconds": 60.0 * (i + 1), "score": s} for i, s in enumerate(scores)]
        (tmp_path / name / "time_to_score.json").write_text(json.dumps({"runs": {name: {"points": points}}}))

    run("dqn_flat-s0", [-5000.0, -6000.0])  # far below the others, as DQN flat is at the recipe's budget
    run("dqn_flat-s1", [-4000.0, -4500.0])
    run("acdzero-s0", [-300.0, -150.0])
    bottom, top = paper_tables.plot_time_to_score(tmp_path, tmp_path / "fig.png",
                                                  [("dqn_flat", "DQN"), ("acdzero", "ACDZero")])
    assert (tmp_path / "fig.png").stat().st_size > 0
    assert bottom <= -5250.0 and top >= -150.0  # the lowest mean, (-6000 - 4500) / 2, is inside


def test_a_claim_is_also_paired_over_the_evaluations_episodes():
    a, b = ("acdzero", "eval.json"), ("gcn_ppo", "eval.json")

    def run(seed, scores, eval_seed=12345):
        return (seed, {"score_mean": sum(scores) / len(scores), "scores": scores, "seed": eval_seed}, None)

    found = {a: [run(0, [-100.0, -200.0, -150.0]), run(1, [-110.0, -190.0, -160.0])],
             b: [run(0, [-120.0, -210.0, -150.0]), run(1, [-120.0, -200.0, -170.0])]}
    d = paper_tables.difference(found, a, b)
    # per-episode means a: -105, -195, -155; b: -120, -205, -160 -> differences 15, 10, 5
    assert d["episode_diff"] == pytest.approx(10.0) and d["episodes"] == 3
    assert d["episode_se"] == pytest.approx((25.0 / 3) ** 0.5)
    assert "| +10.0 +- 2.9 (3 ep.) |" in paper_tables.claims(found)[0]
    found[b][1] = run(1, [-120.0, -200.0, -170.0], eval_seed=777)  # not the same episodes: no pairing
    assert "episodes" not in paper_tables.difference(found, a, b)
    assert paper_tables.claims(found)[0].splitlines()[2].endswith("| - |")


def test_jaxmarl_runs_and_keeps_cyborg_score_are_rows_of_table_one(tmp_path):
    """JaxMARL's baseline runs (``ippo-sN``; calibration runs are not rows) read their training from
    config.json; KEEP's published weights come from cyborg_official's summary.json, beside the
    paper's GCN figure, and its claims compare it with the paper's figure and with our actor on CybORG."""
    metrics = {k: 0.5 for k, _, _ in paper_tables.METRICS}
    for name, score in (("ippo-s0", -3000.0), ("ippo-s1", -3100.0), ("calib-ippo-s100", -9999.0)):
        run = tmp_path / "jaxmarl" / name
        run.mkdir(parents=True)
        (run / "eval.json").write_text(json.dumps({"score_mean": score, "score_se": 10.0, "score_std": 100.0,
                                                   "episodes": 100, "metrics": metrics}))
        (run / "config.json").write_text(json.dumps({"env_steps": 6_000_000, "train_wall_seconds": 3300.0}))
    found = paper_tables.collect_jaxmarl(tmp_path / "jaxmarl")
    assert list(found) == [("jaxmarl_ippo", "eval.json")] and [s for s, _, _ in found[("jaxmarl_ippo", "eval.json")]] == [0, 1]
    md, _ = paper_tables.table(paper_tables.RECIPE_MAIN_ROWS, found, paper=True, recipe=True)
    ippo = next(line for line in md.split("\n") if line.startswith("| IPPO (JaxMARL)"))
    assert "-3050.0 +- 50.0" in ippo and "| 2 of 3 |" in ippo and "| 55 / 55 |" in ippo and "6.00M" in ippo
    assert "| MAPPO (JaxMARL)" in md and "not run yet" in md.split("| MAPPO (JaxMARL)")[1].split("\n")[0]
    summary = tmp_path / "summary.json"
    summary.write_text(json.dumps({"scores": [-190.0, -200.0, -180.0, -190.0], "reward": {"mean": -190.0, "stdev": 8.16},
                                   "parameters": {"seed": 12345}}))
    keep = paper_tables.read_keep(summary)
    assert keep["score"] == -190.0 and keep["episodes"] == 4 and abs(keep["se"] - 8.165 / 2) < 1e-3
    line = paper_tables.keep_line(keep, 12)
    assert "-190.0 +- 4.1 (se over episodes; CybORG)" in line and "-193.68" in line
    ours = tmp_path / "ours.json"
    ours.write_text(json.dumps({"score_mean": -150.0, "score_se": 5.0, "episodes": 30}))
    _, rows = paper_tables.keep_claims(keep, ours)
    assert rows[0]["holds"] == "yes: within 2 SE"  # -190 against the paper's -193.68, SE 4.1
    assert rows[1]["diff"] == 40.0 and rows[1]["holds"] == "yes"
