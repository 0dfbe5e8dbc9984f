"""Config helpers: the bundled environment ids and the id a mistyped one most likely means."""

from __future__ import annotations

import pytest

from occmatch_train.config import SILConfig, bundled_env_ids, suggest_env_id


def test_bundled_env_ids_are_the_versioned_ids_of_the_bundled_experts():
    ids = bundled_env_ids()
    assert {"Hopper-v5", "HalfCheetah-v5", "Walker2d-v5", "Ant-v5", "Humanoid-v5"} <= set(ids)
    assert list(ids) == sorted(ids)


@pytest.mark.parametrize(
    ("given", "meant"),
    [
        ("HalfCheetah", "HalfCheetah-v5"),  # no version
        ("halfcheetah", "HalfCheetah-v5"),  # no version, lower case
        ("hopper-v5", "Hopper-v5"),  # case
        ("Hopper-v4", "Hopper-v5"),  # another version: the bundled one
        ("Walker-v5", "Walker2d-v5"),  # a typo
        ("HalfCheeta-v5", "HalfCheetah-v5"),
    ],
)
def test_suggest_env_id_names_the_bundled_id(given, meant):
    assert suggest_env_id(given) == meant


def test_suggest_env_id_is_none_for_an_exact_or_a_far_id():
    assert suggest_env_id("Hopper-v5") is None
    assert suggest_env_id("CartPole-v1") is None
    # over other candidates: the highest version of the same name
    assert suggest_env_id("CartPole", ["CartPole-v0", "CartPole-v1", "Acrobot-v1"]) == "CartPole-v1"


def test_demos_path_of_a_version_less_id_names_the_bundled_one_and_its_demos_command():
    # Ant-v5's expert is bundled without demonstrations
    with pytest.raises(FileNotFoundError) as info:
        SILConfig(env_id="Ant").demos_path()
    message = str(info.value)
    assert message.startswith("no bundled demonstrations for env_id 'Ant': did you mean 'Ant-v5'?")
    assert "'python -m occmatch_train demos --env Ant-v5 --episodes 32" in message
    with pytest.raises(FileNotFoundError, match=r"did you mean 'HalfCheetah-v5'\? \(its demo"):
        SILConfig(env_id="HalfCheetah").demos_path()
    with pytest.raises(FileNotFoundError, match=r"did you mean 'Hopper-v5'\? \(its demo"):
        SILConfig(env_id="Hopper").demos_path()
    with pytest.raises(FileNotFoundError, match="pass a demonstrations file as demos"):
        SILConfig(env_id="Swimmer-v5").demos_path()  # nothing bundled, nothing close
