import io
import json
import re
import zipfile
from dataclasses import replace

import numpy as np
import pytest
import torch

from occmatch_train.demos import (
    DemoEpisode,
    Demonstrations,
    load_demonstrations,
    save_demonstrations,
)
from occmatch_train.envs import EnvGroup, RunningNormalizer
from occmatch_train.policies import GaussianPolicy
from occmatch_train.rollout import collect_episodes

from .toy_envs import CountingEnv


def _demos():
    envs = EnvGroup([CountingEnv, CountingEnv])
    torch.manual_seed(0)
    norm = RunningNormalizer(2)
    norm.update(np.array([[0.0, 1.0], [4.0, 9.0]]))
    norm.freeze()
    batch = collect_episodes(
        envs,
        GaussianPolicy(2, 1, (4,)),
        norm,
        episodes=5,
        seed=3,
        deterministic=True,
        max_episode_steps=100,
    )
    return batch, norm, Demonstrations.from_batch(batch, norm, {"env_id": "Counting-v0"})


def test_from_batch_layout_and_round_trip(tmp_path):
    batch, norm, demos = _demos()
    assert demos.n_episodes == len(batch)
    assert demos.observations.shape == (batch.n_steps + len(batch), 2)
    for i, ep in enumerate(batch):
        d = demos.episode(i)
        np.testing.assert_allclose(d.observations[:-1], ep.obs)
        np.testing.assert_allclose(d.observations[-1], ep.final_obs)
        np.testing.assert_allclose(d.actions, ep.actions)
        assert d.terminations[-1] == ep.terminated and d.truncations[-1] == ep.truncated
        assert not (d.terminations[:-1] | d.truncations[:-1]).any()
        np.testing.assert_allclose(demos.normalized_observations(i), ep.obs_norm, rtol=1e-6)
    np.testing.assert_allclose(demos.returns, batch.returns)
    path = save_demonstrations(tmp_path / "d.npz", demos)
    back = load_demonstrations(path, env_id="Counting-v0", obs_dim=2, act_dim=1)
    for name in ("observations", "actions", "rewards", "terminations", "truncations",
                 "episode_lengths", "obs_mean", "obs_std"):  # fmt: skip
        np.testing.assert_array_equal(getattr(back, name), getattr(demos, name))
    assert back.metadata == demos.metadata and back.obs_clip == demos.obs_clip
    np.testing.assert_allclose(back.normalizer().std, norm.std, rtol=1e-12)
    with np.load(path, allow_pickle=False) as f:  # plain arrays, Minari's names
        assert {"observations", "actions", "rewards", "terminations", "truncations"} <= set(f.files)


def test_content_digest_is_of_the_samples_not_of_the_file_or_metadata(tmp_path):
    _, _, demos = _demos()
    digest = demos.content_sha256()
    assert re.fullmatch("[0-9a-f]{64}", digest)
    back = load_demonstrations(save_demonstrations(tmp_path / "d.npz", demos))
    assert back.content_sha256() == digest
    assert replace(demos, metadata={"rollout_s": 1.5}).content_sha256() == digest
    changes = {
        "observations": demos.observations + np.float32(1e-3),
        "actions": -demos.actions,
        "rewards": demos.rewards + 1.0,
        "obs_mean": demos.obs_mean + 1.0,
        "obs_std": 2 * demos.obs_std,
        "obs_clip": demos.obs_clip + 1.0,
    }
    for name, value in changes.items():
        assert replace(demos, **{name: value}).content_sha256() != digest, name
    # the same values in another dtype are other data
    wide = replace(demos, observations=demos.observations.astype(np.float64))
    assert wide.content_sha256() != digest


def _write(path, **arrays):
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    path.write_bytes(buf.getvalue())


def _arrays(demos):
    return {
        "format": np.array("occmatch_train.demos/1"),
        "observations": demos.observations,
        "actions": demos.actions,
        "rewards": demos.rewards,
        "terminations": demos.terminations,
        "truncations": demos.truncations,
        "episode_lengths": demos.episode_lengths,
        "episode_starts": demos.episode_starts,
        "obs_mean": demos.obs_mean,
        "obs_std": demos.obs_std,
        "obs_clip": np.float64(demos.obs_clip),
        "metadata": np.array(json.dumps(demos.metadata)),
    }


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda a: a.pop("actions"), "lacks fields"),
        (lambda a: a.update(format=np.array("other/9")), "format"),
        (lambda a: a.update(actions=a["actions"][:-1]), "actions has shape"),
        (lambda a: a.update(observations=a["observations"][:-1]), "observations has shape"),
        (lambda a: a.update(rewards=a["rewards"][:-1]), "rewards has shape"),
        (lambda a: a.update(obs_std=-a["obs_std"]), "obs_std"),
        (lambda a: a.update(obs_mean=a["obs_mean"][:1]), "obs_mean has shape"),
        (lambda a: a.update(metadata=np.array("{not json")), "metadata"),
        (lambda a: a.update(episode_starts=a["episode_starts"] + 1), "episode_starts"),
        (lambda a: a.update(episode_lengths=np.zeros(0, np.int64)), "episode_lengths"),
        (lambda a: a.update(terminations=np.ones_like(a["terminations"])), "before the last"),
        (lambda a: a.update(observations=np.full_like(a["observations"], np.nan)), "non-finite"),
        (lambda a: a.update(obs_clip=np.float64(0)), "obs_clip"),
    ],
)
def test_bad_files_raise_clear_errors(tmp_path, change, message):
    *_, demos = _demos()
    arrays = _arrays(demos)
    change(arrays)
    path = tmp_path / "bad.npz"
    _write(path, **arrays)
    with pytest.raises(ValueError, match="invalid demonstrations") as info:
        load_demonstrations(path)
    assert message in str(info.value)


def test_good_file_written_by_hand_loads(tmp_path):
    *_, demos = _demos()
    path = tmp_path / "ok.npz"
    _write(path, **_arrays(demos))
    assert load_demonstrations(path).n_episodes == demos.n_episodes


def test_corrupt_mismatched_and_object_files(tmp_path):
    *_, demos = _demos()
    good = save_demonstrations(tmp_path / "good.npz", demos)
    truncated = tmp_path / "trunc.npz"
    truncated.write_bytes(good.read_bytes()[:200])
    with pytest.raises(ValueError, match="unreadable"):
        load_demonstrations(truncated)
    text = tmp_path / "text.npz"
    text.write_text("hello")
    with pytest.raises(ValueError, match="invalid demonstrations"):
        load_demonstrations(text)
    single = tmp_path / "single.npy"
    np.save(single, np.zeros(3))
    with pytest.raises(ValueError, match="single array"):
        load_demonstrations(single)
    obj = tmp_path / "obj.npz"
    arrays = _arrays(demos)
    arrays["metadata"] = np.array([{"a": 1}], dtype=object)
    np.savez(obj, **arrays)
    with pytest.raises(ValueError, match="invalid demonstrations"):
        load_demonstrations(obj)
    with pytest.raises(ValueError, match="env_id"):
        load_demonstrations(good, env_id="Hopper-v5")
    with pytest.raises(ValueError, match="observation dimension"):
        load_demonstrations(good, obs_dim=11)
    with pytest.raises(ValueError, match="action dimension"):
        load_demonstrations(good, act_dim=3)
    with pytest.raises(FileNotFoundError):
        load_demonstrations(tmp_path / "none.npz")
    assert zipfile.is_zipfile(good)


def test_from_episodes_validation():
    ep = DemoEpisode(
        observations=np.zeros((4, 2)),
        actions=np.zeros((3, 1)),
        rewards=np.ones(3),
        terminations=np.array([False, False, True]),
        truncations=np.zeros(3, bool),
    )
    demos = Demonstrations.from_episodes([ep, ep], np.zeros(2), np.ones(2))
    assert demos.n_episodes == 2 and list(demos.returns) == [3.0, 3.0]
    assert demos.episode(1).length == 3
    with pytest.raises(IndexError):
        demos.episode(2)
    bad = DemoEpisode(
        observations=np.zeros((3, 2)),
        actions=np.zeros((3, 1)),
        rewards=np.ones(3),
        terminations=np.zeros(3, bool),
        truncations=np.zeros(3, bool),
    )
    with pytest.raises(ValueError, match="observations has shape"):
        Demonstrations.from_episodes([bad], np.zeros(2), np.ones(2))
    with pytest.raises(ValueError, match="at least one"):
        Demonstrations.from_episodes([], np.zeros(2), np.ones(2))
    both = DemoEpisode(
        observations=np.zeros((2, 2)),
        actions=np.zeros((1, 1)),
        rewards=np.ones(1),
        terminations=np.ones(1, bool),
        truncations=np.ones(1, bool),
    )
    with pytest.raises(ValueError, match="both"):
        Demonstrations.from_episodes([both], np.zeros(2), np.ones(2))
    with pytest.raises(TypeError, match="demos"):
        save_demonstrations("x.npz", {"observations": 1})


@pytest.mark.parametrize(
    ("change", "field", "message"),
    [
        (lambda a: a.update(obs_clip=np.array([5.0, 5.0])), "obs_clip", "must be a scalar"),
        (lambda a: a.update(obs_clip=np.array("5")), "obs_clip", "real numbers"),
        (lambda a: a.update(observations=a["observations"].astype(str)), "observations", "real"),
        (lambda a: a.update(actions=a["actions"].astype(str)), "actions", "real numbers"),
        (lambda a: a.update(rewards=a["rewards"].astype(str)), "rewards", "real numbers"),
        (lambda a: a.update(obs_std=a["obs_std"].astype(str)), "obs_std", "real numbers"),
        (lambda a: a.update(terminations=a["terminations"].astype(str)), "terminations", "0/1"),
        (lambda a: a.update(truncations=a["truncations"] * 2.0), "truncations", "0/1"),
        (
            lambda a: a.update(episode_lengths=a["episode_lengths"].astype(str)),
            "episode_lengths",
            "integers",
        ),
        (lambda a: a.update(format=np.array(["occmatch_train.demos/1"])), "format", "scalar"),
        (lambda a: a.update(metadata=np.array(3)), "metadata", "scalar string"),
        (lambda a: a.update(metadata=np.array("[1, 2]")), "metadata", "JSON object"),
    ],
)
def test_fields_of_the_wrong_kind_name_the_file_and_field(tmp_path, change, field, message):
    # before: obs_clip and the string arrays raised numpy's TypeError/ValueError from inside
    # float() or np.isfinite, without the file or the field
    *_, demos = _demos()
    arrays = _arrays(demos)
    change(arrays)
    path = tmp_path / "kind.npz"
    _write(path, **arrays)
    with pytest.raises(ValueError, match="invalid demonstrations") as info:
        load_demonstrations(path)
    assert str(path) in str(info.value) and field in str(info.value)
    assert message in str(info.value)


def test_fractional_episode_lengths_are_rejected(tmp_path):
    # before: episode_lengths [2.4, 2.7] were truncated to [2, 2] and the file loaded
    flags = np.array([False, True])
    ep = DemoEpisode(np.zeros((3, 2)), np.zeros((2, 1)), np.ones(2), flags & False, flags)
    demos = Demonstrations.from_episodes([ep, ep], np.zeros(2), np.ones(2))
    arrays = _arrays(demos)
    arrays["episode_lengths"] = np.array([2.4, 2.7])
    arrays["episode_starts"] = np.array([0.0, 2.0])
    path = tmp_path / "frac.npz"
    _write(path, **arrays)
    with pytest.raises(ValueError, match=r"episode_lengths must hold whole numbers, got 2\.4"):
        load_demonstrations(path)
    arrays["episode_lengths"] = np.array([2.0, np.nan])
    _write(path, **arrays)
    with pytest.raises(ValueError, match="episode_lengths must hold whole numbers"):
        load_demonstrations(path)
    arrays["episode_lengths"] = np.array([2.0, 2.0])  # whole numbers stored as floats load
    _write(path, **arrays)
    back = load_demonstrations(path)
    assert back.episode_lengths.dtype == np.int64 and list(back.episode_lengths) == [2, 2]


def test_text_files_and_directories_are_not_demonstrations(tmp_path):
    # before: a text file gave numpy's "contains pickled (object) data ... allow_pickle"
    # message, a directory "does not exist"
    text = tmp_path / "demos.npz"
    text.write_text("observations,actions\n0.1,0.2\n")
    with pytest.raises(ValueError, match=r"not an \.npz archive") as info:
        load_demonstrations(text)
    assert str(text) in str(info.value) and "pickle" not in str(info.value)
    empty = tmp_path / "empty.npz"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match="it is empty"):
        load_demonstrations(empty)
    with pytest.raises(ValueError, match="is a directory") as info:
        load_demonstrations(tmp_path)
    assert str(tmp_path) in str(info.value)
    missing = tmp_path / "none.npz"
    with pytest.raises(FileNotFoundError, match="does not exist") as info:
        load_demonstrations(missing)
    assert str(missing) in str(info.value)


def test_shape_errors_of_a_file_name_the_file(tmp_path):
    *_, demos = _demos()
    arrays = _arrays(demos)
    arrays["actions"] = arrays["actions"][:-1]
    path = tmp_path / "short.npz"
    _write(path, **arrays)
    with pytest.raises(ValueError, match="actions has shape") as info:
        load_demonstrations(path)
    assert str(info.value).startswith(f"invalid demonstrations in {str(path)!r}: ")


def test_headers_are_checked_before_any_array_is_read(tmp_path, monkeypatch):
    # before: np.load read every array first, so a small file could declare any size
    from occmatch import _npz
    from tests.npz_files import npy_bytes

    *_, demos = _demos()
    good = save_demonstrations(tmp_path / "good.npz", demos)
    read = []
    original = _npz.Arrays.read
    monkeypatch.setattr(_npz.Arrays, "read", lambda self, k: read.append(k) or original(self, k))
    with pytest.raises(ValueError, match="observation dimension is 2, expected 11"):
        load_demonstrations(good, obs_dim=11)
    assert read == ["episode_lengths"]
    with pytest.raises(ValueError, match=r"field observations declares .* more than the limit"):
        load_demonstrations(good, max_bytes=100)
    arrays = {k: np.asarray(v) for k, v in _arrays(demos).items()}
    bomb = tmp_path / "bomb.npz"
    with zipfile.ZipFile(bomb, "w") as zf:
        for name, a in arrays.items():
            if name == "observations":
                zf.writestr(f"{name}.npy", npy_bytes((10**11, 2), data=bytes(64)))
            else:
                buf = io.BytesIO()
                np.save(buf, a)
                zf.writestr(f"{name}.npy", buf.getvalue())
    read.clear()
    with pytest.raises(ValueError, match=r"field observations declares shape \(100000000000, 2\)"):
        load_demonstrations(bomb)
    assert read == []
