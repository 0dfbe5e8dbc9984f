import csv
import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from occmatch_train.__main__ import main
from occmatch_train.cli import (
    COMMANDS,
    build_parser,
    config_from_json,
    config_to_json,
    make_config,
)
from occmatch_train.config import ExpertConfig, SILConfig
from occmatch_train.demos import load_demonstrations
from occmatch_train.expert_files import load_expert


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_help_lists_every_config_field(command, capsys):
    with pytest.raises(SystemExit) as info:
        main([command, "--help"])
    assert info.value.code == 0
    text = capsys.readouterr().out
    cls = COMMANDS[command].config_cls
    for f in dataclasses.fields(cls):
        assert "--" + f.name.replace("_", "-") in text, f.name
        first_words = " ".join(f.metadata["help"].split()[:3])
        assert first_words in " ".join(text.split()), f.name
    # each default is shown once
    for line in " ".join(text.split()).split("--"):
        assert line.lower().count("default") <= 1, line


def test_every_command_is_in_the_table_and_its_runner_exists():
    names = {"sil", "bc", "gail", "airl", "expert", "demos", "export-expert", "evaluate", "rollout"}
    names |= {"video", "summarize", "plot-progress", "plot-diagnostics", "sweep", "report"}
    assert set(COMMANDS) == names
    top = build_parser()[0].format_help()
    for name, cmd in COMMANDS.items():
        assert name in top
        assert callable(cmd.load()), name


def test_help_starts_without_torch():
    code = (
        "import sys\n"
        "from occmatch_train.__main__ import main\n"
        "for argv in (['--help'], ['sil', '--help'], ['evaluate', '--help']):\n"
        "    try:\n"
        "        main(argv)\n"
        "    except SystemExit:\n"
        "        pass\n"
        "assert 'torch' not in sys.modules, 'torch was imported'\n"
        "assert 'gymnasium' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, timeout=120)


def test_without_the_train_extra_one_line_says_what_to_install():
    # torch, gymnasium and mujoco made unimportable in a child interpreter
    code = (
        "import sys\n"
        "for name in ('torch', 'gymnasium', 'mujoco'):\n"
        "    sys.modules[name] = None\n"
        "import importlib.util\n"
        "real = importlib.util.find_spec\n"
        "importlib.util.find_spec = lambda n, *a: None if n in ('torch', 'gymnasium', "
        "'mujoco') else real(n, *a)\n"
        "from occmatch_train.__main__ import main\n"
        "sys.exit(main(['sil', '--iterations', '1']))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 1
    assert out.stderr.strip().count("\n") == 0
    assert "pip install 'occmatch[train]'" in out.stderr and "Traceback" not in out.stderr
    # and how to install from a checkout of the repository
    assert 'pip install -e ".[train]"' in out.stderr


def test_invalid_choice_and_unknown_option_show_the_subcommand(capsys):
    with pytest.raises(SystemExit) as info:
        main(["sil", "--cost", "euclid"])
    err = capsys.readouterr().err
    assert info.value.code == 2 and "'learned'" in err and "'fixed'" in err
    with pytest.raises(SystemExit):
        main(["sil", "--bogus", "1"])
    err = capsys.readouterr().err
    assert "usage: python -m occmatch_train sil" in err and "--bogus" in err
    with pytest.raises(SystemExit):
        main(["evaluate"])
    assert "run_dir is required" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["plot-progress"])
    assert "runs is required" in capsys.readouterr().err


def test_config_values_must_have_their_field_types():
    base = json.loads(config_to_json(make_config(SILConfig)))
    for field, bad in (("max_kl", "0.01"), ("iterations", "10"), ("seed", True),
                       ("num_envs", 2.5), ("progress", "no"), ("env_id", 5),
                       ("hidden_sizes", "64")):  # fmt: skip
        with pytest.raises(ValueError, match=f"SILConfig.{field}"):
            config_from_json(SILConfig, json.dumps({**base, field: bad}))
    ok = config_from_json(SILConfig, json.dumps({**base, "max_kl": 1}))
    assert ok.max_kl == 1.0 and isinstance(ok.max_kl, float)


def test_presets_and_overrides():
    parser, _ = build_parser()
    ns = parser.parse_args(["expert", "--preset", "paper", "--seed", "3", "--env", "Ant-v5"])
    cfg = make_config(ExpertConfig, ns.preset, **{
        k: v for k, v in vars(ns).items() if k not in ("preset", "command")
    })  # fmt: skip
    assert cfg.iterations == 500 and cfg.steps_per_iteration == 50000
    assert cfg.gamma == 0.995 and cfg.seed == 3 and cfg.env_id == "Ant-v5"
    ns = parser.parse_args(["expert", "--preset", "paper", "--iterations", "7"])
    assert make_config(ExpertConfig, "paper", iterations=ns.iterations).iterations == 7
    default = make_config(ExpertConfig)
    assert default.iterations == ExpertConfig().iterations
    ns = parser.parse_args(["expert", "--hidden-sizes", "8", "4", "--no-progress"])
    assert ns.hidden_sizes == [8, 4] and ns.progress is False


def test_bad_values_are_rejected(capsys):
    with pytest.raises(SystemExit) as info:
        main(["expert", "--max-kl", "-1"])
    assert info.value.code == 2
    assert "max_kl" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["expert", "--iterations", "many"])
    with pytest.raises(SystemExit):
        main(["expert", "--preset", "nope"])
    with pytest.raises(ValueError, match="preset"):
        make_config(ExpertConfig, "nope")
    with pytest.raises(ValueError, match="unknown"):
        make_config(ExpertConfig, bogus=1)
    with pytest.raises(ValueError, match="vf_method"):
        make_config(ExpertConfig, vf_method="sgd")


def test_config_json_round_trip():
    cfg = make_config(ExpertConfig, "paper", seed=4, hidden_sizes=[64, 32])
    back = config_from_json(ExpertConfig, config_to_json(cfg))
    assert back == cfg and back.hidden_sizes == (64, 32)
    with pytest.raises(ValueError, match="malformed"):
        config_from_json(ExpertConfig, "{")


@pytest.mark.slow
def test_expert_export_demos_smoke(tmp_path, capsys):
    run = tmp_path / "run"
    code = main([
        "expert", "--env", "Hopper-v5", "--iterations", "2", "--steps-per-iteration", "400",
        "--num-envs", "2", "--run-dir", str(run), "--no-progress", "--eval-episodes", "2",
        "--snapshot-every", "1",
    ])  # fmt: skip
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["iteration"] == 1 and out["env_steps"] >= 800
    rows = (run / "progress.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[0].startswith("iteration,env_steps")
    assert json.loads((run / "eval.json").read_text())["episodes"] == 2
    assert json.loads((run / "config.json").read_text())["steps_per_iteration"] == 400

    exported = tmp_path / "expert"
    assert main([
        "export-expert", "--checkpoint", str(run / "checkpoint.pt"), "--output",
        str(exported), "--episodes", "3",
    ]) == 0  # fmt: skip
    record = json.loads((exported / "expert.json").read_text())
    assert record["evaluation"]["episodes"] == 3
    assert record["provenance"]["iteration"] == 1
    expert = load_expert(exported)
    assert expert.env_id == "Hopper-v5" and expert.normalizer.frozen
    with np.load(exported / "normalizer.npz") as f:
        np.testing.assert_allclose(f["std"], expert.normalizer.std)
    # a snapshot has no config: its run's config and its iteration's log row give them
    (snapshot,) = [p for p in (run / "snapshots").iterdir() if p.name.startswith("iter_00000")]
    assert main([
        "export-expert", "--checkpoint", str(snapshot), "--output", str(tmp_path / "snap"),
        "--episodes", "1",
    ]) == 0  # fmt: skip
    capsys.readouterr()
    prov = json.loads((tmp_path / "snap" / "expert.json").read_text())["provenance"]
    first = next(csv.DictReader(open(run / "progress.csv")))
    assert prov["iteration"] == 0 and prov["config"]["steps_per_iteration"] == 400
    assert prov["env_steps"] == int(first["env_steps"]) and prov["wall_s"] > 0

    demos_path = tmp_path / "demos.npz"
    assert main([
        "demos", "--env", "Hopper-v5", "--expert", str(exported), "--episodes", "3",
        "--output", str(demos_path),
    ]) == 0  # fmt: skip
    demos = load_demonstrations(demos_path, env_id="Hopper-v5", obs_dim=11, act_dim=3)
    assert demos.n_episodes == 3
    np.testing.assert_allclose(demos.obs_mean, expert.normalizer.mean)
    capsys.readouterr()
    code = main(["demos", "--env", "Walker2d-v5", "--expert", str(exported), "--episodes", "1",
                 "--output", str(tmp_path / "w.npz")])  # fmt: skip
    assert code == 2 and "trained on" in capsys.readouterr().err
    assert not (tmp_path / "w.npz").exists()
    # a second run into the same directory without --resume is refused
    code = main(["expert", "--run-dir", str(run), "--iterations", "1", "--no-progress"])
    assert code == 2 and "--resume" in capsys.readouterr().err
    assert load_expert(run / "policy.pt").env_id == "Hopper-v5"


@pytest.mark.parametrize("command", ["bc", "sil", "gail", "airl"])
def test_a_missing_demonstrations_file_is_named_and_leaves_no_run_directory(
    command, tmp_path, capsys
):
    # Ant-v5's expert is bundled without demonstrations (they are large)
    run_dir = tmp_path / "run"
    assert main([command, "--env", "Ant-v5", "--run-dir", str(run_dir)]) == 2
    err = capsys.readouterr().err
    assert "no bundled demonstrations for env_id 'Ant-v5' (its expert is bundled" in err
    assert "'python -m occmatch_train demos --env Ant-v5 --episodes 32 --output" in err
    assert not run_dir.exists()
    missing = tmp_path / "nowhere.npz"
    assert main([command, "--demos", str(missing), "--run-dir", str(run_dir)]) == 2
    assert f"demonstrations file '{missing}' does not exist" in capsys.readouterr().err
    assert not run_dir.exists()


@pytest.mark.parametrize("command", ["sil", "bc"])
def test_a_version_less_env_id_gets_one_line_naming_the_bundled_id(
    command, tmp_path, monkeypatch, capfd
):
    monkeypatch.chdir(tmp_path)
    run_dir = tmp_path / "run"
    assert main([command, "--env", "HalfCheetah", "--run-dir", str(run_dir)]) == 2
    out, err = capfd.readouterr()
    assert err.count("\n") == 1 and "did you mean 'HalfCheetah-v5'" in err, err
    assert "deprecated" not in out + err and "WARN" not in out + err
    assert not run_dir.exists()


# --------------------------------------------------------------------------- run refusals

#: A BC run of one epoch and no final evaluation (a couple of seconds).
_TINY_BC = ["bc", "--iterations", "1", "--final-eval-episodes", "0", "--no-progress"]


def _one_line_error(capsys) -> str:
    """The one error line on stderr (after the run directory's line, where the run began)."""
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if not line.startswith("run directory: ")]
    assert len(lines) == 1 and err.endswith("\n") and "Traceback" not in err, err
    return lines[0] + "\n"


def test_a_run_directory_held_by_a_live_run_is_refused_with_status_2(tmp_path, capsys):
    # before: an uncaught RunLockedError, status 1
    from occmatch_train.run import Run

    run_dir = tmp_path / "run"
    holder = Run.open(make_config(ExpertConfig, run_dir=str(run_dir), progress=False), "f/1")
    try:
        assert main([*_TINY_BC, "--run-dir", str(run_dir), "--resume"]) == 2
        err = _one_line_error(capsys)
        assert f"run_dir '{run_dir}' is in use by pid" in err
    finally:
        holder.close()


def test_a_bad_run_directory_is_refused_with_status_2(tmp_path, capsys):
    # before: a NotADirectoryError traceback, status 1
    (tmp_path / "file").write_text("x")
    run_dir = tmp_path / "file" / "run"
    assert main([*_TINY_BC, "--run-dir", str(run_dir)]) == 2
    err = _one_line_error(capsys)
    assert f"run_dir '{run_dir}' cannot be created: '{tmp_path / 'file'}' is a file" in err


def test_a_full_disk_at_the_first_checkpoint_is_one_line_and_resumable(
    tmp_path, capsys, monkeypatch
):
    # before: torch's "unexpected pos 87680 vs 87568" traceback, then --resume refused the
    # directory (logs without a checkpoint)
    import errno

    from occmatch_train import checkpoint

    write = checkpoint.atomic_write_bytes

    def full(path, data):
        if str(path).endswith("checkpoint.pt"):
            raise OSError(errno.ENOSPC, "No space left on device")
        return write(path, data)

    run_dir = tmp_path / "run"
    with monkeypatch.context() as m:
        m.setattr(checkpoint, "atomic_write_bytes", full)
        assert main([*_TINY_BC, "--run-dir", str(run_dir)]) == 2
    err = _one_line_error(capsys)
    assert f"run_dir '{run_dir}': writing checkpoint.pt failed: No space left on device" in err
    assert "(the disk is full)" in err and "--resume starts the run over" in err
    assert main([*_TINY_BC, "--run-dir", str(run_dir), "--resume"]) == 0
    assert (run_dir / "checkpoint.pt").is_file() and (run_dir / "policy.pt").is_file()


def test_a_corrupt_config_json_is_refused_on_resume(tmp_path, capsys):
    run_dir = tmp_path / "run"
    assert main([*_TINY_BC, "--run-dir", str(run_dir)]) == 0
    capsys.readouterr()
    (run_dir / "config.json").write_text('{"batch_size": 25')
    # before: status 0, config.json rewritten from the checkpoint's config
    assert main([*_TINY_BC, "--run-dir", str(run_dir), "--resume"]) == 2
    assert "config.json is corrupt (config JSON is malformed" in _one_line_error(capsys)
    assert (run_dir / "config.json").read_text() == '{"batch_size": 25'


def test_any_operating_system_refusal_is_one_line_with_status_2(tmp_path, capsys, monkeypatch):
    # before: only some OSError subclasses were caught; a PermissionError (here while
    # reading the demonstrations) ended in a traceback with status 1
    import occmatch_train.algos.bc as bc

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied", str(tmp_path / "demos.npz"))

    monkeypatch.setattr(bc, "load_demonstrations", refuse)
    assert main([*_TINY_BC, "--run-dir", str(tmp_path / "run")]) == 2
    err = _one_line_error(capsys)
    assert "Permission denied" in err and "demos.npz" in err
