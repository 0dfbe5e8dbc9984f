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
from occmatch_train.sweep_report import write_report

PNG = b"\x89PNG\r\n\x1a\n"
KINDS = {
    "sil": (SILConfig, {"cost": "learned"}, SIL_COLUMNS),
    "sil-fixed": (SILConfig, {"cost": "fixed"}, SIL_COLUMNS),
    "gail": (GAILConfig, {}, GAIL_COLUMNS),
    "airl": (AIRLConfig, {}, GAIL_COLUMNS),
    "bc": (BCConfig, {}, BC_COLUMNS),
}


def _trial(sweep: Path, method, traj, seed, *, metric, ret, iterations=3, evaluated=True,
           extra=None, env="Hopper-v5"):  # fmt: skip
    """A finished trial's files, made by hand: config, progress log, evaluation (its keys
    updated from ``extra``)."""
    cls, options, columns = KINDS[method]
    cfg = make_config(cls, trajectories=traj, seed=seed, env_id=env, **options)
    d = sweep / "runs" / f"{method}-{env}-traj{traj}-seed{seed}"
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
        ev.update(extra or {})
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
| Environment | Trajectories | BC | GAIL | SIL | paper BC | paper GAIL | paper AIRL | paper SIL |
|---|---|---|---|---|---|---|---|---|
| Hopper-v5 | 2 | - | - | 0.0700 (1) | 0.467 ± 0.009 | 0.098 ± 0.003 | 0.069 ± 0.001 | \
0.073 ± 0.001 |
| Hopper-v5 | 4 | 0.0400 (1) | 0.0900 [0.0800, 0.1000] (2) | 0.0600 [0.0500, 0.0700] (3) | \
0.408 ± 0.080 | 0.120 ± 0.010 | 0.066 ± 0.009 | 0.082 ± 0.010 |
"""


def test_table1_renders_the_golden_markdown(sweep):
    # trials without per-episode values: the intervals resample the seeds' means, a single
    # seed shows its value alone, nothing is tested and so nothing is in bold
    out = write_report(sweep, evaluate=False, floors={})
    text = (sweep / "report" / "table1-sinkhorn.md").read_text()
    head, rest = text.split("\n\n| Environment", 1)
    assert ("| Environment" + rest).startswith(
        TABLE1 + "\n### Table 1: Sinkhorn metric: interquartile mean"
    )
    caption = head.split("\n\n", 1)[1]
    assert caption.startswith(
        "Test Sinkhorn metric (fixed cosine cost; smaller is closer): mean over seeds of each "
        "seed's mean over its test episodes [95% interval] (number of seeds). The interval is "
        "a two-level bootstrap: the seeds resampled with replacement, then each drawn seed's "
        "test episodes with replacement"
    )
    assert "The trials do not record their protocol" in caption
    assert "†" not in caption  # no expert floor, no mark
    assert "not in bold: without their episodes nothing tests them." in caption
    assert "± 0.0000" not in text and "**" not in text
    assert out["index"] == str(sweep / "report" / "index.md")


def test_iqm_cells_are_occmatch_aggregate_and_nothing_untested_is_bold(sweep):
    write_report(sweep, evaluate=False, seed=3, floors={})
    text = (sweep / "report" / "table1-sinkhorn.md").read_text()
    iqm_part, resolution = text.split("interquartile mean over seeds", 1)[1].split(
        "### Table 1: Sinkhorn metric: resolution", 1
    )
    agg = occmatch.aggregate(np.array([0.05, 0.06, 0.07]), seed=3)
    sil = f"{agg.iqm:.4f} [{agg.iqm_ci[0]:.4f}, {agg.iqm_ci[1]:.4f}]"
    assert "| Hopper-v5 | 4 | 0.0400 [0.0400, 0.0400] | " in iqm_part and sil in iqm_part
    ret = (sweep / "report" / "table2-return.md").read_text()
    row = next(line for line in ret.splitlines() if line.startswith("| Hopper-v5 | 4 |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    # the mean over seeds; two seeds (3400, 3420) resampled: their interval is [3400, 3420]
    assert cells[2:5] == ["3460.0 (1)", "3410.0 [3400.0, 3420.0] (2)",
                          "3100.0 [3000.0, 3200.0] (3)"]  # fmt: skip
    # the paper's values as published, none in bold
    assert cells[5:] == ["659.51 ± 166.32", "3206.85 ± 1.56", "3353.75 ± 1.67",
                         "3325.66 ± 4.24"]  # fmt: skip
    assert "| Hopper-v5 | 4 | - | - | - (no per-episode values) |" in resolution


def test_published_values_appear_in_tables_3_and_4(sweep):
    write_report(sweep, evaluate=False, floors={})
    experts = (sweep / "report" / "table3-experts.md").read_text()
    assert "| Hopper-v5 | 3460.2 ± 12.4 (50) | 0.0387 ± 0.0046 (4) | 3354.74 ± 1.87 |" in experts
    ablation = (sweep / "report" / "table4-ablation.md").read_text()
    ret_row = "| Hopper-v5 | 2 | 750.0 [500.0, 1000.0] (2) | 3300.0 (1) | 264.72 ± 1.28 | "
    assert ret_row + "3376.70 ± 2.45 |" in ablation
    met_row = "| Hopper-v5 | 2 | 0.6500 [0.6000, 0.7000] (2) | 0.0700 (1) | "
    assert met_row + "0.036 ± 0.007 | 0.073 ± 0.001 |" in ablation
    assert "Hopper-v5 | 4 | - | 0.0600 [0.0500, 0.0700] (3) | - | 0.082 ± 0.010" in ablation


def test_published_module():
    assert published("sinkhorn", "Walker2d-v5", 4, "airl") == (0.036, 0.002)
    assert published("return", "Humanoid-v5", 8, "sil") == (4456.09, 2707.92)
    assert published("sinkhorn", "Humanoid-v5", 32, "sil-fixed") == (0.835, 0.012)
    assert published("return", "Hopper-v5", 4, "sil-fixed") is None  # ablation: 2, 8, 32
    assert published("return", "Swimmer-v5", 4, "sil") is None
    assert env_name("Ant-v5") == "Ant" and env_name("Custom") == "Custom"
    with pytest.raises(ValueError, match="quantity"):
        published("wasserstein", "Hopper-v5", 4, "sil")


def _check_latex(report: Path) -> None:
    """Every .tex file of a report: balanced floats, escaped text, one cell per column."""
    paths = sorted(report.glob("*.tex"))
    assert paths
    for tex_path in paths:
        tex = tex_path.read_text()
        assert tex.startswith("% needs \\usepackage{booktabs}\n")
        assert tex.count(r"\begin{table}") == tex.count(r"\end{table}") >= 1
        assert tex.count(r"\begin{tabular}") == tex.count(r"\end{tabular}")
        body = tex.split("\n", 1)[1].replace(" & ", "")  # after the leading % comment
        assert not {"±", "†", "≈"} & set(tex), tex_path
        assert not re.search(r"(?<!\\)[_%&#<>](?![^$]*\$)", body), tex_path
        for table in tex.split(r"\begin{tabular}{")[1:]:
            ncols = len(table.split("}", 1)[0])
            body = table.split(r"\midrule", 1)[1].split(r"\bottomrule", 1)[0]
            head = table.split(r"\toprule", 1)[1].split(r"\midrule", 1)[0]
            for line in [head, *body.strip().splitlines()]:
                assert line.strip().endswith(r"\\") and line.count(" & ") == ncols - 1, line
                assert line.count("$") % 2 == 0, line


def test_latex_tables_are_well_formed(sweep):
    write_report(sweep, evaluate=False, floors={})
    _check_latex(sweep / "report")
    tex1 = (sweep / "report" / "table1-sinkhorn.tex").read_text()
    assert r"& $0.0400$ (1) & $0.0900$ [$0.0800$, $0.1000$] (2) & " in tex1
    assert r"$0.066 \pm 0.009$" in tex1 and r"\mathbf" not in tex1
    assert r"\label{tab:sinkhorn}" in tex1 and r"95\% stratified" in tex1
    assert r"\label{tab:sinkhorn-resolution}" in tex1


def test_index_links_every_output_and_names_what_is_missing(sweep):
    write_report(sweep, evaluate=False)
    report = sweep / "report"
    index = (report / "index.md").read_text()
    links = re.findall(r"\]\(([^)]+)\)", index)
    names = {"table1-sinkhorn.md", "table1-sinkhorn.tex", "table2-return.md", "table3-experts.md",
             "table4-ablation.md", "trials.md", "figures/sinkhorn-hopper-v5.png",
             "figures/return-hopper-v5.png", "figures/metric-return.png"}  # fmt: skip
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
methods' means [95% interval of a two-level bootstrap: each method's seeds resampled with \
replacement, then each drawn seed's test episodes, an episode's metric and return together; \
percentiles over the 2000 resamples where tau is defined, seeded by the report's seed] and \
over the row's trials (1: the metric ranks as the return does); the paper's orders and tau \
from its published means of the same methods.

| Environment | Trajectories | by metric | by return | tau (means) [95% CI] | tau (trials) \
| paper by metric | paper by return | paper tau |
|---|---|---|---|---|---|---|---|---|
| Hopper-v5 | 2 | SIL > SIL (fixed cost) | SIL > SIL (fixed cost) | 1.00 [1.00, 1.00] | 0.33 | \
SIL (fixed cost) > SIL | SIL > SIL (fixed cost) | -1.00 |
| Hopper-v5 | 4 | BC > SIL > GAIL | BC > GAIL > SIL | 0.33 [0.33, 0.33] | -0.33 | \
SIL > GAIL > BC | SIL > GAIL > BC | 1.00 |
"""


def test_ranking_renders_the_golden_markdown(sweep):
    # traj 4: by the means BC is first both ways, SIL and GAIL swap (tau 1/3); over the
    # six trials 5 pairs agree and 10 disagree (tau -1/3). Resampling the seeds never
    # changes the orders of the means (GAIL's two seeds are both above every SIL seed in
    # metric and in return), so the interval is the point.
    write_report(sweep, evaluate=False)
    assert (sweep / "report" / "ranking.md").read_text() == RANKING
    tex = (sweep / "report" / "ranking.tex").read_text()
    assert r"\label{tab:ranking}" in tex and "SIL (fixed cost) $>$ SIL" in tex
    assert r"& $-1.00$ \\" in tex and r"$0.33$ [$0.33$, $0.33$]" in tex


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
    # BC has no training curves; its test values are in the tables and the scatter figure
    assert names == ["index.md", "metric-return.png", "table1-sinkhorn.md", "table1-sinkhorn.tex",
                     "table2-return.md", "table2-return.tex", "table3-experts.md",
                     "table3-experts.tex", "trials.md"]  # fmt: skip
    index = (tmp_path / "out" / "index.md").read_text()
    assert "no trial of SIL with the fixed cost" in index and "no training curves" in index
    assert "(figures/metric-return.png)" in index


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


# ---------------------------------------------------------------------- a planted sweep
# Per-episode metrics and returns drawn from known distributions: BC, GAIL and the
# expert's floor from one, SIL from a clearly shifted one; three seeds of 50 test
# episodes each. Every perturbed return is a linear function of the episode's
# deterministic metric: decreasing (stochastic, noise 0.1: the metric orders the methods
# exactly as the perturbed return does, tau 1 in every resample) or increasing (noise 0.2:
# tau -1).

TRUE_METRIC = {"bc": 0.05, "gail": 0.05, "sil": 0.09, "expert": 0.05}
TRUE_RETURN = {"bc": 3400.0, "gail": 3400.0, "sil": 2000.0, "expert": 3400.0}
PERTURBED_RETURN = {"stochastic": (5000.0, -20000.0), "noise_0.1": (4000.0, -10000.0),
                    "noise_0.2": (1000.0, 10000.0)}  # fmt: skip
EPISODES = 50
CELL = re.compile(r"^(?P<m>-?\d+\.\d+)(?: \[(?P<lo>-?\d+\.\d+), (?P<hi>-?\d+\.\d+)\])?"
                  r"(?: \((?P<n>\d+)\))?(?P<mark>†?)$")  # fmt: skip


def _planted_evaluation(rng, who: str, *, episodes=EPISODES, samples=4000, perturbed=True):
    """An evaluation.json of the planted sweep: per-episode values and the new keys."""
    metric = rng.normal(TRUE_METRIC[who], 0.01, episodes)
    ret = rng.normal(TRUE_RETURN[who], 30.0, episodes)
    ev = {
        "sinkhorn_mean": float(metric.mean()),
        "sinkhorn_std": float(metric.std()),
        "sinkhorn_per_episode": metric.tolist(),
        "return_mean": float(ret.mean()),
        "return_std": float(ret.std()),
        "returns": ret.tolist(),
        "episodes": episodes,
        "pairing": [k % 5 for k in range(episodes)],
        "protocol": "held-out",
    }
    if samples is not None:
        ev["train_expert_samples"] = samples
    if perturbed:
        ev["perturbed"] = {}
        for mode, (a, b) in PERTURBED_RETURN.items():
            r = a + b * metric
            ev["perturbed"][mode] = {
                "return_mean": float(r.mean()), "return_std": float(r.std()),
                "returns": r.tolist(), "sinkhorn_mean": float(1.5 * metric.mean()),
                "sinkhorn_std": float(1.5 * metric.std()), "sinkhorn_ci": None,
                "sinkhorn_per_episode": (1.5 * metric).tolist(), "converged": True,
            }  # fmt: skip
    return ev


def _plant(sweep: Path, *, seeds=(1, 2, 3), methods=("bc", "gail", "sil"), traj=4,
           samples=None, perturbed=True, data_seed=1, env="Hopper-v5") -> dict:  # fmt: skip
    """The planted trials of ``env`` under ``sweep``; returns the planted expert floors.

    The draw is fixed by ``data_seed``. Each 95% interval covers its true mean in about
    95% of draws, so all eight of the tables' do in about two draws of three: the
    default draw is one of those (test_report_stats checks the coverage over many)."""
    rng = np.random.default_rng(data_seed)
    for method in methods:
        for seed in seeds:
            n = (samples or {}).get(method, 4000)
            ev = _planted_evaluation(rng, method, samples=n, perturbed=perturbed)
            _trial(sweep, method, traj, seed, metric=ev["sinkhorn_mean"], ret=ev["return_mean"],
                   extra=ev, env=env)  # fmt: skip
    floor = _planted_evaluation(rng, "expert", samples=None, perturbed=perturbed)
    return {env: floor}


def _table_rows(text: str, title: str) -> list[list[str]]:
    """The cells of the table headed ``### title`` in a Markdown file, header first."""
    part = text.split(f"### {title}\n", 1)[1].split("\n### ", 1)[0]
    lines = [line for line in part.splitlines() if line.startswith("| ")]
    return [[c.strip() for c in line.strip().strip("|").split("|")] for line in lines]


def _cells(text: str, title: str) -> dict:
    """(row key, column name) -> cell text of a table, the row key its first two cells."""
    header, *rows = _table_rows(text, title)
    return {(tuple(r[:2]), h): c for r in rows for h, c in zip(header, r, strict=True)}


def _parse(cell: str) -> dict:
    match = CELL.match(cell.replace("**", ""))
    assert match, cell
    return match.groupdict()


@pytest.fixture(scope="module")
def planted(tmp_path_factory):
    # one report for the module's tests, which only read it
    s = tmp_path_factory.mktemp("report") / "planted"
    floors = _plant(s)
    write_report(s, evaluate=False, floors=floors, seed=0)
    return s, floors


def test_planted_intervals_contain_the_true_means(planted):
    s, floors = planted
    row = ("Hopper-v5", "4")
    for name, true in (("table1-sinkhorn", TRUE_METRIC), ("table2-return", TRUE_RETURN)):
        text = (s / "report" / f"{name}.md").read_text()
        title = "Table 1: Sinkhorn metric" if name == "table1-sinkhorn" else "Table 2: return"
        cells = _cells(text, title)
        for method, label in (("bc", "BC"), ("gail", "GAIL"), ("sil", "SIL"),
                              ("expert", "Expert")):  # fmt: skip
            got = _parse(cells[row, label])
            lo, mean, hi = float(got["lo"]), float(got["m"]), float(got["hi"])
            assert lo < true[method] < hi, (name, method, got)
            assert lo < mean < hi
            assert got["n"] == (None if method == "expert" else "3")
        assert cells[row, "Expert samples"] == "4000"
        caption = text.split("\n\n", 2)[1]
        assert "Every trial is scored held-out" in caption
        assert "two-level bootstrap" in caption and "Holm's correction" in caption
        assert "± 0.0000" not in text
    # the expert's cell is the episode bootstrap of its floor, centred on its mean
    text = (s / "report" / "table1-sinkhorn.md").read_text()
    expert = _parse(_cells(text, "Table 1: Sinkhorn metric")[row, "Expert"])
    assert expert["m"] == f"{floors['Hopper-v5']['sinkhorn_mean']:.4f}"


def test_planted_marks_tell_the_shifted_method_from_the_others(planted):
    s, _ = planted
    row = ("Hopper-v5", "4")
    for name, title in (("table1-sinkhorn", "Table 1: Sinkhorn metric"),
                        ("table2-return", "Table 2: return")):  # fmt: skip
        text = (s / "report" / f"{name}.md").read_text()
        cells = _cells(text, title)
        assert _parse(cells[row, "BC"])["mark"] == "†"
        assert _parse(cells[row, "GAIL"])["mark"] == "†"
        assert _parse(cells[row, "SIL"])["mark"] == ""
        # BC and GAIL cannot be told apart: neither is bold, and nothing else is
        assert "**" not in text
        resolution = _cells(text, f"{title}: resolution")
        assert resolution[row, "indistinguishable from the expert"] == "BC, GAIL"
        assert resolution[row, "indistinguishable pairs"] == "BC ≈ GAIL"
        parsed = [
            re.match(r"(.+ vs .+) (< 0\.001|\d\.\d{3}) \((\d+)\)$", t).groups()
            for t in resolution[row, "tests: Holm-adjusted p (pairs)"].split("; ")
        ]
        tests = {pair: p for pair, p, _ in parsed}
        # 3 seeds x 50 episodes between methods; 50 episodes against the expert
        assert {pair: int(n) for pair, _, n in parsed} == {
            pair: 50 if pair.endswith("expert") else 150 for pair in tests
        }
        assert set(tests) == {"BC vs expert", "GAIL vs expert", "SIL vs expert",
                              "BC vs GAIL", "BC vs SIL", "GAIL vs SIL"}  # fmt: skip
        for pair in ("SIL vs expert", "BC vs SIL", "GAIL vs SIL"):
            assert tests[pair] == "< 0.001" or float(tests[pair]) <= 0.05, (name, pair)
        for pair in ("BC vs expert", "GAIL vs expert", "BC vs GAIL"):
            assert float(tests[pair]) > 0.05, (name, pair)
    caption = (s / "report" / "table1-sinkhorn.md").read_text().split("\n\n", 2)[1]
    assert "†: indistinguishable from the expert." in caption
    assert "two-sided paired sign-flip permutation test" in caption
    assert "paired by (seed, test episode index)" in caption and "Level 0.05" in caption
    assert "overstates the resolution between seeds" in caption
    _check_latex(s / "report")


def test_planted_bold_only_where_the_best_is_resolved(tmp_path):
    # BC against the shifted SIL: BC is the best of its row and distinguishable from it
    s = tmp_path / "s"
    floors = _plant(s, methods=("bc", "sil"))
    write_report(s, evaluate=False, floors=floors)
    for name in ("table1-sinkhorn", "table2-return"):
        text = (s / "report" / f"{name}.md").read_text()
        main_table = text.split("### ", 2)[1]
        row = next(line for line in main_table.splitlines() if line.startswith("| Hopper-v5 |"))
        assert row.count("**") == 2 and row.split(" | ")[2].startswith("**"), row


def test_planted_ranking_tau_has_an_interval_around_it(planted):
    s, _ = planted
    cells = _cells((s / "report" / "ranking.md").read_text(),
                   "Ranking: the Sinkhorn metric against the return")  # fmt: skip
    row = ("Hopper-v5", "4")
    got = re.match(r"^(-?\d\.\d\d) \[(-?\d\.\d\d), (-?\d\.\d\d)\]$",
                   cells[row, "tau (means) [95% CI]"])  # fmt: skip
    assert got, cells[row, "tau (means) [95% CI]"]
    tau, lo, hi = map(float, got.groups())
    assert lo <= tau <= hi and -1 <= lo and hi <= 1
    # SIL is last by both; BC and GAIL are drawn alike, so their order is a coin's: tau
    # takes 1/3 or 1 in the resamples
    assert tau in (0.33, 1.0) and lo >= 0.33


def test_planted_perturbed_table_and_its_rank_correlation(planted):
    s, floors = planted
    text = (s / "report" / "table5-perturbed.md").read_text()
    header, *rows = _table_rows(text, "Table 5: perturbed evaluation")
    assert header[:3] == ["Environment", "Trajectories", "Method"]
    assert header[3:] == [f"{m}: {q}" for m in ("stochastic", "noise 0.1", "noise 0.2")
                          for q in ("return", "metric")]  # fmt: skip
    assert [r[2] for r in rows] == ["BC", "GAIL", "SIL", "Expert (held-out floor)"]
    sil = dict(zip(header, rows[2], strict=True))
    a, b = PERTURBED_RETURN["stochastic"]
    got = _parse(sil["stochastic: return"])
    assert float(got["lo"]) < a + b * TRUE_METRIC["sil"] < float(got["hi"]) and got["n"] == "3"
    got = _parse(sil["noise 0.2: metric"])
    assert float(got["lo"]) < 1.5 * TRUE_METRIC["sil"] < float(got["hi"])
    expert = dict(zip(header, rows[3], strict=True))
    perturbed_mean = floors["Hopper-v5"]["perturbed"]["noise_0.1"]["return_mean"]
    assert _parse(expert["noise 0.1: return"])["m"] == f"{perturbed_mean:.1f}"
    ranks = _cells(text, "Table 5: perturbed evaluation: rank correlation")
    row = ("Hopper-v5", "4")
    # the perturbed returns fall with the metric episode by episode: tau 1 in every
    # resample; under noise 0.2 they rise with it: tau -1
    assert ranks[row, "tau: metric vs stochastic return"] == "1.00 [1.00, 1.00]"
    assert ranks[row, "tau: metric vs noise 0.1 return"] == "1.00 [1.00, 1.00]"
    assert ranks[row, "tau: metric vs noise 0.2 return"] == "-1.00 [-1.00, -1.00]"
    index = (s / "report" / "index.md").read_text()
    assert "(table5-perturbed.md)" in index and "(table5-perturbed.tex)" in index


def test_no_perturbed_evaluation_no_table(tmp_path):
    s = tmp_path / "s"
    floors = _plant(s, methods=("bc", "sil"), perturbed=False)
    out = write_report(s, evaluate=False, floors=floors)
    assert not any("table5" in Path(f).name for f in out["files"])
    index = (s / "report" / "index.md").read_text()
    assert (
        "Table 5: perturbed evaluation" in index and "no trial has a perturbed evaluation" in index
    )


def test_one_seed_shows_its_episode_interval_not_a_zero_spread(tmp_path):
    s = tmp_path / "s"
    floors = _plant(s, seeds=(1,), methods=("bc", "sil"))
    write_report(s, evaluate=False, floors=floors)
    for name, title in (("table1-sinkhorn", "Table 1: Sinkhorn metric"),
                        ("table2-return", "Table 2: return")):  # fmt: skip
        text = (s / "report" / f"{name}.md").read_text()
        assert "± 0.0000" not in text and "± 0.0 " not in text
        got = _parse(_cells(text, title)[("Hopper-v5", "4"), "BC"])
        assert got["n"] == "1" and float(got["lo"]) < float(got["m"]) < float(got["hi"])
    resolution = _cells((s / "report" / "table1-sinkhorn.md").read_text(),
                        "Table 1: Sinkhorn metric: resolution")  # fmt: skip
    assert "(50)" in resolution[("Hopper-v5", "4"), "tests: Holm-adjusted p (pairs)"]


def test_unequal_expert_samples_are_marked(tmp_path):
    s = tmp_path / "s"
    floors = _plant(s, methods=("bc", "sil"), samples={"bc": 4000, "sil": 2000})
    write_report(s, evaluate=False, floors=floors)
    cells = _cells((s / "report" / "table1-sinkhorn.md").read_text(), "Table 1: Sinkhorn metric")
    assert cells[("Hopper-v5", "4"), "Expert samples"] == "unequal: BC 4000, SIL 2000"


def test_trials_of_another_protocol_are_not_tested_against_the_expert(tmp_path):
    s = tmp_path / "s"
    floors = _plant(s, methods=("bc", "sil"))
    for d in (s / "runs").glob("sil-*"):
        ev = json.loads((d / "evaluation.json").read_text())
        (d / "evaluation.json").write_text(json.dumps({**ev, "protocol": "in-sample"}))
    write_report(s, evaluate=False, floors=floors)
    text = (s / "report" / "table1-sinkhorn.md").read_text()
    tests = _cells(text, "Table 1: Sinkhorn metric: resolution")[
        ("Hopper-v5", "4"), "tests: Holm-adjusted p (pairs)"
    ]
    assert "SIL vs" not in tests and "untested: SIL" in tests and "not paired: sil-" in tests
    assert "Protocols: 3 held-out, 3 in-sample trials" in text.split("\n\n", 2)[1]


def test_the_bundled_heldout_floor_is_read(tmp_path, monkeypatch):
    import occmatch_train.sweep_report as report

    s = tmp_path / "s"
    floors = _plant(s, methods=("bc", "sil"))
    data = tmp_path / "data"
    (data / "hopper-v5").mkdir(parents=True)
    (data / "hopper-v5" / "metric-floor-heldout.json").write_text(json.dumps(floors["Hopper-v5"]))
    monkeypatch.setattr(report, "bundled_data_dir", lambda env: data / env.lower())
    write_report(s, evaluate=False)
    cells = _cells((s / "report" / "table1-sinkhorn.md").read_text(), "Table 1: Sinkhorn metric")
    expert = _parse(cells[("Hopper-v5", "4"), "Expert"])
    assert expert["m"] == f"{floors['Hopper-v5']['sinkhorn_mean']:.4f}"
    assert _parse(cells[("Hopper-v5", "4"), "BC"])["mark"] == "†"


def test_floors_must_be_a_mapping_of_evaluations(tmp_path):
    s = tmp_path / "s"
    _plant(s, methods=("bc",), perturbed=False)
    with pytest.raises(TypeError, match="floors must map"):
        write_report(s, evaluate=False, floors=[1, 2])
    with pytest.raises(ValueError, match="lacks return_mean"):
        write_report(s, evaluate=False, floors={"Hopper-v5": {"sinkhorn_mean": 0.1}})
    with pytest.raises(TypeError, match="seed must be an integer"):
        write_report(s, evaluate=False, floors={}, seed=1.5)


def test_trials_without_a_protocol_are_compared_with_each_other_not_the_expert(tmp_path):
    # evaluations from before the held-out protocol: no "protocol"; the floor is held-out
    s = tmp_path / "s"
    floors = _plant(s, methods=("bc", "sil"))
    for d in (s / "runs").iterdir():
        ev = json.loads((d / "evaluation.json").read_text())
        del ev["protocol"]
        (d / "evaluation.json").write_text(json.dumps(ev))
    write_report(s, evaluate=False, floors=floors)
    text = (s / "report" / "table1-sinkhorn.md").read_text()
    row = ("Hopper-v5", "4")
    resolution = _cells(text, "Table 1: Sinkhorn metric: resolution")
    assert resolution[row, "indistinguishable from the expert"] == (
        "- (the expert floor's protocol or pairing is no trial's)"
    )
    assert resolution[row, "indistinguishable pairs"] == "none"
    assert re.fullmatch(
        r"BC vs SIL (< 0\.001|0\.0[0-4]\d) \(150\)",
        resolution[row, "tests: Holm-adjusted p (pairs)"],
    )
    cells = _cells(text, "Table 1: Sinkhorn metric")
    assert "†" not in cells[row, "BC"] and cells[row, "BC"].startswith("**")
    assert "The trials do not record their protocol" in text.split("\n\n", 2)[1]


def _seed_rows(values, key="sinkhorn_fixed"):
    """Progress rows of one seed: ``key`` at 1000, 2000, ... environment steps."""
    return [{"env_steps": 1000 * (i + 1), key: v} for i, v in enumerate(values)]


def test_plot_training_on_a_log_axis_draws_a_positive_geometric_band(tmp_path, monkeypatch):
    import occmatch_train.run_summary as reports
    from occmatch_train.sweep_report import plot_training
    from tests.occmatch_train.figures import drawn_figures, overlapping_titles, plotted_y

    saved = drawn_figures(monkeypatch, reports)
    # seeds far apart: their mean - std is below zero (0.334 - 0.471 at every step)
    spread = [_seed_rows([0.001] * 4), _seed_rows([0.002] * 4), _seed_rows([1.0] * 4)]
    tight = [_seed_rows([0.01, 0.011, 0.012, 0.013]), _seed_rows([0.012, 0.013, 0.014, 0.015])]
    curves = {"sil": {4: spread}, "sil-fixed": {4: tight}}
    out = plot_training(
        curves,
        "sinkhorn_fixed",
        tmp_path / "s.png",
        title="Hopper-v5: Sinkhorn distance during training",
        ylabel="Sinkhorn distance (fixed cost, training pairs)",
        panel_titles={"sil-fixed": "SIL, fixed cost:\nits absorbing-form distance"},
        panel_ylabels={"sil-fixed": "absorbing-form distance"},
    )
    assert out.read_bytes()[:8] == PNG
    ((fig, renderer),) = saved
    ax, other = fig.axes
    assert ax.get_yscale() == "log"
    for a in (ax, other):
        y = plotted_y(a)
        assert y.size and (y > 0).all(), a.get_title()
    # the centre is the geometric mean, the band x/÷ the geometric std
    logs = np.log([0.001, 0.002, 1.0])
    centre = ax.get_lines()[0].get_ydata()
    np.testing.assert_allclose(centre, np.exp(logs.mean()), rtol=1e-12)
    (band,) = ax.collections
    low = band.get_paths()[0].vertices[:, 1].min()
    assert low == pytest.approx(np.exp(logs.mean() - logs.std()), rel=1e-12)
    assert "geometric mean" in fig.get_suptitle() and overlapping_titles(fig, renderer) == []
    # the shared label on the first panel, the panel of another quantity its own
    assert ax.get_ylabel() == "Sinkhorn distance (fixed cost, training pairs)"
    assert other.get_ylabel() == "absorbing-form distance"
    for a in (ax, other):
        assert a.get_xlabel() == "environment steps (millions)"
        assert a.get_legend().get_texts()[0].get_text().startswith("4 traj.")


def test_plot_training_on_a_linear_axis_keeps_mean_and_std(tmp_path, monkeypatch):
    import occmatch_train.run_summary as reports
    from occmatch_train.sweep_report import plot_training
    from tests.occmatch_train.figures import drawn_figures

    saved = drawn_figures(monkeypatch, reports)
    runs = [_seed_rows([100.0, 200.0], "return_mean"), _seed_rows([300.0, 400.0], "return_mean")]
    plot_training(
        {"gail": {2: runs}}, "return_mean", tmp_path / "r.png", title="t", ylabel="return",
        expert=500.0,
    )  # fmt: skip
    ((fig, _),) = saved
    (ax,) = fig.axes
    assert ax.get_yscale() == "linear" and "mean ± std over seeds" in fig.get_suptitle()
    np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), [200.0, 300.0])
    assert ax.get_ylabel() == "return"
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["2 traj. (2 seeds)", "expert"]


# ---------------------------------------------------------------------- two environments
# The planted sweep twice, on Hopper-v5 and HalfCheetah-v5 (another draw), each with its
# own expert floor: one report, a row per environment in every table, each beside the
# paper's values of its environment, and one figure of every trial across both.

TWO_ENVS = ("Hopper-v5", "HalfCheetah-v5")  # the paper's order, which the tables keep


def _plant_two_envs(sweep: Path) -> dict:
    """BC, GAIL and SIL with three seeds on both environments; returns their floors."""
    floors = {}
    for k, env in enumerate(TWO_ENVS):
        floors |= _plant(sweep, env=env, data_seed=1 + k)
    return floors


def _planted_values(sweep: Path, env: str, method: str, key: str) -> list[float]:
    return [
        json.loads((sweep / "runs" / f"{method}-{env}-traj4-seed{seed}" / "evaluation.json")
                   .read_text())[key]
        for seed in (1, 2, 3)
    ]  # fmt: skip


@pytest.fixture(scope="module")
def two_envs(tmp_path_factory):
    # one report for the module's tests, which only read it
    s = tmp_path_factory.mktemp("report") / "two-envs"
    floors = _plant_two_envs(s)
    write_report(s, evaluate=False, floors=floors, seed=0)
    return s, floors


@pytest.mark.parametrize(
    ("name", "title", "quantity", "key", "decimals"),
    [
        ("table1-sinkhorn", "Table 1: Sinkhorn metric", "sinkhorn", "sinkhorn_mean", 4),
        ("table2-return", "Table 2: return", "return", "return_mean", 1),
    ],
)
def test_two_environments_have_a_row_each_beside_the_papers_values(
    two_envs, name, title, quantity, key, decimals
):
    s, floors = two_envs
    text = (s / "report" / f"{name}.md").read_text()
    header, *rows = _table_rows(text, title)
    # the paper's layout: rows environment x trajectories, a column per method
    assert [tuple(r[:2]) for r in rows] == [(env, "4") for env in TWO_ENVS]
    assert header == ["Environment", "Trajectories", "BC", "GAIL", "SIL", "Expert",
                      "Expert samples", "paper BC", "paper GAIL", "paper AIRL",
                      "paper SIL"]  # fmt: skip
    cells = _cells(text, title)
    pub_decimals = 3 if quantity == "sinkhorn" else 2
    for env in TWO_ENVS:
        row = (env, "4")
        for method, label in (("bc", "BC"), ("gail", "GAIL"), ("sil", "SIL")):
            got = _parse(cells[row, label])
            mean = np.mean(_planted_values(s, env, method, key))
            assert got["m"] == f"{mean:.{decimals}f}" and got["n"] == "3", (env, method)
            assert float(got["lo"]) <= float(got["m"]) <= float(got["hi"])
        # SIL is drawn far from the expert in both environments: never marked
        assert _parse(cells[row, "SIL"])["mark"] == ""
        # each row's expert is its own environment's floor
        assert _parse(cells[row, "Expert"])["m"] == f"{floors[env][key]:.{decimals}f}"
        for method, label in (("bc", "BC"), ("gail", "GAIL"), ("airl", "AIRL"), ("sil", "SIL")):
            mean, std = published(quantity, env, 4, method)
            assert cells[row, f"paper {label}"] == (
                f"{mean:.{pub_decimals}f} ± {std:.{pub_decimals}f}"
            )
    # as printed in the paper
    paper_sil = {"sinkhorn": ("0.082 ± 0.010", "0.620 ± 0.101"),
                 "return": ("3325.66 ± 4.24", "4505.88 ± 130.50")}[quantity]  # fmt: skip
    assert (cells[("Hopper-v5", "4"), "paper SIL"],
            cells[("HalfCheetah-v5", "4"), "paper SIL"]) == paper_sil  # fmt: skip
    resolution = _cells(text, f"{title}: resolution")
    for env in TWO_ENVS:
        tests = resolution[(env, "4"), "tests: Holm-adjusted p (pairs)"]
        assert "SIL vs expert" in tests and "BC vs GAIL" in tests
        assert "SIL" not in resolution[(env, "4"), "indistinguishable from the expert"]


def test_two_environments_in_the_expert_perturbed_and_ranking_tables(two_envs):
    s, _ = two_envs
    experts = _cells((s / "report" / "table3-experts.md").read_text(), "Table 3: expert returns")
    assert experts[("Hopper-v5", "3460.2 ± 12.4 (50)"), "paper expert return"] == "3354.74 ± 1.87"
    assert experts[("HalfCheetah-v5", "5750.0 ± 120.2 (50)"), "paper expert return"] == (
        "4726.53 ± 133.12"
    )
    text = (s / "report" / "table5-perturbed.md").read_text()
    _, *rows = _table_rows(text, "Table 5: perturbed evaluation")
    assert [(r[0], r[2]) for r in rows] == [
        (env, m) for env in TWO_ENVS for m in ("BC", "GAIL", "SIL", "Expert (held-out floor)")
    ]
    ranks = _cells(text, "Table 5: perturbed evaluation: rank correlation")
    for env in TWO_ENVS:
        assert ranks[(env, "4"), "tau: metric vs stochastic return"] == "1.00 [1.00, 1.00]"
    _, *ranking = _table_rows((s / "report" / "ranking.md").read_text(),
                              "Ranking: the Sinkhorn metric against the return")  # fmt: skip
    assert [r[0] for r in ranking] == list(TWO_ENVS)
    _check_latex(s / "report")


def test_the_metric_return_figure_has_a_point_per_trial_of_both_environments(tmp_path, monkeypatch):
    import occmatch_train.run_summary as reports
    from tests.occmatch_train.figures import drawn_figures, overlapping_titles

    saved = drawn_figures(monkeypatch, reports)
    s = tmp_path / "two-envs"
    floors = _plant_two_envs(s)
    out = write_report(s, evaluate=False, floors=floors)
    path = s / "report" / "figures" / "metric-return.png"
    assert str(path) in out["files"] and path.read_bytes()[:8] == PNG
    index = (s / "report" / "index.md").read_text()
    assert "![metric against return](figures/metric-return.png)" in index
    ((fig, renderer),) = [
        (f, r) for f, r in saved if f.axes[0].get_xlabel().startswith("test return /")
    ]
    (ax,) = fig.axes
    assert ax.get_xlabel() == "test return / the expert's return (1: the expert's)"
    assert ax.get_ylabel() == "held-out Sinkhorn metric (fixed cosine cost)"
    assert overlapping_titles(fig, renderer) == [] and ax.get_title()
    # one legend entry per method, then one per environment
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend == ["BC", "GAIL", "SIL", *TWO_ENVS]
    # one point per trial: x its return over its environment's expert floor's, y its metric
    xy = np.concatenate([np.asarray(c.get_offsets(), dtype=float) for c in ax.collections])
    assert xy.shape == (18, 2) and np.isfinite(xy).all() and (xy[:, 0] >= 0).all()
    expected = [
        (r / floors[env]["return_mean"], m)
        for env in TWO_ENVS
        for method in ("bc", "gail", "sil")
        for r, m in zip(_planted_values(s, env, method, "return_mean"),
                        _planted_values(s, env, method, "sinkhorn_mean"), strict=True)
    ]  # fmt: skip
    np.testing.assert_allclose(sorted(map(tuple, xy)), sorted(expected), rtol=1e-12)
    # a collection per (environment, method), environment first: a colour per environment,
    # a marker per method
    assert len(ax.collections) == 6
    colours = [tuple(c.get_facecolor()[0]) for c in ax.collections]
    markers = [c.get_paths()[0].vertices.tobytes() for c in ax.collections]
    assert len(set(colours[:3])) == len(set(colours[3:])) == 1 and colours[0] != colours[3]
    assert len(set(markers[:3])) == 3 and markers[:3] == markers[3:]
    # the expert's return at x = 1, each environment's floor metric dotted at its height
    vertical = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]
    assert len(vertical) == 1 and list(vertical[0].get_xdata()) == [1.0, 1.0]
    dotted = sorted(ln.get_ydata()[0] for ln in ax.get_lines() if ln.get_linestyle() == ":")
    assert dotted == pytest.approx(sorted(f["sinkhorn_mean"] for f in floors.values()))


def test_plot_metric_return_keeps_a_negative_return_and_needs_a_point(tmp_path, monkeypatch):
    import occmatch_train.run_summary as reports
    from occmatch_train.sweep_report import plot_metric_return
    from tests.occmatch_train.figures import drawn_figures

    saved = drawn_figures(monkeypatch, reports)
    points = [
        {"env_id": "HalfCheetah-v5", "method": "bc", "sinkhorn": 0.9, "fraction": -0.05},
        {"env_id": "HalfCheetah-v5", "method": "sil", "sinkhorn": 0.05, "fraction": 0.97},
    ]
    plot_metric_return(points, tmp_path / "f.png")
    ((fig, _),) = saved
    (ax,) = fig.axes
    xy = np.concatenate([np.asarray(c.get_offsets(), dtype=float) for c in ax.collections])
    # HalfCheetah's return can be negative: drawn where it falls, not clipped to 0
    assert sorted(xy[:, 0]) == [-0.05, 0.97]
    assert ax.get_yscale() == "log"  # the metrics span more than a decade
    assert "dotted" not in ax.get_title()  # no floors given
    with pytest.raises(ValueError, match="at least one trial"):
        plot_metric_return([], tmp_path / "g.png")
