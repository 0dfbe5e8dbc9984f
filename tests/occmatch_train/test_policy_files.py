"""Policies of other libraries: evaluate --policy and rollout (docs/score-a-policy.md)."""

import json
import re
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from occmatch_train.__main__ import main
from occmatch_train.config import DATA_DIR
from occmatch_train.demos import load_demonstrations
from occmatch_train.evaluation import POLICY_EVALUATION_FIELDS
from occmatch_train.policy_files import load_policy, policy_kind, write_policy_episodes
from occmatch_train.rollout import episode_seed

ROOT = Path(__file__).resolve().parents[2]
FLOOR = json.loads((DATA_DIR / "hopper-v5" / "metric-floor-heldout.json").read_text())
#: What evaluate prints on stdout for --policy.
PRINTED = {
    "target", "env_id", "protocol", "episodes", "return_mean", "return_std",
    "expert_return_mean", "return_pct_of_expert", "sinkhorn_mean", "sinkhorn_std",
    "sinkhorn_ci", "expert_floor", "expert_floor_ci", "sinkhorn_all_trajectories",
    "sinkhorn_termination_aware", "wasserstein_pooled", "mmd_pooled", "perturbed",
    "perturbed_skipped", "converged", "output",
}  # fmt: skip

#: A module of policies written for the tests: ``half`` acts on the first three raw
#: observations, ``wrong`` has two action dimensions where Hopper-v5 has three.
POLICIES = """
import numpy as np

seen = []


def half(obs):
    seen.append(obs.copy())
    return -0.5 * obs[:, :3].astype(np.float32)


def wrong(obs):
    return np.zeros((len(obs), 2))


def broken(obs):
    raise KeyError("no such joint")
"""


class _Half(torch.nn.Module):
    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return -0.5 * obs[:, :3]


@pytest.fixture
def policies(tmp_path, monkeypatch):
    """The module ``policies_for_tests`` importable, and a TorchScript file of ``half``."""
    (tmp_path / "policies_for_tests.py").write_text(POLICIES)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "policies_for_tests", raising=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch marks TorchScript so
        torch.jit.save(torch.jit.script(_Half()), str(tmp_path / "half.pt"))
    return tmp_path


def _evaluate(capsys, *args) -> tuple[int, dict, str]:
    capsys.readouterr()
    code = main(["evaluate", "--env", "Hopper-v5", "--bootstrap", "20", "--pool-points", "100",
                 "--num-envs", "2", *args])  # fmt: skip
    out, err = capsys.readouterr()
    return code, json.loads(out) if code in (0, 3) else {}, err


def test_torchscript_and_callable_policies_are_scored_alike_on_raw_observations(policies, capsys):
    out = policies / "ts.json"
    code, printed, err = _evaluate(
        capsys, "--policy", str(policies / "half.pt"), "--episodes", "2", "--output", str(out)
    )
    assert code == 0 and set(printed) == PRINTED
    written = json.loads(out.read_text())
    assert set(written) == set(POLICY_EVALUATION_FIELDS)
    assert written["policy"]["kind"] == "torchscript" and len(written["policy"]["sha256"]) == 64
    # it cannot sample: the stochastic mode is skipped with its reason, the noise modes run
    assert set(written["perturbed"]) == {"noise_0.1", "noise_0.2"}
    assert "no sampling" in written["perturbed_skipped"]["stochastic"]
    assert "stochastic: skipped" in err
    # scored by the runs' protocol, beside the bundled expert's floor and its interval
    assert written["protocol"] == "held-out" and written["expert"] == FLOOR["expert"]
    assert printed["expert_floor"] == FLOOR["sinkhorn_mean"]
    assert printed["expert_floor_ci"] == FLOOR["sinkhorn_ci"]
    assert f"{FLOOR['sinkhorn_mean']:.4f}" in err
    assert 0 < written["sinkhorn_mean"] <= 2 and written["converged"] is True
    assert written["train_expert"] is None and written["env_steps"] is None
    # the same function as a module:function: the same episodes (it acts on the raw
    # observations: exactly what Hopper-v5 returns from the reset the protocol uses)
    code, again, _ = _evaluate(
        capsys, "--policy", "policies_for_tests:half", "--episodes", "2", "--output",
        str(policies / "callable.json"),
    )  # fmt: skip
    assert code == 0 and again["return_mean"] == printed["return_mean"]
    assert again["sinkhorn_mean"] == printed["sinkhorn_mean"]
    seen = sys.modules["policies_for_tests"].seen
    first_reset = gym.make("Hopper-v5").reset(seed=episode_seed(episode_seed(12345, 10**6), 0))
    assert seen[1].dtype == np.float64
    np.testing.assert_array_equal(seen[1][0], first_reset[0])  # seen[0]: the load check
    assert json.loads((policies / "callable.json").read_text())["policy"]["kind"] == "callable"


def test_a_default_output_beside_the_file_or_named_after_the_callable(
    policies, capsys, monkeypatch
):
    monkeypatch.chdir(policies)
    args = ("--episodes", "1", "--no-perturbed", "--bootstrap", "0")
    assert _evaluate(capsys, "--policy", str(policies / "half.pt"), *args)[0] == 0
    assert (policies / "half.evaluation.json").is_file()
    assert _evaluate(capsys, "--policy", "policies_for_tests:half", *args)[0] == 0
    assert (policies / "policies_for_tests.half.evaluation.json").is_file()


def _one_line_error(capsys, argv, match: str) -> None:
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0 and "Traceback" not in err, err
    assert re.search(match, err), err


@pytest.mark.parametrize("command", ["evaluate", "rollout"])
def test_bad_policies_are_one_line_errors_with_exit_status_2(policies, capsys, command):
    out = ["--output", str(policies / "x.npz")] if command == "rollout" else []
    base = [command, "--env", "Hopper-v5", *out, "--policy"]
    _one_line_error(capsys, [*base, str(policies / "missing.zip")], r"missing\.zip.*does not exist")
    (policies / "notes.txt").write_text("not a policy")
    _one_line_error(capsys, [*base, str(policies / "notes.txt")], "cannot tell what kind")
    torch.save({"w": torch.zeros(2)}, policies / "weights.pt")
    _one_line_error(capsys, [*base, str(policies / "weights.pt")], "torch.save file, not")
    _one_line_error(
        capsys, [*base, "policies_for_tests:wrong"],
        r"actions of shape \(1, 2\).*Hopper-v5 needs \(1, 3\)",
    )  # fmt: skip
    _one_line_error(capsys, [*base, "policies_for_tests:broken"], "KeyError.*no such joint")
    _one_line_error(capsys, [*base, "policies_for_tests:absent"], "has no attribute")
    _one_line_error(capsys, [*base, "no_such_module_here:act"], "cannot import")
    # the TorchScript module's three actions in Walker2d-v5, which has six
    _one_line_error(
        capsys,
        [command, "--env", "Walker2d-v5", *out, "--policy", str(policies / "half.pt")],
        r"shape \(1, 3\) for an observation batch of shape \(1, 17\).*needs \(1, 6\)",
    )
    _one_line_error(
        capsys,
        [*base, str(policies / "half.pt"), "--vec-normalize", str(policies / "notes.txt")],
        "vec_normalize.*torchscript policy",
    )
    # an unknown --policy-kind and a missing --env are refused by the parser
    for argv in (
        [*base, str(policies / "half.pt"), "--policy-kind", "onnx"],
        [command, *out, "--policy", str(policies / "half.pt")],
    ):
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 2


@pytest.mark.parametrize("command", ["evaluate", "rollout"])
def test_an_sb3_policy_without_stable_baselines3_says_what_to_install(
    command, tmp_path, monkeypatch, capsys
):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util,
        "find_spec",
        lambda n, *a: None if n == "stable_baselines3" else real(n, *a),
    )
    out = ["--output", str(tmp_path / "x.npz")] if command == "rollout" else []
    assert main([command, "--env", "Hopper-v5", *out, "--policy", "model.zip"]) == 1
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0 and "pip install 'occmatch[sb3]'" in err


def test_policy_kind_tells_the_files_apart(policies):
    assert policy_kind(str(policies / "half.pt")) == "torchscript"
    assert policy_kind("policies_for_tests:half") == "callable"
    with pytest.raises(FileNotFoundError, match="does not exist"):
        policy_kind(str(policies / "nothing.zip"))
    with pytest.raises(ValueError, match="is a directory"):
        policy_kind(str(policies))
    policy = load_policy("policies_for_tests:half", "Hopper-v5")
    assert (policy.obs_dim, policy.act_dim) == (11, 3) and policy.no_sampling
    with pytest.raises(ValueError, match="cannot sample"):
        policy.make_actor(False)


def test_rollout_writes_episodes_that_occmatch_score_reads(policies, capsys):
    from occmatch.score import score_files

    out = policies / "episodes.npz"
    capsys.readouterr()
    assert main([
        "rollout", "--policy", "policies_for_tests:half", "--env", "Hopper-v5",
        "--episodes", "3", "--num-envs", "2", "--output", str(out),
    ]) == 0  # fmt: skip
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] == 3 and summary["output"] == str(out)
    demos = load_demonstrations(out, env_id="Hopper-v5")
    assert demos.n_episodes == 3 and int(demos.episode_lengths.sum()) == summary["steps"]
    assert demos.metadata["policy"]["kind"] == "callable"
    assert demos.returns.mean() == pytest.approx(summary["return_mean"])
    # the initial states of evaluate's test episodes: the first is Hopper's reset
    first = gym.make("Hopper-v5").reset(seed=episode_seed(episode_seed(12345, 10**6), 0))[0]
    np.testing.assert_allclose(demos.episode(0).observations[0], first, rtol=1e-6)
    scored = score_files(DATA_DIR / "hopper-v5" / "demos.npz", [out], n_boot=20)
    (learner,) = scored["learners"]
    assert learner["episodes"] == 3 and 0 < learner["paper"]["mean"] <= 2
    # the command-line score reads it too
    from occmatch.__main__ import main as occmatch_main

    assert occmatch_main(["score", str(DATA_DIR / "hopper-v5" / "demos.npz"), str(out)]) == 0


def _doc_script() -> str:
    """The training script of docs/score-a-policy.md, with its budget cut to 2,000 steps."""
    page = (ROOT / "docs" / "score-a-policy.md").read_text()
    blocks = re.findall(r"^```python\n(.*?)^```$", page, re.MULTILINE | re.DOTALL)
    (script,) = [b for b in blocks if "model.learn(" in b]
    assert "total_timesteps=200_000" in script
    return script.replace("total_timesteps=200_000", "total_timesteps=2_000")


@pytest.mark.slow
def test_the_worked_example_trains_sb3_ppo_and_scores_it(tmp_path, monkeypatch, capsys):
    pytest.importorskip(
        "stable_baselines3", reason="the sb3 extra is not installed: pip install -e '.[sb3]'"
    )
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    monkeypatch.chdir(tmp_path)
    exec(compile(_doc_script(), "train_ppo.py", "exec"), {"__name__": "__main__"})
    assert Path("ppo-hopper.zip").is_file() and Path("ppo-hopper-vecnormalize.pkl").is_file()
    stats = ["--vec-normalize", "ppo-hopper-vecnormalize.pkl"]
    code, printed, err = _evaluate(
        capsys, "--policy", "ppo-hopper.zip", *stats, "--episodes", "2", "--no-perturbed"
    )
    assert code == 0 and set(printed) == PRINTED, err
    written = json.loads(Path("ppo-hopper.evaluation.json").read_text())
    assert set(written) == set(POLICY_EVALUATION_FIELDS)
    assert written["policy"]["kind"] == "sb3" and written["env_steps"] == 2048
    assert written["policy"]["vec_normalize"] == "ppo-hopper-vecnormalize.pkl"
    assert printed["expert_floor"] == FLOOR["sinkhorn_mean"]
    assert printed["expert_floor_ci"] == FLOOR["sinkhorn_ci"]
    assert printed["expert_return_mean"] > 3000
    assert printed["return_pct_of_expert"] == pytest.approx(
        100 * printed["return_mean"] / printed["expert_return_mean"]
    )
    assert 0 < printed["sinkhorn_mean"] <= 2 and printed["perturbed"] == {}
    # rolled out as SB3 acts: its own loop, from the protocol's first initial state, with
    # the VecNormalize statistics, takes the same actions and gets the same reward
    write_policy_episodes(
        "ppo-hopper.zip", "Hopper-v5", "eps.npz", vec_normalize=stats[1], episodes=1,
        num_envs=1,
    )  # fmt: skip
    ours = load_demonstrations("eps.npz").episode(0)
    model = PPO.load("ppo-hopper.zip", device="cpu")
    vec = VecNormalize.load(stats[1], DummyVecEnv([lambda: gym.make("Hopper-v5")]))
    vec.training = False
    env = gym.make("Hopper-v5")
    obs, _ = env.reset(seed=episode_seed(episode_seed(12345, 10**6), 0))
    actions, rewards, done = [], [], False
    while not done:
        action, _ = model.predict(vec.normalize_obs(obs[None]), deterministic=True)
        actions.append(action[0])
        obs, reward, terminated, truncated, _ = env.step(action[0])
        rewards.append(reward)
        done = terminated or truncated
    np.testing.assert_allclose(ours.actions, np.array(actions), rtol=1e-5, atol=1e-6)
    assert ours.rewards.sum() == pytest.approx(sum(rewards), rel=1e-6)
    # without the statistics the same file acts otherwise
    unnormalised = load_policy("ppo-hopper.zip", "Hopper-v5").make_actor(True)
    assert not np.allclose(unnormalised(ours.observations[:1].astype(np.float64)),
                           ours.actions[:1])  # fmt: skip
    # statistics that are not VecNormalize's, and a model of another action space
    Path("notes.txt").write_text("not a pickle")
    base = ["evaluate", "--env", "Hopper-v5", "--policy", "ppo-hopper.zip"]
    _one_line_error(capsys, [*base, "--vec-normalize", "notes.txt"], "not a readable VecNormalize")
    _one_line_error(capsys, [*base, "--vec-normalize", "none.pkl"], "none.pkl.*does not exist")
    _one_line_error(
        capsys, ["evaluate", "--env", "Walker2d-v5", "--policy", "ppo-hopper.zip"],
        r"acts in Box.*\(3,\).*Walker2d-v5 has actions Box.*\(6,\)",
    )  # fmt: skip
    # it samples: seeded, reproducible, and torch's global generator is left alone
    policy = load_policy("ppo-hopper.zip", "Hopper-v5", vec_normalize=stats[1])
    state = torch.get_rng_state()
    obs = np.repeat(ours.observations[:1].astype(np.float64), 4, axis=0)
    draws = [policy.make_actor(False, torch.Generator().manual_seed(3))(obs) for _ in range(2)]
    np.testing.assert_array_equal(draws[0], draws[1])
    assert not np.allclose(draws[0][0], draws[0][1])
    assert torch.equal(torch.get_rng_state(), state)
