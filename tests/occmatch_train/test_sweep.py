"""Sweeps: the file's grid, trial names, validation, trial states, failures, resume, Ray."""

import dataclasses
import importlib.util
import json
import os
import shlex
import signal
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from occmatch_train.__main__ import main
from occmatch_train.cli import COMMANDS, build_parser, config_from_namespace, config_to_json
from occmatch_train.sweep import (
    RAY_MISSING,
    _attempt,
    expand_sweep,
    load_sweep,
    run_sweep,
    tomllib,
    trial_state,
)

GRID = {
    "grid": {"method": ["sil", "sil-fixed", "bc"], "trajectories": [2, 4], "seed": [1]},
    "base": {"preset": "small", "num_envs": 2},
    "methods": {
        "bc": {"preset": "", "final_eval_episodes": 5},
        "sil": {"grid": {"critic_lr": [4e-4, 5e-4]}},
    },
}

#: A sweep of BC trials small enough to train in a test (a few epochs, one test episode).
TINY = """
[grid]
method = ["bc"]
trajectories = [2]
seed = [1, 2]

[base]
iterations = 3
patience = 0
num_envs = 1
final_eval_episodes = 1
"""


@pytest.fixture(autouse=True)
def _cwd_outside_tmp_path(tmp_path_factory, monkeypatch):
    """Run every test from a directory of its own, outside its ``tmp_path``, so that the
    trials' paths are absolute wherever the suite runs from (a test that wants them
    relative changes into its ``tmp_path``)."""
    monkeypatch.chdir(tmp_path_factory.mktemp("cwd"))


def _write(path, text):
    path.write_text(textwrap.dedent(text))
    return path


def test_grid_expands_in_order_with_deterministic_names_and_options(tmp_path):
    trials = expand_sweep(GRID, base_dir=tmp_path, directory=tmp_path / "s")
    assert [t.name for t in trials] == [
        "sil-Hopper-v5-traj2-seed1-critic_lr=0.0004",
        "sil-Hopper-v5-traj2-seed1-critic_lr=0.0005",
        "sil-Hopper-v5-traj4-seed1-critic_lr=0.0004",
        "sil-Hopper-v5-traj4-seed1-critic_lr=0.0005",
        "sil-fixed-Hopper-v5-traj2-seed1",
        "sil-fixed-Hopper-v5-traj4-seed1",
        "bc-Hopper-v5-traj2-seed1",
        "bc-Hopper-v5-traj4-seed1",
    ]
    sil, fixed, bc = trials[1], trials[5], trials[7]
    assert (sil.command, sil.preset, fixed.command, bc.command, bc.preset) == (
        "sil", "small", "sil", "bc", None,
    )  # fmt: skip
    cfg = sil.config()
    assert cfg.cost == "learned" and cfg.critic_lr == 5e-4 and cfg.trajectories == 2
    assert cfg.iterations == 300 and cfg.max_env_steps == 3_000_000  # the small preset
    assert cfg.num_envs == 2 and cfg.progress is False
    assert cfg.run_dir == str((tmp_path / "s" / "runs" / sil.name).resolve())
    assert fixed.config().cost == "fixed"
    bc_cfg = bc.config()
    assert bc_cfg.trajectories == 4 and bc_cfg.final_eval_episodes == 5
    assert bc_cfg.iterations == 500  # BC's default, no preset
    assert bc.log.endswith(f"logs/{bc.name}.log")
    # the same file gives the same trials
    again = expand_sweep(GRID, base_dir=tmp_path, directory=tmp_path / "s")
    assert [t.name for t in again] == [t.name for t in trials]


def test_trials_follow_the_axes_as_written_with_method_anywhere(tmp_path):
    spec = {
        "grid": {"trajectories": [2, 4], "method": ["bc", "sil"], "seed": [1, 2]},
        "methods": {"sil": {"grid": {"critic_lr": [4e-4, 5e-4]}}},
    }
    names = [t.name for t in expand_sweep(spec, base_dir=tmp_path, directory=tmp_path / "s")]
    assert names == [
        "bc-Hopper-v5-traj2-seed1",
        "bc-Hopper-v5-traj2-seed2",
        "sil-Hopper-v5-traj2-seed1-critic_lr=0.0004",  # a method's own axes vary fastest
        "sil-Hopper-v5-traj2-seed1-critic_lr=0.0005",
        "sil-Hopper-v5-traj2-seed2-critic_lr=0.0004",
        "sil-Hopper-v5-traj2-seed2-critic_lr=0.0005",
        "bc-Hopper-v5-traj4-seed1",
        "bc-Hopper-v5-traj4-seed2",
        "sil-Hopper-v5-traj4-seed1-critic_lr=0.0004",
        "sil-Hopper-v5-traj4-seed1-critic_lr=0.0005",
        "sil-Hopper-v5-traj4-seed2-critic_lr=0.0004",
        "sil-Hopper-v5-traj4-seed2-critic_lr=0.0005",
    ]


def test_names_of_tuple_bool_and_string_axes(tmp_path):
    spec = {
        "grid": {"method": ["gail"], "disc_hidden": [[64, 64], [32]], "env_id": ["Walker2d-v5"]},
        "methods": {"gail": {"grid": {"init_from_bc": [True]}}},
    }
    names = [t.name for t in expand_sweep(spec, base_dir=tmp_path, directory=tmp_path)]
    assert names == [
        "gail-Walker2d-v5-traj4-seed0-disc_hidden=64x64-init_from_bc=true",
        "gail-Walker2d-v5-traj4-seed0-disc_hidden=32-init_from_bc=true",
    ]


def test_relative_demos_are_taken_from_the_sweep_file_and_none_is_none(tmp_path):
    spec = {"grid": {"method": ["bc"], "demos": ["mine.npz", "none"]}}
    a, b = expand_sweep(spec, base_dir=tmp_path, directory=tmp_path / "s")
    assert a.config().demos == str(tmp_path.resolve() / "mine.npz")
    assert b.config().demos is None


def test_demos_templates_name_each_trials_fields(tmp_path):
    spec = {
        "grid": {"method": ["bc"], "env_id": ["Hopper-v5", "Walker2d-v5"], "seed": [3]},
        "base": {"demos": "demos/{env_id}-seed{seed}.npz"},
    }
    hopper, walker = expand_sweep(spec, base_dir=tmp_path, directory=tmp_path / "s")
    assert hopper.config().demos == str(tmp_path.resolve() / "demos" / "Hopper-v5-seed3.npz")
    assert walker.config().demos == str(tmp_path.resolve() / "demos" / "Walker2d-v5-seed3.npz")
    assert hopper.options["demos"] == hopper.config().demos  # the command line has the file


@pytest.mark.parametrize(
    ("template", "message"),
    [
        (
            "demos/{environment}.npz",
            r"base\.demos: 'demos/\{environment\}\.npz' names "
            r"\{environment\}, which is not a field of BCConfig",
        ),
        ("demos/{env_id.npz", r"base\.demos: 'demos/\{env_id\.npz' is not a valid template"),
    ],
)
def test_bad_demos_templates_name_the_entry(tmp_path, template, message):
    spec = {"grid": {"method": ["bc"]}, "base": {"demos": template}}
    with pytest.raises(ValueError, match=message):
        expand_sweep(spec, base_dir=tmp_path, directory=tmp_path / "s")


def test_missing_demonstrations_stop_the_sweep_before_it_starts(tmp_path, capsys):
    (tmp_path / "demos").mkdir()
    (tmp_path / "demos" / "Hopper-v5.npz").write_bytes(b"")  # exists: not checked further
    sweep_file = _write(
        tmp_path / "envs.toml",
        """
        [grid]
        method = ["bc"]
        env_id = ["Hopper-v5", "Walker2d-v5", "Ant-v5"]
        [base]
        demos = "demos/{env_id}.npz"
        """,
    )
    status = main(["sweep", str(sweep_file), "--local", "--no-progress"])
    err = capsys.readouterr().err
    assert status == 2
    assert "trial bc-Walker2d-v5-traj4-seed0: demos file" in err
    assert "Walker2d-v5.npz' does not exist (write it from the bundled expert: python -m " in err
    assert "demos --env Walker2d-v5 --episodes 32 --output" in err
    assert "1 other trial misses its file" in err
    assert not (tmp_path / "envs" / "runs").exists()  # nothing started
    # the dry run lists the trials, then says the same
    assert main(["sweep", str(sweep_file), "--dry-run"]) == 2
    out, err = capsys.readouterr()
    assert "bc-Ant-v5-traj4-seed0" in out and "trial bc-Walker2d-v5-traj4-seed0" in err


def test_an_environment_without_bundled_demonstrations_is_named(tmp_path, capsys):
    # Ant-v5's expert is bundled without demonstrations (they are large)
    sweep_file = _write(tmp_path / "ant.toml", '[grid]\nmethod = ["bc"]\nenv_id = ["Ant-v5"]\n')
    assert main(["sweep", str(sweep_file), "--local", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "trial bc-Ant-v5-traj4-seed0: no bundled demonstrations for env_id 'Ant-v5'" in err
    assert "python -m occmatch_train demos --env Ant-v5 --episodes 32" in err


def test_command_lines_rebuild_the_trial_configs(tmp_path):
    parser, _ = build_parser()
    for trial in expand_sweep(GRID, base_dir=tmp_path, directory=tmp_path / "s"):
        argv = shlex.split(trial.command_line())
        assert argv[:4] == ["python", "-m", "occmatch_train", trial.command]
        ns = parser.parse_args(argv[3:])
        cfg = config_from_namespace(COMMANDS[trial.command].config_cls, ns)
        assert dataclasses.replace(cfg, progress=False) == trial.config()


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"grid": {"method": ["sil", "sill"]}}, r"grid\.method: unknown method 'sill'"),
        ({"grid": {"trajectories": [2]}}, r"grid\.method is required"),
        ({"grid": {"method": ["bc"], "trajectories": [2, "4"]}},
         r"grid\.trajectories\[1\]: BCConfig\.trajectories must be int, got '4'"),
        ({"grid": {"method": ["bc"], "seed": 3}}, r"grid\.seed must be a non-empty list"),
        ({"grid": {"method": ["bc"], "critic_features": [5]}},
         r"grid\.critic_features: 'critic_features' is not a field of bc \(BCConfig\)"),
        ({"grid": {"method": ["sil", "bc"]}, "base": {"critic_lr": 1e-4}},
         r"base\.critic_lr: 'critic_lr' is not a field of bc"),
        ({"grid": {"method": ["sil"]}, "methods": {"sil": {"bogus": 1}}},
         r"methods\.sil\.bogus: 'bogus' is not a field of sil"),
        ({"grid": {"method": ["sil"]}, "base": {"max_kl": "0.1"}},
         r"base\.max_kl: SILConfig\.max_kl must be float"),
        ({"grid": {"method": ["sil"]}, "base": {"run_dir": "x"}},
         r"base\.run_dir is set by the sweep itself"),
        ({"grid": {"method": ["sil"], "cost": ["fixed"]}},
         r"grid\.cost is set by the method \(sil: cost = 'learned'\)"),
        ({"grid": {"method": ["bc"]}, "base": {"preset": "small"}},
         r"base\.preset: 'small' is not a preset of bc"),
        ({"grid": {"method": ["gail"]}, "methods": {"gail": {"preset": "huge"}}},
         r"methods\.gail\.preset: 'huge' is not a preset of gail"),
        ({"grid": {"method": ["bc"]}, "methods": {"gail": {}}},
         r"methods\.gail: gail is not in grid\.method"),
        ({"grid": {"method": ["bc"]}, "extra": {}}, r"unknown top-level keys \['extra'\]"),
        ({"grid": {"method": ["bc"], "seed": [1]}, "base": {"seed": 2}},
         r"grid\.seed is also set in base\.seed"),
        ({"grid": {"method": ["bc"], "trajectories": [0]}},
         r"trial method=bc trajectories=0: invalid bc setting trajectories=0"),
        ({"grid": {"method": ["bc"]}, "base": {"final_eval_episodes": 0}},
         r"final_eval_episodes must be at least 1 in a sweep"),
    ],
)  # fmt: skip
def test_bad_sweep_files_name_the_entry(tmp_path, change, message):
    with pytest.raises(ValueError, match=message):
        expand_sweep(change, base_dir=tmp_path, directory=tmp_path / "s")


def test_bad_files_are_one_line_and_exit_2_before_anything_starts(tmp_path, capsys):
    bad = _write(tmp_path / "bad.toml", '[grid]\nmethod = ["bc"]\ntrajectories = [2, "4"]\n')
    assert main(["sweep", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "bad.toml: grid.trajectories[1]" in err
    assert not (tmp_path / "bad").exists()
    assert main(["sweep", str(tmp_path / "missing.toml")]) == 2
    assert "does not exist" in capsys.readouterr().err
    broken = _write(tmp_path / "broken.toml", "[grid\n")
    assert main(["sweep", str(broken)]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["sweep"])
    assert "sweep is required" in capsys.readouterr().err


@pytest.mark.parametrize(
    "template",
    [
        "{seed:>300000000}",  # before: 2.6 GB of padding, then an OSError traceback
        "demos/{env_id.__class__.__mro__}.npz",  # before: accepted (the first name checked)
        "{env_id!r}",
        "{env_id[0]}",
        "demos/{}.npz",
        "{0}",
    ],
)
def test_demos_templates_take_plain_field_names_only(tmp_path, template):
    spec = {"grid": {"method": ["bc"]}, "base": {"demos": template}}
    with pytest.raises(ValueError, match=r"base\.demos: .* which is not a plain field name"):
        expand_sweep(spec, base_dir=tmp_path, directory=tmp_path / "s")


def test_doubled_braces_in_a_demos_template_are_literal(tmp_path):
    spec = {"grid": {"method": ["bc"]}, "base": {"demos": "d/{{x}}-{env_id}-{seed}.npz"}}
    (trial,) = expand_sweep(spec, base_dir=tmp_path, directory=tmp_path / "s")
    assert trial.config().demos == str(tmp_path.resolve() / "d" / "{x}-Hopper-v5-0.npz")


def _ten_axes(values=10):
    """A grid of ten axes of ``values`` values each (``values ** 10`` trials)."""
    fields = ["seed", "trajectories", "iterations", "patience", "num_envs", "batch_size",
              "final_eval_episodes", "subsample_every", "threads", "lr"]  # fmt: skip
    lines = ["[grid]", 'method = ["bc"]']
    for name in fields:
        numbers = [k + 1 if name != "lr" else (k + 1) / 100 for k in range(values)]
        lines.append(f"{name} = {numbers}")
    return "\n".join(lines) + "\n"


def test_a_grid_is_sized_before_it_is_expanded_and_capped(tmp_path, capsys):
    spec = {"grid": {"method": ["bc", "sil"], "seed": [1, 2, 3]},
            "methods": {"sil": {"grid": {"critic_lr": [1e-4, 2e-4]}}}}  # fmt: skip
    with pytest.raises(ValueError, match=r"has 9 trials \(bc: 3, sil: 6\), more than the 8 a"):
        expand_sweep(spec, base_dir=tmp_path, directory=tmp_path, max_trials=8)
    assert len(expand_sweep(spec, base_dir=tmp_path, directory=tmp_path, max_trials=9)) == 9
    # before: a grid of 10^10 trials was still enumerating after 120 s
    with pytest.raises(ValueError, match=r"the grid has 10,000,000,000 trials \(bc: 10,000,"):
        expand_sweep(tomllib.loads(_ten_axes()), base_dir=tmp_path, directory=tmp_path)
    # the command's --max-trials raises the cap (default 10,000)
    path = _write(tmp_path / "grid.toml", _ten_axes(values=3))  # 59,049 trials
    assert main(["sweep", str(path), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "grid.toml: the grid has 59,049 trials" in err
    assert "more than the 10,000 a sweep may have" in err and "--max-trials" in err
    small = _write(tmp_path / "small.toml", TINY)
    assert main(["sweep", str(small), "--dry-run", "--max-trials", "1"]) == 2
    assert "has 2 trials (bc: 2), more than the 1 a" in capsys.readouterr().err
    assert main(["sweep", str(small), "--dry-run", "--max-trials", "2"]) == 0
    assert main(["sweep", str(small), "--dry-run", "--max-trials", "0"]) == 2
    assert "max_trials (--max-trials) must be a positive integer" in capsys.readouterr().err


def test_a_trial_name_too_long_for_a_file_name_is_refused(tmp_path):
    spec = {"grid": {"method": ["bc"], "hidden_sizes": [[8] * 150]}}
    with pytest.raises(ValueError, match=r"its name is \d+ bytes long, more than a run dir"):
        expand_sweep(spec, base_dir=tmp_path, directory=tmp_path / "s")


def test_unreadable_sweep_files_are_named(tmp_path, capsys):
    latin = tmp_path / "latin.toml"
    latin.write_bytes(b'[grid]\nmethod = ["bc"]\n# caf\xe9\n')
    assert main(["sweep", str(latin)]) == 2
    err = capsys.readouterr().err
    # before: "'utf-8' codec can't decode byte 0xe9 in position 28", no file named
    assert err.count("\n") == 1 and f"{latin}: not UTF-8 text (byte 0xe9 on line 3)" in err
    (tmp_path / "x.toml").mkdir()
    assert main(["sweep", str(tmp_path / "x.toml")]) == 2
    # before: "does not exist"
    assert "x.toml' is a directory, not a TOML file" in capsys.readouterr().err
    huge = tmp_path / "huge.toml"
    huge.write_bytes(b"#" * (2**20 + 1))
    assert main(["sweep", str(huge)]) == 2
    assert "huge.toml' is 1,048,577 bytes, more than a sweep file may be" in capsys.readouterr().err


#: Runs the command in a fresh interpreter and prints its peak resident memory (kB): the
#: high-water mark of this process image (VmHWM), not ru_maxrss, which on Linux keeps the
#: peak of the forked parent (the test process) across exec.
_PEAK = """
import sys
from occmatch_train.__main__ import main
status = main(sys.argv[1:])
with open("/proc/self/status") as f:
    print(next(line.split()[1] for line in f if line.startswith("VmHWM:")))
sys.exit(status)
"""


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ('[grid]\nmethod = ["bc"]\n[base]\ndemos = "{seed:>300000000}"\n',
         "which is not a plain field name"),
        ('[grid]\nmethod = ["bc"]\n[base]\ndemos = "{env_id.__class__.__mro__}"\n',
         "which is not a plain field name"),
        (_ten_axes(), "the grid has 10,000,000,000 trials"),
        (b"[grid]\n# \xff\n", "not UTF-8 text"),
        (None, "is a directory"),
    ],
    ids=["padding", "attribute", "1e10-trials", "not-utf8", "directory"],
)  # fmt: skip
def test_each_refusal_is_quick_small_and_one_line(tmp_path, content, message):
    import resource
    import subprocess

    path = tmp_path / "case.toml"
    if content is None:
        path.mkdir()
    elif isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)

    def limit():  # (the old code's 2.6 GB ends in a MemoryError here instead)
        resource.setrlimit(resource.RLIMIT_AS, (2**31, 2**31))

    start = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-c", _PEAK, "sweep", str(path), "--dry-run"],
        capture_output=True, text=True, timeout=60, preexec_fn=limit,
    )  # fmt: skip
    seconds = time.monotonic() - start
    assert done.returncode == 2, done.stderr[-2000:]
    assert done.stderr.count("\n") == 1 and message in done.stderr and str(path) in done.stderr
    assert "Traceback" not in done.stderr and seconds < 10
    assert int(done.stdout.split()[-1]) < 300 * 1024  # kB


def test_dry_run_lists_trials_states_and_commands_and_runs_nothing(tmp_path, capsys):
    path = _write(tmp_path / "grid.toml", TINY)
    assert main(["sweep", str(path), "--dry-run"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith(f"sweep {path}: 2 trials in {(tmp_path / 'grid').resolve()}")
    assert out[1].split() == ["new", "bc-Hopper-v5-traj2-seed1"]
    assert out[2].split()[:4] == ["python", "-m", "occmatch_train", "bc"]
    assert "--seed 2" in out[4] and len(out) == 5
    assert not (tmp_path / "grid").exists()
    other = tmp_path / "elsewhere"
    assert main(["sweep", str(path), "--dry-run", "--storage", str(other)]) == 0
    assert str(other.resolve() / "runs" / "bc-Hopper-v5-traj2-seed1") in capsys.readouterr().out


def _fake_finished(trial, *, episodes=None, iteration=4, last_row=4):
    """Files of a run that trained to ``last_row`` and was evaluated at ``iteration``."""
    from pathlib import Path

    d = Path(trial.run_dir)
    d.mkdir(parents=True, exist_ok=True)
    cfg = trial.config()
    (d / "config.json").write_text(config_to_json(cfg))
    rows = [{"iteration": k} for k in range(last_row + 1)]
    (d / "progress.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (d / "checkpoint.pt").write_bytes(b"x")
    (d / "policy.pt").write_bytes(b"x")
    ev = {"episodes": episodes or cfg.final_eval_episodes, "iteration": iteration}
    (d / "evaluation.json").write_text(json.dumps(ev))
    return d


def test_trial_state_from_the_run_directory(tmp_path):
    (trial,) = expand_sweep({"grid": {"method": ["bc"]}}, base_dir=tmp_path, directory=tmp_path)
    assert trial_state(trial) == "new"
    d = tmp_path / "runs" / trial.name
    d.mkdir(parents=True)
    (d / "config.json").write_text("{}")
    assert trial_state(trial) == "new"  # started, killed before its first row
    (d / "progress.jsonl").write_text('{"iteration": 0}\n')
    assert trial_state(trial) == "restart"  # rows but no checkpoint: start over
    (d / "checkpoint.pt").write_bytes(b"x")
    assert trial_state(trial) == "resume"
    _fake_finished(trial)
    assert trial_state(trial) == "finished"
    _fake_finished(trial, iteration=3)  # evaluated before the last iteration
    assert trial_state(trial) == "resume"
    _fake_finished(trial, episodes=7)  # another number of test episodes
    assert trial_state(trial) == "resume"
    _fake_finished(trial)
    saved = json.loads((d / "config.json").read_text())
    (d / "config.json").write_text(json.dumps({**saved, "threads": 4, "tensorboard": True}))
    assert trial_state(trial) == "finished"  # settings that change no result
    (d / "config.json").write_text(json.dumps({**saved, "lr": 0.5}))
    assert trial_state(trial) == "resume"  # another trial: resuming it will say so
    _fake_finished(trial)
    (d / "policy.pt").unlink()
    assert trial_state(trial) == "resume"


def test_a_committed_run_with_only_its_csv_log_is_finished(tmp_path):
    # Committed run directories keep progress.csv and drop progress.jsonl and the
    # checkpoint: linked into a sweep, such a run counts as its finished trial.
    (trial,) = expand_sweep({"grid": {"method": ["bc"]}}, base_dir=tmp_path, directory=tmp_path)
    d = _fake_finished(trial)
    (d / "progress.jsonl").unlink()
    (d / "checkpoint.pt").unlink()
    (d / "progress.csv").write_text("iteration,loss\n" + "".join(f"{k},0.5\n" for k in range(5)))
    assert trial_state(trial) == "finished"
    (d / "progress.csv").write_text("iteration,loss\n" + "".join(f"{k},0.5\n" for k in range(6)))
    assert trial_state(trial) == "restart"  # evaluated at 4, logged to 5, no checkpoint


def test_local_sweep_records_a_failure_resumes_it_and_skips_the_finished(
    tmp_path, monkeypatch, capsys
):
    from occmatch_train.algos import bc

    # run from the directory that holds the package (the repository, for an editable
    # install): the tracebacks name its files relative to it
    root = Path(bc.__file__).resolve().parents[2]
    monkeypatch.chdir(root)
    path = _write(tmp_path / "tiny.toml", TINY)
    sweep = load_sweep(path)
    crashed, good = sweep.trials  # seed 1 crashes in its third epoch; seed 2 finishes
    stale = sweep.directory / "failures" / f"{good.name}.json"
    stale.parent.mkdir(parents=True)
    stale.write_text("{}")  # a failure of an earlier attempt
    real_epoch = bc.BCTrainer.epoch
    calls = {"n": 0}

    def epoch(self, train, val):
        calls["n"] += 1
        if calls["n"] == 3:
            raise RuntimeError("simulated crash in epoch 2")
        return real_epoch(self, train, val)

    monkeypatch.setattr(bc.BCTrainer, "epoch", epoch)
    assert main(["sweep", str(path), "--local", "--no-progress"]) == 1
    out = capsys.readouterr().out
    record = json.loads((sweep.directory / "failures" / f"{crashed.name}.json").read_text())
    assert record["error"] == "RuntimeError: simulated crash in epoch 2"
    assert "Traceback" in record["traceback"] and record["run_dir"] == crashed.run_dir
    assert 'File "occmatch_train/algos/bc.py"' in record["traceback"]
    assert str(root) not in record["traceback"]
    assert f"FAILED {crashed.name}: RuntimeError: simulated crash in epoch 2" in out
    assert f"finished {good.name}: return" in out
    assert "1 of 2 trials finished, 1 failed" in out
    assert not stale.exists()  # the good trial's old failure record is gone
    assert trial_state(crashed) == "resume" and trial_state(good) == "finished"
    listing = json.loads((sweep.directory / "trials.json").read_text())
    assert [t["name"] for t in listing] == [crashed.name, good.name]

    monkeypatch.setattr(bc.BCTrainer, "epoch", real_epoch)
    good_eval = (sweep.directory / "runs" / good.name / "evaluation.json").read_bytes()
    assert main(["sweep", str(path), "--local", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "1 already finished, 1 to run (1 resumed)" in out
    assert f"resumed and finished {crashed.name}" in out and good.name not in out.split("\n", 1)[1]
    from occmatch_train.run_state import read_rows

    rows = read_rows(crashed.run_dir)
    assert [r["iteration"] for r in rows] == [0, 1, 2]  # 0 and 1 kept, 2 run once
    assert trial_state(crashed) == "finished"
    assert not (sweep.directory / "failures" / f"{crashed.name}.json").exists()
    assert (sweep.directory / "runs" / good.name / "evaluation.json").read_bytes() == good_eval
    log = (sweep.directory / "logs" / f"{crashed.name}.log").read_text()
    assert "new: python -m occmatch_train bc" in log and "resume: python -m" in log
    assert "RuntimeError: simulated crash in epoch 2" in log  # the traceback, in the log
    assert 'File "occmatch_train/algos/bc.py"' in log and str(root) not in log


def test_a_run_killed_while_evaluating_is_evaluated_by_the_next_sweep(tmp_path, capsys):
    path = _write(tmp_path / "tiny.toml", TINY.replace("seed = [1, 2]", "seed = [3]"))
    (trial,) = load_sweep(path).trials
    assert main(["sweep", str(path), "--local", "--no-progress"]) == 0
    ev_path = tmp_path / "tiny" / "runs" / trial.name / "evaluation.json"
    first = json.loads(ev_path.read_text())
    ev_path.unlink()  # trained, exported, then killed before the evaluation was written
    assert trial_state(trial) == "resume"
    summary = run_sweep(load_sweep(path), local=True, progress=False)
    assert summary["finished"] == [trial.name] and summary["failed"] == {}
    again = json.loads(ev_path.read_text())
    assert again["returns"] == first["returns"] and again["episodes"] == 1
    capsys.readouterr()


def test_without_ray_one_line_says_how_to_install_it_and_local_needs_nothing(
    tmp_path, monkeypatch, capsys
):
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda n, *a: None if n == "ray" else real(n, *a)
    )
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    path = _write(tmp_path / "tiny.toml", TINY.replace("seed = [1, 2]", "seed = [4]"))
    assert main(["sweep", str(path)]) == 1
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and 'pip install "occmatch[sweep]"' in captured.err
    assert RAY_MISSING in captured.err and "--local" in captured.err
    assert not (tmp_path / "tiny" / "runs").exists()
    assert main(["sweep", str(path), "--dry-run"]) == 0
    assert main(["sweep", str(path), "--local", "--no-progress"]) == 0
    assert "1 of 1 trials finished, 0 failed" in capsys.readouterr().out


@pytest.mark.slow
def test_a_local_ray_runs_two_trials_and_a_rerun_skips_them(tmp_path, capsys):
    path = _write(tmp_path / "ray.toml", TINY.replace("seed = [1, 2]", "seed = [5, 6]"))
    sweep = load_sweep(path)
    assert main(["sweep", str(path), "--num-cpus", "2", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "on Ray (local)" in out and "2 of 2 trials finished, 0 failed" in out
    for t in sweep.trials:
        assert trial_state(t) == "finished"
        ev = json.loads((sweep.directory / "runs" / t.name / "evaluation.json").read_text())
        assert ev["episodes"] == 1 and ev["env_id"] == "Hopper-v5"
        assert "new: python -m occmatch_train bc" in open(t.log).read()
    assert main(["sweep", str(path), "--num-cpus", "2", "--no-progress"]) == 0
    assert "2 already finished, 0 to run" in capsys.readouterr().out


def _processes():
    """pid -> (parent pid, start time, state) of every process, from Linux's ``/proc``."""
    table = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            table[int(entry)] = (int(fields[1]), fields[19], fields[0])
    return table


def _descendants(pid):
    """(pid, start time) of every live descendant of ``pid``."""
    children = {}
    for child, (ppid, start, state) in _processes().items():
        if state != "Z":
            children.setdefault(ppid, []).append((child, start))
    found, parents = set(), [pid]
    while parents:
        for child in children.get(parents.pop(), []):
            found.add(child)
            parents.append(child[0])
    return found


def _alive(processes):
    """Those of ``processes`` (pid, start time) still running (not exited, not zombies)."""
    table = _processes()
    return {(p, s) for p, s in processes if p in table and table[p][1:] != (s, "Z")
            and table[p][1] == s}  # fmt: skip


def _holds_open(pid, path):
    try:
        fds = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return False
    for fd in fds:
        try:
            if os.readlink(f"/proc/{pid}/fd/{fd}") == os.path.realpath(path):
                return True
        except OSError:
            continue
    return False


def _stop(pid):
    """SIGSTOP ``pid`` and wait until it is stopped (or gone)."""
    os.kill(pid, signal.SIGSTOP)
    while True:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] in "tTZX":
                    return
        except OSError:
            return
        time.sleep(0.001)


class _Watch(threading.Thread):
    """While a sweep runs in this process: every process it starts (its local Ray's).

    With ``victim``, the worker that trains that trial (the process holding its log open)
    is stepped, stopped between slices of 10 ms, until its first ``checkpoint.pt``
    exists, and then killed (SIGKILL) while stopped: in the middle of its training
    whatever the machine's speed. ``killed`` is then its pid.
    """

    def __init__(self, victim=None):
        super().__init__(daemon=True)
        self.victim, self.seen, self.killed = victim, set(), None
        self.done = threading.Event()

    def run(self):
        while not self.done.is_set():
            procs = _descendants(os.getpid())
            self.seen |= procs
            v = self.victim
            if v is not None and self.killed is None:
                for pid in (p for p, _ in procs if _holds_open(p, v.log)):
                    _stop(pid)
                    while not (Path(v.run_dir) / "checkpoint.pt").is_file():
                        os.kill(pid, signal.SIGCONT)
                        time.sleep(0.01)
                        _stop(pid)
                    os.kill(pid, signal.SIGKILL)
                    self.killed = pid
            self.done.wait(0.2)

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.done.set()
        self.join()
        deadline = time.monotonic() + 30  # the shut-down Ray's processes exit
        while _alive(self.seen) and time.monotonic() < deadline:
            time.sleep(0.1)


#: Three BC trials: traj1 finishes, traj2 is killed mid-run, traj1000 raises when it
#: loads the demonstrations (which hold fewer).
RAY_TRIALS = """
[grid]
method = ["bc"]
trajectories = [1, 2, 1000]
seed = [7]

[base]
iterations = 10
patience = 0
num_envs = 1
final_eval_episodes = 1
"""


@pytest.mark.slow
@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="finds processes in /proc")
@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="needs the sweep extra")
def test_ray_sweep_survives_a_killed_worker_and_a_raising_trial_and_the_rerun_resumes(
    tmp_path, capsys
):
    from occmatch_train.checkpoint import load_checkpoint
    from occmatch_train.run_state import read_rows

    path = _write(tmp_path / "ray.toml", RAY_TRIALS)
    sweep = load_sweep(path)
    good, killed, raising = sweep.trials
    argv = ["sweep", str(path), "--num-cpus", "2", "--no-progress"]
    with _Watch(victim=killed) as watch:
        assert main(argv) == 1
    out = capsys.readouterr().out
    assert watch.killed is not None and watch.seen and not _alive(watch.seen)  # Ray is gone
    assert "on Ray (local)" in out and "1 of 3 trials finished, 2 failed" in out
    assert f"finished {good.name}: return" in out
    failures = sweep.directory / "failures"
    died = json.loads((failures / f"{killed.name}.json").read_text())
    assert died["error"].startswith("WorkerCrashedError: The worker died unexpectedly")
    assert f"FAILED {killed.name}: WorkerCrashedError" in out and died["run_dir"] == killed.run_dir
    raised = json.loads((failures / f"{raising.name}.json").read_text())
    assert raised["error"].startswith("ValueError: trajectories=1000 but")
    assert "training pool holds 16" in raised["error"] and "Traceback" in raised["traceback"]
    assert f"FAILED {raising.name}: ValueError: trajectories=1000" in out
    assert trial_state(good) == "finished" and trial_state(killed) == "resume"
    ckpt = load_checkpoint(Path(killed.run_dir) / "checkpoint.pt")["iteration"]
    before = read_rows(killed.run_dir)[: ckpt + 1]
    assert ckpt < 9 and [r["iteration"] for r in before] == list(range(ckpt + 1))
    good_files = [*sorted(Path(good.run_dir).rglob("*")), Path(good.log)]
    stamps = {p: p.stat().st_mtime_ns for p in good_files}

    with _Watch() as watch:
        assert main(argv) == 1  # the raising trial fails again
    out = capsys.readouterr().out
    assert watch.seen and not _alive(watch.seen)
    assert "1 already finished, 2 to run (1 resumed)" in out
    assert f"resumed and finished {killed.name}" in out and good.name not in out
    assert f"FAILED {raising.name}: ValueError: trajectories=1000" in out
    assert "2 of 3 trials finished, 1 failed" in out
    assert trial_state(killed) == "finished" and not (failures / f"{killed.name}.json").exists()
    rows = read_rows(killed.run_dir)
    assert [r["iteration"] for r in rows] == list(range(10))
    assert rows[: ckpt + 1] == before  # continued after the checkpoint, not started over
    log = Path(killed.log).read_text()
    headers = [line.split()[2] for line in log.splitlines() if line.startswith("=== ")]
    assert headers == ["new:", "resume:"]  # one attempt killed, one resumed
    assert [*sorted(Path(good.run_dir).rglob("*")), Path(good.log)] == good_files
    assert {p: p.stat().st_mtime_ns for p in good_files} == stamps  # skipped, not rerun


def test_the_documented_sweep_files_expand(tmp_path):
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    repro = load_sweep(root / "docs" / "reproduction" / "sweep.toml", tmp_path / "repro")
    assert len(repro.trials) == 45
    by_method = {}
    for t in repro.trials:
        by_method.setdefault(t.method, []).append(t)
    assert sorted(by_method) == ["airl", "bc", "gail", "sil", "sil-fixed"]
    for method, trials in by_method.items():
        cfgs = [t.config() for t in trials]
        assert sorted({(c.trajectories, c.seed) for c in cfgs}) == [
            (n, s) for n in (2, 4, 8) for s in (100, 101, 102)
        ]
        assert {c.env_id for c in cfgs} == {"Hopper-v5"}
        assert {c.final_eval_episodes for c in cfgs} == {50}
        assert {t.preset for t in trials} == ({None} if method == "bc" else {"small"})
    assert {t.config().cost for t in by_method["sil-fixed"]} == {"fixed"}
    # the fair reproduction: six methods, every one on the same expert data
    fair = load_sweep(root / "docs" / "reproduction" / "fair.toml", tmp_path / "fair")
    assert len(fair.trials) == 54
    methods = {t.method for t in fair.trials}
    assert methods == {"bc-reference", "bc", "gail", "airl", "sil-fixed", "sil"}
    data = {}
    for t in fair.trials:
        cfg = t.config()
        data.setdefault((cfg.trajectories, cfg.seed), set()).add(
            (cfg.demos, cfg.trajectories, cfg.subsample_every, cfg.seed)
        )
        assert cfg.final_eval_episodes == 50 and cfg.subsample_every == 20
    assert len(data) == 9 and all(len(v) == 1 for v in data.values())
    ref = [t.config() for t in fair.trials if t.method == "bc-reference"]
    assert {(c.iterations, c.lr, c.batch_size, c.val_fraction) for c in ref} == {
        (100, 1e-4, 1024, 0.0)
    }
    cross = load_sweep(root / "docs" / "reproduction" / "reward-cross.toml", tmp_path / "x")
    assert len(cross.trials) == 6
    assert {(t.config().reward_form, t.config().reward_scale) for t in cross.trials} == {
        ("paper", "running")
    }
    paper = load_sweep(root / "docs" / "reproduction" / "paper.toml", tmp_path / "paper")
    assert len(paper.trials) == 276
    counts = {}
    for t in paper.trials:
        cfg = t.config()
        counts.setdefault(t.method, set()).add(cfg.trajectories)
        assert cfg.demos == str(root / "docs" / "reproduction" / "demos" / f"{cfg.env_id}.npz")
        if t.method != "bc":
            assert cfg.steps_per_iteration == 50_000 and cfg.iterations is None
    assert counts["sil-fixed"] == {2, 8, 32}
    assert counts["sil"] == counts["bc"] == counts["airl"] == {2, 4, 8, 16, 32}
    humanoid = load_sweep(root / "docs" / "reproduction" / "paper-humanoid.toml", tmp_path / "h")
    assert len(humanoid.trials) == 45
    for t in humanoid.trials:
        cfg = t.config()
        assert cfg.env_id == "Humanoid-v5" and cfg.trajectories in (8, 16, 32)
        assert cfg.demos == str(root / "docs" / "reproduction" / "demos" / "Humanoid-v5.npz")
    text = (root / "docs" / "sweeps.md").read_text()
    example = re.search(r"```toml\n(# sweeps/hopper.toml.*?)```", text, re.S).group(1)
    path = tmp_path / "hopper.toml"
    path.write_text(example)
    assert len(load_sweep(path).trials) == 120


def test_the_three_environment_sweep_runs_halfcheetah_first_on_the_fair_protocol(tmp_path):
    """docs/reproduction/three-envs.toml: fair.toml's six methods and settings on
    HalfCheetah-v5 and Walker2d-v5 with 4 trajectories, every HalfCheetah trial first."""
    from occmatch_train.config import bundled_data_dir

    root = Path(__file__).resolve().parents[2]
    path = root / "docs" / "reproduction" / "three-envs.toml"
    sweep = load_sweep(path, tmp_path / "three-envs")
    assert len(sweep.trials) == 36
    assert load_sweep(path).directory == root / "docs" / "reproduction" / "three-envs"
    cfgs = [t.config() for t in sweep.trials]
    envs = [c.env_id for c in cfgs]
    assert envs == ["HalfCheetah-v5"] * 18 + ["Walker2d-v5"] * 18
    # within an environment by method (the grid's order), then seed
    assert [t.method for t in sweep.trials[:18:3]] == [
        "bc-reference", "bc", "gail", "airl", "sil-fixed", "sil"
    ]  # fmt: skip
    assert [c.seed for c in cfgs[:3]] == [100, 101, 102]
    trpo = [t for t in sweep.trials if t.command != "bc"]
    assert len(trpo) == 24 and {t.preset for t in trpo} == {"small"}
    assert {t.preset for t in sweep.trials if t.command == "bc"} == {None}
    assert {t.method for t in trpo} == {"gail", "airl", "sil-fixed", "sil"}
    data = {}
    for cfg in cfgs:
        assert cfg.trajectories == 4 and cfg.final_eval_episodes == 50
        assert cfg.subsample_every == 20
        assert cfg.demos_path() == bundled_data_dir(cfg.env_id) / "demos.npz"
        data.setdefault((cfg.env_id, cfg.seed), set()).add(
            (str(cfg.demos_path()), cfg.trajectories, cfg.subsample_every, cfg.seed)
        )
    # one row per (environment, seed), and within it every method's expert data the same
    assert len(data) == 6 and all(len(v) == 1 for v in data.values())
    ref = [c for t, c in zip(sweep.trials, cfgs, strict=True) if t.method == "bc-reference"]
    assert {(c.iterations, c.lr, c.batch_size, c.val_fraction) for c in ref} == {
        (100, 1e-4, 1024, 0.0)
    }
    assert {t.config().cost for t in sweep.trials if t.method == "sil-fixed"} == {"fixed"}
    # the same [base] and [methods.*] as fair.toml
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    spec = tomllib.loads(path.read_text())
    fair = tomllib.loads((root / "docs" / "reproduction" / "fair.toml").read_text())
    assert spec["base"] == fair["base"] and spec["methods"] == fair["methods"]
    assert sorted(spec["grid"]["method"]) == sorted(fair["grid"]["method"])
    # the held-out floors the report compares with, and the header's count
    for env in ("HalfCheetah-v5", "Walker2d-v5"):
        assert (bundled_data_dir(env) / "metric-floor-heldout.json").is_file()
    header = path.read_text().split("[grid]", 1)[0]
    assert "36 trials" in " ".join(header.split())


def test_a_sweep_inside_the_working_directory_records_relative_paths_and_its_command(
    tmp_path, monkeypatch, capsys
):
    """Trials of a sweep kept inside the working directory (a repository) get run
    directories relative to it, so that their configs and provenance name none of
    the machine's directories; each session's provenance records the trial's own
    command, not the program that ran it."""
    monkeypatch.chdir(tmp_path)
    _write(tmp_path / "tiny.toml", TINY.replace("seed = [1, 2]", "seed = [4]"))
    (trial,) = load_sweep(tmp_path / "tiny.toml").trials
    assert trial.run_dir == str(Path("tiny") / "runs" / trial.name)
    assert trial.log == str(Path("tiny") / "logs" / f"{trial.name}.log")
    assert main(["sweep", "tiny.toml", "--local", "--no-progress"]) == 0
    run_dir = tmp_path / trial.run_dir
    assert json.loads((run_dir / "config.json").read_text())["run_dir"] == trial.run_dir
    (session,) = json.loads((run_dir / "provenance.json").read_text())["sessions"]
    assert session["argv"] == ["python -m occmatch_train", *trial.args()]
    assert shlex.split(trial.command_line())[3:] == trial.args()
    for name in ("config.json", "provenance.json"):
        assert str(tmp_path.resolve()) not in (run_dir / name).read_text()
    capsys.readouterr()


def test_a_relative_trial_on_a_node_without_the_sweeps_directory_fails_clearly(tmp_path):
    (trial,) = expand_sweep(
        {"grid": {"method": ["bc"]}}, base_dir=tmp_path, directory=tmp_path / "s"
    )
    relative = dataclasses.replace(trial, run_dir="s/runs/x", log="s/logs/x.log")
    outcome = _attempt(relative, cwd=str(tmp_path / "not-on-this-node"))
    assert outcome["status"] == "failed"
    assert "--storage" in outcome["error"] and "not-on-this-node" in outcome["error"]


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="needs the sweep extra")
def test_a_sweep_runs_unchanged_on_an_existing_ray_cluster(tmp_path, capsys):
    """A one-node cluster started as on a head node (``ray start --head``); the sweep
    joins it with ``--address`` and leaves it running; stopping the head stops it."""
    import shutil
    import socket
    import subprocess
    import tempfile

    port = _free_port()
    # Ray's Unix sockets live in its temp dir: keep the path short
    ray_tmp = tempfile.mkdtemp(prefix="ray", dir="/tmp")
    head = subprocess.Popen(
        [sys.executable, "-m", "ray.scripts.scripts", "start", "--head", "--block",
         "--num-cpus", "2", "--port", str(port), "--temp-dir", ray_tmp,
         "--include-dashboard", "false", "--disable-usage-stats"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while True:
            assert head.poll() is None, "ray start --head exited"
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                assert time.monotonic() < deadline, "the head node did not come up"
                time.sleep(0.5)
        path = _write(tmp_path / "cluster.toml", TINY.replace("seed = [1, 2]", "seed = [8, 9]"))
        argv = ["sweep", str(path), "--address", f"127.0.0.1:{port}", "--no-progress"]
        assert main(argv) == 0
        out = capsys.readouterr().out
        assert f"on Ray (127.0.0.1:{port})" in out and "2 of 2 trials finished, 0 failed" in out
        assert all(trial_state(t) == "finished" for t in load_sweep(path).trials)
        assert head.poll() is None  # the sweep left the cluster running
        assert main(argv) == 0
        assert "2 already finished, 0 to run" in capsys.readouterr().out
    finally:
        head.terminate()  # ray start --block stops the node's processes on SIGTERM
        try:
            head.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
            head.wait()
        shutil.rmtree(ray_tmp, ignore_errors=True)
