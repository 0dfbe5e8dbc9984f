import dataclasses

import numpy as np
import pytest
import torch

from occmatch_train.envs import EnvGroup, RunningNormalizer
from occmatch_train.policies import GaussianPolicy, ValueFunction, gaussian_kl
from occmatch_train.rollout import collect_episodes
from occmatch_train.trpo import (
    TRPOConfig,
    compute_advantages,
    conjugate_gradient,
    fisher_vector_product,
    gae,
    get_flat_params,
    line_search,
    set_flat_params,
    trpo_update,
)

from .toy_envs import CountingEnv, TargetEnv


def _brute_force_gae(rewards, values, boot, gamma, lam):
    t_len = len(rewards)
    v_next = np.append(values[1:], boot)
    deltas = rewards + gamma * v_next - values
    return np.array(
        [sum((gamma * lam) ** k * deltas[t + k] for k in range(t_len - t)) for t in range(t_len)]
    )


def test_gae_terminated_closed_form():
    # lambda = 1, V = 0, r = 1: A_t is the discounted return to go, no bootstrap
    gamma = 0.9
    adv, ret = gae(np.ones(4), np.zeros(4), 0.0, gamma, 1.0)
    expected = np.array([(1 - gamma ** (4 - t)) / (1 - gamma) for t in range(4)])
    np.testing.assert_allclose(adv, expected)
    np.testing.assert_allclose(ret, expected)


def test_gae_truncated_bootstraps_final_value():
    gamma, boot = 0.9, 10.0
    adv, _ = gae(np.ones(3), np.zeros(3), boot, gamma, 1.0)
    expected = np.array(
        [(1 - gamma ** (3 - t)) / (1 - gamma) + gamma ** (3 - t) * boot for t in range(3)]
    )
    np.testing.assert_allclose(adv, expected)
    # lambda = 0: one-step TD errors
    values = np.array([1.0, 2.0, 3.0])
    adv0, ret0 = gae(np.array([0.5, 0.5, 0.5]), values, boot, gamma, 0.0)
    np.testing.assert_allclose(adv0, [0.5 + 0.9 * 2 - 1, 0.5 + 0.9 * 3 - 2, 0.5 + 0.9 * 10 - 3])
    np.testing.assert_allclose(ret0, adv0 + values)


def test_gae_matches_brute_force_general():
    rng = np.random.default_rng(1)
    r, v = rng.normal(size=7), rng.normal(size=7)
    adv, _ = gae(r, v, 0.7, 0.99, 0.95)
    np.testing.assert_allclose(adv, _brute_force_gae(r, v, 0.7, 0.99, 0.95))
    with pytest.raises(ValueError, match="equal shape"):
        gae(r, v[:3], 0.0, 0.99, 0.95)


def test_batch_advantages_bootstrap_only_on_truncation():
    envs = EnvGroup([CountingEnv, CountingEnv])
    policy = GaussianPolicy(2, 1, (4,))
    batch = collect_episodes(
        envs, policy, RunningNormalizer(2), episodes=6, seed=5, max_episode_steps=100
    )
    assert batch.terminated.any() and batch.truncated.any()  # a mixed batch
    torch.manual_seed(0)
    value_fn = ValueFunction(2, (4,))
    with torch.no_grad():
        values = value_fn(torch.from_numpy(batch.obs_norm)).double().numpy()
        finals = value_fn(torch.from_numpy(batch.final_obs_norm)).double().numpy()
    adv, ret = compute_advantages(value_fn, batch, batch.rewards, 0.9, 0.8)
    for i, s in enumerate(batch.slices):
        boot = finals[i] if batch.truncated[i] else 0.0
        expected = _brute_force_gae(batch.rewards[s], values[s], boot, 0.9, 0.8)
        np.testing.assert_allclose(adv[s], expected, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(ret, adv + values, rtol=1e-6)


def test_conjugate_gradient_solves_spd_system():
    rng = np.random.default_rng(0)
    m = rng.normal(size=(6, 6))
    a = torch.tensor(m @ m.T + 6 * np.eye(6))
    b = torch.tensor(rng.normal(size=6))
    x = conjugate_gradient(lambda v: a @ v, b, iters=6, residual_tol=1e-30)
    np.testing.assert_allclose(x.numpy(), np.linalg.solve(a.numpy(), b.numpy()), rtol=1e-8)
    # fewer iterations than the dimension: not exact, but the residual shrinks
    x2 = conjugate_gradient(lambda v: a @ v, b, iters=2)
    assert torch.linalg.norm(a @ x2 - b) < torch.linalg.norm(b)
    with pytest.raises(ValueError, match="1-D"):
        conjugate_gradient(lambda v: v, torch.zeros(2, 2))


def test_fisher_vector_product_matches_explicit_kl_hessian():
    torch.manual_seed(0)
    policy = GaussianPolicy(2, 2, (3,)).double()
    obs = torch.randn(5, 2, dtype=torch.float64)
    theta0 = get_flat_params(policy).clone()
    with torch.no_grad():
        old_mean, old_log_std = policy(obs)

    def kl_of(theta):
        # functional forward of the same network
        params = {}
        i = 0
        for name, p in policy.named_parameters():
            params[name] = theta[i : i + p.numel()].view_as(p)
            i += p.numel()
        mean, log_std = torch.func.functional_call(policy, params, (obs,))
        return gaussian_kl(old_mean, old_log_std, mean, log_std).mean()

    hess = torch.autograd.functional.hessian(kl_of, theta0)
    v = torch.randn(theta0.numel(), dtype=torch.float64)
    fvp = fisher_vector_product(policy, obs, v, damping=0.1)
    np.testing.assert_allclose(fvp.numpy(), (hess @ v + 0.1 * v).numpy(), rtol=1e-6, atol=1e-9)


def test_line_search_rejects_steps_violating_kl():
    x0 = torch.zeros(2)
    step = torch.tensor([1.0, 0.0])

    def evaluate(x):  # surrogate improves along the step; kl = 100 |x|^2
        return float(x[0]), float(100 * (x**2).sum())

    x, info = line_search(evaluate, x0, step, max_kl=1e-6, backtracks=5)
    assert not info["accepted"] and torch.equal(x, x0) and info["step_fraction"] == 0.0
    # with a looser bound, the first fraction satisfying kl <= max_kl is accepted
    x, info = line_search(evaluate, x0, step, max_kl=2.0, backtracks=5)
    assert info["accepted"] and info["step_fraction"] == 0.125
    assert info["kl"] <= 2.0
    np.testing.assert_allclose(x.numpy(), [0.125, 0.0])


def test_line_search_rejects_steps_that_do_not_improve():
    x, info = line_search(lambda x: (-float(x[0]), 0.0), torch.zeros(1), torch.ones(1), max_kl=1.0)
    assert not info["accepted"] and float(x[0]) == 0.0


def _toy_setup(seed=0):
    torch.manual_seed(seed)
    envs = EnvGroup([TargetEnv for _ in range(4)])
    policy = GaussianPolicy(3, 2, (32, 32))
    value_fn = ValueFunction(3, (32, 32))
    return envs, policy, value_fn, RunningNormalizer(3)


def test_trpo_update_respects_trust_region_and_reward_hook():
    envs, policy, value_fn, norm = _toy_setup()
    gen = torch.Generator().manual_seed(0)
    batch = collect_episodes(
        envs, policy, norm, steps=800, seed=0, generator=gen, max_episode_steps=16
    )
    cfg = TRPOConfig(max_kl=0.01, gamma=0.9)
    obs = torch.from_numpy(batch.obs_norm)
    with torch.no_grad():
        m0, s0 = policy(obs)
    theta0 = get_flat_params(policy).clone()
    v0 = get_flat_params(value_fn).clone()
    stats = trpo_update(policy, value_fn, batch, batch.rewards, cfg)
    with torch.no_grad():
        m1, s1 = policy(obs)
        kl = float(gaussian_kl(m0, s0, m1, s1).mean())
    assert stats["accepted"] and 0 < kl <= cfg.max_kl * 1.0001
    assert abs(kl - stats["kl"]) < 1e-6
    assert not torch.equal(get_flat_params(value_fn), v0)

    # the same rewards given per episode give the same update
    set_flat_params(policy, theta0)
    set_flat_params(value_fn, v0)
    trpo_update(policy, value_fn, batch, batch.split_per_episode(batch.rewards), cfg)
    with torch.no_grad():
        m2, _ = policy(obs)
    np.testing.assert_allclose(m2.numpy(), m1.numpy(), rtol=1e-5, atol=1e-6)

    # a different reward model moves the policy differently
    set_flat_params(policy, theta0)
    set_flat_params(value_fn, v0)
    trpo_update(policy, value_fn, batch, -batch.rewards, cfg)
    with torch.no_grad():
        m3, _ = policy(obs)
    assert not np.allclose(m3.numpy(), m1.numpy(), atol=1e-4)


def test_trpo_update_bad_rewards():
    envs, policy, value_fn, norm = _toy_setup()
    batch = collect_episodes(envs, policy, norm, episodes=4, seed=0, max_episode_steps=16)
    cfg = TRPOConfig()
    with pytest.raises(ValueError, match="shape"):
        trpo_update(policy, value_fn, batch, np.zeros(batch.n_steps - 1), cfg)
    with pytest.raises(ValueError, match="episodes"):
        trpo_update(policy, value_fn, batch, [np.zeros(16)] * 3, cfg)
    with pytest.raises(ValueError, match=r"rewards\[0\]"):
        trpo_update(policy, value_fn, batch, [np.zeros(15)] * 4, cfg)
    bad = batch.rewards.copy()
    bad[0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        trpo_update(policy, value_fn, batch, bad, cfg)
    with pytest.raises(ValueError, match="max_kl"):
        trpo_update(policy, value_fn, batch, batch.rewards, dataclasses.replace(cfg, max_kl=0))
    with pytest.raises(ValueError, match="value_optimizer"):
        trpo_update(
            policy, value_fn, batch, batch.rewards, dataclasses.replace(cfg, vf_method="adam")
        )
    with pytest.raises(TypeError, match="EpisodeBatch"):
        trpo_update(policy, value_fn, list(batch), batch.rewards, cfg)


@pytest.mark.slow
@pytest.mark.parametrize("vf_method", ["lbfgs", "adam"])
def test_trpo_improves_return_on_toy_task(vf_method):
    envs, policy, value_fn, norm = _toy_setup(seed=1)
    gen = torch.Generator().manual_seed(1)
    cfg = TRPOConfig(max_kl=0.05, gamma=0.9, lam=0.95, vf_method=vf_method)
    v_opt = torch.optim.Adam(value_fn.parameters(), lr=cfg.vf_lr) if vf_method == "adam" else None
    returns = []
    for it in range(15):
        batch = collect_episodes(
            envs, policy, norm, steps=1000, seed=it, generator=gen, max_episode_steps=16
        )
        returns.append(batch.returns.mean())
        trpo_update(policy, value_fn, batch, batch.rewards, cfg, v_opt, gen)
    final = collect_episodes(
        envs,
        policy,
        norm,
        episodes=40,
        seed=999,
        deterministic=True,
        max_episode_steps=16,
        update_normalizer=False,
    )
    # the initial (near-zero mean, std 1) policy scores about -16 * (0.43 + 2) = -39
    assert returns[0] < -25
    assert final.returns.mean() > -3.0
    assert np.mean(returns[-3:]) > returns[0] + 15


def test_reward_model_interface():
    from occmatch_train.rewards import EnvironmentReward, RewardModel, check_rewards

    envs, policy, _, norm = _toy_setup()
    batch = collect_episodes(envs, policy, norm, episodes=3, seed=0, max_episode_steps=16)
    model = EnvironmentReward()
    assert isinstance(model, RewardModel) and model.update(batch, iteration=0) == {}
    assert model.columns == () and model.state_dict() == {}
    np.testing.assert_array_equal(check_rewards(batch, model.rewards(batch)), batch.rewards)
    with pytest.raises(ValueError, match="shape"):
        check_rewards(batch, batch.rewards[:-1])
    with pytest.raises(ValueError, match="non-finite"):
        check_rewards(batch, np.full(batch.n_steps, np.inf))
