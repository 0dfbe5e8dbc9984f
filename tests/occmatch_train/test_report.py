"""The sweep report: tables (Markdown, LaTeX), published values, figures, the index."""

import json
import re
from pathlib import Path

import numpy as np
import pytest

import occmatch
from occmatch_train.__main__ import main
from occmatch_train.algos.bc import COLUMNS as BC_COLUMNS
from occmatch_train.algos.gail import COLUMNS as GAIL_COLUMNS
from occmatch_train.algos.sil import COLUMNS as SIL_COLUMNS
from occmatch_train.cli import config_to_json, make_config
from occmatch_train.config import AIRLConfig, BCConfig, GAILConfig, SILConfig
from occmatch_train.evaluation import HEADLINE_FIELDS
from occmatch_train.published import env_name, published
from occmatch_train.report import write_report

PNG = b"\x89PNG\r\n\x1a\n"
KINDS = {
    "sil": (SILConfig, {"cost": "learned"}, SIL_COLUMNS),
    "sil-fixed": (SILConfig, {"cost": "fixed"}, SIL_COLUMNS),
    "gail": (GAILConfig, {}, GAIL_COLUMNS),
    "airl": (AIRLConfig, {}, GAIL_COLUMNS),
    "bc": (BCConfig, {}, BC_COLUMNS),
}


def _trial(sweep: Path, method, traj, seed, *, metric, ret, iterations=3, evaluated=True):
    """A finished trial's files, made by hand: config, progress log, evaluation."""
    cls, extra, columns = KINDS[method]
    cfg = make_config(cls, trajectories=traj, seed=seed, **extra)
    d = sweep / "runs" / f"{method}-Hopper-v5-traj{traj}-seed{seed}"
    d.mkdir(parents=True)
    (d / "config.json").write_text(config_to_json(cfg))
    rows = []
    for k in range(iterations):
        row = dict.fromkeys(columns, 0.5)
        row.update(iteration=k, time_iteration_s=2.0, wall_s=2.0 * (k + 1))
        if "env_steps" in columns:
            row.update(env_steps=1000 * (k + 1), episodes=3, return_mean=ret * (k + 1) / iterations)
            row["sinkhorn_fixed"] = metric + 0.1 * (iterations - 1 - k)
        rows.append(row)
    (d / "progress.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    if evaluated:
        ev = dict.fromkeys(HEADLINE_FIELDS, 0.0)
        ev.update(return_mean=ret, sinkhorn_mean=metric, iteration=iterations - 1, episodes=50)
        ev["converged"] = True
        (d / "evaluation.json").write_text(json.dumps(ev))
    return d


@pytest.fixture
def sweep(tmp_path):
    s = tmp_path / "sweep"
    for seed, m in zip((1, 2, 3), (0.05, 0.06, 0.07), strict=True):
        _trial(s, "sil", 4, seed, metric=m, ret=3000 + 100 * (seed - 1))
    for seed, m in zip((1, 2), (0.08, 0.10), strict=True):
        _trial(s, "gail", 4, seed, metric=m, ret=3380 + 20 * seed)
    _trial(s, "bc", 4, 1, metric=0.04, ret=3460)
    _trial(s, "sil", 2, 1, metric=0.07, ret=3300)
    for seed in (1, 2):
        _trial(s, "sil-fixed", 2, seed, metric=0.5 + 0.1 * seed, ret=500.0 * seed)
    _trial(s, "airl", 4, 1, metric=0.2, ret=100, evaluated=False)  # still training
    (s / "failures").mkdir()
    (s / "failures" / "gail-Hopper-v5-traj8-seed1.json").write_text("{}")
    return s


TABLE1 = """\
### Table 1: Sinkhorn metric

Test Sinkhorn metric (fixed cosine cost; smaller is closer): mean ± standard deviation over \
seeds (number of seeds), each seed the mean over its test episodes; the paper's values (-v2 \
environments) are mean ± standard deviation over its 50 test episodes. The best of each row \
in bold.

| Environment | Trajectories | BC | GAIL | SIL | paper BC | paper GAIL | paper AIRL | paper SIL |
|---|---|---|---|---|---|---|---|---|
| Hopper-v5 | 2 | - | - | 0.0700 ± 0.0000 (1) | 0.467 ± 0.009 | 0.098 ± 0.003 | \
**0.069 ± 0.001** | 0.073 ± 0.001 |
| Hopper-v5 | 4 | **0.0400 ± 0.0000** (1) | 0.0900 ± 0.0100 (2) | 0.0600 ± 0.0082 (3) | \
0.408 ± 0.080 | 0.120 ± 0.010 | **0.066 ± 0.009** | 0.082 ± 0.010 |
"""


def test_table1_renders_the_golden_markdown(sweep):
    out = write_report(sweep, evaluate=False)
    text = (sweep / "report" / "table1-sinkhorn.md").read_text()
    assert text.startswith(TABLE1 + "\n### Table 1: Sinkhorn metric: interquartile mean")
    assert out["index"] == str(sweep / "report" / "index.md")


def test_iqm_cells_are_occmatch_aggregate_and_the_best_is_marked(sweep):
    write_report(sweep, evaluate=False, seed=3)
    text = (sweep / "report" / "table1-sinkhorn.md").read_text()
    iqm_part = text.split("interquartile mean over seeds", 1)[1]
    agg = occmatch.aggregate(np.array([0.05, 0.06, 0.07]), seed=3)
    sil = f"{agg.iqm:.4f} [{agg.iqm_ci[0]:.4f}, {agg.iqm_ci[1]:.4f}]"
    assert "| Hopper-v5 | 4 | **0.0400** [0.0400, 0.0400] | " in iqm_part
    assert sil in iqm_part and f"**{sil}" not in iqm_part
    # returns: larger is better, so BC's 3460 is the best of its row
    ret = (sweep / "report" / "table2-return.md").read_text()
    row = next(line for line in ret.splitlines() if line.startswith("| Hopper-v5 | 4 |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[2:5] == ["**3460.0 ± 0.0** (1)", "3410.0 ± 10.0 (2)", "3100.0 ± 81.6 (3)"]
    assert cells[5:] == ["659.51 ± 166.32", "3206.85 ± 1.56", "**3353.75 ± 1.67**",
                         "3325.66 ± 4.24"]  # fmt: skip


def test_published_values_appear_in_tables_3_and_4(sweep):
    write_report(sweep, evaluate=False)
    experts = (sweep / "report" / "table3-experts.md").read_text()
    assert "| Hopper-v5 | 3460.2 ± 12.4 (50) | 0.0387 ± 0.0046 (4) | 3354.74 ± 1.87 |" in experts
    ablation = (sweep / "report" / "table4-ablation.md").read_text()
    ret_row = "| Hopper-v5 | 2 | 750.0 ± 250.0 (2) | **3300.0 ± 0.0** (1) | 264.72 ± 1.28 | "
    assert ret_row + "**3376.70 ± 2.45** |" in ablation
    met_row = "| Hopper-v5 | 2 | 0.6500 ± 0.0500 (2) | **0.0700 ± 0.0000** (1) | "
    assert met_row + "**0.036 ± 0.007** | 0.073 ± 0.001 |" in ablation
    assert "Hopper-v5 | 4 | - | 0.0600 ± 0.0082 (3) | - | 0.082 ± 0.010" in ablation


def test_published_module():
    assert published("sinkhorn", "Walker2d-v5", 4, "airl") == (0.036, 0.002)
    assert published("return", "Humanoid-v5", 8, "sil") == (4456.09, 2707.92)
    assert published("sinkhorn", "Humanoid-v5", 32, "sil-fixed") == (0.835, 0.012)
    assert published("return", "Hopper-v5", 4, "sil-fixed") is None  # ablation: 2, 8, 32
    assert published("return", "Swimmer-v5", 4, "sil") is None
    assert env_name("Ant-v5") == "Ant" and env_name("Custom") == "Custom"
    with pytest.raises(ValueError, match="quantity"):
        published("wasserstein", "Hopper-v5", 4, "sil")


def test_latex_tables_are_well_formed(sweep):
    write_report(sweep, evaluate=False)
    for tex_path in sorted((sweep / "report").glob("*.tex")):
        tex = tex_path.read_text()
        assert tex.startswith("% needs \\usepackage{booktabs}\n")
        assert tex.count(r"\begin{table}") == tex.count(r"\end{table}") >= 1
        assert tex.count(r"\begin{tabular}") == tex.count(r"\end{tabular}")
        body = tex.split("\n", 1)[1].replace(" & ", "")  # after the leading % comment
        assert "±" not in tex and not re.search(r"(?<!\\)[_%&#<>](?![^$]*\$)", body)
        for table in tex.split(r"\begin{tabular}{")[1:]:
            ncols = len(table.split("}", 1)[0])
            body = table.split(r"\midrule", 1)[1].split(r"\bottomrule", 1)[0]
            head = table.split(r"\toprule", 1)[1].split(r"\midrule", 1)[0]
            for line in [head, *body.strip().splitlines()]:
                assert line.strip().endswith(r"\\") and line.count(" & ") == ncols - 1, line
                assert line.count("$") % 2 == 0, line
    tex1 = (sweep / "report" / "table1-sinkhorn.tex").read_text()
    assert r"$\mathbf{0.0400 \pm 0.0000}$ (1)" in tex1 and r"$\mathbf{0.066 \pm 0.009}$" in tex1
    assert r"\label{tab:sinkhorn}" in tex1 and r"95\% stratified" in tex1


def test_index_links_every_output_and_names_what_is_missing(sweep):
    write_report(sweep, evaluate=False)
    report = sweep / "report"
    index = (report / "index.md").read_text()
    links = re.findall(r"\]\(([^)]+)\)", index)
    names = {"table1-sinkhorn.md", "table1-sinkhorn.tex", "table2-return.md", "table3-experts.md",
             "table4-ablation.md", "trials.md", "figures/sinkhorn-hopper-v5.png",
             "figures/return-hopper-v5.png"}  # fmt: skip
    assert names <= set(links)
    for link in links:
        assert (report / link).is_file(), link
    for png in report.glob("figures/*.png"):
        assert png.read_bytes()[:8] == PNG and png.stat().st_size > 5000
    assert "9 evaluated trials" in index and "1 unfinished" in index
    assert "airl-Hopper-v5-traj4-seed1" in index  # unfinished: no evaluation yet
    assert "gail-Hopper-v5-traj8-seed1" in index  # its failure record
    # SIL with the fixed cost logs the plain distance in sinkhorn_fixed: no note
    assert "The panel of SIL with the fixed cost" not in index
    trials = (report / "trials.md").read_text()
    assert trials.count("| sil-Hopper-v5-traj4-seed") == 3 and "airl-Hopper" not in trials


def _as_logged_before_sinkhorn_trained(run_dir: Path) -> None:
    """Drop the column from a trial's log: a fixed-cost SIL run of an earlier trainer,
    whose sinkhorn_fixed is the distance that trained it."""
    log = run_dir / "progress.jsonl"
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    for r in rows:
        del r["sinkhorn_trained"]
    log.write_text("".join(json.dumps(r) + "\n" for r in rows))


@pytest.mark.parametrize("form", ["absorbing", "paper"])
def test_the_absorbing_note_is_for_absorbing_runs_of_the_earlier_trainer(tmp_path, form):
    s = tmp_path / "s"
    d = _trial(s, "sil-fixed", 2, 1, metric=0.5, ret=500.0)
    cfg = json.loads((d / "config.json").read_text())
    (d / "config.json").write_text(json.dumps({**cfg, "reward_form": form}))
    write_report(s, evaluate=False)
    note = "The panel of SIL with the fixed cost shows the distance that trained it"
    assert note not in (s / "report" / "index.md").read_text()  # the current columns
    _as_logged_before_sinkhorn_trained(d)
    write_report(s, evaluate=False)
    assert (note in (s / "report" / "index.md").read_text()) == (form == "absorbing")


RANKING = """\
### Ranking: the Sinkhorn metric against the return

Methods best first by their mean test Sinkhorn metric over seeds (smallest first) and by \
their mean test return (largest first); Kendall's tau-b between the two orders over the \
methods' means and over the row's trials (1: the metric ranks as the return does); the \
paper's orders and tau from its published means of the same methods.

| Environment | Trajectories | by metric | by return | tau (means) | tau (trials) \
| paper by metric | paper by return | paper tau |
|---|---|---|---|---|---|---|---|---|
| Hopper-v5 | 2 | SIL > SIL (fixed cost) | SIL > SIL (fixed cost) | 1.00 | 0.33 | \
SIL (fixed cost) > SIL | SIL > SIL (fixed cost) | -1.00 |
| Hopper-v5 | 4 | BC > SIL > GAIL | BC > GAIL > SIL | 0.33 | -0.33 | SIL > GAIL > BC | \
SIL > GAIL > BC | 1.00 |
"""


def test_ranking_renders_the_golden_markdown(sweep):
    # traj 4: by the means BC is first both ways, SIL and GAIL swap (tau 1/3); over the
    # six trials 5 pairs agree and 10 disagree (tau -1/3)
    write_report(sweep, evaluate=False)
    assert (sweep / "report" / "ranking.md").read_text() == RANKING
    tex = (sweep / "report" / "ranking.tex").read_text()
    assert r"\label{tab:ranking}" in tex and "SIL (fixed cost) $>$ SIL" in tex
    assert r"& $-1.00$ \\" in tex


def test_trials_of_the_sweep_without_a_run_directory_are_named_not_started(sweep, capsys):
    listing = [{"name": d.name} for d in sorted((sweep / "runs").iterdir())]
    listing += [{"name": "gail-Hopper-v5-traj8-seed1"}, {"name": "bc-Hopper-v5-traj8-seed2"}]
    (sweep / "trials.json").write_text(json.dumps(listing))
    assert main(["report", str(sweep), "--no-evaluate"]) == 0
    assert "(1 unfinished, 2 not started)" in capsys.readouterr().out
    index = (sweep / "report" / "index.md").read_text()
    assert (
        "- Not started (2 trials of the sweep's trials.json without a run directory): "
        "gail-Hopper-v5-traj8-seed1, bc-Hopper-v5-traj8-seed2\n"
    ) in index
    # without trials.json (a directory of runs gathered by hand) nothing is said
    (sweep / "trials.json").unlink()
    assert write_report(sweep, evaluate=False)["not_started"] == []
    assert "Not started" not in (sweep / "report" / "index.md").read_text()


def test_a_sweep_without_the_ablation_or_rollouts(tmp_path):
    s = tmp_path / "s"
    _trial(s, "bc", 2, 1, metric=0.3, ret=1000)
    out = write_report(s, tmp_path / "out", evaluate=False)
    names = sorted(Path(f).name for f in out["files"])
    assert names == ["index.md", "table1-sinkhorn.md", "table1-sinkhorn.tex", "table2-return.md",
                     "table2-return.tex", "table3-experts.md", "table3-experts.tex",
                     "trials.md"]  # fmt: skip
    index = (tmp_path / "out" / "index.md").read_text()
    assert "no trial of SIL with the fixed cost" in index and "no training curves" in index


def test_report_evaluates_a_finished_trial_without_evaluation(tmp_path, capsys):
    s = tmp_path / "s"
    run_dir = s / "runs" / "bc-Hopper-v5-traj2-seed1"
    argv = ["bc", "--trajectories", "2", "--seed", "1", "--iterations", "2", "--patience", "0",
            "--num-envs", "1", "--final-eval-episodes", "1", "--no-progress",
            "--run-dir", str(run_dir)]  # fmt: skip
    assert main(argv) == 0
    (run_dir / "evaluation.json").unlink()
    capsys.readouterr()
    assert main(["report", str(s)]) == 0
    out = capsys.readouterr().out
    assert "evaluated bc-Hopper-v5-traj2-seed1: return" in out and "(1 test episodes)" in out
    assert f"report of 1 evaluated trials (0 unfinished): {s / 'report' / 'index.md'}" in out
    ev = json.loads((run_dir / "evaluation.json").read_text())
    assert ev["episodes"] == 1 and ev["iteration"] == 1
    assert "(1 evaluated by this report)" in (s / "report" / "index.md").read_text()
    # a second report finds it evaluated
    assert main(["report", str(s), "--output", str(tmp_path / "again")]) == 0
    assert "evaluated bc" not in capsys.readouterr().out


def test_report_errors_are_one_line_and_exit_2(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "runs" in err and "does not exist" in err
    _trial(tmp_path, "sil", 4, 1, metric=0.1, ret=1, evaluated=False)
    assert main(["report", str(tmp_path)]) == 2
    assert "no trial" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["report"])
    assert "sweep_dir is required" in capsys.readouterr().err
