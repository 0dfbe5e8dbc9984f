"""Reward models: SIL's Sinkhorn reward (proxy, critic step, warm starts), the scaler."""

import copy

import numpy as np
import pytest
import torch

import occmatch
from occmatch_train.checkpoint import load_checkpoint, save_checkpoint
from occmatch_train.config import bundled_data_dir
from occmatch_train.demos import load_demonstrations
from occmatch_train.occupancy import expert_trajectories, iteration_pairing, learner_samples
from occmatch_train.rewards import RewardModel, RewardScaler, ScaledReward, SinkhornReward

from .test_adversarial import _batch, _identity_normalizer


def _episodes(rng, lengths, d):
    learner = rng.normal(size=(sum(lengths), d)).astype(np.float32)
    ends = np.cumsum(lengths)
    slices = [slice(int(e - n), int(e)) for e, n in zip(ends, lengths, strict=True)]
    return learner, slices


# ---------------------------------------------------------------- reward proxy


def test_reward_proxy_on_hand_made_episode():
    # every expert point points along e1; learner samples at cosine cost 0, 1, 2 and 1
    expert = [np.tile(np.array([[1.0, 0.0]], dtype=np.float32), (5, 1))]
    learner = np.array([[2.0, 0.0], [0.0, 3.0], [-1.0, 0.0], [0.0, -1.0]], dtype=np.float32)
    model = SinkhornReward(expert, None, cost="fixed")
    rewards, info = model.step(learner, [slice(0, 4)], np.array([0]))
    length = 4
    # all expert rows equal, so c_j = C_j / L and r_j = (2 / L) (2 - C_j)
    np.testing.assert_allclose(rewards, [4 / length, 2 / length, 0.0, 2 / length], atol=1e-5)
    assert rewards[0] > rewards[1] > rewards[2]
    np.testing.assert_allclose(info["distance"], (0 + 1 + 2 + 1) / 4, atol=1e-5)
    np.testing.assert_allclose(rewards.sum(), 4 - 2 * info["distance"], atol=1e-5)
    assert np.isnan(info["critic_loss"])


@pytest.mark.parametrize("cost", ["fixed", "learned"])
def test_reward_proxy_range_and_sum_per_episode(cost):
    rng = np.random.default_rng(3)
    torch.manual_seed(0)
    expert = [rng.normal(size=(n, 5)).astype(np.float32) for n in (6, 8, 7)]
    lengths = [3, 11, 1, 25, 9]
    learner, slices = _episodes(rng, lengths, 5)
    pairing = np.array([0, 2, 1, 1, 0])
    model = SinkhornReward(expert, None, cost=cost, critic_features=4)
    rewards, info = model.step(learner, slices, pairing)
    assert rewards.shape == (sum(lengths),)
    for s, n, w in zip(slices, lengths, info["distances"], strict=True):
        r = rewards[s]
        assert r.min() >= -1e-6 and r.max() <= 4.0 / n + 1e-6
        np.testing.assert_allclose(r.sum(), 4.0 - 2.0 * w, atol=1e-4)
    # the distances are the library's Sinkhorn distances of the pairs under the cost
    if cost == "fixed":
        ref = occmatch.sinkhorn_distances(
            [expert[k] for k in pairing], [learner[s] for s in slices], reg=0.01
        )
        np.testing.assert_allclose(info["distances"], ref, rtol=1e-4, atol=1e-5)


def test_rewards_come_from_the_critic_before_its_step():
    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    expert = [rng.normal(size=(10, 4)).astype(np.float32)]
    learner, slices = _episodes(rng, [12, 7], 4)
    model = SinkhornReward(expert, None, critic_features=3, critic_lr=1e-2)
    frozen = copy.deepcopy(model)
    rewards, _ = model.step(learner, slices, np.array([0, 0]))
    ref, _ = frozen.step(learner, slices, np.array([0, 0]))
    np.testing.assert_allclose(rewards, ref, atol=1e-6)
    after, _ = model.step(learner, slices, np.array([0, 0]))
    assert np.abs(after - rewards).max() > 1e-6  # the critic did move


# ---------------------------------------------------------------- critic


def test_critic_loss_gradient_equals_minus_mean_of_batched_values():
    rng = np.random.default_rng(1)
    torch.manual_seed(1)
    expert = [rng.normal(size=(9, 6)).astype(np.float32) for _ in range(3)]
    learner, slices = _episodes(rng, [4, 15, 8, 2], 6)
    pairing = np.array([2, 0, 2, 1])
    model = SinkhornReward(expert, None, critic_features=5)
    critic = copy.deepcopy(model.critic)
    feats = critic(torch.cat([*map(torch.as_tensor, expert), torch.as_tensor(learner)]))
    fe = [feats[9 * k : 9 * (k + 1)] for k in range(3)]
    fl = feats[27:]
    costs = [occmatch.cosine_cost(fe[k], fl[s]) for s, k in zip(slices, pairing, strict=True)]
    res = occmatch.sinkhorn_batch(costs, reg=0.01)
    (-res.values.mean()).backward()
    model.optimizer = torch.optim.SGD(model.critic.parameters(), lr=0.0)
    _, info = model.step(learner, slices, pairing)
    np.testing.assert_allclose(info["critic_loss"], float(-res.values.detach().mean()), rtol=1e-5)
    for p, q in zip(model.critic.parameters(), critic.parameters(), strict=True):
        torch.testing.assert_close(p.grad, q.grad, rtol=1e-4, atol=1e-7)


def test_critic_step_increases_the_distance_on_a_fixed_batch():
    rng = np.random.default_rng(2)
    torch.manual_seed(2)
    expert = [rng.normal(loc=0.3, size=(20, 6)).astype(np.float32) for _ in range(2)]
    learner, slices = _episodes(rng, [30, 25, 40], 6)
    pairing = np.array([0, 1, 0])
    model = SinkhornReward(expert, None)
    before = model.distances(learner, slices, pairing, learned=True).mean()
    _, info = model.step(learner, slices, pairing)
    np.testing.assert_allclose(info["distance"], before, rtol=1e-5)
    one = model.distances(learner, slices, pairing, learned=True).mean()
    assert one > before
    for _ in range(20):
        model.step(learner, slices, pairing)
    after = model.distances(learner, slices, pairing, learned=True).mean()
    assert after > one + 0.01


def test_solves_are_warm_started_per_expert_and_the_starts_are_checkpointed(tmp_path):
    # The second iteration's pairs start from the first's mean potentials per expert
    # trajectory: same distances and rewards as a cold solve, fewer iterations; the
    # starts travel in the state dict, so a restored model solves identically.
    rng = np.random.default_rng(5)
    torch.manual_seed(5)
    expert = [rng.normal(loc=0.2, size=(50, 6)).astype(np.float32) for _ in range(2)]
    model = SinkhornReward(expert, None)
    learner, slices = _episodes(rng, [200, 150, 90, 260], 6)
    model.step(learner, slices, np.array([0, 1, 0, 1]))
    learner, slices = _episodes(rng, [180, 240, 60], 6)
    pairing = np.array([1, 0, 0])
    cold = copy.deepcopy(model)
    cold.load_state_dict({**model.state_dict(), "warm": None})
    calls = []
    real = occmatch.sinkhorn_batch

    def spy(costs, **kw):
        res = real(costs, **kw)
        calls.append((kw.get("init_f"), res.n_iter.sum()))
        return res

    occmatch.sinkhorn_batch = spy
    try:
        state = model.state_dict()
        save_checkpoint(tmp_path / "ck.pt", {"reward_model": state})
        restored = SinkhornReward(expert, None)
        restored.load_state_dict(load_checkpoint(tmp_path / "ck.pt")["reward_model"])
        r_warm, i_warm = model.step(learner, slices, pairing)
        r_cold, i_cold = cold.step(learner, slices, pairing)
        r_rest, _ = restored.step(learner, slices, pairing)
    finally:
        occmatch.sinkhorn_batch = real
    (init_w, iters_w), (init_c, iters_c), (_, iters_r) = calls
    assert all(f is not None and f.shape == (50,) for f in init_w)
    assert all(f is None for f in init_c)
    assert iters_w < iters_c and iters_r == iters_w
    np.testing.assert_allclose(i_warm["distances"], i_cold["distances"], rtol=1e-6)
    np.testing.assert_allclose(r_warm, r_cold, rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(r_rest, r_warm)


def test_reward_model_interface_and_bad_input():
    rng = np.random.default_rng(0)
    demos = load_demonstrations(bundled_data_dir("Hopper-v5") / "demos.npz")
    experts = expert_trajectories(demos, 2)
    model = SinkhornReward(experts, demos.normalizer(), cost="fixed")
    assert isinstance(model, RewardModel) and isinstance(ScaledReward(model), RewardModel)
    with pytest.raises(ValueError, match="cost"):
        SinkhornReward(experts, None, cost="euclid")
    with pytest.raises(ValueError, match="reg"):
        SinkhornReward(experts, None, reg=0.0)
    with pytest.raises(ValueError, match="at least one"):
        SinkhornReward([], None)
    learner, slices = _episodes(rng, [5, 5], 14)
    with pytest.raises(ValueError, match="pairing"):
        model.step(learner, slices, np.array([0, 2]))
    with pytest.raises(ValueError, match="pairing"):
        model.step(learner, slices, np.array([0]))
    with pytest.raises(ValueError, match="update"):
        model.rewards(object())


# ---------------------------------------------------------------- reward scaler


def test_reward_scaler_divides_by_running_std_without_mean_subtraction(tmp_path):
    scaler = RewardScaler(clip=10.0)
    first = np.array([1.0, 2.0, 3.0])
    out = scaler(first)
    np.testing.assert_allclose(out, first / np.sqrt(first.var() + 1e-8))
    assert (out > 0).all()  # no mean subtraction
    second = np.array([0.5, 4.0, 2.5, 1.0])
    out2 = scaler(second)
    pooled = np.concatenate([first, second])
    np.testing.assert_allclose(scaler.std, np.sqrt(pooled.var() + 1e-8))
    np.testing.assert_allclose(scaler.mean, pooled.mean())
    np.testing.assert_allclose(out2, second / np.sqrt(pooled.var() + 1e-8))
    assert scaler.count == 7
    clipped = RewardScaler(clip=10.0)
    clipped(np.random.default_rng(0).normal(size=1000))
    np.testing.assert_array_equal(clipped(np.array([50.0, -50.0])), [10.0, -10.0])
    # persists through a checkpoint
    save_checkpoint(tmp_path / "s.pt", {"scaler": scaler.state_dict()})
    restored = RewardScaler()
    restored.load_state_dict(load_checkpoint(tmp_path / "s.pt")["scaler"])
    probe = np.array([0.1, 0.2])
    np.testing.assert_array_equal(restored(probe.copy()), scaler(probe.copy()))
    with pytest.raises(ValueError, match="clip"):
        RewardScaler(clip=0)
    with pytest.raises(ValueError, match="missing"):
        restored.load_state_dict({"count": 1})


def test_horizon_reward_form_by_hand_on_a_short_and_a_long_episode():
    # one expert point along e1: the plan of episode L puts 1/L on every sample, so
    # c_j = C_j / L and the paper's reward is r_j = 2 (2/L - C_j/L) = (2/L)(2 - C_j);
    # with horizon T it is multiplied by L/T: (2/T)(2 - C_j), whatever L
    expert = [np.array([[1.0, 0.0]], dtype=np.float32)]
    short = [[1.0, 0.0], [0.0, 1.0]]  # costs 0, 1
    long = [[2.0, 0.0], [3.0, 0.0], [-1.0, 0.0], [0.0, -2.0]]  # costs 0, 0, 2, 1
    learner = np.array(short + long, dtype=np.float32)
    slices = [slice(0, 2), slice(2, 6)]
    paper, _ = SinkhornReward(expert, None, cost="fixed").step(learner, slices, np.array([0, 0]))
    horizon, _ = SinkhornReward(expert, None, cost="fixed", reward_form="horizon", horizon=4).step(
        learner, slices, np.array([0, 0])
    )
    np.testing.assert_allclose(paper, [2.0, 1.0, 1.0, 1.0, 0.0, 0.5], atol=1e-6)
    np.testing.assert_allclose(horizon, [1.0, 0.5, 1.0, 1.0, 0.0, 0.5], atol=1e-6)
    # the paper's form: both episodes return 4 - 2W; the horizon form pays the longer one
    assert paper[:2].sum() == pytest.approx(4 - 2 * 0.5, abs=1e-6)
    assert paper[2:].sum() == pytest.approx(4 - 2 * 0.75, abs=1e-6)
    assert horizon[2:].sum() > horizon[:2].sum()
    with pytest.raises(ValueError, match="horizon"):
        SinkhornReward(expert, None, horizon=0)


def test_absorbing_reward_form_by_hand():
    # Expert points e1, e2 (weights 1/2), T = 2. Episode A: one sample at e1, terminated
    # at L = 1: with the absorbing point (weight 1/2, cost 2 to both) the optimal plan
    # sends the sample to e1 (cost 0) and the absorbing mass to e2, so c = 0 and
    # r = 2 (2/T - 0) = 2; its return 2 is 4 - 2 W_T with W_T = 1. Episode B: the same
    # sample, truncated: the paper's form, the sample split over e1 and e2 (cost 0 and
    # 1), c = 1/2, r = 2 (2/1 - 1/2) = 3. Episode C: e1 and e2 themselves, L = T: no
    # absorbing point, r = 2 (2/2 - 0) = 2 each, return 4.
    expert = [np.array([[1.0, 0.0], [0.0, 1.0]])]
    learner = np.array([[1.0, 0.0], [1.0, 0.0], [2.0, 0.0], [0.0, 3.0]])
    slices = [slice(0, 1), slice(1, 2), slice(2, 4)]
    terminated = np.array([True, False, True])
    model = SinkhornReward(expert, None, cost="fixed", reward_form="absorbing", horizon=2)
    rewards, info = model.step(learner, slices, np.zeros(3, dtype=np.int64), terminated)
    np.testing.assert_allclose(rewards, [2.0, 3.0, 2.0, 2.0], atol=1e-6)
    # the first pair's distance is the library's termination-aware distance
    w_t = occmatch.sinkhorn_distance(
        expert[0], learner[:1], horizon=2, expert_terminated=False, learner_terminated=True
    )
    assert info["distances"][0] == pytest.approx(float(w_t), abs=1e-6)
    assert rewards[0] == pytest.approx(4 - 2 * float(w_t), abs=1e-6)
    # the paper's form on the same data: the terminated episode A is paid 3, as B
    paper, _ = SinkhornReward(expert, None, cost="fixed").step(
        learner, slices, np.zeros(3, dtype=np.int64), terminated
    )
    np.testing.assert_allclose(paper, [3.0, 3.0, 2.0, 2.0], atol=1e-6)
    with pytest.raises(ValueError, match="terminated"):
        model.step(learner, slices, np.zeros(3, dtype=np.int64))
    with pytest.raises(ValueError, match="terminated must have shape"):
        model.step(learner, slices, np.zeros(3, dtype=np.int64), terminated[:2])
    with pytest.raises(ValueError, match="reward_form"):
        SinkhornReward(expert, None, reward_form="dac")


@pytest.mark.parametrize(
    ("cost", "form"),
    [("fixed", "absorbing"), ("fixed", "paper"), ("learned", "absorbing"), ("learned", "paper")],
)
def test_sinkhorn_fixed_is_the_plain_metric_whatever_the_training_solves(cost, form):
    # sinkhorn_fixed: the pairs under the fixed cosine cost with uniform weights, as a
    # baseline's monitor logs it; sinkhorn_trained: the training solves' distance (for
    # the fixed cost's absorbing form with the absorbing mass at cost 2: above the plain)
    rng = np.random.default_rng(7)
    torch.manual_seed(7)
    norm = _identity_normalizer(3)
    expert = [rng.normal(size=(40, 5)).astype(np.float32) for _ in range(2)]
    batch = _batch(rng, [30, 20, 40], [True, False, True])  # rows of 3 + 2 columns
    learner = learner_samples(batch, norm)
    pairing = iteration_pairing(3, 2, seed=0, iteration=0)
    plain = SinkhornReward(expert, norm, cost="fixed").distances(
        learner, batch.slices, pairing, learned=False
    )
    model = SinkhornReward(expert, norm, cost=cost, reward_form=form, horizon=50, seed=0)
    training_only = copy.deepcopy(model)
    row = model.update(batch, iteration=0)
    _, info = training_only.step(learner, batch.slices, pairing, batch.terminated)
    assert set(row) == set(SinkhornReward.columns)
    assert row["sinkhorn_fixed"] == pytest.approx(float(plain.mean()), rel=1e-5)
    assert row["sinkhorn_trained"] == pytest.approx(info["distance"], rel=1e-6)
    if cost == "learned":
        assert row["sinkhorn_learned"] == row["sinkhorn_trained"]
    else:
        assert np.isnan(row["sinkhorn_learned"])
    if cost == "fixed" and form == "absorbing":
        assert row["sinkhorn_trained"] > row["sinkhorn_fixed"] + 0.2
    elif cost == "fixed":
        assert row["sinkhorn_trained"] == row["sinkhorn_fixed"]
    # the monitor's solves keep their own warm starts: the training solves' are those
    # of a model that never monitored
    warm, alone = model.state_dict()["warm"], training_only.state_dict()["warm"]
    trained = "learned" if cost == "learned" else "fixed"
    assert warm[trained].keys() == alone[trained].keys() and warm[trained]
    for k in warm[trained]:
        torch.testing.assert_close(warm[trained][k], alone[trained][k])
    assert bool(warm["monitor"]) == (cost == "fixed" and form == "absorbing")
    # no monitor: nan where it would have solved
    quiet = SinkhornReward(expert, norm, cost=cost, reward_form=form, horizon=50, monitor=False)
    monitored = cost == "learned" or form == "absorbing"
    assert np.isnan(quiet.update(batch, iteration=0)["sinkhorn_fixed"]) == monitored


def test_scaled_reward_diagnostics():
    class Fixed:
        columns = ()

        def update(self, batch, *, iteration):
            return {}

        def rewards(self, batch):
            return np.array([1.0, 2.0, 300.0, -1.0])

    class Batch:
        n_steps = 4

    model = ScaledReward(Fixed(), clip=1.0, diagnostics=True)
    assert model.columns[-3:] == ("reward_raw_std", "reward_scaled_mean", "reward_clip_fraction")
    batch = Batch()
    stats = model.update(batch, iteration=0)
    raw = np.array([1.0, 2.0, 300.0, -1.0])
    scaled = np.clip(raw / np.sqrt(raw.var() + 1e-8), -1, 1)
    assert stats["reward_raw_std"] == pytest.approx(raw.std())
    assert stats["reward_scaled_mean"] == pytest.approx(scaled.mean())
    assert stats["reward_clip_fraction"] == 0.25
    np.testing.assert_allclose(model.rewards(batch), scaled)


def test_scaled_reward_fixed_factor_is_unclipped_and_keeps_statistics():
    raw = np.array([0.0, 0.001, 0.004, 0.002])

    class Fixed:
        columns = ()

        def update(self, batch, *, iteration):
            return {}

        def rewards(self, batch):
            return raw

    class Batch:
        n_steps = 4

    model = ScaledReward(Fixed(), clip=1.0, factor=500.0, diagnostics=True)
    batch = Batch()
    stats = model.update(batch, iteration=0)
    # 0.004 * 500 = 2 is above the clip of 1: a fixed factor does not clip
    np.testing.assert_allclose(model.rewards(batch), [0.0, 0.5, 2.0, 1.0])
    assert stats["reward_clip_fraction"] == 0.0
    assert stats["reward_scaled_mean"] == pytest.approx(0.875)
    assert stats["reward_std"] == pytest.approx(np.sqrt(raw.var() + 1e-8))
    assert model.scaler.count == 4
    for bad in (0.0, -1.0, float("inf"), float("nan"), "2"):
        with pytest.raises(ValueError, match="factor"):
            ScaledReward(Fixed(), factor=bad)


# ---------------------------------------------------------------- pairing


@pytest.mark.parametrize("form", ["paper", "absorbing"])
def test_pooled_pairing_solves_every_episode_against_all_expert_points(form):
    rng = np.random.default_rng(11)
    norm = _identity_normalizer(3)
    expert = [rng.normal(size=(n, 5)).astype(np.float32) for n in (12, 9, 15)]
    batch = _batch(rng, [30, 20, 40], [True, False, True])
    learner = learner_samples(batch, norm)

    def model(expert_set, pairing="random"):
        return SinkhornReward(
            expert_set, norm, cost="fixed", reward_form=form, horizon=50, pairing=pairing
        )

    def rewards(m, iteration):
        row = m.update(batch, iteration=iteration)
        return m.rewards(batch), row

    pooled = model(expert, "pooled")
    r_pooled, row = rewards(pooled, 3)
    # the same as a model given one expert trajectory of every point
    r_single, _ = rewards(model([np.concatenate(expert)]), 3)
    np.testing.assert_allclose(r_pooled, r_single, rtol=1e-6, atol=1e-7)
    # whatever the iteration: no draw decides a sample's reward
    r_next, _ = rewards(model(expert, "pooled"), 4)
    np.testing.assert_allclose(r_next, r_pooled, rtol=1e-5, atol=1e-6)
    # the monitor is against the pooled set: the library's distances of the episodes
    ref = occmatch.sinkhorn_distances(
        [np.concatenate(expert)] * 3, [learner[s] for s in batch.slices], reg=0.01
    )
    assert row["sinkhorn_fixed"] == pytest.approx(float(np.mean(ref)), rel=1e-5)
    # the paper's random pairing gives other rewards on this batch
    r_random, _ = rewards(model(expert), 3)
    assert not np.allclose(r_random, r_pooled, atol=1e-4)


def test_pairing_is_checked():
    with pytest.raises(ValueError, match="pairing must be one of"):
        SinkhornReward([np.ones((3, 2), dtype=np.float32)], None, pairing="nearest")


# ---------------------------------------------------------------- potential costs


@pytest.mark.parametrize("form", ["paper", "absorbing"])
def test_potential_costs_keep_each_episodes_return(form):
    rng = np.random.default_rng(5)
    norm = _identity_normalizer(3)
    expert = [rng.normal(size=(n, 5)).astype(np.float32) for n in (12, 9)]
    batch = _batch(rng, [30, 20, 40], [True, False, True])

    def rewards(reward_cost):
        m = SinkhornReward(
            expert, norm, cost="fixed", reward_form=form, horizon=50, reward_cost=reward_cost
        )
        m.update(batch, iteration=0)
        return m.rewards(batch)

    transported, potential = rewards("transported"), rewards("potential")
    for s in batch.slices:
        # the same return per episode (4 - 2 W, or 4 L/T - 2 W_T minus the absorbing
        # point's cost), split otherwise over the steps
        np.testing.assert_allclose(potential[s].sum(), transported[s].sum(), atol=1e-5)
    assert not np.allclose(potential, transported, atol=1e-4)


def test_potential_costs_are_the_first_variation_of_the_entropic_cost():
    # moving mass delta from learner sample k to sample j changes the entropic transport
    # cost (the dual objective <a, f> + <b, g> at the optimum) by (g_j - g_k) delta:
    # the potential costs c_j / b_j = 2 (g_j - s) carry twice those differences
    rng = np.random.default_rng(0)
    expert = rng.normal(size=(7, 4)).astype(np.float32)
    learner = rng.normal(size=(11, 4)).astype(np.float32)
    model = SinkhornReward([expert], None, cost="fixed", reward_cost="potential")
    r, _ = model.step(learner, [slice(0, 11)], np.array([0]))
    b = np.full(11, 1 / 11)
    c = 2.0 * b - r / 2.0  # r_j = 2 (2 b_j - c_j), c_j = 2 b_j (g_j - s)
    per_mass = c / b  # 2 (g_j - s)
    C = occmatch.cosine_cost(expert.astype(np.float64), learner.astype(np.float64))

    def dual_objective(b):
        res = occmatch.sinkhorn(None, b, C, reg=0.01, tol=1e-12)
        return float(np.full(7, 1 / 7) @ res.f + b @ res.g)

    delta = 1e-5
    for j, k in ((0, 1), (3, 8), (10, 2)):
        moved = b.copy()
        moved[j] += delta
        moved[k] -= delta
        slope = (dual_objective(moved) - dual_objective(b)) / delta
        assert slope == pytest.approx((per_mass[j] - per_mass[k]) / 2.0, rel=2e-2, abs=1e-3)


def test_reward_cost_is_checked():
    with pytest.raises(ValueError, match="reward_cost must be one of"):
        SinkhornReward([np.ones((3, 2), dtype=np.float32)], None, reward_cost="dual")
