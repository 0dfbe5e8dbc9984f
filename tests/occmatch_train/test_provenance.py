"""provenance.json: one entry per start of a run, with the code revision and versions."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from occmatch_train.cli import make_config
from occmatch_train.config import ExpertConfig
from occmatch_train.provenance import PROVENANCE_FILE, code_revision, record_session
from occmatch_train.run import Run

from .test_run import FMT, _train


def _cfg(run_dir, **kw):
    return make_config(ExpertConfig, run_dir=str(run_dir), progress=False, **kw)


def _sessions(run_dir):
    return json.loads((run_dir / PROVENANCE_FILE).read_text())["sessions"]


def test_every_start_of_a_run_appends_a_session(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["/x/occmatch_train/__main__.py", "expert", "--seed", "3"])
    _train(Run.open(_cfg(tmp_path, iterations=4), FMT), 2)
    run = Run.open(_cfg(tmp_path, iterations=4, resume=True), FMT)
    _train(run, 4)
    first, second = _sessions(tmp_path)
    assert (first["start_iteration"], second["start_iteration"]) == (0, 2)
    assert first["argv"] == ["python -m occmatch_train", "expert", "--seed", "3"]
    assert first["started"].endswith("Z") and first["started"] <= second["started"]
    versions = first["versions"]
    assert versions["python"] == sys.version.split()[0]
    import numpy

    assert versions["numpy"] == numpy.__version__ and "torch" in versions
    # --restart starts the record over with the run
    Run.open(_cfg(tmp_path, iterations=4, restart=True), FMT).close()
    assert [s["start_iteration"] for s in _sessions(tmp_path)] == [0]


def test_an_unreadable_record_is_kept_aside_and_a_new_one_started(tmp_path):
    (tmp_path / PROVENANCE_FILE).write_text("{not json")
    entry = record_session(tmp_path, 7)
    assert _sessions(tmp_path) == [entry]
    assert (tmp_path / (PROVENANCE_FILE + ".unreadable")).read_text() == "{not json"


@pytest.mark.skipif(shutil.which("git") is None, reason="needs the git executable")
def test_code_revision_of_a_checkout_clean_and_dirty(tmp_path):
    def git(*args):
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    git("init", "-q")
    git("config", "user.email", "t@example.org")
    git("config", "user.name", "t")
    (tmp_path / "a.py").write_text("x = 1\n")
    git("add", "a.py")
    git("commit", "-qm", "one")
    head = subprocess.run(
        ["git", "rev-parse", "HEAD"], cwd=tmp_path, capture_output=True, text=True, check=True
    ).stdout.strip()
    (tmp_path / "untracked.txt").write_text("not counted")
    assert code_revision(tmp_path / "a.py") == (head, False)
    (tmp_path / "a.py").write_text("x = 2\n")
    assert code_revision(tmp_path) == (head, True)
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    assert code_revision(outside)[0] == head  # a subdirectory of the checkout
    assert code_revision(tmp_path.parent / "no-such-dir") == (None, None)
    # only the given paths count: a changed file elsewhere (a run's log) does not
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "log.csv").write_text("1\n")
    git("add", "runs/log.csv")
    git("commit", "-qm", "two")
    head = subprocess.run(
        ["git", "rev-parse", "HEAD"], cwd=tmp_path, capture_output=True, text=True, check=True
    ).stdout.strip()
    (tmp_path / "runs" / "log.csv").write_text("1\n2\n")
    assert code_revision(tmp_path) == (head, True)
    assert code_revision(tmp_path, paths=[tmp_path / "a.py", tmp_path / "gone.toml"]) == (
        head,
        False,
    )
    (tmp_path / "a.py").write_text("x = 3\n")
    assert code_revision(tmp_path, paths=[tmp_path / "a.py"]) == (head, True)


def test_a_session_counts_changes_to_the_code_only():
    import occmatch
    from occmatch_train import provenance

    paths = provenance._code_paths()
    assert Path(occmatch.__file__).resolve().parent in paths
    assert Path(provenance.__file__).resolve().parent in paths  # occmatch_train
    assert paths[-1].name == "pyproject.toml"
