"""The progress reports of a long solve (occmatch._progress)."""

from __future__ import annotations

from occmatch import _progress


def test_a_reporter_reports_only_once_its_interval_has_passed(monkeypatch):
    clock = [100.0]
    monkeypatch.setattr(_progress.time, "perf_counter", lambda: clock[0])
    seen = []
    report = _progress.Reporter(seen.append, 30, 40)
    report(0, 3, 0.8, 1, 0.5)  # before PROGRESS_AFTER: nothing
    assert seen == []
    clock[0] += _progress.PROGRESS_AFTER
    report(1, 3, 0.2, 7, 1e-3)
    (p,) = seen
    assert (p.n, p.m, p.stage, p.n_stages, p.reg, p.n_iter, p.error) == (30, 40, 2, 3, 0.2, 7, 1e-3)
    assert p.elapsed == _progress.PROGRESS_AFTER and not p.done
    report(2, 3, 0.05, 8, 1e-4)  # the next one waits for the interval again
    assert len(seen) == 1
    report.done(9, 1e-10)
    assert seen[-1].done and seen[-1].stage == 3 and seen[-1].n_iter == 9


def test_a_solve_that_never_reported_makes_no_final_report_and_false_reports_nothing(capsys):
    seen = []
    report = _progress.Reporter(seen.append, 3, 4)
    report.done(5, 1e-10)
    assert seen == []
    quiet = _progress.Reporter(False, 3, 4)
    quiet.next = 0.0
    quiet(0, 1, 0.1, 1, 0.1)
    quiet.done(1, 0.1)
    assert capsys.readouterr().err == ""


def test_true_prints_one_line_on_stderr(capsys):
    report = _progress.Reporter(True, 3, 4)
    report.next = 0.0
    report(0, 2, 0.5, 3, 2.5e-4)
    report.done(4, 1e-10)
    lines = capsys.readouterr().err.splitlines()
    assert lines[0].startswith("occmatch sinkhorn 3 x 4: stage 1/2 (reg 0.5), pass 3")
    assert "marginal error 2.50e-04" in lines[0]
    assert lines[1].startswith("occmatch sinkhorn 3 x 4: done, pass 4")
