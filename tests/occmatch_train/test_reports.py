import pytest

from occmatch_train.algos.expert import CSV_FIELDS
from occmatch_train.plots import plot_progress, read_progress


def _csv(path, rows):
    lines = [",".join(CSV_FIELDS)]
    for i in range(rows):
        values = {k: float(i) for k in CSV_FIELDS}
        values["env_steps"] = 1000.0 * (i + 1)
        lines.append(",".join(str(values[k]) for k in CSV_FIELDS))
    path.write_text("\n".join(lines) + "\n")
    return path


def test_read_and_plot_progress(tmp_path):
    a = _csv(tmp_path / "a.csv", 5)
    b = _csv(tmp_path / "b.csv", 3)
    cols = read_progress(a)
    assert set(CSV_FIELDS) == set(cols) and cols["env_steps"].tolist()[-1] == 5000.0
    out = plot_progress([a, b], tmp_path / "fig" / "curve.png", labels=["a", "b"], title="t")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_progress_bad_input(tmp_path):
    a = _csv(tmp_path / "a.csv", 2)
    with pytest.raises(ValueError, match="labels"):
        plot_progress([a], tmp_path / "x.png", labels=["a", "b"])
    with pytest.raises(ValueError, match="at least one"):
        plot_progress([], tmp_path / "x.png")
    with pytest.raises(FileNotFoundError):
        read_progress(tmp_path / "missing.csv")
    empty = _csv(tmp_path / "e.csv", 0)
    with pytest.raises(ValueError, match="no rows"):
        read_progress(empty)
