"""The committed tables are what ``paper_tables`` makes from ``results/``, and README.md /
RESULTS.md show them as made (every table row appears verbatim)."""
import os

import pytest

from experiments import paper_tables

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TABLES = ("table_main.md", "table_ablation.md", "table_levers.md")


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


@pytest.mark.parametrize("name", TABLES)
def test_committed_table_is_what_paper_tables_makes(made, name):
    with open(os.path.join(ROOT, "results", name)) as f, open(made / name) as g:
        assert f.read() == g.read(), f"results/{name} is stale: re-run python -m experiments.paper_tables"


@pytest.mark.parametrize("doc,names", [("README.md", ("table_main.md",)), ("RESULTS.md", TABLES)])
def test_documents_show_the_tables_as_made(made, doc, names):
    text = open(os.path.join(ROOT, doc)).read()
    for name in names:
        rows = [line for line in (made / name).read_text().split("\n") if line.startswith("|")]
        missing = [r for r in rows if r not in text]
        assert not missing, f"{doc} differs from {name} in: {missing[:3]}"
