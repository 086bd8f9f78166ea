"""The tree stays small enough to submit: one session may submit at most 512 MiB packed (256 MiB of
diffs), and a run's training state is the one thing here that can blow that (an uncompressed DQN
checkpoint, replay buffer included, was 176 MB; one session's submission was refused for it).
Finished runs keep only their policy (``archive_run``); an in-progress run keeps its latest
checkpoint, gzipped (``checkpoint.STATE_FILE``)."""
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MAX_FILE_MB = 32  # a gzipped DQN checkpoint is ~19 MB; a policy ~1 MB


def _tracked() -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return [ROOT / p for p in out.decode().split("\0") if p]


def test_no_tracked_file_is_too_large_to_submit():
    big = {str(p.relative_to(ROOT)): round(p.stat().st_size / 2**20, 1) for p in _tracked()
           if p.is_file() and p.stat().st_size > MAX_FILE_MB * 2**20}
    assert not big, (f"tracked files over {MAX_FILE_MB} MiB (MiB): {big}; a finished run keeps only its policy "
                     "(python -m experiments.tables.archive_run RUN), an in-progress one its latest gzipped checkpoint")
