"""The run directory: creation, naming, locking, resume and its log repair, restart."""

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from occmatch_train.cli import make_config
from occmatch_train.config import ExpertConfig
from occmatch_train.run import (
    CORE_COLUMNS,
    Run,
    RunDirectoryError,
    RunLockedError,
    columns_of,
)
from occmatch_train.run_state import read_rows

FMT = "test-checkpoint/1"


class _Batch:
    """The parts of an EpisodeBatch that Run.log reads."""

    def __init__(self, lengths):
        self.lengths = np.asarray(lengths)
        self.returns = self.lengths * 1.5
        self.n_steps = int(self.lengths.sum())

    def __len__(self):
        return len(self.lengths)


class _Component:
    def __init__(self):
        self.value = 0

    def state_dict(self):
        return {"component": {"value": self.value}}

    def load_state_dict(self, state, path=None):
        self.value = state["component"]["value"]


def _cfg(run_dir, **kw):
    return make_config(ExpertConfig, run_dir=str(run_dir), progress=False, **kw)


def _stats(k):
    keys = ("kl", "step_fraction", "entropy", "value_loss", "explained_variance")
    return {key: 0.1 * (k + 1) for key in keys}


def _train(run, n, component=None, checkpoint_upto=None, stats=_stats):
    """Run n iterations of a fake loop; checkpoint all of them or up to an iteration."""
    component = component or _Component()
    for it in run.iterations():
        if it.index >= n:
            break
        with it.phase("collect"):
            batch = _Batch([10, 20 + it.index])
        it.times["reward"] = it.times["update"] = 0.0
        component.value = it.index
        run.log(it, batch, stats(it.index))
        if checkpoint_upto is None or it.index <= checkpoint_upto:
            run.checkpoint(it, component)
    return run.close(export_policy=False)


def test_new_run_writes_config_and_one_schema_to_both_logs(tmp_path):
    run = Run.open(_cfg(tmp_path / "r", iterations=3), FMT)
    out = _train(run, 3)
    assert out["iteration"] == 2 and out["env_steps"] == 30 + 31 + 32
    assert json.loads((tmp_path / "r" / "config.json").read_text())["iterations"] == 3
    header = (tmp_path / "r" / "progress.csv").read_text().splitlines()[0]
    assert header.split(",") == list(CORE_COLUMNS)
    rows = read_rows(tmp_path / "r")
    assert [r["iteration"] for r in rows] == [0, 1, 2]
    jsonl = [json.loads(x) for x in (tmp_path / "r" / "progress.jsonl").read_text().splitlines()]
    assert jsonl == rows and rows[-1]["return_max"] == 1.5 * 22
    assert rows[-1]["wall_s"] == pytest.approx(sum(r["time_iteration_s"] for r in rows))
    assert columns_of(("a", "b")).index("a") == CORE_COLUMNS.index("length_mean") + 1


def test_existing_run_needs_resume_or_restart(tmp_path):
    _train(Run.open(_cfg(tmp_path, iterations=2), FMT), 2)
    with pytest.raises(ValueError, match="--resume"):
        Run.open(_cfg(tmp_path, iterations=2), FMT)
    (tmp_path / "snapshots").mkdir()
    (tmp_path / "notes.txt").write_text("mine")
    run = Run.open(_cfg(tmp_path, iterations=2, restart=True), FMT)
    assert run.start == 0 and not (tmp_path / "checkpoint.pt").exists()
    assert not (tmp_path / "snapshots").exists()
    assert (tmp_path / "notes.txt").read_text() == "mine"  # only the run's own files go
    run.close()
    with pytest.raises(ValueError, match="restart"):
        make_config(ExpertConfig, run_dir=str(tmp_path), resume=True, restart=True)


def test_default_run_directory_gets_a_fresh_suffix(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    first = Run.open(make_config(ExpertConfig, iterations=1, progress=False), FMT)
    _train(first, 1)
    second = Run.open(make_config(ExpertConfig, iterations=1, progress=False), FMT)
    assert second.dir.name == first.dir.name + "-2"
    _train(second, 1)
    third = Run.open(make_config(ExpertConfig, iterations=1, progress=False), FMT)
    assert third.dir.name == first.dir.name + "-3"
    third.close()
    resumed = Run.open(make_config(ExpertConfig, iterations=1, progress=False, resume=True), FMT)
    assert resumed.dir == first.dir and resumed.finished
    resumed.close()


def test_run_dir_that_is_a_file_is_refused_before_anything(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(ValueError, match="not a directory"):
        Run.open(_cfg(tmp_path / "f"), FMT)


def test_resume_restores_state_and_truncates_logs_to_the_checkpoint(tmp_path):
    # the row of iteration 2 was logged but the process died before its checkpoint
    _train(Run.open(_cfg(tmp_path, iterations=5), FMT), 3, checkpoint_upto=1)
    assert len(read_rows(tmp_path)) == 3
    comp = _Component()
    run = Run.open(_cfg(tmp_path, iterations=5, resume=True), FMT)
    assert run.restore(comp) == 2 and comp.value == 1
    assert [r["iteration"] for r in read_rows(tmp_path)] == [0, 1]
    csv_rows = (tmp_path / "progress.csv").read_text().splitlines()
    assert len(csv_rows) == 3
    _train(run, 5, comp)
    rows = read_rows(tmp_path)
    assert [r["iteration"] for r in rows] == [0, 1, 2, 3, 4]
    assert rows[-1]["env_steps"] == sum(30 + k for k in range(5))


def test_resume_takes_rows_from_whichever_log_is_intact(tmp_path):
    _train(Run.open(_cfg(tmp_path, iterations=3), FMT), 3)
    exact = read_rows(tmp_path)
    lines = (tmp_path / "progress.jsonl").read_text().splitlines()
    lines[1] = lines[1][:15]  # a corrupt line in the middle
    (tmp_path / "progress.jsonl").write_text("\n".join(lines) + "\n")
    run = Run.open(_cfg(tmp_path, iterations=4, resume=True), FMT)
    rows = read_rows(tmp_path)  # rebuilt from the CSV (6 significant digits)
    assert [r["iteration"] for r in rows] == [0, 1, 2]
    np.testing.assert_allclose(rows[1]["wall_s"], exact[1]["wall_s"], rtol=1e-5)
    run.close()
    (tmp_path / "progress.jsonl").unlink()  # a missing JSONL: the CSV again
    Run.open(_cfg(tmp_path, iterations=4, resume=True), FMT).close()
    assert len(read_rows(tmp_path)) == 3
    # a cut-short last line (a kill while appending) is dropped, not an error
    with (tmp_path / "progress.jsonl").open("a") as f:
        f.write('{"iteration": 3, "env')
    Run.open(_cfg(tmp_path, iterations=4, resume=True), FMT).close()
    assert len(read_rows(tmp_path)) == 3


def test_logs_that_contradict_the_checkpoint_are_an_error(tmp_path):
    _train(Run.open(_cfg(tmp_path, iterations=3), FMT), 3)
    for name in ("progress.jsonl", "progress.csv"):
        text = (tmp_path / name).read_text().splitlines()
        (tmp_path / name).write_text("\n".join(text[:-1]) + "\n")  # iteration 2 lost
    with pytest.raises(ValueError, match="do not match checkpoint"):
        Run.open(_cfg(tmp_path, iterations=4, resume=True), FMT)


def test_resume_reads_a_column_added_since_the_run_started_as_nan(tmp_path):
    # a run checkpointed before its model logged "added": resumed by the newer code, the
    # earlier rows read nan in it; a column that only some rows lack is still an error
    _train(Run.open(_cfg(tmp_path, iterations=2), FMT), 2)
    newer = {"columns": ("added",)}
    run = Run.open(_cfg(tmp_path, iterations=3, resume=True), FMT, **newer)
    _train(run, 3, stats=lambda k: {**_stats(k), "added": 7.0})
    rows = read_rows(tmp_path)
    assert [r["iteration"] for r in rows] == [0, 1, 2]
    assert np.isnan(rows[0]["added"]) and np.isnan(rows[1]["added"]) and rows[2]["added"] == 7
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    assert header == list(columns_of(("added",)))
    lines = (tmp_path / "progress.jsonl").read_text().splitlines()
    row = json.loads(lines[-1])
    del row["added"]  # iteration 2 loses the column (and no CSV to fall back on)
    (tmp_path / "progress.jsonl").write_text("\n".join([*lines[:-1], json.dumps(row)]) + "\n")
    (tmp_path / "progress.csv").unlink()
    with pytest.raises(ValueError, match=r"progress\.jsonl does not hold iterations 0\.\.2"):
        Run.open(_cfg(tmp_path, iterations=4, resume=True), FMT, **newer)


def test_resume_without_checkpoint_but_with_logs_is_an_error(tmp_path):
    _train(Run.open(_cfg(tmp_path, iterations=2), FMT), 2)
    (tmp_path / "checkpoint.pt").unlink()
    with pytest.raises(ValueError, match="no checkpoint"):
        Run.open(_cfg(tmp_path, iterations=3, resume=True), FMT)
    run = Run.open(_cfg(tmp_path, iterations=3, restart=True), FMT)
    assert run.start == 0 and read_rows(tmp_path) == []
    run.close()


def test_resume_checks_format_and_config_but_not_the_path(tmp_path):
    _train(Run.open(_cfg(tmp_path / "a", iterations=2), FMT), 2)
    with pytest.raises(ValueError, match="not 'other/1'"):
        Run.open(_cfg(tmp_path / "a", iterations=3, resume=True), "other/1")
    with pytest.raises(ValueError, match="max_kl"):
        Run.open(_cfg(tmp_path / "a", iterations=3, resume=True, max_kl=0.5), FMT)
    # a moved copy, a trailing slash and a relative path all resume
    shutil.copytree(tmp_path / "a", tmp_path / "moved")
    for given in (tmp_path / "moved", f"{tmp_path / 'a'}/"):
        run = Run.open(_cfg(given, iterations=3, resume=True), FMT)
        assert run.start == 2
        run.close()
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp_path)
        run = Run.open(_cfg("a", iterations=3, resume=True), FMT)
        assert run.start == 2
        run.close()


def test_finished_run_says_so_and_how_to_extend_it(tmp_path, capsys):
    _train(Run.open(_cfg(tmp_path, iterations=2), FMT), 2)
    run = Run.open(make_config(ExpertConfig, run_dir=str(tmp_path), iterations=2, resume=True), FMT)
    assert run.finished and list(run.iterations()) == []
    run.close()
    err = capsys.readouterr().err
    assert "is finished" in err and "--iterations" in err
    extended = Run.open(_cfg(tmp_path, iterations=3, resume=True), FMT)
    assert not extended.finished and [it.index for it in extended.iterations()] == [2]
    extended.close()


def test_step_budget_stops_before_an_iteration_that_would_exceed_it(tmp_path):
    run = Run.open(_cfg(tmp_path, iterations=50, steps_per_iteration=30, max_env_steps=100), FMT)
    out = _train(run, 50)
    assert out["iteration"] == 2 and out["env_steps"] == 30 + 31 + 32  # a fourth: past 100


def test_stale_temporaries_are_removed_at_start(tmp_path):
    _train(Run.open(_cfg(tmp_path, iterations=1), FMT), 1)
    for name in (".checkpoint.pt.abc123.tmp", ".progress.jsonl.x9.tmp"):
        (tmp_path / name).write_bytes(b"partial")
    (tmp_path / "keep.tmp").write_bytes(b"mine")
    Run.open(_cfg(tmp_path, iterations=2, resume=True), FMT).close()
    assert sorted(p.name for p in tmp_path.glob("*.tmp")) == ["keep.tmp"]


def test_second_process_is_refused_while_a_run_holds_the_directory(tmp_path):
    run = Run.open(_cfg(tmp_path, iterations=1), FMT)
    with pytest.raises(RunLockedError, match=f"pid {os.getpid()}"):
        Run.open(_cfg(tmp_path, iterations=1, resume=True), FMT)
    run.close()
    Run.open(_cfg(tmp_path, iterations=1, resume=True), FMT).close()  # released


@pytest.mark.slow
def test_lock_of_a_killed_run_is_released(tmp_path):
    holder = textwrap.dedent(
        f"""
        import sys, time
        from occmatch_train.cli import make_config
        from occmatch_train.config import ExpertConfig
        from occmatch_train.run import Run
        run = Run.open(make_config(ExpertConfig, run_dir={str(tmp_path)!r}, progress=False), "f/1")
        print("locked", flush=True)
        time.sleep(60)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", holder], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "locked"
        with pytest.raises(RunLockedError, match=f"pid {proc.pid}"):
            Run.open(_cfg(tmp_path, resume=True), "f/1")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    deadline = time.monotonic() + 10
    while True:
        try:
            Run.open(_cfg(tmp_path, resume=True), "f/1").close()
            break
        except RunLockedError:
            assert time.monotonic() < deadline
            time.sleep(0.1)


def test_read_rows_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="progress"):
        read_rows(tmp_path)
    (tmp_path / "progress.jsonl").write_text('{"a": 1}\nbroken\n{"a": 2}\n')
    (tmp_path / "progress.csv").write_text("a\n1\nx\n2\n")
    with pytest.raises(ValueError, match="no readable log"):
        read_rows(tmp_path)


def _scalars(run_dir):
    """Every TensorBoard scalar of a run: tag -> [(step, value), ...]."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir / "tensorboard"), size_guidance={"scalars": 0})
    acc.Reload()
    return {t: [(e.step, e.value) for e in acc.Scalars(t)] for t in acc.Tags()["scalars"]}


def test_tensorboard_scalars_are_the_progress_columns(tmp_path):
    _train(Run.open(_cfg(tmp_path, iterations=3, tensorboard=True), FMT), 3)
    rows = read_rows(tmp_path)
    scalars = _scalars(tmp_path)
    assert set(scalars) == set(CORE_COLUMNS) - {"iteration"}
    for column, events in scalars.items():
        assert [s for s, _ in events] == [0, 1, 2], column
        np.testing.assert_allclose([v for _, v in events], [r[column] for r in rows], rtol=1e-6)


def test_tensorboard_of_a_resumed_run_has_each_iteration_once(tmp_path):
    # iteration 2 was logged (and written to TensorBoard) but not checkpointed
    _train(Run.open(_cfg(tmp_path, iterations=4, tensorboard=True), FMT), 3, checkpoint_upto=1)
    assert [s for s, _ in _scalars(tmp_path)["env_steps"]] == [0, 1, 2]
    _train(Run.open(_cfg(tmp_path, iterations=4, tensorboard=True, resume=True), FMT), 4)
    rows = read_rows(tmp_path)
    events = _scalars(tmp_path)["env_steps"]
    assert [s for s, _ in events] == [0, 1, 2, 3]
    assert [v for _, v in events] == [r["env_steps"] for r in rows]


def test_tensorboard_turned_on_when_resuming_writes_the_earlier_rows(tmp_path):
    _train(Run.open(_cfg(tmp_path, iterations=2), FMT), 2)
    assert not (tmp_path / "tensorboard").exists()
    _train(Run.open(_cfg(tmp_path, iterations=3, tensorboard=True, resume=True), FMT), 3)
    assert [s for s, _ in _scalars(tmp_path)["return_mean"]] == [0, 1, 2]
    # --restart removes the old scalars with the old logs
    _train(Run.open(_cfg(tmp_path, iterations=1, tensorboard=True, restart=True), FMT), 1)
    assert [s for s, _ in _scalars(tmp_path)["return_mean"]] == [0]


def test_tensorboard_missing_is_one_clear_line(tmp_path, monkeypatch, capsys):
    import importlib.util

    from occmatch_train.__main__ import main

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda n, *a: None if n == "tensorboard" else real(n, *a)
    )
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)
    assert main(["expert", "--tensorboard", "--run-dir", str(tmp_path / "r")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'occmatch[tensorboard]'" in err
    assert not (tmp_path / "r").exists()  # refused before anything started
    # the run object says the same, and leaves the directory unlocked
    with pytest.raises(ModuleNotFoundError, match=r"occmatch\[tensorboard\]"):
        Run.open(_cfg(tmp_path / "r", iterations=1, tensorboard=True), FMT)
    Run.open(_cfg(tmp_path / "r", iterations=1), FMT).close()


def test_a_run_without_rollouts_resumes(tmp_path):
    from occmatch_train.config import BCConfig
    from occmatch_train.run import OFFLINE_COLUMNS

    def cfg(**kw):
        return make_config(BCConfig, run_dir=str(tmp_path), progress=False, **kw)

    def train(run, n, upto):
        for it in run.iterations():
            if it.index >= n:
                break
            it.times["update"] = 0.01
            run.log_values(it, {"loss": float(it.index)})
            if it.index <= upto:
                run.checkpoint(it, _Component())
        run.close()

    columns = ("loss",)
    train(Run.open(cfg(iterations=4), FMT, columns=columns, core=OFFLINE_COLUMNS), 3, upto=1)
    run = Run.open(cfg(iterations=4, resume=True), FMT, columns=columns, core=OFFLINE_COLUMNS)
    assert run.start == 2 and [r["iteration"] for r in read_rows(tmp_path)] == [0, 1]
    train(run, 4, upto=3)
    assert [r["loss"] for r in read_rows(tmp_path)] == [0.0, 1.0, 2.0, 3.0]


# --------------------------------------------------------------------------- refusals


def test_a_held_lock_is_a_value_error_naming_the_directory(tmp_path):
    # before: a RuntimeError only, which the command line let through as a traceback
    run = Run.open(_cfg(tmp_path, iterations=1), FMT)
    with pytest.raises(ValueError, match=f"run_dir '{tmp_path}' is in use by pid {os.getpid()}"):
        Run.open(_cfg(tmp_path, iterations=1, resume=True), FMT)
    run.close()


def test_a_run_directory_that_cannot_be_created_names_the_cause(tmp_path, monkeypatch):
    (tmp_path / "file").write_text("x")
    target = tmp_path / "file" / "sub" / "run"
    # before: NotADirectoryError
    with pytest.raises(RunDirectoryError, match=f"run_dir '{target}' cannot be created: "
                       f"'{tmp_path / 'file'}' is a file, not a directory"):  # fmt: skip
        Run.open(_cfg(target), FMT)

    def refused(self, *args, **kwargs):
        raise PermissionError(errno.EPERM, "Operation not permitted", str(self))

    monkeypatch.setattr(Path, "mkdir", refused)
    # before: PermissionError (a directory under /sys, say)
    with pytest.raises(RunDirectoryError, match="cannot be created: Operation not permitted"):
        Run.open(_cfg(tmp_path / "denied"), FMT)


def _full_disk(monkeypatch, name="checkpoint.pt", after=0):
    """Writes of ``name`` (through checkpoint.atomic_write_bytes) fail with ENOSPC after
    ``after`` successful ones."""
    from occmatch_train import checkpoint

    write, done = checkpoint.atomic_write_bytes, []

    def full(path, data):
        if Path(path).name == name:
            if len(done) >= after:
                raise OSError(errno.ENOSPC, "No space left on device")
            done.append(path)
        return write(path, data)

    monkeypatch.setattr(checkpoint, "atomic_write_bytes", full)


def test_a_full_disk_at_the_first_checkpoint_leaves_a_run_that_resume_accepts(
    tmp_path, monkeypatch
):
    # before: torch's "unexpected pos 87680 vs 87568", and once space was freed --resume
    # refused the directory (logs without a checkpoint)
    with monkeypatch.context() as m:
        _full_disk(m)
        run = Run.open(_cfg(tmp_path, iterations=3), FMT)
        with pytest.raises(RunDirectoryError) as e:
            _train(run, 3)
    message = str(e.value)
    assert message.startswith(f"run_dir '{tmp_path}': writing checkpoint.pt failed: No space")
    assert "(the disk is full)" in message and "--resume starts the run over" in message
    assert "\n" not in message
    assert read_rows(tmp_path) == [] and not (tmp_path / "checkpoint.pt").exists()
    run = Run.open(_cfg(tmp_path, iterations=3, resume=True), FMT)  # the lock was released
    assert run.start == 0
    _train(run, 3)
    assert [r["iteration"] for r in read_rows(tmp_path)] == [0, 1, 2]


def test_a_full_disk_at_a_later_checkpoint_resumes_from_the_one_before(tmp_path, monkeypatch):
    with monkeypatch.context() as m:
        _full_disk(m, after=2)
        run = Run.open(_cfg(tmp_path, iterations=4), FMT)
        with pytest.raises(RunDirectoryError, match=r"checkpoint of iteration 1$"):
            _train(run, 4)
    assert [r["iteration"] for r in read_rows(tmp_path)] == [0, 1]
    run = Run.open(_cfg(tmp_path, iterations=4, resume=True), FMT)
    assert run.start == 2
    # and a resumed run that fails before its own first checkpoint names the resumed one
    with monkeypatch.context() as m:
        _full_disk(m)
        with pytest.raises(RunDirectoryError, match=r"checkpoint of iteration 1$"):
            _train(run, 4)
    assert [r["iteration"] for r in read_rows(tmp_path)] == [0, 1]


def test_a_full_disk_while_logging_cuts_both_logs_back(tmp_path, monkeypatch):
    run = Run.open(_cfg(tmp_path, iterations=3), FMT)
    opened = Path.open

    def full(self, mode="r", *args, **kwargs):
        if self.name == "progress.jsonl" and mode == "a" and run.start == 1:
            raise OSError(errno.ENOSPC, "No space left on device")
        return opened(self, mode, *args, **kwargs)

    with monkeypatch.context() as m:
        m.setattr(Path, "open", full)
        with pytest.raises(RunDirectoryError, match="writing the progress logs failed: No space"):
            _train(run, 3)
    # iteration 1's CSV line had been appended: cut, as the JSONL log has no such row
    csv_lines = (tmp_path / "progress.csv").read_text().splitlines()
    assert len(csv_lines) == 2 and [r["iteration"] for r in read_rows(tmp_path)] == [0]
    assert Run.open(_cfg(tmp_path, iterations=3, resume=True), FMT).start == 1


@pytest.mark.parametrize(
    "content",
    [b"{broken", b"[1, 2]", b'{"bogus_field": 1}', b"\xff\xfe", None],
    ids=["not-json", "not-an-object", "unknown-field", "not-utf8", "directory"],
)
def test_a_corrupt_config_json_on_resume_is_an_error(tmp_path, content):
    run = Run.open(_cfg(tmp_path, iterations=2), FMT)
    _train(run, 1)
    config = tmp_path / "config.json"
    config.unlink()
    if content is None:
        config.mkdir()
    else:
        config.write_bytes(content)
    # before: silently rewritten from the given config
    with pytest.raises(ValueError, match=f"run_dir '{tmp_path}': config.json is corrupt"):
        Run.open(_cfg(tmp_path, iterations=2, resume=True), FMT)
    if content is not None:
        assert config.read_bytes() == content  # left as it was
        config.unlink()  # deleted: the resume writes it from the config
        assert Run.open(_cfg(tmp_path, iterations=2, resume=True), FMT).start == 1
        assert json.loads(config.read_text())["iterations"] == 2


def test_a_clean_close_removes_the_lock_file_and_a_stale_handle_cannot_lock(tmp_path):
    # before: .lock stayed behind after a clean exit
    run = Run.open(_cfg(tmp_path), "f/1")
    assert (tmp_path / ".lock").is_file()
    with pytest.raises(RunLockedError):
        Run.open(_cfg(tmp_path, resume=True), "f/1")
    run.close()
    assert not (tmp_path / ".lock").exists()
    # a run opened after the close locks a new file and is the only holder
    again = Run.open(_cfg(tmp_path, resume=True), "f/1")
    try:
        assert (tmp_path / ".lock").is_file()
        with pytest.raises(RunLockedError):
            Run.open(_cfg(tmp_path, resume=True), "f/1")
    finally:
        again.close()
    assert not (tmp_path / ".lock").exists()


def test_console_lines_are_compact_with_a_periodic_header(tmp_path, capsys):
    # before: about 560 characters a line, no header, and bc printed every epoch
    from occmatch_train.run import HEADER_EVERY, LINE_WIDTH

    run = Run.open(_cfg(tmp_path), "f/1", columns=("sinkhorn_fixed", "sinkhorn_learned", "kl"))
    row = {
        "iteration": 12345, "env_steps": 123_456_789, "return_mean": -12345.678,
        "length_mean": 999.9, "sinkhorn_fixed": 0.12345, "sinkhorn_learned": 1.5, "kl": 0.0299,
        "time_reward_s": 0.5, "time_iteration_s": 10.0,
    }  # fmt: skip
    header, line = run._line(row)
    assert len(header) == len(line) <= LINE_WIDTH
    assert header.split() == ["it", "steps", "return", "len", "metric", "learned", "kl",
                              "reward%", "s"]  # fmt: skip
    assert line.split() == ["12345", "123.46M", "-12345.7", "1000", "0.1235", "1.5000",
                            "0.0299", "5.0", "10.0"]  # fmt: skip
    next(run.iterations())  # the loop's start names the directory, even without progress
    run.close()
    assert f"run directory: {tmp_path}" in capsys.readouterr().err
    # a run without environment steps (bc) prints every 10th epoch and its last one
    bc = make_config(ExpertConfig, run_dir=str(tmp_path / "bc"), progress=True, iterations=25)
    lines = []
    from occmatch_train.run import OFFLINE_COLUMNS

    offline = Run.open(bc, "f/1", columns=("train_nll",), core=OFFLINE_COLUMNS)
    its = offline.iterations()
    first = next(its)  # (the loop's start opens the bar, replaced here by a recorder)
    offline._bar = type("Bar", (), {"write": lambda self, t: lines.append(t),
                                    "update": lambda self, n: None,
                                    "close": lambda self: None})()  # fmt: skip
    for it in [first, *its]:
        with it.phase("update"):
            pass
        offline.log_values(it, {"train_nll": 1.0 / (it.index + 1)})
    offline.close()
    numbers = [int(t.split()[0]) for t in lines if not t.startswith(" " * 3 + "it")]
    assert numbers == [0, 10, 20, 24], lines
    assert sum(t.split()[0] == "it" for t in lines) == 1 + (len(numbers) - 1) // HEADER_EVERY


def test_config_json_records_the_command_and_resumes_over_an_old_one(tmp_path):
    run = Run.open(_cfg(tmp_path, iterations=2), FMT)
    _train(run, 1)
    config = tmp_path / "config.json"
    saved = json.loads(config.read_text())
    assert saved["command"] == "expert"
    # a run directory written before the command was recorded resumes as before
    del saved["command"]
    config.write_text(json.dumps(saved))
    assert Run.open(_cfg(tmp_path, iterations=2, resume=True), FMT).start == 1
    assert json.loads(config.read_text())["command"] == "expert"
    # one that records another command is refused, and left as it was
    text = json.dumps({**saved, "command": "sil"})
    config.write_text(text)
    corrupt = r"config\.json is corrupt \(it is the config of a 'sil' run"
    with pytest.raises(ValueError, match=corrupt):
        Run.open(_cfg(tmp_path, iterations=2, resume=True), FMT)
    assert config.read_text() == text
