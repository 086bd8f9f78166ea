"""Every ``python -m experiments...`` command line in the documentation parses, and every training
command gives a valid configuration (README.md, RESULTS.md, BENCHMARKS.md, docs/GUIDE.md: code blocks and inline
code). Placeholders (``RUN_DIR``) stand as written and optional parts (``[--search]``) are kept,
so the longest documented form is the one checked. Running them is ``test_cli.py``'s job (the
main commands, in miniature); this catches a flag or a flag combination that the code no longer
accepts, such as a search switch that leaves a preset invalid."""
from __future__ import annotations

import argparse
import importlib
import os
import re
import shlex
import shutil

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DOCS = ("README.md", "RESULTS.md", "BENCHMARKS.md", "docs/GUIDE.md")
_CMD = re.compile(r"python -m (experiments(?:\.[a-z_0-9]+)+)((?:[ \t]+[^\s`#|&;]+)*)")


def _split(text: str) -> tuple[list[str], str]:
    """(shell code blocks, the prose outside every fenced block)."""
    blocks, prose, lang, cur = [], [], None, []
    for line in text.split("\n"):
        if line.lstrip().startswith("```"):
            if lang is None:
                lang, cur = line.strip()[3:].strip(), []
            else:
                if lang in ("", "bash", "sh", "shell"):
                    blocks.append("\n".join(cur).replace("\\\n", " "))
                lang = None
        elif lang is None:
            prose.append(line)
        else:
            cur.append(line)
    return blocks, "\n".join(prose)


def documented_commands() -> list[tuple[str, str, list[str]]]:
    """(document, module, argv) for each distinct documented command line. In prose, a module
    named without arguments is a reference to it, not a command line."""
    out, seen = [], set()
    for doc in DOCS:
        path = os.path.join(ROOT, doc)
        if not os.path.exists(path):
            continue
        blocks, prose = _split(open(path).read())
        lines = [line.split("  #")[0] for b in blocks for line in b.split("\n")]
        inline = [" ".join(s.split()) for s in re.findall(r"`([^`]+)`", prose, flags=re.S)]
        for line, in_prose in [(x, False) for x in lines] + [(x, True) for x in inline]:
            for m in _CMD.finditer(line):
                args = m.group(2).replace("[", " ").replace("]", " ").replace("...", " ")
                argv = shlex.split(args)
                key = (m.group(1), tuple(argv))
                if (in_prose and not argv) or key in seen:
                    continue
                seen.add(key)
                out.append((doc, m.group(1), argv))
    return out


COMMANDS = documented_commands()


def test_the_documentation_has_commands():
    modules = {m for _, m, _ in COMMANDS}
    assert len(COMMANDS) >= 20 and {"experiments.cc4_train", "experiments.cc4_eval"} <= modules


class _Parsed(Exception):
    pass


def _parse(module, argv, monkeypatch):
    """The module's own ``parse_args`` where it has one (with its checks), else its ``main`` up to
    the moment its parser has read the arguments."""
    mod = importlib.import_module(module)
    if hasattr(mod, "parse_args"):
        return mod.parse_args(argv)
    real = argparse.ArgumentParser.parse_args

    def stop(self, args=None, namespace=None):
        raise _Parsed(real(self, args, namespace))

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", stop)
    with pytest.raises(_Parsed) as e:
        mod.main(argv)
    return e.value.args[0]


@pytest.mark.parametrize("doc,module,argv", COMMANDS, ids=[f"{d}:{m[12:]} {' '.join(a)}"[:90] for d, m, a in COMMANDS])
def test_documented_command_parses(doc, module, argv, monkeypatch):
    try:
        args = _parse(module, argv, monkeypatch)
    except SystemExit as e:  # argparse's error exit
        pytest.fail(f"{doc}: `python -m {module} {' '.join(argv)}` is rejected (exit {e.code})")
    if module == "experiments.cc4_train" and not args.resume:
        cfg = importlib.import_module(module).build_config(args)
        if cfg.algo != "dqn_flat":
            cfg.resolved()


# ---------------------------------------------------------------------------------------------
# Every documented command, run in miniature
# ---------------------------------------------------------------------------------------------
# Each command runs in-process (its module's ``main``) from a scratch folder in which
# ``results/checkpoints``, ``results/runs``, ``results/reference``, ``results/levers`` and ``results/triage`` are the
# repository's own (read only: committed checkpoints load as documented) and everything else --
# run folders, reports, figures -- is written fresh. A command is made tiny without changing what
# it exercises: the smoke preset and a few env-steps for training (a documented ``--resume``
# resumes a tiny run of its own), two episodes for evaluations, the smallest sizes for benchmarks
# and probes. Placeholders (RUN_DIR, RUN) are a tiny trained run with snapshots. The default suite
# runs the first documented command of each module (tests/test_cli.py covers training, resuming
# and evaluation beside them); the others, mostly a compilation each, are marked slow
# (``pytest -m slow``), like the few modules whose smallest run takes minutes.
_LINKED = ("checkpoints", "runs", "reference", "levers", "triage", "red_teams", "oracle_bound", "policy_search", "ceilings")
_SLOW_MODULES = {"experiments.bench.agent", "experiments.studies.red_teams", "experiments.studies.search_advantage",
                 "experiments.studies.red_probe", "experiments.studies.model_consistency", "experiments.studies.oracle_bound",
                 "experiments.studies.model_ranking", "experiments.studies.red_belief"}


def _opt(argv, flag, value):
    """``argv`` with ``flag``'s value(s) replaced by ``value`` (appended when absent)."""
    if flag in argv:
        i = argv.index(flag)
        j = i + 1
        while j < len(argv) and not argv[j].startswith("--"):
            j += 1
        return argv[:i + 1] + [str(value)] + argv[j:]
    return argv + [flag, str(value)]


def miniature(module, argv, run_dir):
    """The tiny version of a documented command line: ``(argv, needs)`` with ``needs`` one of
    "" (runs anywhere), "cyborg", "multiprocess", "devices" (several XLA devices) or "slow"."""
    argv = [str(run_dir) if a in ("RUN_DIR", "RUN") else a for a in argv]
    name = module.split(".")[-1]  # bench.env, bench.guard, bench.agent: "env", "guard", "agent"
    if "--out" in argv:  # never write through a linked folder into the repository's committed results
        out = argv[argv.index("--out") + 1]
        parts = out.split("/")
        if len(parts) > 2 and parts[0] == "results" and parts[1] in _LINKED:
            argv = _opt(argv, "--out", "scratch/" + "/".join(parts[1:]))
    if "--env" in argv and argv[argv.index("--env") + 1] == "cyborg" or name in ("fidelity", "run_submission", "triage_parity", "cyborg_official") \
            or "--engine" in argv and argv[argv.index("--engine") + 1] == "cyborg":
        needs = "cyborg"  # run_submission: a published entry's agents import CybORG
    elif "--coordinator" in argv:
        needs = "multiprocess"
    elif "--devices" in argv and argv[argv.index("--devices") + 1] not in ("1",):
        needs = "devices"
    else:
        suite = name == "run_suite" and "--list" not in argv  # trains and evaluates a job
        needs = "slow" if module in _SLOW_MODULES or suite else ""
    # a documented deeper search (--search-set num_simulations=64): the same flag, a tree a miniature affords
    argv = ["num_simulations=2" if a.startswith("num_simulations=") else a for a in argv]
    if name == "cc4_train":
        if "--preset" in argv:
            argv = _opt(argv, "--preset", "smoke")
        argv = _opt(argv, "--total-steps", 64 if "--resume" in argv else 32) + ["--no-progress"]
        if "--init-from" in argv:  # fine-tuning: from the tiny smoke run (a full-size one does not fit smoke)
            argv = _opt(argv, "--init-from", run_dir)
    elif name in ("cc4_eval", "cc4_view"):
        if "--record" not in argv or name == "cc4_eval":
            argv = _opt(argv, "--episodes", 4 if "--record" in argv else 2)
        argv = _opt(argv, "--batch", 4 if "--record" in argv else 2)
    elif name == "fidelity":
        argv = _opt(_opt(argv, "--episodes", 1), "--jax-episodes", 2)
    elif name == "red_teams":
        argv = _opt(argv, "--episodes", 2)
    elif name == "time_to_score":
        argv = _opt(_opt(argv, "--episodes", 2), "--batch", 2)
    elif name == "run_suite" and "--list" not in argv:
        argv = _opt(_opt(argv, "--root", "suite"), "--only", "acdzero-s0") + ["--smoke"]
    elif name == "search_advantage":
        argv = _opt(_opt(_opt(argv, "--episodes", 2), "--starts", 100), "--horizons", 2)
    elif name == "oracle_bound" and "--base" in argv:  # rollouts to the end: decide the last steps only
        argv = _opt(_opt(_opt(_opt(argv, "--play", 1), "--candidates", 1), "--rollouts", 1), "--from-step", 494)
        if "--episode-range" in argv:  # a part of the one episode played
            i = argv.index("--episode-range")
            argv = argv[:i + 1] + ["0", "1"] + argv[i + 3:]
    elif name == "oracle_bound" and "--play" in argv:
        argv = _opt(_opt(_opt(_opt(argv, "--play", 1), "--candidates", 1), "--rollouts", 1), "--horizon", 2)
    elif name == "oracle_bound":
        argv = _opt(_opt(_opt(_opt(_opt(argv, "--episodes", 1), "--starts", 494), "--candidates", 2), "--rollouts", 1),
                    "--agents", 0)
    elif name == "compare_engines":  # the committed reports (read from the repository), a scratch output
        for flag in ("--ours", "--cyborg"):
            argv = _opt(argv, flag, os.path.join(ROOT, argv[argv.index(flag) + 1]))
        argv = _opt(argv, "--out", "engines.md")
    elif name in ("run_submission", "triage_parity"):
        # a published entry fetched outside the repository: PUNCH's (ACDZERO_SUBMISSION), or the triage
        # heuristic (ACDZERO_TRIAGE_ENTRY) for the commands of its BlueFixedActionWrapper handing
        triage = name == "triage_parity" or "fixed" in argv
        folder = os.environ.get("ACDZERO_TRIAGE_ENTRY" if triage else "ACDZERO_SUBMISSION", "no-submission")
        argv = _opt(_opt(argv, "--submission", folder), "--episodes", 1)
        if "--out" in argv:
            argv = _opt(argv, "--out", "submission.json")
    elif name == "cyborg_official":  # CybORG's own loop on a published entry fetched outside the repository
        folder = os.environ.get("ACDZERO_SUBMISSION", "no-submission")
        argv = _opt(_opt([folder if a == "SUBMISSION" else a for a in argv], "--max-eps", 2), "--out", "official")
    elif name == "jaxmarl_baseline":  # JaxMARL's own baseline file, fetched outside the repository
        root = os.environ.get("ACDZERO_JAXMARL", "no-jaxmarl-checkout")
        argv = [a.replace("PATH/JaxMARL", root) for a in argv]
        argv = _opt(_opt(_opt(argv, "--set", "TOTAL_TIMESTEPS=2048"), "--val-episodes", 1), "--episodes", 1)
        argv = _opt(_opt(argv, "--out", "scratch/jaxmarl"), "--config", os.path.join(ROOT, argv[argv.index("--config") + 1]))
        needs = "jaxmarl-baselines"
    elif name == "offline_model":  # the smoke networks, a few updates; the trained actors: the tiny run
        if "--resume" not in argv:
            argv = _opt(argv, "--preset", "smoke")
        if "--actors" in argv:
            argv = _opt(argv, "--actors", run_dir)
        argv = _opt(argv, "--total-steps", 64 if "--resume" in argv else 32) + ["--no-progress"]
    elif name == "model_ranking":  # the models: the tiny run; the last steps of two episodes
        argv = _opt(_opt(_opt(_opt(argv, "--checkpoints", run_dir), "--episodes", 2), "--starts", 494), "--rollouts", 1)
    elif name == "model_consistency":
        argv = _opt(argv, "--rollouts", 1)
    elif name == "red_belief":
        argv = _opt(_opt(argv, "--episodes", 1), "--batch", 1)
    elif name == "red_probe":
        argv = _opt(_opt(_opt(argv, "--envs", 4), "--every", 200), "--steps", 5)
    elif name == "env":
        argv = _opt(_opt(argv, "--batches", 1), "--env-steps", 2000)
    elif name == "guard":  # one round of tiny calls: the verdict is test_bench_guard's, not timed here
        argv = _opt(_opt(_opt(_opt(_opt(_opt(argv, "--batch", 8), "--steps", 4), "--rounds", 1), "--max-rounds", 1), "--calls", 1),
                    "--tolerance", 0.99)
        argv = ["HEAD" if a in ("REV", "REV2") else a for a in argv]  # the docs' placeholders for revisions
        if "--against" not in argv and "--update" not in argv:  # the committed baseline, read (never written) here
            argv = _opt(argv, "--baseline", os.path.join(ROOT, "results", "bench_guard.json"))
    elif name == "agent":
        argv = argv + ["--quick"]
    elif name == "rule_ablation":  # two episodes a variant; a search's best.json the docs make first: the committed vector
        argv = _opt(_opt(argv, "--episodes", 2), "--batch", 2)
        committed = os.path.join(ROOT, argv[argv.index("--params") + 1])  # the commands run from the scratch folder
        argv = _opt(argv, "--params", committed if os.path.exists(committed) else
                    os.path.join(ROOT, "acdzero_jax", "envs", "cc4", "data", "tuned_triage.json"))
    elif name == "policy_search":  # one generation of three vectors on two episodes, validated on two
        for flag, v in (("--generations", 1), ("--population", 3), ("--elite", 1), ("--episodes", 2),
                        ("--chunk", 3), ("--val-episodes", 2)):
            argv = _opt(argv, flag, v)
    elif name == "archive_run":  # on a copy: the tiny run keeps its snapshots for the other commands
        copy = os.path.join(os.path.dirname(str(run_dir)), "archived")
        if os.path.isdir(str(run_dir)) and not os.path.exists(copy):
            shutil.copytree(str(run_dir), copy)
        argv = [str(copy) if a == str(run_dir) else a for a in argv]
    return argv, needs


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    """A scratch folder (the commands' working directory) with the repository's committed results
    linked in and a tiny trained run with snapshots (``runs/tiny``) for the placeholders."""
    from experiments import cc4_train

    ws = tmp_path_factory.mktemp("docs")
    (ws / "results").mkdir()
    for name in _LINKED:
        os.symlink(os.path.join(ROOT, "results", name), ws / "results" / name)
    tiny = ws / "runs" / "tiny"
    assert cc4_train.main(["--preset", "smoke", "--total-steps", "64", "--snapshot-every", "1", "--out", str(tiny),
                           "--no-progress"]) == 0
    return ws, tiny


def _needs_marks(needs):
    return {"cyborg": [pytest.mark.cyborg], "multiprocess": [pytest.mark.multiprocess],
            "devices": [pytest.mark.slow], "slow": [pytest.mark.slow], "": [],
            "jaxmarl-baselines": []}[needs]  # skips unless its baselines and their imports are here


def _marks(i, module, argv):
    needs = miniature(module, argv, "RUN")[1]
    first = all(m != module or miniature(m, a, "RUN")[1] for _, m, a in COMMANDS[:i])
    return _needs_marks(needs if needs or first else "slow")


_RUNS = [pytest.param(d, m, a, marks=_marks(i, m, a), id=f"{d}:{m[12:]} {' '.join(a)}"[:90])
         for i, (d, m, a) in enumerate(COMMANDS)]


@pytest.mark.parametrize("doc,module,argv", _RUNS)
def test_documented_command_runs_in_miniature(doc, module, argv, workspace, monkeypatch):
    ws, tiny = workspace
    mini, needs = miniature(module, argv, tiny)
    if needs == "jaxmarl-baselines":
        for m in ("jaxmarl", "distrax", "hydra", "wandb"):
            pytest.importorskip(m, reason=f"JaxMARL's baselines import {m}")
        if not os.path.exists(mini[mini.index("--file") + 1]):
            pytest.skip("set ACDZERO_JAXMARL to a checkout of github:FLAIROx/JaxMARL (its baselines are not in this repository)")
    if needs == "cyborg":
        from acdzero_jax.envs.cyborg_bridge import CybORGUnavailable, import_cyborg

        try:
            import_cyborg()
        except CybORGUnavailable as e:
            pytest.skip(f"CybORG is not installed ({e})")
        folder = mini[0] if module == "experiments.cyborg_official" else (
            mini[mini.index("--submission") + 1] if "--submission" in mini else None)
        if module == "experiments.cyborg_official" and folder.startswith("runs/sub_"):
            # a submission the docs build first (build_submission --policy NAME --out runs/sub_NAME)
            from experiments import build_submission

            folder = str(ws / folder)
            mini = [folder] + mini[1:]
            if not os.path.exists(folder):
                assert build_submission.main(["--policy", os.path.basename(folder)[4:], "--out", folder]) == 0
        if folder is not None and not os.path.exists(folder):
            pytest.skip("set ACDZERO_SUBMISSION (PUNCH's entry) or ACDZERO_TRIAGE_ENTRY (the triage heuristic) to a CC4 "
                        "submission folder (their code is not in this repository)")
    monkeypatch.chdir(ws)
    from experiments import cc4_train

    trains = module in ("experiments.cc4_train", "experiments.studies.offline_model")
    if trains and "--resume" not in mini:  # scratch output, trained afresh
        out = os.path.realpath(mini[mini.index("--out") + 1])
        assert not out.startswith(os.path.realpath(ROOT) + os.sep), f"{out}: would write into the repository"
        shutil.rmtree(out, ignore_errors=True)
    if "--checkpoint" in mini and not os.path.exists(mini[mini.index("--checkpoint") + 1]):
        # a run the documentation trains first (in another test, maybe on another worker)
        assert cc4_train.main(["--preset", "smoke", "--total-steps", "32", "--no-progress",
                               "--out", mini[mini.index("--checkpoint") + 1]]) == 0
    if trains and "--resume" in mini:  # a run of its own to resume
        out = mini[mini.index("--out") + 1]
        if not os.path.exists(os.path.join(out, "checkpoint")):
            fresh = [x for x in _opt(mini, "--total-steps", 32) if x != "--resume"]
            if "--preset" not in fresh:
                fresh = ["--preset", "smoke"] + fresh
            assert importlib.import_module(module).main(fresh) == 0
    if module == "experiments.policy_search" and "--resume" in mini:  # a search of its own to resume
        out = mini[mini.index("--out") + 1]
        if not os.path.exists(os.path.join(out, "state.json")):
            assert importlib.import_module(module).main([x for x in mini if x != "--resume"]) == 0
    if module == "experiments.cc4_view" and "--record" in mini:  # the record the README makes first
        rec = mini[mini.index("--record") + 1]
        if not os.path.exists(rec):
            from experiments import cc4_eval

            assert cc4_eval.main(["--policy", "blind_recover", "--episodes", "4", "--batch", "4",
                                  "--record", os.path.dirname(rec)]) == 0
    if needs in ("multiprocess", "devices"):
        _run_in_subprocesses(module, mini, needs)
        return
    rc = importlib.import_module(module).main(mini)
    assert rc in (0, None), f"{doc}: `python -m {module} {' '.join(argv)}` (in miniature: {' '.join(mini)}) exited {rc}"


def _run_in_subprocesses(module, mini, needs):
    """Commands that need several devices or processes run as their own processes: with 4
    forced host devices, or all processes of a documented multi-process command at once."""
    import subprocess
    import sys

    env = dict(os.environ, PYTHONPATH=ROOT)
    if needs == "devices":
        env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4"
        r = subprocess.run([sys.executable, "-m", module, *mini], env=env, capture_output=True, text=True, timeout=900)
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        return
    n = int(mini[mini.index("--num-processes") + 1])
    mini = _opt(mini, "--out", mini[mini.index("--out") + 1] + f"-{mini[mini.index('--process-id') + 1]}")
    procs = [subprocess.Popen([sys.executable, "-m", module, *_opt(mini, "--process-id", i)], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for i in range(n)]
    outs = [p.communicate(timeout=900)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs), "\n".join(o[-1500:] for o in outs)
