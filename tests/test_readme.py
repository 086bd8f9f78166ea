"""The README's and the guide's Python snippets run as written (one namespace per document, in order)."""
import os
import re

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _python_blocks(doc: str):
    with open(os.path.join(ROOT, doc)) as f:
        return re.findall(r"```python\n(.*?)```", f.read(), flags=re.S)


def test_the_documents_have_python_snippets():
    assert len(_python_blocks("README.md")) >= 2 and len(_python_blocks("docs/GUIDE.md")) >= 3


@pytest.mark.slow
def test_readme_python_snippets_run():
    ns: dict = {}
    for block in _python_blocks("README.md"):
        exec(compile(block, "README.md", "exec"), ns)  # noqa: S102
    assert ns["scores"].shape == (8,)
    assert int(ns["runner"].update) == 1
    assert ns["obs"]["blue_agent_4"].shape == (210,) and set(ns["dones"]) == set(ns["marl"].agents) | {"__all__"}


@pytest.mark.slow
def test_guide_python_snippets_run():
    ns: dict = {}
    for block in _python_blocks("docs/GUIDE.md"):
        exec(compile(block, "docs/GUIDE.md", "exec"), ns)  # noqa: S102
    assert ns["flat"].shape == (1024, 5, 210)
    assert ns["mask"].shape == (1024, 5, 242)
    assert ns["scores"].shape == (8,)
    assert int(ns["runner"].update) == 1
    assert ns["vec_obs"].shape == (64, 5, 210)
