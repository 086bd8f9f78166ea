"""``envs.cc4.ceilings``: rule sets told the true red sessions. They act only on existing hosts of
each agent's own zones, follow their tiers, and are reached only through their own runner: nothing
on a defender's path imports them."""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from acdzero_jax.envs.cc4 import CC4Env, actions as A, constants as C
from acdzero_jax.envs.cc4.ceilings import CEILINGS, CeilingOptions, ceiling_policy, ceiling_target, get_ceiling
from acdzero_jax.envs.cc4.state import RedTruth, red_truth
from tests.cc4.helpers import random_play

ROOT = Path(__file__).resolve().parents[2]
CEILINGS_MODULE = "acdzero_jax.envs.cc4.ceilings"
RUNNER_MODULE = "acdzero_jax.evaluation.ceiling_runner"
PRIVILEGED_MODULE = "acdzero_jax.training.privileged"
AGENT = 1  # operational zone A: one subnet


def _imports(path: Path) -> list[tuple[str, bool]]:
    """(module imported, at module level?) for every import in a source file."""
    tree = ast.parse(path.read_text())
    top = {id(n) for n in tree.body}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, id(node) in top) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.append((node.module, id(node) in top))
            out += [(f"{node.module}.{a.name}", id(node) in top) for a in node.names]
    return out


def _sources():
    for folder in ("acdzero_jax", "experiments", "submission"):
        yield from (ROOT / folder).rglob("*.py")


def test_only_their_runner_imports_the_ceilings():
    importers = {p.relative_to(ROOT).as_posix() for p in _sources()
                 if any(m == CEILINGS_MODULE for m, _ in _imports(p))} - {"acdzero_jax/envs/cc4/ceilings.py"}
    # their runner, and training's privileged signals (the teacher told the truth), never a defender
    assert importers == {"acdzero_jax/evaluation/ceiling_runner.py", "acdzero_jax/training/privileged.py"}
    runner_users = {p.relative_to(ROOT).as_posix(): [top for m, top in _imports(p) if m == RUNNER_MODULE]
                    for p in _sources()}
    runner_users = {k: v for k, v in runner_users.items() if v}
    assert set(runner_users) <= {"acdzero_jax/loading.py", "experiments/policy_search.py"}
    assert not any(any(v) for v in runner_users.values()), "the runner is imported inside the --ceiling branch only"


def test_a_defender_s_path_never_loads_the_ceilings():
    code = (
        "import sys\n"
        "from experiments import cc4_eval, build_submission\n"
        "from acdzero_jax.agent import agents\n"
        "from acdzero_jax.envs.cc4 import policies, submission_env, pettingzoo\n"
        "from acdzero_jax.loading import load_policy\n"
        "args = cc4_eval.parse_args(['--policy', 'alert_triage', '--episodes', '1'])\n"
        "load_policy(args)\n"
        "args = cc4_eval.parse_args(['--checkpoint', 'results/checkpoints/strong-seed0', '--episodes', '1'])\n"
        "load_policy(args)\n"
        f"bad = [m for m in ('{CEILINGS_MODULE}', '{RUNNER_MODULE}', '{PRIVILEGED_MODULE}') if m in sys.modules]\n"
        "assert not bad, bad\n"
        "args = cc4_eval.parse_args(['--ceiling', 'perfect_detection', '--episodes', '1'])\n"
        "load_policy(args)\n"
        f"assert '{CEILINGS_MODULE}' in sys.modules\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]


@pytest.fixture(scope="module")
def visited():
    """Observations of a few steps of real episodes (random blue), each with its true red sessions."""
    from acdzero_jax.envs.cc4.policies import random

    obs, truth = random_play(lambda state, ts: (ts.observation, red_truth(ts.extras)), random, 3, 2, steps=60)
    take = lambda tree, i, t: jax.tree.map(lambda x: x[i, t], tree)  # noqa: E731
    return [(take(obs, i, t), take(truth, i, t)) for i in range(2) for t in (0, 19, 39, 59)]


_TARGETS = {name: jax.jit(lambda o, tr, m, opt=opt: ceiling_target(o, tr, m, opt)) for name, opt in CEILINGS.items()}


@settings(max_examples=25, deadline=None)
@given(name=st.sampled_from(sorted(CEILINGS)), which=st.integers(0, 7), seed=st.integers(0, 2**31 - 1),
       density=st.floats(0.0, 1.0))
def test_ceilings_act_only_on_existing_hosts_of_their_own_zones(visited, name, which, seed, density):
    obs, _ = visited[which]
    rng = np.random.default_rng(seed)
    any_ = rng.random(C.N_HOSTS) < density  # red anywhere, also on absent and contractor hosts
    truth = RedTruth(red_any=jnp.asarray(any_), red_root=jnp.asarray(any_ & (rng.random(C.N_HOSTS) < 0.5)))
    p = np.asarray(_TARGETS[name](obs, truth, obs.action_mask))
    np.testing.assert_allclose(p.sum(-1), 1.0, rtol=1e-6)
    exists = np.asarray(obs.host_exists)
    for a in range(C.N_BLUE):
        for idx in np.nonzero(p[a])[0]:
            host = A.ACTION_HOST[a, idx]
            if host >= 0:
                assert host in A.agent_slots(a) and exists[host], (name, a, A.action_label(a, idx))
            assert bool(obs.action_mask[a, idx]) or idx == A.SLEEP_INDEX[a]
        if bool(obs.busy[a]):
            assert p[a, A.SLEEP_INDEX[a]] == 1.0, "a busy agent Sleeps"


def _idle_start():
    _, ts = CC4Env().reset(jax.random.key(0))
    obs = ts.observation
    mine = np.where((C.HOST_BLUE == AGENT) & np.asarray(obs.host_exists))[0]
    return obs.replace(t=jnp.int32(40), busy=jnp.zeros(C.N_BLUE, bool)), mine


def _support(obs, truth, options):
    p = np.asarray(ceiling_target(obs, truth, obs.action_mask, options))
    return {A.action_label(AGENT, i) for i in np.nonzero(p[AGENT])[0]}


def _label(verb, host):
    return A.action_label(AGENT, A.action_index(AGENT, verb, slot=int(host)))


def test_the_tiers():
    obs, mine = _idle_start()
    h_root, h_user = mine[0], mine[1]
    none = RedTruth(jnp.zeros(C.N_HOSTS, bool), jnp.zeros(C.N_HOSTS, bool))
    both = RedTruth(none.red_any.at[h_root].set(True).at[h_user].set(True), none.red_root.at[h_root].set(True))
    user = RedTruth(none.red_any.at[h_user].set(True), none.red_root)
    pd = CEILINGS["perfect_detection"]
    assert _support(obs, both, pd) == {_label(C.B_RESTORE, h_root)}
    assert _support(obs, user, pd) == {_label(C.B_REMOVE, h_user)}
    assert _support(obs, user, CEILINGS["restore_everywhere"]) == {_label(C.B_RESTORE, h_user)}
    # nothing to recover: a decoy on every host first (none has one yet), then Sleep
    assert _support(obs, none, pd) == {_label(C.B_DECOY, h) for h in mine}
    decoyed = obs.replace(decoys=obs.decoys.at[mine, 3].set(True))
    assert _support(decoyed, none, pd) == {A.action_label(AGENT, A.SLEEP_INDEX[AGENT])}
    assert _support(decoyed, none, CEILINGS["perfect_detection-decoys2"]) == {_label(C.B_DECOY, h) for h in mine}
    assert _support(obs, none, CEILINGS["perfect_detection-no_decoys"]) == {A.action_label(AGENT, A.SLEEP_INDEX[AGENT])}


def test_blue_timing_knows_only_where_blue_s_view_points():
    obs, mine = _idle_start()
    obs = obs.replace(decoys=obs.decoys.at[mine, 3].set(True), last_analysed=obs.last_analysed.at[mine].set(30))
    h = mine[2]
    truth = RedTruth(jnp.zeros(C.N_HOSTS, bool).at[h].set(True), jnp.zeros(C.N_HOSTS, bool))
    bt = CEILINGS["perfect_detection-blue_timing"]
    # no signal on the host: it gathers information as alert_triage does (the round-robin Analyse)
    assert all(lbl.startswith("Analyse") for lbl in _support(obs, truth, bt))
    assert _support(obs, truth, CEILINGS["perfect_detection"]) == {_label(C.B_REMOVE, h)}
    alerted = obs.replace(last_proc=obs.last_proc.at[h].set(35))
    assert _support(alerted, truth, bt) == {_label(C.B_REMOVE, h)}
    found = obs.replace(found_esc=obs.found_esc.at[h].set(True))
    rooted = RedTruth(truth.red_any, truth.red_root.at[h].set(True))
    assert _support(found, rooted, bt) == {_label(C.B_RESTORE, h)}


def test_restore_survivors_restores_what_a_remove_missed():
    obs, mine = _idle_start()
    h = mine[0]
    truth = RedTruth(jnp.zeros(C.N_HOSTS, bool).at[h].set(True), jnp.zeros(C.N_HOSTS, bool))
    removed = obs.replace(last_removed=obs.last_removed.at[h].set(39))
    assert _support(removed, truth, CEILINGS["perfect_detection-restore_survivors"]) == {_label(C.B_RESTORE, h)}
    assert _support(removed, truth, CEILINGS["perfect_detection"]) == {_label(C.B_REMOVE, h)}


def test_bad_names_and_options_are_clear_errors():
    with pytest.raises(ValueError, match="unknown ceiling 'oracle'"):
        get_ceiling("oracle")
    with pytest.raises(ValueError, match="decoys must be in"):
        CeilingOptions(decoys=5)
    from experiments import cc4_eval

    with pytest.raises(SystemExit):
        cc4_eval.parse_args(["--ceiling", "oracle"])
    with pytest.raises(SystemExit):
        cc4_eval.parse_args(["--ceiling", "perfect_detection", "--blind"])


def test_cc4_eval_runs_a_ceiling(tmp_path, capsys):
    import json

    from experiments import cc4_eval

    out = tmp_path / "c.json"
    assert cc4_eval.main(["--ceiling", "perfect_detection", "--episodes", "2", "--batch", "2", "--out", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert rep["source"] == "ceiling:perfect_detection" and rep["algo"] == "ceiling:perfect_detection"
    assert rep["episodes"] == 2 and "by_type_zone" in rep["breakdown"]
    assert "not a defender" in capsys.readouterr().out


def test_the_policy_samples_its_target(visited):
    obs, truth = visited[5]
    pol = jax.jit(ceiling_policy(CEILINGS["perfect_detection"]))
    p = np.asarray(ceiling_target(obs, truth, obs.action_mask))
    for k in range(5):
        a = np.asarray(pol(obs, truth, obs.action_mask, jax.random.key(k)))
        assert all(p[i, a[i]] > 0 for i in range(C.N_BLUE))


def test_the_truth_teachers_are_the_ceilings():
    from acdzero_jax.config import TRUTH_TEACHERS

    assert sorted(TRUTH_TEACHERS) == sorted(CEILINGS)


@settings(max_examples=20, deadline=None)
@given(which=st.integers(0, 7), seed=st.integers(0, 2**31 - 1), density=st.floats(0.0, 0.5))
def test_the_teacher_told_the_truth_recovers_where_red_is_and_defers_elsewhere(visited, which, seed, density):
    """``training.privileged.truth_teacher_target``: an agent with red on one of its existing hosts
    gets the ceiling's Restore / Remove; every other agent keeps the blue-view teacher's target."""
    from acdzero_jax.envs.cc4.policies import TEACHER_TARGETS
    from acdzero_jax.training.privileged import truth_teacher_target

    obs, _ = visited[which]
    rng = np.random.default_rng(seed)
    any_ = rng.random(C.N_HOSTS) < density
    truth = RedTruth(red_any=jnp.asarray(any_), red_root=jnp.asarray(any_ & (rng.random(C.N_HOSTS) < 0.5)))
    blue = TEACHER_TARGETS["alert_triage"](obs, obs.action_mask)
    told = np.asarray(truth_teacher_target(obs, truth, obs.action_mask, blue, "perfect_detection"))
    ceiling = np.asarray(ceiling_target(obs, truth, obs.action_mask, CEILINGS["perfect_detection"]))
    exists = np.asarray(obs.host_exists)
    for a in range(C.N_BLUE):
        red_here = any(any_[h] and exists[h] for h in A.agent_slots(a))
        if red_here and not bool(obs.busy[a]):
            np.testing.assert_array_equal(told[a], ceiling[a])
            verbs = {A.action_label(a, i).split()[0] for i in np.nonzero(told[a])[0]}
            assert verbs <= {"Restore", "Remove"}, verbs
        else:
            np.testing.assert_array_equal(told[a], np.asarray(blue[a]))
    with pytest.raises(ValueError, match="unknown ceiling"):
        truth_teacher_target(obs, truth, obs.action_mask, blue, "oracle")
