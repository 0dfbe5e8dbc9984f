import warnings

import mujoco
import numpy as np
import pytest

from occmatch_train.envs import (
    MUJOCO_ENVS,
    MujocoDeprecationWarning,
    MujocoWarning,
    RunningNormalizer,
    _mujoco_warning,
    make_env,
    make_env_group,
)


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


@pytest.mark.parametrize(
    ("given", "meant"),
    [("HalfCheetah", "HalfCheetah-v5"), ("Hopper", "Hopper-v5"), ("CartPole", "CartPole-v1")],
)
def test_a_version_less_id_is_refused_naming_the_versioned_one(given, meant):
    # Gymnasium would resolve it to its latest version with a warning; the bundled
    # experts and demonstrations are kept under the versioned id
    with pytest.raises(ValueError, match=rf"^env_id '{given}' names no environment version"):
        make_env(given)
    with pytest.raises(ValueError, match=rf"did you mean '{meant}'\?$"):
        make_env(given)


@pytest.mark.parametrize(
    ("given", "meant"),
    [("hopper-v5", "Hopper-v5"), ("HalfCheeta-v5", "HalfCheetah-v5"), ("Walker-v5", "Walker2d-v5")],
)
def test_an_unregistered_id_names_the_closest_registered_one(given, meant):
    with pytest.raises(ValueError, match=rf"'{given}' is not a registered .*'{meant}'\?$"):
        make_env(given)
    with pytest.raises(ValueError, match=r"^env_id 'NoSuchThing-v0' is not a registered [^:]*$"):
        make_env("NoSuchThing-v0")  # nothing close: no suggestion


def test_library_deprecations_are_not_shown_when_an_environment_is_made(
    tmp_path, monkeypatch, capfd
):
    monkeypatch.chdir(tmp_path)
    previous = mujoco.get_mju_user_warning()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        make_env("HalfCheetah-v5").close()  # MuJoCo: compiler attribute 'settotalmass'
        make_env("Hopper-v4").close()  # Gymnasium: the environment is out of date
    out, err = capfd.readouterr()
    assert "deprecated" not in err + out and "out of date" not in err + out
    assert [str(w.message) for w in caught] == []
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    assert mujoco.get_mju_user_warning() is previous  # MuJoCo's own handler back


def test_other_mujoco_warnings_still_reach_the_user():
    with pytest.warns(MujocoWarning, match="^MuJoCo: Nan, Inf or huge value") as record:
        _mujoco_warning("Nan, Inf or huge value in QACC at DOF 0")
    assert not issubclass(record[0].category, DeprecationWarning)
    with pytest.warns(MujocoDeprecationWarning):
        _mujoco_warning("compiler attribute 'x' is deprecated")
