import numpy as np
import pytest

from occmatch_train.envs import MUJOCO_ENVS, RunningNormalizer, make_env, make_env_group


def test_running_statistics_equal_batch_statistics():
    rng = np.random.default_rng(0)
    data = rng.normal(3.0, 2.0, size=(1000, 4))
    norm = RunningNormalizer(4)
    for chunk in np.array_split(data, 7):
        norm.update(chunk)
    np.testing.assert_allclose(norm.mean, data.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(norm.var, data.var(axis=0), rtol=1e-10)
    z = norm.normalize(data)
    assert z.dtype == np.float32
    np.testing.assert_allclose(z.mean(axis=0), 0, atol=1e-5)
    np.testing.assert_allclose(z.std(axis=0), 1, atol=1e-4)


def test_clip_and_freeze():
    norm = RunningNormalizer(2, clip=5.0)
    norm.update(np.array([[0.0, 0.0], [2.0, 2.0]]))
    assert np.all(norm.normalize(np.array([1e6, -1e6])) == [5.0, -5.0])
    norm.freeze()
    norm.update(np.full((10, 2), 100.0))
    np.testing.assert_array_equal(norm.mean, [1.0, 1.0])
    assert norm.count == 2 and norm.frozen


def test_state_dict_round_trip_and_from_stats():
    norm = RunningNormalizer(3)
    norm.update(np.arange(12.0).reshape(4, 3))
    other = RunningNormalizer(3)
    other.load_state_dict(norm.state_dict())
    x = np.linspace(-3, 3, 9).reshape(3, 3)
    np.testing.assert_array_equal(other.normalize(x), norm.normalize(x))
    fixed = RunningNormalizer.from_stats(norm.mean, norm.std)
    assert fixed.frozen
    np.testing.assert_allclose(fixed.std, norm.std, rtol=1e-12)
    with pytest.raises(ValueError, match="missing"):
        other.load_state_dict({"mean": norm.mean})
    with pytest.raises(ValueError, match="shapes"):
        RunningNormalizer(2).load_state_dict(norm.state_dict())


def test_normaliser_bad_input():
    with pytest.raises(ValueError, match="dim"):
        RunningNormalizer(0)
    with pytest.raises(ValueError, match="clip"):
        RunningNormalizer(2, clip=0)
    norm = RunningNormalizer(2)
    with pytest.raises(ValueError, match="shape"):
        norm.update(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="last dimension"):
        norm.normalize(np.zeros(3))
    with pytest.raises(ValueError, match="std"):
        RunningNormalizer.from_stats(np.zeros(2), np.array([1.0, 0.0]))


@pytest.mark.parametrize("env_id", MUJOCO_ENVS)
def test_mujoco_env_groups(env_id, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes MUJOCO_LOG.TXT warnings into the cwd
    envs = make_env_group(env_id, 2)
    assert envs.num_envs == 2 and envs.max_episode_steps == 1000
    obs = envs.reset(0, seed=0)
    assert obs.shape == (envs.obs_dim,) and obs.dtype == np.float64
    nxt, reward, term, trunc = envs.step(0, np.full(envs.act_dim, 10.0))  # clipped
    assert nxt.shape == obs.shape and isinstance(reward, float)
    assert isinstance(term, bool) and isinstance(trunc, bool)
    envs.close()


def test_bad_env_arguments():
    with pytest.raises(ValueError, match="env_id"):
        make_env("NoSuchEnv-v0")
    with pytest.raises(TypeError, match="env_id"):
        make_env(3)
    with pytest.raises(ValueError, match="num_envs"):
        make_env_group("Hopper-v5", 0)
