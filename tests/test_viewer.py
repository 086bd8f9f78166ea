"""Episode records and the viewer: the record is the simulator's own per-step info for a fixed
seed; the page is self-contained; the browser test (marker ``browser``, skipped without
Chromium) moves the timeline and checks that the drawing follows the step with no request made."""
import json
import shutil
import subprocess

import jax
import numpy as np
import pytest

from acdzero_jax.envs.cc4 import CC4Env
from acdzero_jax.envs.cc4 import constants as C
from acdzero_jax.envs.cc4.policies import get_policy
from acdzero_jax.envs.cc4.rollout import policy_from_reference, run_episodes
from acdzero_jax.evaluation.episode import check_record, collect_for_record, records_from
from acdzero_jax.evaluation.viewer import render_html, summary_figure

ENV = CC4Env()


@pytest.fixture(scope="module")
def played():
    """Two episodes of blind_recover (seed 3): the record and the simulator's own step info."""
    act = policy_from_reference(get_policy("blind_recover"))
    raw = lambda ts: {"info": ts.extras, "obs": ts.observation, "reward": ts.reward}  # noqa: E731
    run = jax.jit(lambda k: run_episodes(ENV, act, k, 2, collect=lambda ts: {**collect_for_record(ts), **raw(ts)}))
    res = jax.device_get(run(jax.random.key(3)))
    recs = records_from({k: v for k, v in res.collected.items() if k not in ("info", "obs")}, res.score,
                        engine="jax", source="blind_recover", seed=3)
    return recs, res


def test_record_is_the_simulators_own_step_info(played):
    recs, res = played
    info, obs = res.collected["info"], res.collected["obs"]
    for n, rec in enumerate(recs):
        check_record(rec)
        assert rec["T"] == ENV.config.episode_length and rec["score"] == pytest.approx(float(res.score[n]))
        for t in (0, 57, rec["T"] - 1):
            assert rec["truth"]["red_root"][t] == np.nonzero(info.host_red_root[n, t])[0].tolist()
            assert rec["truth"]["red_user"][t] == np.nonzero(info.host_red_user[n, t])[0].tolist()
            assert rec["blue"]["exec_verb"][t] == info.blue_exec_verb[n, t].tolist()
            assert rec["blue"]["exec_host"][t] == info.blue_exec_host[n, t].tolist()
            assert rec["blue"]["action"][t] == obs.action[n, t].tolist()
            assert rec["reward"]["team"][t] == pytest.approx(float(res.collected["reward"][n, t]), abs=1e-4)
            assert [tuple(d) for d in rec["blue"]["decoys"][t]] == list(zip(*map(list, np.nonzero(obs.decoys[n, t]))))
        # the hosts listed are the episode's true topology, contractor hosts included
        assert [h["slot"] for h in rec["hosts"]] == np.nonzero(info.host_exists[n, 0])[0].tolist()
        assert any(C.HOST_SUBNET[h["slot"]] == C.CN and h["kind"] == "user" for h in rec["hosts"])
        # blind_recover acts: its Removes / Restores are in the record, with labels
        verbs = np.asarray(rec["blue"]["exec_verb"])
        assert np.isin(verbs, (C.B_REMOVE, C.B_RESTORE)).sum() > 50
        assert all(rec["labels"][f"{a}:{i}"] for a in range(5) for i in set(np.asarray(rec["blue"]["action"])[:, a]))
    json.dumps(recs[0])  # plain JSON


def test_bad_records_are_refused_by_name(played):
    rec = dict(played[0][0])
    with pytest.raises(ValueError, match="schema"):
        check_record({**rec, "schema": 99})
    with pytest.raises(ValueError, match="lacks"):
        check_record({k: v for k, v in rec.items() if k != "truth"})
    with pytest.raises(ValueError, match="truth.red_user"):
        check_record({**rec, "truth": {**rec["truth"], "red_user": rec["truth"]["red_user"][:-1]}})


def test_page_is_self_contained_and_the_figure_is_written(played, tmp_path):
    page = render_html(played[0][0])
    assert "const REC = " in page and "</script></body></html>" in page
    for needle in ("http://", "https://", "src=", "<link", "@import", "fetch(", "XMLHttpRequest"):
        assert needle not in page.replace('"http://www.w3.org/2000/svg"', ""), needle
    summary_figure(played[0][0], tmp_path / "e.png")
    assert (tmp_path / "e.png").stat().st_size > 10_000


def _chromium():
    return shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


@pytest.mark.browser
def test_the_page_follows_the_timeline_in_a_headless_browser(played, tmp_path):
    """Headless Chromium: the DOM after the page script ran, at step 0 and after moving the slider
    (a URL fragment sets the step), differs where the step's data differ; and the page loaded no
    resource at all (the Resource Timing list the browser keeps of every request a page makes,
    written into the DOM by the test's hook)."""
    browser = _chromium()
    if browser is None:
        pytest.skip("no Chromium installed (Debian: apt-get install chromium)")
    rec = played[0][0]
    hook = ("const sl = document.getElementById('slider'); sl.value = +(location.hash.slice(1) || 0);"
            "sl.dispatchEvent(new Event('input'));"
            "document.body.dataset.resources = JSON.stringify(performance.getEntriesByType('resource').map(e => e.name));")
    page = render_html(rec).replace("draw();\n</script>", "draw();\n" + hook + "\n</script>")
    assert hook in page
    path = tmp_path / "episode.html"
    path.write_text(page)
    late = max(range(rec["T"]), key=lambda t: len(rec["truth"]["red_user"][t]) + len(rec["truth"]["red_root"][t]))

    def dom(step):
        out = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=3000",
                              "--dump-dom", f"file://{path}#{step}"], capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr[-2000:]
        return out.stdout

    first, later = dom(0), dom(late)
    assert 'data-step="0"' in first and f'data-step="{late}"' in later
    red = lambda d: d.count('fill="#8b0000"') + d.count('fill="#ff6b6b"')  # noqa: E731
    n_red = len(set(rec["truth"]["red_user"][late]) | set(rec["truth"]["red_root"][late]))
    assert red(later) == n_red and red(first) < red(later)
    for d in (first, later):
        assert 'data-resources="[]"' in d, "the page requested something"
