"""The README's Python snippets run as written (one namespace, in order)."""
import os
import re

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _python_blocks():
    with open(os.path.join(ROOT, "README.md")) as f:
        return re.findall(r"```python\n(.*?)```", f.read(), flags=re.S)


def test_readme_has_python_snippets():
    assert len(_python_blocks()) >= 3


@pytest.mark.slow
def test_readme_python_snippets_run():
    ns: dict = {}
    for block in _python_blocks():
        exec(compile(block, "README.md", "exec"), ns)  # noqa: S102
    assert ns["flat"].shape == (1024, 5, 210)
    assert ns["mask"].shape == (1024, 5, 242)
    assert ns["scores"].shape == (8,)
    assert int(ns["runner"].update) == 1
