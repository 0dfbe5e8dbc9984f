import dataclasses
import json

import numpy as np
import pytest

from occmatch_train.__main__ import main
from occmatch_train.algos.expert import ExpertConfig
from occmatch_train.cli import (
    COMMANDS,
    build_parser,
    config_from_json,
    config_to_json,
    make_config,
)
from occmatch_train.demos import load_demonstrations
from occmatch_train.experts import load_expert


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


def test_commands_registered():
    assert {"expert", "demos", "export-expert"} <= set(COMMANDS)
    top = build_parser().format_help()
    for name in ("expert", "demos", "export-expert"):
        assert name in top


def test_presets_and_overrides():
    parser = build_parser()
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
