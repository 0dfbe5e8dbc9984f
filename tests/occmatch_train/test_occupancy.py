"""Occupancy samples: expert subsampling, pairing, learner rows, the recorded expert set."""

import io
import json

import numpy as np
import pytest

from occmatch_train.config import BCConfig, GAILConfig, SILConfig, bundled_data_dir
from occmatch_train.demos import load_demonstrations
from occmatch_train.occupancy import (
    demo_pools,
    expert_trajectories,
    heldout_expert_set,
    iteration_pairing,
    load_expert_set,
    make_expert_set,
    save_expert_set,
    subsample_steps,
    training_expert_set,
    training_trajectories,
)
from tests.npz_files import npy_bytes, write_zip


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
        "indices": [0, 1, 2],
        "pool": "all",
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


def _spec_member(count) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.array(json.dumps({"trajectories": count})))
    return buf.getvalue()


@pytest.mark.parametrize(
    ("members", "match"),
    [
        # a 200-byte member declaring 56 TB: refused from its header, nothing allocated
        ({"trajectory_0": npy_bytes((10**12, 7))}, "trajectory_0.*declares shape"),
        ({"trajectory_0": npy_bytes((4, 7), np.int64, bytes(224))}, "non-float"),
        ({"trajectory_0": npy_bytes((0, 7))}, "empty"),
        ({}, "lacks"),
    ],
)
def test_an_expert_set_with_lying_or_wrong_headers_is_refused(tmp_path, members, match):
    write_zip(tmp_path / "expert_set.npz", {"spec": _spec_member(1), **members})
    with pytest.raises(ValueError, match=f"not a valid expert set: .*{match}"):
        load_expert_set(tmp_path)


def test_an_expert_set_without_a_usable_spec_is_refused(tmp_path):
    cases = ((_spec_member(0), "no trajectory count"), (npy_bytes((), data=bytes(8)), "no JSON"))
    for spec, match in cases:
        write_zip(tmp_path / "expert_set.npz", {"spec": spec})
        with pytest.raises(ValueError, match=match):
            load_expert_set(tmp_path)


def test_pools_split_the_file_in_two_disjoint_halves():
    train, heldout = demo_pools(32)
    assert list(train) == list(range(16)) and list(heldout) == list(range(16, 32))
    train, heldout = demo_pools(5)
    assert list(train) == [0, 1] and list(heldout) == [2, 3, 4]
    with pytest.raises(ValueError, match="at least 2 episodes"):
        demo_pools(1)


@pytest.mark.parametrize("n", [1, 2, 4, 8, 16])
def test_no_seed_draws_a_held_out_trajectory(n):
    """The training pool and the held-out pool are disjoint for every seed and count."""
    _, heldout = demo_pools(32)
    for seed in range(200):
        idx = training_trajectories(32, n, seed=seed)
        assert len(idx) == n == len(set(idx)) and idx == sorted(idx)
        assert not set(idx) & set(heldout), (seed, idx)
    # the draw is seeded: the same seed, the same trajectories; another seed, others
    assert training_trajectories(32, 4, seed=100) == training_trajectories(32, 4, seed=100)
    draws = {tuple(training_trajectories(32, 4, seed=s)) for s in range(10)}
    assert len(draws) > 1
    with pytest.raises(ValueError, match="training pool holds 16"):
        training_trajectories(32, 17)


def test_every_method_trains_on_the_same_samples():
    """Under default settings SIL, GAIL and BC of one seed get the same expert samples."""
    path = bundled_data_dir("Hopper-v5") / "demos.npz"
    demos = load_demonstrations(path)
    sets = [
        training_expert_set(demos, path, cls(trajectories=4, seed=101))
        for cls in (SILConfig, GAILConfig, BCConfig)
    ]
    specs = [s.spec for s in sets]
    assert specs[0] == specs[1] == specs[2]
    assert specs[0]["points"] == 200 and specs[0]["subsample_every"] == 20
    assert specs[0]["pool"] == "training" and max(specs[0]["indices"]) < 16
    for a, b in zip(sets[0].trajectories, sets[2].trajectories, strict=True):
        np.testing.assert_array_equal(a, b)
    # BC's pairs and the discriminators' transitions are the same samples as SIL's points
    from occmatch_train.algos.bc import bc_pairs
    from occmatch_train.rewards import expert_transitions

    points = np.concatenate(sets[0].trajectories)
    (s, a), _ = bc_pairs(demos, sets[2], val_fraction=0.0)
    bc_rows = np.concatenate([s.numpy(), a.numpy()], axis=1)
    assert sorted(map(tuple, bc_rows)) == sorted(map(tuple, points))
    for absorbing in (False, True):
        data = expert_transitions(demos, sets[1], demos.normalizer(), absorbing=absorbing)
        np.testing.assert_allclose(data["rows"][: len(points)], points, atol=1e-6)
        assert (data["absorbing"] == 0).sum() == len(points)
    # the full trajectories are one setting for every method alike
    full = training_expert_set(demos, path, GAILConfig(trajectories=4, seed=101, subsample_every=1))
    assert full.spec["points"] == 4000


def test_subsample_steps_match_the_points():
    demos = load_demonstrations(bundled_data_dir("Hopper-v5") / "demos.npz")
    steps = subsample_steps(demos, [3, 20], every=20, seed=9)
    points = expert_trajectories(demos, [3, 20], every=20, seed=9)
    for i, k, x in zip([3, 20], steps, points, strict=True):
        full = np.concatenate([demos.normalized_observations(i), demos.episode(i).actions], axis=1)
        np.testing.assert_array_equal(full[k], x)
        assert np.all(np.diff(k) == 20) and 0 <= k[0] < 20
    assert [len(k) for k in subsample_steps(demos, [0], every=1)] == [demos.episode(0).length]


def test_heldout_set_is_the_second_half():
    path = bundled_data_dir("Hopper-v5") / "demos.npz"
    demos = load_demonstrations(path)
    held = heldout_expert_set(demos, path)
    assert held.spec["indices"] == list(range(16, 32)) and held.spec["pool"] == "held-out"
    assert held.spec["points"] == 16 * 50
