"""Occupancy samples: expert subsampling, pairing, learner rows, the recorded expert set."""

import numpy as np
import pytest

from occmatch_train.config import bundled_data_dir
from occmatch_train.demos import load_demonstrations
from occmatch_train.occupancy import (
    expert_trajectories,
    iteration_pairing,
    load_expert_set,
    make_expert_set,
    save_expert_set,
)


def test_expert_subsampling_is_seeded_and_reproducible():
    demos = load_demonstrations(bundled_data_dir("Hopper-v5") / "demos.npz")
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


def test_expert_set_is_recorded_and_read_back_exactly(tmp_path):
    path = bundled_data_dir("Hopper-v5") / "demos.npz"
    demos = load_demonstrations(path)
    made = make_expert_set(demos, path, 3, every=10, seed=7)
    assert made.spec == {
        "demos": "demos.npz",
        "trajectories": 3,
        "subsample_every": 10,
        "subsample_seed": 7,
        "points": 300,
    }
    assert load_expert_set(tmp_path) is None
    save_expert_set(tmp_path, made)
    back = load_expert_set(tmp_path)
    assert back.spec == made.spec
    for x, y in zip(back.trajectories, made.trajectories, strict=True):
        np.testing.assert_array_equal(x, y)
        assert x.dtype == np.float32
    (tmp_path / "expert_set.npz").write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="not a valid expert set"):
        load_expert_set(tmp_path)
    with pytest.raises(ValueError, match="trajectories=40"):
        make_expert_set(demos, path, 40)
