"""Behavioural cloning: recovers a linear-Gaussian expert, early-stops, splits its pairs."""

import math

import numpy as np
import pytest
import torch

from occmatch_train.algos.bc import BCTrainer, bc_pairs
from occmatch_train.config import bundled_data_dir
from occmatch_train.demos import load_demonstrations
from occmatch_train.occupancy import make_expert_set
from occmatch_train.policies import GaussianPolicy


def _linear_gaussian(rng, n, noise=0.1):
    w = np.array([[0.5, -1.0, 0.2], [1.5, 0.3, -0.7]])
    s = rng.normal(size=(n, 3))
    a = s @ w.T + noise * rng.normal(size=(n, 2))
    return w, torch.as_tensor(s, dtype=torch.float32), torch.as_tensor(a, dtype=torch.float32)


@pytest.mark.slow
def test_bc_recovers_a_linear_gaussian_expert():
    rng = np.random.default_rng(0)
    w, s, a = _linear_gaussian(rng, 4000)
    torch.manual_seed(0)
    policy = GaussianPolicy(3, 2, (32, 32))
    trainer = BCTrainer(policy, lr=3e-3, batch_size=128, seed=0)
    held = _linear_gaussian(rng, 500)[1:]
    for _ in range(30):
        stats = trainer.epoch((s, a), held)
    policy.load_state_dict(trainer.best_state)
    test_s = torch.as_tensor(rng.normal(size=(200, 3)), dtype=torch.float32)
    with torch.no_grad():
        mean, log_std = policy(test_s)
        log_std = log_std.detach()
    np.testing.assert_allclose(mean.numpy(), test_s.numpy() @ w.T, atol=0.15)
    np.testing.assert_allclose(log_std[0].numpy(), np.log(0.1), atol=0.25)
    # the negative log-likelihood approaches the noise's own entropy
    entropy = 2 * (0.5 * math.log(2 * math.pi * math.e) + math.log(0.1))
    assert stats["val_nll"] == pytest.approx(entropy, abs=0.3)


def test_bc_stops_early_when_the_held_out_loss_stops_falling():
    rng = np.random.default_rng(1)
    _, s, a = _linear_gaussian(rng, 40, noise=0.5)  # few pairs: the model overfits
    held = _linear_gaussian(rng, 40, noise=0.5)[1:]
    torch.manual_seed(1)
    trainer = BCTrainer(GaussianPolicy(3, 2, (64, 64)), lr=1e-2, batch_size=8, seed=1)
    epochs, patience = 0, 5
    while epochs < 500 and trainer.stale < patience:
        stats = trainer.epoch((s, a), held)
        epochs += 1
    assert epochs < 500 and trainer.stale == patience
    assert stats["val_nll"] > stats["best_val_nll"] == trainer.best_val
    # the kept state is the best one, not the last
    trainer.policy.load_state_dict(trainer.best_state)
    assert trainer.nll(*held) == pytest.approx(trainer.best_val, rel=1e-6)


def test_bc_pairs_split_is_seeded_and_disjoint():
    path = bundled_data_dir("Hopper-v5") / "demos.npz"
    demos = load_demonstrations(path)
    full = make_expert_set(demos, path, [0, 1], every=1)
    (ts, ta), (vs, _) = bc_pairs(demos, full, val_fraction=0.25, seed=3)
    assert len(ts) + len(vs) == 2000 and len(vs) == 500 and ta.shape == (1500, 3)
    again = bc_pairs(demos, full, val_fraction=0.25, seed=3)
    torch.testing.assert_close(again[1][0], vs)
    rows = {tuple(r) for r in ts.numpy().round(5)}
    assert not any(tuple(r) in rows for r in vs.numpy().round(5))
    sub = make_expert_set(demos, path, [5], every=20, seed=2)
    (s, a), (none, _) = bc_pairs(demos, sub, val_fraction=0.0)
    assert len(none) == 0 and len(s) == sub.spec["points"] == 50
    # the pairs are exactly the expert set's points, in some order
    points = {tuple(r) for r in sub.trajectories[0].round(5)}
    assert {tuple(r) for r in torch.cat([s, a], 1).numpy().round(5)} == points
