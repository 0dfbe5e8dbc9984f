import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from occmatch_train.demos import load_demonstrations
from occmatch_train.envs import make_env_group
from occmatch_train.expert_files import bundled_expert_dir, evaluate_policy, load_expert


def test_bundled_hopper_files_are_consistent():
    root = bundled_expert_dir("Hopper-v5")
    record = json.loads((root / "expert.json").read_text())
    assert record["env_id"] == "Hopper-v5"
    assert record["evaluation"]["episodes"] == 50
    assert record["evaluation"]["return_mean"] >= 3000
    expert = load_expert(root)
    assert expert.env_id == "Hopper-v5" and expert.normalizer.frozen
    with np.load(root / "normalizer.npz", allow_pickle=False) as f:
        np.testing.assert_allclose(f["mean"], expert.normalizer.mean)
        np.testing.assert_allclose(f["std"], expert.normalizer.std)
    demos = load_demonstrations(root / "demos.npz", env_id="Hopper-v5", obs_dim=11, act_dim=3)
    assert demos.n_episodes == 32
    assert np.all(demos.episode_lengths == 1000)
    np.testing.assert_allclose(demos.obs_mean, expert.normalizer.mean)
    np.testing.assert_allclose(demos.obs_std, expert.normalizer.std)
    assert demos.returns.mean() >= 3000
    total = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
    assert total < 4 * 2**20
    with pytest.raises(ValueError, match="no bundled expert"):
        bundled_expert_dir("Nope-v0")


@pytest.mark.slow
def test_bundled_hopper_expert_reaches_its_return():
    torch.set_num_threads(1)
    expert = load_expert(bundled_expert_dir("Hopper-v5"))
    envs = make_env_group("Hopper-v5", 4)
    batch = evaluate_policy(envs, expert.policy, expert.normalizer, 4, seed=2024)
    assert batch.returns.min() >= 3000
    assert np.all(batch.lengths == 1000)


def test_bundled_demos_reproduce_expert_actions():
    root = bundled_expert_dir("Hopper-v5")
    expert = load_expert(root)
    demos = load_demonstrations(root / "demos.npz")
    ep = demos.episode(0)
    with torch.no_grad():
        obs = torch.from_numpy(expert.normalizer.normalize(ep.observations[:-1]))
        mean, _ = expert.policy(obs)
    # actions are the deterministic policy mean (observations were stored as float32)
    np.testing.assert_allclose(mean.numpy(), ep.actions, atol=2e-3)


@pytest.mark.parametrize(
    "env_id", ["Hopper-v5", "Walker2d-v5", "HalfCheetah-v5", "Ant-v5", "Humanoid-v5"]
)
def test_every_bundled_expert_loads_and_records_its_evaluation(env_id):
    root = bundled_expert_dir(env_id)
    record = json.loads((root / "expert.json").read_text())
    assert record["env_id"] == env_id
    assert record["evaluation"]["episodes"] == 50 and record["evaluation"]["deterministic"]
    assert record["provenance"]["config"]["env_id"] == env_id
    expert = load_expert(root)
    envs = make_env_group(env_id, 1)
    assert expert.policy.obs_dim == envs.obs_dim and expert.policy.act_dim == envs.act_dim
    batch = evaluate_policy(envs, expert.policy, expert.normalizer, 1, seed=5)
    # one deterministic episode lands within 5 standard deviations (and 10%) of the record
    ev = record["evaluation"]
    assert abs(batch.returns[0] - ev["return_mean"]) < max(
        5 * ev["return_std"], 0.1 * ev["return_mean"]
    )


REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(
    ("env_id", "path"),
    [
        ("Hopper-v5", "occmatch_train/data/hopper-v5/demos.npz"),
        ("HalfCheetah-v5", "occmatch_train/data/halfcheetah-v5/demos.npz"),
        ("Humanoid-v5", "docs/reproduction/demos/Humanoid-v5.npz"),
    ],
)
def test_committed_demonstrations_hold_the_samples_their_provenance_publishes(env_id, path):
    # each expert's PROVENANCE.md publishes the content digest of its demonstrations (the
    # Humanoid ones are kept beside the sweep files that use them, not in the package)
    text = (bundled_expert_dir(env_id) / "PROVENANCE.md").read_text()
    (published,) = re.findall(r"`([0-9a-f]{64})`", text)  # the one digest it quotes
    demos = load_demonstrations(REPO / path, env_id=env_id)
    assert demos.n_episodes == 32 and demos.content_sha256() == published


@pytest.mark.parametrize("env_id", ["Hopper-v5", "Walker2d-v5", "HalfCheetah-v5"])
def test_held_out_floor_is_the_expert_against_the_held_out_pool(env_id):
    """The committed floor scores the expert against demonstrations 16-31 only, and its
    PROVENANCE publishes the same numbers."""
    from occmatch_train.occupancy import demo_pools
    from occmatch_train.run_summary import expert_reference

    d = bundled_expert_dir(env_id)
    floor = json.loads((d / "metric-floor-heldout.json").read_text())
    _, heldout = demo_pools(load_demonstrations(d / "demos.npz").n_episodes)
    assert floor["protocol"] == "held-out" and floor["expert"]["indices"] == list(heldout)
    assert floor["episodes"] == 50 and floor["converged"] is True and floor["seed"] == 12345
    low, high = floor["sinkhorn_ci"]
    assert low < floor["sinkhorn_mean"] < high
    assert set(floor["perturbed"]) == {"stochastic", "noise_0.1", "noise_0.2"}
    assert f"**{floor['sinkhorn_mean']:.4f}**" in (d / "PROVENANCE.md").read_text()
    assert expert_reference(env_id)["floor"]["sinkhorn_mean"] == floor["sinkhorn_mean"]
