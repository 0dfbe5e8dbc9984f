"""GAIL's and AIRL's reward models: separation on toy data, AIRL's f and reward by hand."""

import copy

import numpy as np
import pytest
import torch

from occmatch_train.demos import DemoEpisode, Demonstrations
from occmatch_train.envs import RunningNormalizer
from occmatch_train.occupancy import make_expert_set
from occmatch_train.policies import GaussianPolicy
from occmatch_train.rewards import AIRLReward, GAILReward, RewardModel, expert_transitions
from occmatch_train.rollout import Episode, EpisodeBatch


def _identity_normalizer(dim):
    norm = RunningNormalizer(dim, clip=100.0)
    norm.load_state_dict(
        {
            "count": 10.0,
            "mean": np.zeros(dim),
            "var": np.ones(dim),
            "clip": 100.0,
            "eps": 0.0,
            "frozen": True,
        }
    )
    return norm


def _separable(rng, n, d, loc):
    return rng.normal(loc=loc, scale=0.5, size=(n, d)).astype(np.float32)


def test_gail_discriminator_loss_falls_and_separates_toy_data():
    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    expert = {"rows": _separable(rng, 512, 4, 1.5)}
    learner = {"rows": torch.as_tensor(_separable(rng, 512, 4, -1.5))}
    model = GAILReward(expert, None, hidden_sizes=(16, 16), lr=3e-3, batch_size=128, seed=0)
    assert isinstance(model, RewardModel)
    first = model._train(learner)
    for _ in range(30):
        last = model._train(learner)
    assert last["disc_loss"] < 0.5 * first["disc_loss"]
    assert last["disc_acc_learner"] > 0.95 and last["disc_acc_expert"] > 0.95
    with torch.no_grad():
        # -log D: large on expert-like pairs, near 0 on learner-like ones
        r_learner = model._reward(learner).mean()
        r_expert = model._reward({"rows": torch.as_tensor(expert["rows"])}).mean()
        bonus = GAILReward(expert, None, form="logit_bonus")
        r_bonus = bonus._reward(learner)
    assert r_expert > 2.0 > 0.5 > r_learner >= 0
    assert float(r_bonus.min()) >= 1.0 and float(r_bonus.max()) <= 21.0
    with pytest.raises(ValueError, match="form"):
        GAILReward(expert, None, form="airl")


def _policy(obs_dim, act_dim):
    torch.manual_seed(3)
    return GaussianPolicy(obs_dim, act_dim, (8,))


def test_airl_reward_is_f_minus_log_pi_and_h_is_dropped_on_terminations():
    rng = np.random.default_rng(1)
    obs_dim, act_dim, n = 3, 2, 6
    policy = _policy(obs_dim, act_dim)
    expert = {
        "rows": rng.normal(size=(n, obs_dim + act_dim)).astype(np.float32),
        "next_obs": rng.normal(size=(n, obs_dim)).astype(np.float32),
        "done": np.zeros(n, dtype=np.float32),
        "absorbing": np.zeros(n, dtype=np.float32),
        "next_absorbing": np.zeros(n, dtype=np.float32),
    }
    model = AIRLReward(expert, None, policy, gamma=0.9, hidden_sizes=(8,), seed=0)
    data = {k: torch.as_tensor(v) for k, v in expert.items()}
    data["done"] = torch.tensor([0, 1, 0, 1, 0, 0], dtype=torch.float32)
    s, a = data["rows"][:, :obs_dim], data["rows"][:, obs_dim:]
    zero = torch.zeros(n, 1)
    with torch.no_grad():
        g = model.g(torch.cat([data["rows"], zero], 1)).squeeze(-1)
        h_s = model.h(torch.cat([s, zero], 1)).squeeze(-1)
        h_next = model.h(torch.cat([data["next_obs"], zero], 1)).squeeze(-1)
        by_hand = g + 0.9 * h_next * (1 - data["done"]) - h_s
        torch.testing.assert_close(model.f(data), by_hand)
        # terminal transitions carry no h(s'), truncated/ongoing ones do
        assert torch.allclose(model.f(data)[data["done"] == 1], (g - h_s)[data["done"] == 1])
        log_pi = policy.log_prob(s, a)
        torch.testing.assert_close(model._reward(data), by_hand - log_pi)


def _batch(rng, lengths, terminated, obs_dim=3, act_dim=2, loc=0.0):
    episodes = []
    for n, term in zip(lengths, terminated, strict=True):
        obs = rng.normal(loc=loc, size=(n, obs_dim))
        episodes.append(
            Episode(
                obs=obs,
                obs_norm=obs.astype(np.float32),
                actions=rng.normal(loc=loc, size=(n, act_dim)).astype(np.float32),
                rewards=np.zeros(n),
                terminated=term,
                truncated=not term,
                final_obs=rng.normal(size=obs_dim),
                final_obs_norm=rng.normal(size=obs_dim).astype(np.float32),
            )
        )
    return EpisodeBatch(episodes)


def test_airl_learner_transitions_mark_only_terminations_and_training_separates():
    rng = np.random.default_rng(2)
    norm = _identity_normalizer(3)
    policy = _policy(3, 2)
    demo_eps = []
    for n, term in ((40, True), (50, False)):
        demo_eps.append(
            DemoEpisode(
                observations=rng.normal(loc=1.0, size=(n + 1, 3)).astype(np.float32),
                actions=rng.normal(loc=1.0, size=(n, 2)).astype(np.float32),
                rewards=np.zeros(n),
                terminations=np.eye(1, n, n - 1, dtype=bool)[0] if term else np.zeros(n, bool),
                truncations=np.zeros(n, bool) if term else np.eye(1, n, n - 1, dtype=bool)[0],
            )
        )
    demos = Demonstrations.from_episodes(demo_eps, np.zeros(3), np.ones(3), 100.0)
    data = expert_transitions(demos, make_expert_set(demos, "demos.npz", 2, every=1), norm)
    assert data["rows"].shape == (90, 5) and data["done"].sum() == 1 and data["done"][39] == 1
    np.testing.assert_allclose(data["next_obs"][0], demo_eps[0].observations[1], rtol=1e-6)
    model = AIRLReward(data, norm, policy, gamma=0.99, hidden_sizes=(16,), lr=1e-2, seed=0)
    batch = _batch(rng, [30, 20, 40], [True, False, True], loc=-1.0)
    stats = [model.update(batch, iteration=k) for k in range(150)]
    assert stats[-1]["disc_loss"] < stats[0]["disc_loss"]
    assert stats[-1]["disc_acc_learner"] > 0.9 and stats[-1]["disc_acc_expert"] > 0.9
    rewards = model.rewards(batch)
    assert rewards.shape == (batch.n_steps,) and np.isfinite(rewards).all()
    transitions = model._learner_data(batch)
    assert transitions["done"].tolist() == [float(i in (29, 89)) for i in range(90)]
    # the state round-trips and the restored model rewards identically
    other = AIRLReward(data, norm, policy, gamma=0.99, hidden_sizes=(16,), lr=1e-2, seed=5)
    other.load_state_dict(copy.deepcopy(model.state_dict()))
    a, b = model.update(batch, iteration=151), other.update(batch, iteration=151)
    assert a["disc_loss"] == b["disc_loss"]
    np.testing.assert_array_equal(model.rewards(batch), other.rewards(batch))
    with pytest.raises(ValueError, match="reward_model"):
        other.load_state_dict({"g": {}})


def test_airl_absorbing_state_takes_the_terminations_and_their_value():
    rng = np.random.default_rng(4)
    norm = _identity_normalizer(3)
    policy = _policy(3, 2)
    batch = _batch(rng, [5, 4, 6], [True, False, True])
    plain = AIRLReward(
        _expert_like(rng, absorbing=False), norm, policy, gamma=0.9, hidden_sizes=(8,)
    )
    data = _learner_transitions_of(plain, batch)
    assert data["done"].tolist() == [float(i in (4, 14)) for i in range(15)]
    torch.manual_seed(0)
    model = AIRLReward(
        _expert_like(rng, absorbing=True), norm, policy, gamma=0.9, hidden_sizes=(8,),
        absorbing=True,
    )  # fmt: skip
    data = {k: torch.as_tensor(v) for k, v in model._learner_data(batch).items()}
    # 15 real transitions plus one absorbing self-transition per termination
    assert len(data["rows"]) == 17 and data["done"].sum() == 0
    assert data["absorbing"].tolist() == [0.0] * 15 + [1.0, 1.0]
    assert data["next_absorbing"].tolist() == [float(i in (4, 14)) for i in range(15)] + [1, 1]
    assert float(data["rows"][15:].abs().sum()) == 0
    with torch.no_grad():
        logits = model._logits(data)
        reward = model._reward(data)
        flag = torch.zeros(1, 6)
        flag[0, 5] = 1.0
        g_abs = model.g(flag).squeeze()
        h_abs = model.h(flag[:, [0, 1, 2, 5]]).squeeze()
        f_abs = g_abs + 0.9 * h_abs - h_abs
    torch.testing.assert_close(logits[15], f_abs)  # no log pi in the absorbing state
    assert reward.shape == (15,)
    expected = logits[:15].clone()
    expected[[4, 14]] += 0.9 / 0.1 * f_abs
    torch.testing.assert_close(reward, expected)
    # a truncated episode's last step keeps its own reward
    torch.testing.assert_close(reward[8], logits[8])


def _expert_like(rng, absorbing):
    n = 12
    data = {
        "rows": rng.normal(size=(n, 5)).astype(np.float32),
        "next_obs": rng.normal(size=(n, 3)).astype(np.float32),
        "done": np.zeros(n, np.float32),
        "absorbing": np.zeros(n, np.float32),
        "next_absorbing": np.zeros(n, np.float32),
    }
    del absorbing
    return data


def _learner_transitions_of(model, batch):
    return model._learner_data(batch)
