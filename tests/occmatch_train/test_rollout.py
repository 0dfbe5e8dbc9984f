import numpy as np
import pytest
import torch

from occmatch_train.envs import EnvGroup, RunningNormalizer
from occmatch_train.policies import GaussianPolicy
from occmatch_train.rollout import Episode, EpisodeBatch, collect_episodes, episode_seed

from .toy_envs import CountingEnv


def _setup(num_envs=3):
    envs = EnvGroup([CountingEnv for _ in range(num_envs)])
    torch.manual_seed(0)
    policy = GaussianPolicy(2, 1, (8,))
    norm = RunningNormalizer(2)
    return envs, policy, norm


def _expected(seed):
    return 2 + seed % 5, seed % 2 == 0


def test_whole_episodes_to_step_budget_and_flags():
    envs, policy, norm = _setup()
    batch = collect_episodes(envs, policy, norm, steps=20, seed=7, max_episode_steps=100)
    assert batch.n_steps >= 20
    # no sample is an autoreset slot: each episode's counter runs 0..T-1 without gaps
    for k, ep in enumerate(batch):
        seed = episode_seed(7, k)
        length, terminates = _expected(seed)
        assert ep.length == length
        np.testing.assert_array_equal(ep.obs[:, 0], np.arange(length))
        np.testing.assert_array_equal(ep.obs[:, 1], seed)
        np.testing.assert_array_equal(ep.rewards, np.arange(1, length + 1))
        assert ep.terminated == terminates and ep.truncated == (not terminates)
        np.testing.assert_array_equal(ep.final_obs, [length, seed])
        np.testing.assert_array_equal(ep.next_obs[:, 0], np.arange(1, length + 1))
    # every action the envs received is a stored sample, and vice versa
    assert sum(len(e.actions_seen) for e in envs.envs) == batch.n_steps
    # stopping rule: the last episode started with fewer than 20 samples collected, then
    # at most num_envs episodes of at most 6 steps were finished
    assert batch.n_steps < 20 + envs.num_envs * 6
    assert batch.n_steps == int(batch.lengths.sum()) == batch.obs.shape[0]


def test_episode_count_mode_and_reproducibility():
    envs, policy, norm = _setup()
    g1 = torch.Generator().manual_seed(3)
    b1 = collect_episodes(
        envs,
        policy,
        norm,
        episodes=5,
        seed=1,
        generator=g1,
        max_episode_steps=50,
        update_normalizer=False,
    )
    g2 = torch.Generator().manual_seed(3)
    b2 = collect_episodes(
        envs,
        policy,
        norm,
        episodes=5,
        seed=1,
        generator=g2,
        max_episode_steps=50,
        update_normalizer=False,
    )
    assert len(b1) == 5
    np.testing.assert_array_equal(b1.actions, b2.actions)
    np.testing.assert_array_equal(b1.obs, b2.obs)


def test_max_episode_steps_truncates():
    envs, policy, norm = _setup(1)
    batch = collect_episodes(envs, policy, norm, episodes=4, seed=0, max_episode_steps=3)
    for k, ep in enumerate(batch):
        length, terminates = _expected(episode_seed(0, k))
        assert ep.length == min(length, 3)
        if length > 3:
            assert ep.truncated and not ep.terminated
        else:
            assert ep.terminated == terminates


def test_step_flags_and_split():
    envs, policy, norm = _setup()
    batch = collect_episodes(envs, policy, norm, episodes=6, seed=2, max_episode_steps=100)
    term, trunc = batch.step_flags()
    ends = np.cumsum(batch.lengths) - 1
    assert term.sum() == batch.terminated.sum() and trunc.sum() == batch.truncated.sum()
    np.testing.assert_array_equal(term[ends], batch.terminated)
    np.testing.assert_array_equal(trunc[ends], batch.truncated)
    assert not (term | trunc)[np.setdiff1d(np.arange(batch.n_steps), ends)].any()
    parts = batch.split_per_episode(batch.rewards)
    assert [len(p) for p in parts] == list(batch.lengths)
    with pytest.raises(ValueError, match="rows"):
        batch.split_per_episode(np.zeros(batch.n_steps + 1))


def test_normaliser_updated_once_with_all_observations_and_obs_norm_consistent():
    envs, policy, norm = _setup()
    before = RunningNormalizer(2)
    batch = collect_episodes(envs, policy, norm, steps=15, seed=4, max_episode_steps=100)
    # obs_norm was computed with the statistics before the update (the initial ones)
    np.testing.assert_allclose(batch.obs_norm, before.normalize(batch.obs), rtol=1e-6)
    np.testing.assert_allclose(norm.mean, batch.obs.mean(axis=0))
    np.testing.assert_allclose(norm.var, batch.obs.var(axis=0))
    assert norm.count == batch.n_steps


def test_frozen_normaliser_is_not_updated():
    envs, policy, norm = _setup()
    norm.update(np.array([[1.0, 2.0], [3.0, 5.0]]))
    norm.freeze()
    mean = norm.mean.copy()
    collect_episodes(envs, policy, norm, steps=10, seed=4, max_episode_steps=100)
    np.testing.assert_array_equal(norm.mean, mean)
    assert norm.count == 2


def test_deterministic_actions_are_policy_mean():
    envs, policy, norm = _setup()
    batch = collect_episodes(
        envs, policy, norm, episodes=3, seed=0, deterministic=True, max_episode_steps=10
    )
    with torch.no_grad():
        mean, _ = policy(torch.from_numpy(batch.obs_norm))
    np.testing.assert_allclose(batch.actions, mean.numpy(), rtol=1e-6)


def test_action_noise_zero_is_the_deterministic_collection_and_noise_has_its_scale():
    envs, policy, norm = _setup()
    kw = dict(episodes=4, seed=3, deterministic=True, max_episode_steps=10)
    clean = collect_episodes(envs, policy, norm, update_normalizer=False, **kw)
    zero = collect_episodes(envs, policy, norm, update_normalizer=False, action_noise=0.0, **kw)
    np.testing.assert_array_equal(clean.actions, zero.actions)
    np.testing.assert_array_equal(clean.obs, zero.obs)
    np.testing.assert_array_equal(clean.returns, zero.returns)
    noisy = collect_episodes(envs, policy, norm, update_normalizer=False, action_noise=0.5, **kw)
    again = collect_episodes(envs, policy, norm, update_normalizer=False, action_noise=0.5, **kw)
    np.testing.assert_array_equal(noisy.actions, again.actions)  # seeded by seed
    with torch.no_grad():
        mean, _ = policy(torch.from_numpy(noisy.obs_norm))
    noise = noisy.actions - mean.numpy()
    half_range = (envs.action_high - envs.action_low) / 2
    assert noise.std() == pytest.approx(0.5 * half_range[0], rel=0.35)
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="action_noise"):
            collect_episodes(envs, policy, norm, action_noise=bad, **kw)


def test_bad_arguments():
    envs, policy, norm = _setup()
    with pytest.raises(ValueError, match="exactly one"):
        collect_episodes(envs, policy, norm, max_episode_steps=5)
    with pytest.raises(ValueError, match="steps"):
        collect_episodes(envs, policy, norm, steps=0, max_episode_steps=5)
    with pytest.raises(ValueError, match="max_episode_steps"):
        collect_episodes(envs, policy, norm, steps=5)
    with pytest.raises(ValueError, match=r"normalizer\.dim"):
        collect_episodes(envs, policy, RunningNormalizer(3), steps=5, max_episode_steps=5)
    with pytest.raises(TypeError, match="envs"):
        collect_episodes([CountingEnv()], policy, norm, steps=5, max_episode_steps=5)


def test_episode_and_batch_validation():
    obs = np.zeros((3, 2))
    good = dict(
        obs=obs,
        obs_norm=obs.astype(np.float32),
        actions=np.zeros((3, 1), np.float32),
        rewards=np.ones(3),
        terminated=True,
        truncated=False,
        final_obs=np.zeros(2),
        final_obs_norm=np.zeros(2, np.float32),
    )
    ep = Episode(**good)
    assert ep.length == 3 and ep.ret == 3.0
    with pytest.raises(ValueError, match="both"):
        Episode(**{**good, "truncated": True})
    with pytest.raises(ValueError, match="must end"):
        Episode(**{**good, "terminated": False})
    with pytest.raises(ValueError, match="rewards"):
        Episode(**{**good, "rewards": np.ones(2)})
    with pytest.raises(ValueError, match="at least one"):
        EpisodeBatch([])
    with pytest.raises(TypeError, match="Episode"):
        EpisodeBatch([good])


def test_sampled_actions_have_policy_mean_and_std():
    envs, policy, norm = _setup()
    with torch.no_grad():
        policy.log_std.fill_(np.log(0.5))
    batch = collect_episodes(
        envs,
        policy,
        norm,
        steps=3000,
        seed=0,
        max_episode_steps=100,
        update_normalizer=False,
        generator=torch.Generator().manual_seed(0),
    )
    with torch.no_grad():
        mean, _ = policy(torch.from_numpy(batch.obs_norm))
    noise = batch.actions - mean.numpy()
    assert abs(noise.mean()) < 0.05
    assert abs(noise.std() - 0.5) < 0.03


def test_custom_policy_network_falls_back_to_torch():
    envs, policy, norm = _setup()
    policy.mean_net.append(torch.nn.Tanh())
    batch = collect_episodes(
        envs, policy, norm, episodes=3, seed=0, deterministic=True, max_episode_steps=10
    )
    with torch.no_grad():
        mean, _ = policy(torch.from_numpy(batch.obs_norm))
    np.testing.assert_allclose(batch.actions, mean.numpy(), rtol=1e-6)
    assert np.all(np.abs(batch.actions) <= 1)


def test_actions_clipped_for_the_env_but_stored_raw():
    envs, policy, norm = _setup(1)
    with torch.no_grad():
        policy.mean_net[-1].bias.fill_(3.0)
        policy.mean_net[-1].weight.zero_()
    batch = collect_episodes(
        envs, policy, norm, episodes=2, seed=0, deterministic=True, max_episode_steps=10
    )
    np.testing.assert_allclose(batch.actions, 3.0)
    assert envs.envs[0].actions_seen == [1.0] * batch.n_steps


class _RecordingPolicy:
    """A policy of another library: acts through ``make_actor``, recording what it sees."""

    def __init__(self, act):
        self.act = act
        self.seen = []
        self.modes = []

    def make_actor(self, deterministic, generator):
        self.modes.append(deterministic)

        def actor(obs):
            self.seen.append(obs.copy())
            return self.act(obs)

        return actor


def test_a_policy_with_make_actor_gets_the_raw_observations_without_a_normaliser():
    envs = EnvGroup([CountingEnv for _ in range(2)])
    policy = _RecordingPolicy(lambda obs: 0.125 * obs[:, :1])
    batch = collect_episodes(
        envs, policy, None, episodes=3, seed=5, deterministic=True, max_episode_steps=10
    )
    assert policy.modes == [True]
    seen = np.concatenate(policy.seen)
    # raw float64 observations, stored as obs (and as float32 in obs_norm)
    assert seen.dtype == np.float64
    np.testing.assert_array_equal(np.sort(seen[:, 0]), np.sort(batch.obs[:, 0]))
    np.testing.assert_array_equal(batch.obs_norm, batch.obs.astype(np.float32))
    np.testing.assert_array_equal(batch.final_obs_norm[:, 0], batch.lengths)
    # the actions it chose, as float32, are the ones stored and stepped
    assert batch.actions.dtype == np.float32
    np.testing.assert_array_equal(batch.actions[:, 0], 0.125 * batch.obs[:, 0])
    assert sorted(a for e in envs.envs for a in e.actions_seen) == sorted(batch.actions[:, 0])
    # update_normalizer has nothing to update
    collect_episodes(envs, policy, None, episodes=1, seed=5, max_episode_steps=10)
    assert policy.modes == [True, False]


@pytest.mark.parametrize(
    ("act", "message"),
    [
        (lambda obs: np.zeros((len(obs), 2)), r"shape \(\d, 2\) for \d observations.*\(\d, 1\)"),
        (lambda obs: np.zeros(1), r"shape \(1,\)"),
        (lambda obs: np.full((len(obs), 1), np.nan), "not finite"),
    ],
)
def test_actions_of_the_wrong_shape_or_not_finite_are_refused(act, message):
    envs = EnvGroup([CountingEnv for _ in range(2)])
    with pytest.raises(ValueError, match=message):
        collect_episodes(envs, _RecordingPolicy(act), None, episodes=2, max_episode_steps=10)
