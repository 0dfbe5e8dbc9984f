"""``python -m occmatch score``: the file formats, every bad file and option, Minari."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest

from occmatch.io import read_episodes
from occmatch.score import main


def _write(path, n_eps=3, length=40, obs_dim=3, act_dim=2, final=True, terminate=(), **over):
    rng = np.random.default_rng(len(str(path)))
    lengths = np.full(n_eps, length)
    obs = rng.normal(size=(n_eps * (length + final), obs_dim))
    act = rng.normal(size=(n_eps * length, act_dim))
    term = np.zeros(n_eps * length, bool)
    for i in terminate:
        term[(i + 1) * length - 1] = True
    data = dict(
        observations=obs,
        actions=act,
        terminations=term,
        truncations=~term,
        episode_lengths=lengths,
    )
    data.update(over)
    np.savez(path, **{k: v for k, v in data.items() if v is not None})
    return path


def _run(args, capsys):
    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.slow  # POT's first import and five metrics: about 4 s
def test_score_prints_the_table_and_writes_json(tmp_path, capsys):
    expert = _write(tmp_path / "expert.npz", n_eps=4, length=60)
    good = _write(tmp_path / "good.npz", length=60, final=False)
    fall = _write(tmp_path / "fall.npz", length=20, terminate=(0, 1, 2))
    out = tmp_path / "out.json"
    code, text, err = _run(
        [expert, good, fall, "--every", "5", "--bootstrap", "50", "--output", out, "--reg", "0.05"],
        capsys,
    )
    assert code == 0, err
    assert "termination" in text and "pairwise" in text
    result = json.loads(out.read_text())
    rows = {r["path"].rsplit("/", 1)[-1]: r for r in result["learners"]}
    assert rows["fall.npz"]["terminated"] == 3 and result["options"]["horizon"] == 60
    assert rows["fall.npz"]["termination"]["mean"] > rows["fall.npz"]["paper"]["mean"] + 1.0
    assert rows["good.npz"]["termination"]["mean"] == rows["good.npz"]["paper"]["mean"]
    assert len(result["comparisons"]) == 2


def test_layouts_with_and_without_final_observations_agree(tmp_path):
    a = read_episodes(_write(tmp_path / "a.npz", final=True))
    starts = np.arange(3) * 40
    b = read_episodes(
        _write(tmp_path / "b.npz", final=False, episode_lengths=None, episode_starts=starts)
    )
    assert [e["observations"].shape for e in a.episodes] == [(40, 3)] * 3
    assert list(b.lengths) == [40, 40, 40]
    np.save(tmp_path / "plain.npy", np.ones((5, 4)))
    p = read_episodes(tmp_path / "plain.npy")
    assert p.plain and p.lengths.tolist() == [5]


BAD = {
    "missing actions": (dict(actions=None), "'actions'"),
    "missing observations": (dict(observations=None), "'observations'"),
    "nan": (dict(actions=np.full((120, 2), np.nan)), "NaN"),
    "wrong rows": (dict(observations=np.ones((50, 3))), "'observations'"),
    "zero length": (dict(episode_lengths=np.array([0, 60, 60])), "length 0"),
    "bad sum": (dict(episode_lengths=np.array([10, 10, 10])), "sums to"),
    "flags shape": (dict(terminations=np.zeros(7, bool)), "'terminations'"),
    "3-D actions": (dict(actions=np.ones((120, 2, 1))), "'actions'"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_every_bad_file_gives_one_clear_error_and_is_not_modified(tmp_path, capsys, case):
    over, needle = BAD[case]
    expert = _write(tmp_path / "expert.npz")
    bad = _write(tmp_path / "bad.npz", **over)
    digest = hashlib.sha256(bad.read_bytes()).hexdigest()
    code, _, err = _run([expert, bad], capsys)
    assert code == 2
    assert str(bad) in err and needle in err and "Traceback" not in err
    assert err.count("\n") == 1
    assert hashlib.sha256(bad.read_bytes()).hexdigest() == digest


def test_mismatched_dimensions_missing_and_unreadable_files(tmp_path, capsys):
    expert = _write(tmp_path / "expert.npz")
    wide = _write(tmp_path / "wide.npz", obs_dim=4)
    code, _, err = _run([expert, wide], capsys)
    assert code == 2 and "wide.npz" in err and "'observations'" in err and "4 columns" in err
    code, _, err = _run([expert, tmp_path / "nope.npz"], capsys)
    assert code == 2 and "does not exist" in err
    (tmp_path / "text.npz").write_text("hello")
    code, _, err = _run([expert, tmp_path / "text.npz"], capsys)
    assert code == 2 and "text.npz" in err
    np.save(tmp_path / "plain.npy", np.ones((5, 5)))
    code, _, err = _run([expert, tmp_path / "plain.npy"], capsys)
    assert code == 2 and "plain" in err
    long = _write(tmp_path / "long.npz", length=80)
    code, _, err = _run([expert, long], capsys)
    assert code == 2 and "horizon" in err


@pytest.mark.parametrize(
    ("option", "needle"),
    [
        (["--reg", "0"], "--reg"),
        (["--every", "0"], "--every"),
        (["--discount", "1.5"], "--discount"),
        (["--horizon", "0"], "--horizon"),
        (["--bootstrap", "0"], "--bootstrap"),
        (["--confidence", "1"], "--confidence"),
        (["--seed", "-1"], "--seed"),
    ],
)
def test_every_bad_option_gives_its_message(tmp_path, capsys, option, needle):
    expert = _write(tmp_path / "expert.npz")
    code, _, err = _run([expert, expert, *option], capsys)
    assert code == 2 and needle in err


def test_output_onto_an_input_is_refused(tmp_path, capsys):
    expert = _write(tmp_path / "expert.npz")
    code, _, err = _run([expert, expert, "--output", expert], capsys)
    assert code == 2 and "overwritten" in err


@pytest.mark.slow  # a fresh interpreter
def test_bare_invocation_is_still_the_demo_and_score_is_a_subcommand(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "occmatch", "score", "--help"], capture_output=True, text=True
    )
    assert out.returncode == 0 and "EXPERT" in out.stdout.upper()


@pytest.mark.slow  # Minari's DataCollector and an environment: a few seconds
def test_reads_a_dataset_written_by_minaris_data_collector(tmp_path, monkeypatch, capsys):
    # the minari extra (minari[create]: the DataCollector needs jax) is part of the
    # README's test install; without it this test fails rather than skipping
    import gymnasium as gym
    import minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    env = minari.DataCollector(gym.make("Pendulum-v1", max_episode_steps=30))
    env.reset(seed=0)
    for _ in range(4):
        done = False
        while not done:
            _, _, term, trunc, _ = env.step(env.action_space.sample())
            done = term or trunc
        env.reset()
    env.create_dataset("occmatch/pendulum-test-v0", algorithm_name="random")
    path = tmp_path / "datasets" / "occmatch" / "pendulum-test-v0"
    f = read_episodes(path)
    assert f.lengths.tolist() == [30] * 4
    assert f.episodes[0]["observations"].shape == (30, 3)
    code, _, err = _run([path, path, "--every", "3", "--bootstrap", "20"], capsys)
    assert code == 0, err


def _one_line_error(code, err, *needles):
    assert code == 2, err
    assert "Traceback" not in err and err.count("\n") == 1 and err.startswith("error: ")
    for needle in needles:
        assert needle in err, err


def test_a_header_asking_for_any_allocation_is_refused(tmp_path, capsys):
    # before: a 192-byte .npy declaring shape (10**12, 7) ended in numpy's
    # "_ArrayMemoryError: Unable to allocate 50.9 TiB" traceback, exit 1
    from tests.npz_files import npy_bytes

    np.save(tmp_path / "expert.npy", np.ones((5, 7)))
    bomb = tmp_path / "bomb.npy"
    bomb.write_bytes(npy_bytes((10**12, 7), data=bytes(64)))
    code, _, err = _run([tmp_path / "expert.npy", bomb], capsys)
    _one_line_error(code, err, "bomb.npy", "declares shape (1000000000000, 7)")
    code, _, err = _run([bomb, tmp_path / "expert.npy"], capsys)
    _one_line_error(code, err, "bomb.npy", "64 bytes")


def test_a_learner_of_the_wrong_width_is_refused_before_it_is_decompressed(
    tmp_path, capsys, monkeypatch
):
    # before: a deflated npz of 4M x 7 zeros took 854 MB before the width error
    import tracemalloc

    from occmatch import _npz
    from tests.npz_files import write_zeros_member

    expert = _write(tmp_path / "expert.npz")
    np.save(tmp_path / "plain.npy", np.ones((5, 5)))
    wide = write_zeros_member(tmp_path / "wide.npz", "x", (1_000_000, 7))
    read = []
    original = _npz.Arrays.read
    monkeypatch.setattr(_npz.Arrays, "read", lambda self, k: read.append(k) or original(self, k))
    tracemalloc.start()
    try:
        code, _, err = _run([tmp_path / "plain.npy", wide], capsys)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    _one_line_error(code, err, "wide.npz", "'array' has 7 columns", "has 5")
    assert peak < 5_000_000 and read == ["array"]  # only the expert's array was read
    code, _, err = _run([expert, wide], capsys)
    _one_line_error(code, err, "wide.npz", "plain (n, d) array", "same form")
    code, _, err = _run([expert, wide, "--max-decompressed-mb", "1"], capsys)
    _one_line_error(code, err, "wide.npz", "field 'x'", "--max-decompressed-mb")
    code, _, err = _run([expert, expert, "--max-decompressed-mb", "0"], capsys)
    _one_line_error(code, err, "--max-decompressed-mb must be positive")


def test_a_stored_member_larger_than_the_file_names_the_member(tmp_path, capsys):
    from tests.npz_files import npy_bytes, write_zip

    expert = _write(tmp_path / "expert.npz")
    bad = write_zip(
        tmp_path / "bad.npz",
        {
            "observations": npy_bytes((123, 3), data=bytes(123 * 3 * 8)),
            "actions": npy_bytes((10**10, 2), data=bytes(80)),
        },
    )
    code, _, err = _run([expert, bad], capsys)
    _one_line_error(code, err, "bad.npz", "field 'actions'", "stored member holds only 80 bytes")


def test_inconsistent_headers_are_refused_before_the_arrays_are_read(tmp_path, monkeypatch):
    from occmatch import _npz
    from occmatch.io import DataError

    path = _write(tmp_path / "bad.npz", terminations=np.zeros(7, bool))
    monkeypatch.setattr(_npz.Arrays, "read", lambda self, k: pytest.fail(f"read {k}"))
    with pytest.raises(DataError, match="'terminations': must have shape \\(120,\\)"):
        read_episodes(path)


@pytest.mark.parametrize(
    "content",
    [bytes(range(40, 104)), b"observations,actions\n0.1,0.2\n"],
    ids=["random bytes", "text"],
)
def test_what_is_not_an_archive_gets_our_message_not_numpys(tmp_path, capsys, content):
    # before: numpy's "Cannot load file containing pickled data when allow_pickle=False"
    expert = _write(tmp_path / "expert.npz")
    (tmp_path / "x.npz").write_bytes(content)
    code, _, err = _run([expert, tmp_path / "x.npz"], capsys)
    _one_line_error(code, err, "x.npz", "not an .npz or .npy archive")
    assert "pickle" not in err


def test_a_fifo_learner_is_refused_not_waited_on(tmp_path, capsys):
    import os
    import threading

    if not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs here")
    expert = _write(tmp_path / "expert.npz")
    fifo = tmp_path / "fifo.npz"
    os.mkfifo(fifo)
    codes = []
    t = threading.Thread(target=lambda: codes.append(main([str(expert), str(fifo)])), daemon=True)
    t.start()
    t.join(10)
    if t.is_alive():  # before: blocked forever; release it before failing
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
        t.join(5)
        pytest.fail("reading a FIFO blocked")
    _one_line_error(codes[0], capsys.readouterr().err, "fifo.npz", "not a regular file")


@pytest.mark.parametrize(
    ("output", "needle"),
    [
        (".", "is a directory"),
        ("expert.npz.d/out.json", "does not exist"),
        ("plain.npy/out.json", "is a file, not a directory"),
        ("plain.npy/deeper/out.json", "is a file, not a directory"),
    ],
)
def test_a_bad_output_is_refused_before_any_scoring(tmp_path, capsys, monkeypatch, output, needle):
    # before: the files were read and scored, and the write failed at the end (or a
    # directory got IsADirectoryError after all the work)
    import occmatch.score

    expert = _write(tmp_path / "expert.npz")
    np.save(tmp_path / "plain.npy", np.ones((5, 5)))
    monkeypatch.setattr(occmatch.score, "read_episodes", lambda *a, **k: pytest.fail("read"))
    code, _, err = _run([expert, expert, "--output", tmp_path / output], capsys)
    _one_line_error(code, err, "--output", needle)


def test_a_p_value_at_the_permutation_bound_is_printed_as_a_bound():
    # before: 1,000 permutations printed "p = 0.0010", a resolution they do not have
    from occmatch.score import format_table

    result = {
        "options": {"confidence": 0.95, "n_boot": 1000, "every": 20, "horizon": None,
                    "discount": None, "reg": 0.01},
        "expert": {"path": "expert.npz", "episodes": 4},
        "learners": [],
        "comparisons": [
            {"a": "a.npz", "b": "b.npz", "metric": "paper", "difference": 0.1, "ci": [0.05, 0.15],
             "p_value": 1 / 1001, "significant": True, "alpha": 0.05, "paired": False},
            {"a": "a.npz", "b": "c.npz", "metric": "paper", "difference": 0.01, "ci": [-0.1, 0.1],
             "p_value": 0.4, "significant": False, "alpha": 0.05, "paired": False},
        ],
        "seconds": 1.0,
    }  # fmt: skip
    text = format_table(result)
    assert "p <= 0.001 (significant" in text and "p = 0.0010" not in text
    assert "p = 0.4000 (not significant" in text


def _learner_set(tmp_path):
    """An expert and three learners: one that falls, two of the same file name."""
    expert = _write(tmp_path / "expert-demonstrations-of-a-hopper.npz", n_eps=4, length=60)
    (tmp_path / "seed-0").mkdir()
    (tmp_path / "seed-1").mkdir()
    return expert, [
        _write(tmp_path / "seed-0" / "learner-episodes.npz", length=60, final=False),
        _write(tmp_path / "seed-1" / "learner-episodes.npz", length=60),
        _write(tmp_path / "a-learner-whose-episodes-all-end-in-a-fall.npz", length=20,
               terminate=(0, 1, 2)),
    ]  # fmt: skip


def test_the_table_fits_100_columns_and_the_json_keeps_every_field(tmp_path, capsys):
    # before: a table 178 characters wide (five metrics with intervals on one row)
    expert, learners = _learner_set(tmp_path)
    out = tmp_path / "out.json"
    code, text, err = _run(
        [expert, *learners, "--every", "5", "--bootstrap", "20", "--output", out], capsys
    )
    assert code == 0, err
    lines = text.splitlines()
    assert max(map(len, lines)) <= 100, max(lines, key=len)
    # the learners are told apart by their directories, every metric is shown
    assert "seed-0/learner-episodes.npz" in text and "seed-1/learner-episodes.npz" in text
    for metric in ("paper", "termination", "discounted", "wasserstein", "mmd", "pairwise"):
        assert metric in text
    result = json.loads(out.read_text())
    assert set(result) == {"options", "expert", "learners", "comparisons", "seconds"}
    assert set(result["options"]) == {
        "features", "normalize", "reg", "seed", "every", "horizon", "discount", "n_boot",
        "confidence",
    }  # fmt: skip
    assert [r["path"] for r in result["learners"]] == [str(p) for p in learners]
    for row in result["learners"]:
        assert {"path", "episodes", "mean_length", "terminated"} <= set(row)
        for metric in ("paper", "termination", "discounted", "wasserstein", "mmd"):
            assert set(row[metric]) == {"mean", "std", "ci", "per_episode"}
            assert len(row[metric]["per_episode"]) == row["episodes"]
    assert len(result["comparisons"]) == 2 * 3  # three pairs, two metrics each
    for c in result["comparisons"]:
        assert set(c) == {
            "a", "b", "metric", "difference", "ci", "p_value", "significant", "alpha", "paired"
        }  # fmt: skip


def test_progress_goes_to_stderr_a_line_per_stage_and_quiet_silences_it(tmp_path, capsys):
    expert, learners = _learner_set(tmp_path)
    args = [expert, *learners[:2], "--every", "5", "--bootstrap", "20"]
    code, text, err = _run(args, capsys)
    assert code == 0, err
    stages = err.splitlines()
    # not a terminal: one line per stage (five metrics of two learners, two comparisons)
    assert len(stages) == 2 * 4 + 2, err  # no termination-aware solves: nothing terminated
    assert stages[0].endswith("learner 1/2 seed-0/learner-episodes.npz (3 episodes): paper")
    assert any(
        s.endswith("learner 2/2 seed-1/learner-episodes.npz (3 episodes): mmd") for s in stages
    )
    assert stages[-1].endswith(": termination") and "comparing" in stages[-1]
    assert "\r" not in err and "learner 1/2" not in text and "comparing" not in text
    code, quiet, err = _run([*args, "--quiet"], capsys)
    assert code == 0 and err == ""
    assert quiet.replace(quiet.splitlines()[-1], "") == text.replace(text.splitlines()[-1], "")


def test_progress_on_a_terminal_rewrites_one_status_line_and_erases_it():
    import io

    from occmatch.score import StatusLine

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    stream = Terminal()
    progress = StatusLine(stream)
    assert progress.live
    progress("learner 1/1 a.npz (3 episodes): wasserstein", 0, 3)
    progress("learner 1/1 a.npz (3 episodes): wasserstein", 2, 3)
    progress("comparing a.npz - b.npz: paper", 0, 1)
    progress.close()
    shown = stream.getvalue()
    assert "\n" not in shown and shown.count("\r") == 4 and shown.endswith("\r\x1b[K")
    assert "wasserstein 0/3" in shown and "wasserstein 2/3" in shown
    assert "paper 0/1" not in shown and "comparing a.npz - b.npz: paper\x1b[K" in shown
    log = io.StringIO()
    progress = StatusLine(log)
    progress("wasserstein", 0, 3)
    progress("wasserstein", 1, 3)
    progress.close()
    assert not progress.live and log.getvalue().count("\n") == 1


def test_long_names_and_paths_are_cut_to_the_width():
    from occmatch.score import METRICS, format_table

    long = "/data/" + "x" * 150 + "/expert.npz"
    cell = {"mean": 0.1234, "std": 0.01, "ci": [0.1, 0.2], "per_episode": [0.1234]}
    names = ["a" * 80 + "-first.npz", "a" * 80 + "-second.npz"]
    result = {
        "options": {"confidence": 0.95, "n_boot": 1000, "every": 20, "horizon": 1000,
                    "discount": 0.99, "reg": 0.01},
        "expert": {"path": long, "episodes": 32},
        "learners": [{"path": n, "episodes": 1, "mean_length": 1000.0, "terminated": 0,
                      **{m: cell for m in METRICS}} for n in names],
        "comparisons": [{"a": names[0], "b": names[1], "metric": "paper", "difference": -0.01,
                         "ci": [-0.02, 0.0], "p_value": 0.04, "significant": False,
                         "alpha": 0.01, "paired": True}],
        "seconds": 1.0,
    }  # fmt: skip
    lines = format_table(result).splitlines()
    assert max(map(len, lines)) <= 100
    assert lines[0].startswith("expert: …") and lines[0].endswith("x/expert.npz")
    # each name keeps its start and its end, so the two stay distinct: in the learners'
    # table, in each metric's rows and in the comparison's heading
    for end in ("-first.npz", "-second.npz"):
        assert sum(end in line for line in lines) == 1 + len(METRICS) + 1
