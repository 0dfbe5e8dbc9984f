"""The demo (``python -m occmatch``): learners of decreasing quality, ranked as they are."""

import pytest

from occmatch.__main__ import demo


@pytest.mark.slow  # about 10 s: four learners, every distance
def test_demo_ranks_the_learners_and_shows_what_termination_changes(capsys):
    assert demo([]) == 0
    out = capsys.readouterr().out
    rows = {}
    for line in out.splitlines():
        for name in ("close imitator", "rough imitator", "early faller", "random policy"):
            if line.startswith(name):
                values = line[len(name) :].split()
                # len, sinkhorn, [ci_low, ci_high], term-aware, discounted, divergence, ...
                rows[name] = {"sinkhorn": float(values[1]), "term": float(values[4])}
    assert len(rows) == 4, out
    close, rough, faller, random = (rows[k] for k in rows)
    # the paper's metric ranks the imitators by quality, the random policy last
    assert close["sinkhorn"] < rough["sinkhorn"] < random["sinkhorn"]
    # it places the early faller next to the close imitator; the termination-aware
    # metric sees the fall and puts it behind the rough imitator
    assert faller["sinkhorn"] < rough["sinkhorn"]
    assert faller["term"] > rough["term"] > close["term"]
    assert close["term"] == close["sinkhorn"]  # nothing terminates: the same value
    assert "termination-aware metric sees that it falls" in out
