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


def test_a_lever_command_is_retyped_under_a_moved_preset_name():
    """A run recorded under a preset name that now means another configuration shows the name that
    trains it today; a command that still trains its run is shown as typed."""
    from acdzero_jax.config import PRESET_RENAMES, TRAIN_PRESETS, to_dict

    old, (new, _) = next(iter(PRESET_RENAMES.items()))
    saved = to_dict(TRAIN_PRESETS[new].resolved())
    assert paper_tables.retyped(f"--preset {old} --seed 0", saved) == f"--preset {new} --seed 0"
    today = to_dict(TRAIN_PRESETS[old].resolved())
    assert paper_tables.retyped(f"--preset {old} --seed 0", today) == f"--preset {old} --seed 0"
    ablated = to_dict(paper_tables.dataclasses.replace(TRAIN_PRESETS[new], ablate="no_mcts").resolved())
    assert paper_tables.retyped(f"--preset {old} --ablate no_mcts", ablated) == f"--preset {new} --ablate no_mcts"
    assert paper_tables.retyped("--preset cpu --seed 0", saved) == "--preset cpu --seed 0"  # not moved: as typed
