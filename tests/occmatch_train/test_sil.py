"""SIL: reward proxy, critic step, pairing and subsampling, reward scaler, CLI smoke run."""

import copy
import json

import numpy as np
import pytest
import torch

import occmatch
from occmatch_train.__main__ import main
from occmatch_train.algos.sil import (
    CSV_FIELDS,
    RewardScaler,
    SILConfig,
    SinkhornRewardModel,
    expert_trajectories,
    iteration_pairing,
    plot_sil_runs,
)
from occmatch_train.checkpoint import load_checkpoint, save_checkpoint
from occmatch_train.cli import make_config
from occmatch_train.demos import load_demonstrations
from occmatch_train.experts import bundled_expert_dir, load_expert


def _episodes(rng, lengths, d):
    learner = rng.normal(size=(sum(lengths), d)).astype(np.float32)
    ends = np.cumsum(lengths)
    slices = [slice(int(e - n), int(e)) for e, n in zip(ends, lengths, strict=True)]
    return learner, slices


# ---------------------------------------------------------------- reward proxy


def test_reward_proxy_on_hand_made_episode():
    # every expert point points along e1; learner samples at cosine cost 0, 1, 2 and 1
    expert = [np.tile(np.array([[1.0, 0.0]], dtype=np.float32), (5, 1))]
    learner = np.array([[2.0, 0.0], [0.0, 3.0], [-1.0, 0.0], [0.0, -1.0]], dtype=np.float32)
    model = SinkhornRewardModel(2, cost="fixed")
    rewards, info = model.step(expert, learner, [slice(0, 4)], np.array([0]))
    length = 4
    # all expert rows equal, so c_j = C_j / L and r_j = (2 / L) (2 - C_j)
    np.testing.assert_allclose(rewards, [4 / length, 2 / length, 0.0, 2 / length], atol=1e-5)
    assert rewards[0] > rewards[1] > rewards[2]
    np.testing.assert_allclose(info["distance"], (0 + 1 + 2 + 1) / 4, atol=1e-5)
    np.testing.assert_allclose(rewards.sum(), 4 - 2 * info["distance"], atol=1e-5)
    assert np.isnan(info["critic_loss"])


@pytest.mark.parametrize("cost", ["fixed", "learned"])
def test_reward_proxy_range_and_sum_per_episode(cost):
    rng = np.random.default_rng(3)
    torch.manual_seed(0)
    expert = [rng.normal(size=(n, 5)).astype(np.float32) for n in (6, 8, 7)]
    lengths = [3, 11, 1, 25, 9]
    learner, slices = _episodes(rng, lengths, 5)
    pairing = np.array([0, 2, 1, 1, 0])
    model = SinkhornRewardModel(5, cost=cost, critic_features=4)
    rewards, info = model.step(expert, learner, slices, pairing)
    assert rewards.shape == (sum(lengths),)
    for s, n, w in zip(slices, lengths, info["distances"], strict=True):
        r = rewards[s]
        assert r.min() >= -1e-6 and r.max() <= 4.0 / n + 1e-6
        np.testing.assert_allclose(r.sum(), 4.0 - 2.0 * w, atol=1e-4)
    # the distances are the library's Sinkhorn distances of the pairs under the cost
    if cost == "fixed":
        ref = occmatch.sinkhorn_distances(
            [expert[k] for k in pairing], [learner[s] for s in slices], reg=0.01
        )
        np.testing.assert_allclose(info["distances"], ref, rtol=1e-4, atol=1e-5)


def test_rewards_come_from_the_critic_before_its_step():
    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    expert = [rng.normal(size=(10, 4)).astype(np.float32)]
    learner, slices = _episodes(rng, [12, 7], 4)
    model = SinkhornRewardModel(4, critic_features=3, critic_lr=1e-2)
    frozen = copy.deepcopy(model)
    rewards, _ = model.step(expert, learner, slices, np.array([0, 0]))
    ref, _ = frozen.step(expert, learner, slices, np.array([0, 0]))
    np.testing.assert_allclose(rewards, ref, atol=1e-6)
    after, _ = model.step(expert, learner, slices, np.array([0, 0]))
    assert np.abs(after - rewards).max() > 1e-6  # the critic did move


# ---------------------------------------------------------------- critic


def test_critic_loss_gradient_equals_minus_mean_of_batched_values():
    rng = np.random.default_rng(1)
    torch.manual_seed(1)
    expert = [rng.normal(size=(9, 6)).astype(np.float32) for _ in range(3)]
    learner, slices = _episodes(rng, [4, 15, 8, 2], 6)
    pairing = np.array([2, 0, 2, 1])
    model = SinkhornRewardModel(6, critic_features=5)
    critic = copy.deepcopy(model.critic)
    feats = critic(torch.cat([*map(torch.as_tensor, expert), torch.as_tensor(learner)]))
    fe = [feats[9 * k : 9 * (k + 1)] for k in range(3)]
    fl = feats[27:]
    costs = [occmatch.cosine_cost(fe[k], fl[s]) for s, k in zip(slices, pairing, strict=True)]
    res = occmatch.sinkhorn_batch(costs, reg=0.01)
    (-res.values.mean()).backward()
    model.optimizer = torch.optim.SGD(model.critic.parameters(), lr=0.0)
    _, info = model.step(expert, learner, slices, pairing)
    np.testing.assert_allclose(info["critic_loss"], float(-res.values.detach().mean()), rtol=1e-5)
    for p, q in zip(model.critic.parameters(), critic.parameters(), strict=True):
        torch.testing.assert_close(p.grad, q.grad, rtol=1e-4, atol=1e-7)


def test_critic_step_increases_the_distance_on_a_fixed_batch():
    rng = np.random.default_rng(2)
    torch.manual_seed(2)
    expert = [rng.normal(loc=0.3, size=(20, 6)).astype(np.float32) for _ in range(2)]
    learner, slices = _episodes(rng, [30, 25, 40], 6)
    pairing = np.array([0, 1, 0])
    model = SinkhornRewardModel(6)
    before = model.distances(expert, learner, slices, pairing, learned=True).mean()
    _, info = model.step(expert, learner, slices, pairing)
    np.testing.assert_allclose(info["distance"], before, rtol=1e-5)
    one = model.distances(expert, learner, slices, pairing, learned=True).mean()
    assert one > before
    for _ in range(20):
        model.step(expert, learner, slices, pairing)
    after = model.distances(expert, learner, slices, pairing, learned=True).mean()
    assert after > one + 0.01


def test_solves_are_warm_started_per_expert_and_the_starts_are_checkpointed(tmp_path):
    # The second iteration's pairs start from the first's mean potentials per expert
    # trajectory: same distances and rewards as a cold solve, fewer iterations; the
    # starts travel in the state dict, so a restored model solves identically.
    rng = np.random.default_rng(5)
    torch.manual_seed(5)
    expert = [rng.normal(loc=0.2, size=(50, 6)).astype(np.float32) for _ in range(2)]
    model = SinkhornRewardModel(6)
    learner, slices = _episodes(rng, [200, 150, 90, 260], 6)
    model.step(expert, learner, slices, np.array([0, 1, 0, 1]))
    learner, slices = _episodes(rng, [180, 240, 60], 6)
    pairing = np.array([1, 0, 0])
    cold = copy.deepcopy(model)
    cold.load_state_dict({**model.state_dict(), "warm": None})
    calls = []
    real = occmatch.sinkhorn_batch

    def spy(costs, **kw):
        res = real(costs, **kw)
        calls.append((kw.get("init_f"), res.n_iter.sum()))
        return res

    occmatch.sinkhorn_batch = spy
    try:
        state = model.state_dict()
        save_checkpoint(tmp_path / "ck.pt", {"reward_model": state})
        restored = SinkhornRewardModel(6)
        restored.load_state_dict(load_checkpoint(tmp_path / "ck.pt")["reward_model"])
        r_warm, i_warm = model.step(expert, learner, slices, pairing)
        r_cold, i_cold = cold.step(expert, learner, slices, pairing)
        r_rest, _ = restored.step(expert, learner, slices, pairing)
    finally:
        occmatch.sinkhorn_batch = real
    (init_w, iters_w), (init_c, iters_c), (_, iters_r) = calls
    assert all(f is not None and f.shape == (50,) for f in init_w)
    assert all(f is None for f in init_c)
    assert iters_w < iters_c and iters_r == iters_w
    np.testing.assert_allclose(i_warm["distances"], i_cold["distances"], rtol=1e-6)
    np.testing.assert_allclose(r_warm, r_cold, rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(r_rest, r_warm)


def test_reward_model_interface_and_bad_input():
    rng = np.random.default_rng(0)
    demos = load_demonstrations(bundled_expert_dir("Hopper-v5") / "demos.npz")
    model = SinkhornRewardModel(14, cost="fixed")
    with pytest.raises(ValueError, match="cost"):
        SinkhornRewardModel(14, cost="euclid")
    with pytest.raises(ValueError, match="reg"):
        SinkhornRewardModel(14, reg=0.0)
    learner, slices = _episodes(rng, [5, 5], 14)
    experts = expert_trajectories(demos, 2)
    with pytest.raises(ValueError, match="pairing"):
        model.step(experts, learner, slices, np.array([0, 2]))
    with pytest.raises(ValueError, match="pairing"):
        model.step(experts, learner, slices, np.array([0]))
    with pytest.raises(ValueError, match="update"):
        model.rewards(object())


# ---------------------------------------------------------------- pairing and subsampling


def test_expert_subsampling_is_seeded_and_reproducible():
    demos = load_demonstrations(bundled_expert_dir("Hopper-v5") / "demos.npz")
    a = expert_trajectories(demos, 4, every=20, seed=0)
    b = expert_trajectories(demos, 4, every=20, seed=0)
    c = expert_trajectories(demos, 4, every=20, seed=5)
    assert len(a) == 4 and all(x.shape == (50, 14) for x in a)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert any(not np.array_equal(x, y) for x, y in zip(a, c, strict=True))
    # each trajectory is every 20th row of [normalised state, action] from one offset
    for i, x in enumerate(a):
        full = np.concatenate([demos.normalized_observations(i), demos.episode(i).actions], axis=1)
        offsets = [o for o in range(20) if np.array_equal(full[o::20], x)]
        assert len(offsets) == 1
    assert np.abs(a[0][:, :11]).max() <= 5.0
    with pytest.raises(ValueError, match="n must lie"):
        expert_trajectories(demos, 33)
    with pytest.raises(TypeError, match="demos"):
        expert_trajectories([], 2)


def test_pairing_is_seeded_and_reproducible():
    p = iteration_pairing(40, 4, seed=0, iteration=3)
    np.testing.assert_array_equal(p, iteration_pairing(40, 4, seed=0, iteration=3))
    assert not np.array_equal(p, iteration_pairing(40, 4, seed=0, iteration=4))
    assert not np.array_equal(p, iteration_pairing(40, 4, seed=1, iteration=3))
    assert p.shape == (40,) and p.min() >= 0 and p.max() < 4 and len(set(p)) > 1
    with pytest.raises(ValueError, match="iteration"):
        iteration_pairing(4, 2, seed=0, iteration=-1)


# ---------------------------------------------------------------- reward scaler


def test_reward_scaler_divides_by_running_std_without_mean_subtraction(tmp_path):
    scaler = RewardScaler(clip=10.0)
    first = np.array([1.0, 2.0, 3.0])
    out = scaler(first)
    np.testing.assert_allclose(out, first / np.sqrt(first.var() + 1e-8))
    assert (out > 0).all()  # no mean subtraction
    second = np.array([0.5, 4.0, 2.5, 1.0])
    out2 = scaler(second)
    pooled = np.concatenate([first, second])
    np.testing.assert_allclose(scaler.std, np.sqrt(pooled.var() + 1e-8))
    np.testing.assert_allclose(scaler.mean, pooled.mean())
    np.testing.assert_allclose(out2, second / np.sqrt(pooled.var() + 1e-8))
    assert scaler.count == 7
    clipped = RewardScaler(clip=10.0)
    clipped(np.random.default_rng(0).normal(size=1000))
    np.testing.assert_array_equal(clipped(np.array([50.0, -50.0])), [10.0, -10.0])
    # persists through a checkpoint
    save_checkpoint(tmp_path / "s.pt", {"scaler": scaler.state_dict()})
    restored = RewardScaler()
    restored.load_state_dict(load_checkpoint(tmp_path / "s.pt")["scaler"])
    probe = np.array([0.1, 0.2])
    np.testing.assert_array_equal(restored(probe.copy()), scaler(probe.copy()))
    with pytest.raises(ValueError, match="clip"):
        RewardScaler(clip=0)
    with pytest.raises(ValueError, match="missing"):
        restored.load_state_dict({"count": 1})


# ---------------------------------------------------------------- config


def test_config_presets_and_validation():
    assert make_config(SILConfig).n_iterations() == 20
    paper = make_config(SILConfig, "paper")
    assert paper.n_iterations() == 250 and paper.steps_per_iteration == 50000
    assert make_config(SILConfig, "paper", env_id="Humanoid-v5").n_iterations() == 350
    assert make_config(SILConfig, "paper", iterations=7).n_iterations() == 7
    small = make_config(SILConfig, "small")
    assert small.n_iterations() * small.steps_per_iteration == 3_000_000
    assert small.max_env_steps == 3_000_000
    # The paper's critic learning rate is the default; the 3M-step preset uses 2e-4.
    assert make_config(SILConfig).critic_lr == paper.critic_lr == 5e-4
    assert small.critic_lr == 2e-4
    assert make_config(SILConfig, "small", critic_lr=5e-4).critic_lr == 5e-4
    for name, bad in (("cost", "l2"), ("trajectories", 0), ("critic_lr", 0.0), ("reg", -1.0)):
        with pytest.raises(ValueError, match=name):
            make_config(SILConfig, **{name: bad})


# ---------------------------------------------------------------- CLI smoke run


def _rows(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


@pytest.mark.slow
def test_sil_cli_smoke_run_writes_artefacts_and_resumes(tmp_path, capsys):
    run = tmp_path / "run"
    common = [
        "sil", "--steps-per-iteration", "300", "--num-envs", "2", "--trajectories", "2",
        "--no-progress", "--plot-every", "1",
    ]  # fmt: skip
    assert main([*common, "--iterations", "2", "--run-dir", str(run)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["iteration"] == 1 and out["env_steps"] >= 600
    for name in ("config.json", "progress.csv", "progress.jsonl", "checkpoint.pt", "policy.pt"):
        assert (run / name).is_file(), name
    assert (run / "sinkhorn.png").stat().st_size > 1000
    csv_lines = (run / "progress.csv").read_text().splitlines()
    assert csv_lines[0] == ",".join(CSV_FIELDS) and len(csv_lines) == 3
    rows = _rows(run / "progress.jsonl")
    assert [r["iteration"] for r in rows] == [0, 1]
    for r in rows:
        assert 0 < r["sinkhorn_fixed"] <= 2 and 0 < r["sinkhorn_learned"] <= 2
        assert r["critic_loss"] == pytest.approx(-r["sinkhorn_learned"], rel=1e-4)
        assert 0 < r["time_sinkhorn_s"] < r["time_iteration_s"]
    config = json.loads((run / "config.json").read_text())
    assert config["steps_per_iteration"] == 300 and config["cost"] == "learned"
    state = load_checkpoint(run / "checkpoint.pt")
    assert state["iteration"] == 1 and state["reward_model"]["critic"] is not None
    assert state["reward_scaler"]["count"] == out["env_steps"]
    assert load_expert(run / "policy.pt").env_id == "Hopper-v5"

    # without --resume the run is refused; with it, training continues where it stopped
    assert main([*common, "--iterations", "3", "--run-dir", str(run)]) == 2
    assert "--resume" in capsys.readouterr().err
    assert main([*common, "--iterations", "3", "--run-dir", str(run), "--resume"]) == 0
    capsys.readouterr()
    rows = _rows(run / "progress.jsonl")
    assert [r["iteration"] for r in rows] == [0, 1, 2]
    resumed = load_checkpoint(run / "checkpoint.pt")
    assert resumed["iteration"] == 2 and resumed["reward_scaler"]["count"] == rows[-1]["env_steps"]

    # the resumed run equals an uninterrupted one
    straight = tmp_path / "straight"
    assert main([*common, "--iterations", "3", "--run-dir", str(straight)]) == 0
    capsys.readouterr()
    ref = load_checkpoint(straight / "checkpoint.pt")
    for key in ("policy", "value"):
        for name, tensor in ref[key].items():
            torch.testing.assert_close(resumed[key][name], tensor, msg=f"{key}.{name}")
    for name, tensor in ref["reward_model"]["critic"].items():
        torch.testing.assert_close(resumed["reward_model"]["critic"][name], tensor)
    assert _rows(straight / "progress.jsonl")[-1]["env_steps"] == rows[-1]["env_steps"]

    # the overlay plot of several runs
    png = tmp_path / "runs.png"
    assert main(["plot-sil", "--runs", str(run), str(straight), "--output", str(png)]) == 0
    assert png.stat().st_size > 1000 and str(png) in capsys.readouterr().out
    with pytest.raises(ValueError, match="labels"):
        plot_sil_runs([run], png, labels=["a", "b"])

    # a step budget stops before an iteration that would exceed it
    budget = tmp_path / "budget"
    code = main(
        [*common, "--iterations", "10", "--max-env-steps", "1000", "--run-dir", str(budget)]
    )
    assert code == 0
    capsys.readouterr()
    budget_rows = _rows(budget / "progress.jsonl")
    assert 1 <= len(budget_rows) < 10 and budget_rows[-1]["env_steps"] <= 1000

    # a changed training setting is refused on resume
    code = main([*common, "--iterations", "4", "--run-dir", str(run), "--resume", "--reg", "0.1"])
    assert code == 2 and "reg" in capsys.readouterr().err


@pytest.mark.slow
def test_sil_fixed_cost_ablation_smoke(tmp_path, capsys):
    run = tmp_path / "fixed"
    code = main([
        "sil", "--cost", "fixed", "--iterations", "1", "--steps-per-iteration", "200",
        "--num-envs", "2", "--run-dir", str(run), "--no-progress",
    ])  # fmt: skip
    assert code == 0
    capsys.readouterr()
    (row,) = _rows(run / "progress.jsonl")
    assert np.isnan(row["sinkhorn_learned"]) and np.isnan(row["critic_loss"])
    assert 0 < row["sinkhorn_fixed"] <= 2
    state = load_checkpoint(run / "checkpoint.pt")
    assert state["reward_model"]["critic"] is None
    assert (run / "sinkhorn.png").is_file()
