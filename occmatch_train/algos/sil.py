"""Sinkhorn Imitation Learning (SIL, Algorithm 1 of the paper), learned or fixed cost.

One iteration, top to bottom:

1. collect whole learner episodes with the current policy (a step budget, every episode
   in flight finished); observations are normalised with the expert's frozen statistics;
2. pair each learner episode with one random expert trajectory
   (:func:`occmatch.pair_episodes`, seeded by the iteration);
3. embed every point of the iteration (expert and learner) in one critic forward pass,
   slice the features per pair into cosine cost matrices and solve all pairs with one
   :func:`occmatch.sinkhorn_batch` call;
4. per-sample rewards ``2 (2/L - c_i)`` from the plans and the critic *before* its update
   (:func:`occmatch.transport_rewards` with ``shaped=True``), divided by a running
   standard deviation (no mean subtraction) and clipped at ``reward_clip``;
5. one Adam step of the critic on ``-mean(<P, C_w>)`` with the plans held fixed (the
   gradient flows through the cost matrices only);
6. one :func:`~occmatch_train.trpo.trpo_update` on those rewards.

With ``cost="fixed"`` (the paper's Table 4 ablation) step 3 uses the fixed cosine cost
on ``[normalised state, action]`` and step 5 is skipped.

Run directory layout::

    config.json     the full SILConfig
    progress.csv    one row per finished iteration (see CSV_FIELDS)
    progress.jsonl  the same rows as JSON objects
    checkpoint.pt   latest state (policy, value, critic, optimisers, reward scaler, RNG)
    policy.pt       final policy in the expert-file format (occmatch_train.experts)
    sinkhorn.png    Sinkhorn distance during training (the paper's Figures 1 and 2)
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch

import occmatch

from ..checkpoint import atomic_write_bytes, load_checkpoint, save_checkpoint
from ..cli import config_from_json, config_to_json, register_command
from ..demos import Demonstrations, load_demonstrations
from ..envs import make_env_group
from ..experts import EXPERT_FORMAT, bundled_expert_dir
from ..plots import paths_and_labels, pyplot, save_figure
from ..policies import GaussianPolicy, ValueFunction, mlp
from ..rollout import EpisodeBatch, collect_episodes, episode_seed
from ..trpo import TRPOConfig, make_value_optimizer, trpo_update

__all__ = [
    "CSV_FIELDS",
    "PlotSILConfig",
    "RewardScaler",
    "SILConfig",
    "SinkhornRewardModel",
    "expert_trajectories",
    "iteration_pairing",
    "learner_samples",
    "make_critic",
    "plot_sil_runs",
    "plot_sinkhorn",
    "train_sil",
]

CHECKPOINT_FORMAT = "occmatch_train.sil-checkpoint/1"


def _help(text: str, aliases: tuple[str, ...] = (), **kw):
    return field(metadata={"help": text, "aliases": aliases}, **kw)


@dataclass
class SILConfig(TRPOConfig):
    """Sinkhorn Imitation Learning from demonstrations (writes a run directory)."""

    max_kl: float = _help("Trust-region bound on the mean KL(old || new).", default=0.03)
    fvp_subsample: int = _help(
        "Use every k-th sample for the Fisher-vector product (1 = all samples).", default=5
    )
    env_id: str = _help(
        "Gymnasium environment id (alias --env).", default="Hopper-v5", aliases=("--env",)
    )
    demos: str | None = _help(
        "Demonstrations file (default: the bundled demos of env_id).", default=None
    )
    trajectories: int = _help(
        "Number of expert demonstrations used (the first N of the file).", default=4
    )
    subsample_every: int = _help(
        "Keep every k-th expert step, from a seeded random offset per trajectory.", default=20
    )
    cost: str = _help(
        "Transport cost: 'learned' (adversarial critic, SIL) or 'fixed' (cosine on "
        "[normalised state, action], the ablation).",
        default="learned",
    )
    critic_hidden: tuple[int, ...] = _help(
        "Hidden layer sizes of the critic MLP.", default=(128, 128)
    )
    critic_features: int = _help("Critic output (feature) dimension k.", default=30)
    critic_lr: float = _help("Adam learning rate of the critic.", default=5e-4)
    reg: float = _help("Entropic regularisation of the Sinkhorn solves.", default=0.01)
    reward_clip: float = _help(
        "Clip rewards, after division by their running std, to +-reward_clip.", default=10.0
    )
    seed: int = _help(
        "Seed for initialisation, action noise, resets, pairing and subsampling.", default=0
    )
    num_envs: int = _help("Environments stepped in process per policy call.", default=8)
    iterations: int | None = _help(
        "Number of SIL iterations (None: the paper's count, 350 for Humanoid, else 250).",
        default=20,
    )
    steps_per_iteration: int = _help(
        "Minimum environment steps per iteration (whole episodes are finished).", default=5000
    )
    max_env_steps: int | None = _help(
        "Total environment-step budget: no iteration starts whose batch (estimated by the "
        "previous batch's size) would take env_steps past it (None = no budget).",
        default=None,
    )
    hidden_sizes: tuple[int, ...] = _help(
        "Hidden layer sizes of the policy and value MLPs.", default=(128, 128)
    )
    run_dir: str | None = _help(
        "Run directory (default: runs/sil/<env_id>-<cost>-traj<N>-seed<seed>).", default=None
    )
    resume: bool = _help("Continue from run_dir/checkpoint.pt if it exists.", default=False)
    plot_every: int = _help(
        "Redraw sinkhorn.png every k iterations (0 = only at the end).", default=10
    )
    threads: int = _help("torch CPU threads (1 is fastest for stepping).", default=1)
    progress: bool = _help("Show a progress bar and one line per iteration.", default=True)

    PRESETS: ClassVar[dict[str, dict]] = {
        "small": {
            # 3M steps in 300 TRPO steps of 10,000: on Hopper-v5 this learns much
            # faster than 150 steps of 20,000, and a critic slower than the paper's
            # 5e-4 keeps the policy on the expert's gait once it has found it
            # (docs/sil.md, "Choosing the budget").
            "iterations": 300,
            "steps_per_iteration": 10000,
            "max_env_steps": 3_000_000,
            "max_kl": 0.03,
            "critic_lr": 2e-4,
        },
        "paper": {
            "iterations": None,
            "steps_per_iteration": 50000,
            "max_kl": 0.1,
            "fvp_subsample": 1,
        },
    }

    #: Fields that may differ when resuming (they do not change the training state).
    RUN_CONTROL = ("iterations", "max_env_steps", "resume", "progress", "threads", "plot_every")

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        super().validate()
        checks = {
            "trajectories": isinstance(self.trajectories, int) and self.trajectories >= 1,
            "subsample_every": self.subsample_every >= 1,
            "cost": self.cost in ("learned", "fixed"),
            "critic_hidden": len(self.critic_hidden) >= 1 and min(self.critic_hidden) >= 1,
            "critic_features": self.critic_features >= 1,
            "critic_lr": self.critic_lr > 0,
            "reg": self.reg > 0,
            "reward_clip": self.reward_clip > 0,
            "seed": self.seed >= 0,
            "num_envs": self.num_envs >= 1,
            "iterations": self.iterations is None or self.iterations >= 0,
            "steps_per_iteration": self.steps_per_iteration >= 1,
            "max_env_steps": self.max_env_steps is None or self.max_env_steps >= 1,
            "hidden_sizes": len(self.hidden_sizes) >= 1 and min(self.hidden_sizes) >= 1,
            "plot_every": self.plot_every >= 0,
            "threads": self.threads >= 1,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"invalid SIL setting {name}={getattr(self, name)!r}")

    def n_iterations(self) -> int:
        """The number of iterations to run.

        Returns
        -------
        int
            ``iterations``, or the paper's count (350 for Humanoid, 250 otherwise) when it
            is None.
        """
        if self.iterations is not None:
            return int(self.iterations)
        return 350 if self.env_id.lower().startswith("humanoid") else 250

    def resolved_run_dir(self) -> Path:
        """The run directory.

        Returns
        -------
        pathlib.Path
            ``run_dir``, or ``runs/sil/<env_id>-<cost>-traj<N>-seed<seed>`` when it is None.
        """
        if self.run_dir:
            return Path(self.run_dir)
        name = f"{self.env_id}-{self.cost}-traj{self.trajectories}-seed{self.seed}"
        return Path("runs") / "sil" / name

    def demos_path(self) -> Path:
        """The demonstrations file.

        Returns
        -------
        pathlib.Path
            ``demos``, or the bundled ``demos.npz`` of ``env_id``.
        """
        if self.demos:
            return Path(self.demos)
        return bundled_expert_dir(self.env_id) / "demos.npz"

    def trpo(self) -> TRPOConfig:
        """The TRPO part of this config.

        Returns
        -------
        TRPOConfig
        """
        names = [f.name for f in dataclasses.fields(TRPOConfig)]
        return TRPOConfig(**{n: getattr(self, n) for n in names})


# ----------------------------------------------------------------------------- data


def expert_trajectories(
    demos: Demonstrations, n: int, *, every: int = 20, seed: int = 0
) -> list[np.ndarray]:
    """The first ``n`` demonstrations as subsampled ``[normalised state, action]`` points.

    Each trajectory keeps every ``every``-th step from its own random offset in
    ``[0, every)`` (:func:`occmatch.subsample`), drawn from a generator seeded by
    ``seed``: a 1000-step demonstration with ``every=20`` gives 50 points.

    Parameters
    ----------
    demos : Demonstrations
    n : int
        Number of demonstrations, ``1 <= n <= demos.n_episodes``.
    every : int, default 20
    seed : int, default 0

    Returns
    -------
    list of numpy.ndarray
        ``n`` float32 arrays of shape ``(ceil((T_k - offset_k) / every), obs_dim + act_dim)``.

    Raises
    ------
    ValueError
        If ``n`` is outside ``[1, demos.n_episodes]``.
    TypeError
        If ``demos`` is not a Demonstrations.
    """
    if not isinstance(demos, Demonstrations):
        raise TypeError(f"demos must be a Demonstrations, got {type(demos).__name__}")
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise TypeError(f"n must be an int, got {n!r}")
    if not 1 <= n <= demos.n_episodes:
        raise ValueError(f"n must lie in [1, {demos.n_episodes}] for these demos, got {n}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 20]))
    out = []
    for i in range(int(n)):
        full = np.concatenate(
            [demos.normalized_observations(i), demos.episode(i).actions.astype(np.float32)], axis=1
        )
        out.append(np.ascontiguousarray(occmatch.subsample(full, every=every, rng=rng)))
    return out


def iteration_pairing(n_learner: int, n_expert: int, *, seed: int, iteration: int) -> np.ndarray:
    """The expert trajectory of each learner episode in one training iteration.

    :func:`occmatch.pair_episodes` with a generator derived from ``(seed, iteration)``,
    so a resumed run pairs exactly as an uninterrupted one.

    Returns
    -------
    numpy.ndarray of int64, shape (n_learner,)
        Entries in ``[0, n_expert)``.
    """
    if isinstance(iteration, bool) or not isinstance(iteration, (int, np.integer)) or iteration < 0:
        raise ValueError(f"iteration must be a nonnegative int, got {iteration!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a nonnegative int, got {seed!r}")
    rng = np.random.default_rng([int(seed), int(iteration), 1])
    return occmatch.pair_episodes(n_learner, n_expert, rng=rng)


def learner_samples(batch: EpisodeBatch, normalizer) -> np.ndarray:
    """``[normalised state, raw action]`` rows of every sample of a batch (not subsampled).

    Parameters
    ----------
    batch : EpisodeBatch
    normalizer : RunningNormalizer
        The expert's frozen normaliser.

    Returns
    -------
    numpy.ndarray, shape (batch.n_steps, obs_dim + act_dim), float32
    """
    if not isinstance(batch, EpisodeBatch):
        raise TypeError(f"batch must be an EpisodeBatch, got {type(batch).__name__}")
    obs = normalizer.normalize(batch.obs)
    return np.concatenate([obs, batch.actions.astype(np.float32)], axis=1)


def _unit_rows(x: torch.Tensor) -> torch.Tensor:
    """Rows scaled to unit length (zero rows stay zero), as occmatch's cosine cost does."""
    return torch.nn.functional.normalize(x, dim=1, eps=1e-12)


def make_critic(in_dim: int, hidden_sizes=(128, 128), features: int = 30) -> torch.nn.Module:
    """The SIL critic ``f_w``: ReLU MLP ``in_dim -> hidden... -> features``, linear output.

    Returns
    -------
    torch.nn.Sequential
        Maps (n, in_dim) to (n, features).
    """
    return mlp(in_dim, tuple(hidden_sizes), features)


# ----------------------------------------------------------------------------- rewards


class RewardScaler:
    """Divide rewards by their running standard deviation (no mean subtraction), then clip.

    The statistics (count, mean, population variance of every reward seen) are merged
    batch by batch and persist across iterations and through :meth:`state_dict`.
    Each call first merges the batch, then scales it: ``clip(r / std, -clip, clip)``.

    Parameters
    ----------
    clip : float, default 10.0
    eps : float, default 1e-8
        Added to the variance before the square root.
    """

    def __init__(self, clip: float = 10.0, eps: float = 1e-8):
        if not clip > 0:
            raise ValueError(f"clip must be positive, got {clip!r}")
        if not eps > 0:
            raise ValueError(f"eps must be positive, got {eps!r}")
        self.clip = float(clip)
        self.eps = float(eps)
        self.count = 0.0
        self.mean = 0.0
        self.var = 0.0

    @property
    def std(self) -> float:
        """The current scale ``sqrt(var + eps)``."""
        return math.sqrt(self.var + self.eps)

    def update(self, rewards: np.ndarray) -> None:
        """Merge a 1-D batch of rewards into the statistics."""
        r = np.asarray(rewards, dtype=np.float64)
        if r.ndim != 1:
            raise ValueError(f"rewards must be 1-D, got shape {r.shape}")
        if r.size == 0:
            return
        n = float(r.size)
        total = self.count + n
        delta = float(r.mean()) - self.mean
        m2 = self.var * self.count + float(r.var()) * n + delta**2 * self.count * n / total
        self.mean += delta * n / total
        self.var = m2 / total
        self.count = total

    def __call__(self, rewards: np.ndarray) -> np.ndarray:
        """Merge ``rewards`` into the statistics and return them scaled and clipped.

        Returns
        -------
        numpy.ndarray, same shape as ``rewards``, float64
        """
        self.update(rewards)
        r = np.asarray(rewards, dtype=np.float64)
        return np.clip(r / self.std, -self.clip, self.clip)

    def state_dict(self) -> dict:
        """Statistics as plain numbers (checkpoint-safe).

        Returns
        -------
        dict
            Keys ``count``, ``mean``, ``var``, ``clip``, ``eps``.
        """
        return {
            "count": self.count,
            "mean": self.mean,
            "var": self.var,
            "clip": self.clip,
            "eps": self.eps,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore statistics written by :meth:`state_dict`."""
        missing = {"count", "mean", "var", "clip", "eps"} - set(state)
        if missing:
            raise ValueError(f"reward scaler state is missing keys {sorted(missing)}")
        for k in ("count", "mean", "var", "clip", "eps"):
            setattr(self, k, float(state[k]))


class SinkhornRewardModel:
    """The SIL reward proxy and critic, a batch-level reward model.

    ``update(expert, batch)`` pairs the batch's episodes with expert trajectories,
    solves every pair in one batched Sinkhorn call, computes the shaped rewards from the
    critic *before* its update, then takes one critic step (learned cost only);
    ``rewards(batch)`` returns the rewards computed for that batch (the raw, unscaled
    ``2 (2/L - c_i)``; the training loop scales them).

    Parameters
    ----------
    in_dim : int
        ``obs_dim + act_dim``.
    cost : {"learned", "fixed"}
    critic_hidden : sequence of int, default (128, 128)
    critic_features : int, default 30
    critic_lr : float, default 5e-4
    reg : float, default 0.01
    """

    def __init__(
        self,
        in_dim: int,
        *,
        cost: str = "learned",
        critic_hidden=(128, 128),
        critic_features: int = 30,
        critic_lr: float = 5e-4,
        reg: float = 0.01,
    ):
        if cost not in ("learned", "fixed"):
            raise ValueError(f"cost must be 'learned' or 'fixed', got {cost!r}")
        if not reg > 0:
            raise ValueError(f"reg must be positive, got {reg!r}")
        self.cost = cost
        self.reg = float(reg)
        self.critic = None
        self.optimizer = None
        if cost == "learned":
            self.critic = make_critic(in_dim, critic_hidden, critic_features)
            self.optimizer = torch.optim.Adam(self.critic.parameters(), lr=critic_lr)
        self._cached: tuple[int, np.ndarray] | None = None
        # Warm starts: per cost ("learned"/"fixed") and expert trajectory, the mean
        # (centred) row potentials of the last solve against that trajectory.
        self._warm: dict[str, dict[int, np.ndarray]] = {"learned": {}, "fixed": {}}

    def _solve(self, costs, pairing, learned: bool):
        """Batched Sinkhorn of the pairs, warm-started per expert trajectory.

        Each pair starts from the mean row potentials of the last solve against the
        same expert trajectory (the critic and the policy move little per
        iteration), which cuts the iterations by more than half; the solution is the
        same to the solver's tolerance. The starts are then refreshed from this solve.
        """
        warm = self._warm["learned" if learned else "fixed"]
        init = [warm.get(int(k)) for k in pairing]
        res = occmatch.sinkhorn_batch(costs, reg=self.reg, init_f=init)
        for k in np.unique(pairing):
            fs = [res.f[i].detach().double().numpy() for i in np.flatnonzero(pairing == k)]
            warm[int(k)] = np.mean([f - f.mean() for f in fs], axis=0)
        return res

    def _grouped_costs(self, expert, learner, slices, pairing, learned):
        """Cost blocks per expert trajectory and per-pair cost views, one embedding pass.

        Every point of the iteration (all expert trajectories, all learner samples) is
        embedded in one forward pass (learned cost) or used as is (fixed cost). For each
        expert trajectory ``k`` one cosine cost block ``(n_k, sum of its episodes'
        lengths)`` is built, without gradient, against the learner episodes paired with
        it; each pair's cost matrix is a view of its block's columns.

        Returns
        -------
        groups : list of (list of int, numpy.ndarray, torch.Tensor, torch.Tensor, torch.Tensor)
            Per expert trajectory in use: its episode indices in column order, the
            learner rows of its block in that order (int64), the cost block ``(n_k,
            len(cols))`` without gradient, and the row-normalised expert features
            ``(n_k, d')`` and learner features ``(len(cols), d')`` (carrying the critic's
            gradient for the learned cost).
        costs : list of torch.Tensor
            Per-episode cost matrices ``(n_k, L_i)`` in episode order, without gradient.
        """
        ex = [torch.as_tensor(e) for e in expert]
        ln = torch.as_tensor(learner)
        if learned:
            sizes = [e.shape[0] for e in ex]
            feats = self.critic(torch.cat([*ex, ln], dim=0))
            ends = np.cumsum(sizes)
            fe = [feats[int(b) - n : int(b)] for b, n in zip(ends, sizes, strict=True)]
            fl = feats[int(ends[-1]) :]
        else:
            fe, fl = ex, ln
        groups = []
        costs: list[torch.Tensor | None] = [None] * len(slices)
        for k in np.unique(pairing):
            members = [int(i) for i in np.flatnonzero(pairing == k)]
            cols = np.concatenate([np.arange(slices[i].start, slices[i].stop) for i in members])
            ue = _unit_rows(fe[int(k)])
            ul = _unit_rows(fl[torch.from_numpy(cols)])
            with torch.no_grad():
                # occmatch's cosine cost on the same unit vectors: 1 - cos, in [0, 2].
                block = occmatch.cosine_cost(ue.detach(), ul.detach())
            groups.append((members, cols, block, ue, ul))
            offset = 0
            for i in members:
                n = slices[i].stop - slices[i].start
                costs[i] = block[:, offset : offset + n]
                offset += n
        return groups, costs

    def distances(
        self, expert, learner: np.ndarray, slices, pairing, *, learned: bool
    ) -> np.ndarray:
        """Sinkhorn distance of every pair without gradient or critic step (monitoring).

        Returns
        -------
        numpy.ndarray, shape (len(pairing),), float64
        """
        if learned and self.critic is None:
            raise ValueError("learned distances need cost='learned'")
        pairing = self._check_pairing(expert, slices, pairing)
        with torch.no_grad():
            _, costs = self._grouped_costs(expert, learner, slices, pairing, learned)
            res = self._solve(costs, pairing, learned)
        return res.values.double().numpy()

    @staticmethod
    def _check_pairing(expert, slices, pairing) -> np.ndarray:
        pairing = np.asarray(pairing, dtype=np.int64)
        if pairing.shape != (len(slices),):
            raise ValueError(
                f"pairing must have shape ({len(slices)},) for {len(slices)} episodes, "
                f"got {pairing.shape}"
            )
        if len(expert) == 0:
            raise ValueError("expert must hold at least one trajectory")
        if pairing.size and (pairing.min() < 0 or pairing.max() >= len(expert)):
            raise ValueError(f"pairing indices must lie in [0, {len(expert)})")
        return pairing

    def step(self, expert, learner: np.ndarray, slices, pairing) -> tuple[np.ndarray, dict]:
        """One SIL reward-and-critic step on learner samples already paired with experts.

        All pairs are solved in one :func:`occmatch.sinkhorn_batch` call. The rewards
        come from the plans and the costs before the critic moves. The critic loss is
        ``-(1/B) sum_i <P_i, C_w,i>`` with every plan held fixed: the value and the
        envelope gradient of ``-values.mean()``, evaluated per expert block as
        ``sum P - sum_ij P_ij e_i . l_j`` on unit critic features rather than through
        ``B`` separate cost graphs.

        Parameters
        ----------
        expert : list of K arrays (n_k, d)
            Subsampled expert trajectories.
        learner : numpy.ndarray, shape (n_steps, d)
            Every learner sample, episodes concatenated.
        slices : list of slice
            ``learner[slices[i]]`` is episode ``i``.
        pairing : numpy.ndarray of int, shape (n_episodes,)
            Expert index of each episode.

        Returns
        -------
        rewards : numpy.ndarray, shape (n_steps,), float64
            ``2 (2/L_i - c_j)`` per sample, from the critic before the step.
        info : dict
            ``distance`` (mean <P, C> before the step), ``critic_loss`` (minus it, the
            loss that was stepped; nan for the fixed cost), ``converged`` (fraction of
            converged solves), ``distances`` (per-pair values, numpy (n_episodes,)).
        """
        pairing = self._check_pairing(expert, slices, pairing)
        learned = self.cost == "learned"
        with torch.set_grad_enabled(learned):
            groups, costs = self._grouped_costs(expert, learner, slices, pairing, learned)
        res = self._solve(costs, pairing, learned)
        rewards = torch.empty(len(learner), dtype=torch.float64)
        objective = 0.0
        for members, cols, block, ue, ul in groups:
            plan = torch.cat([res.plans[i] for i in members], dim=1)
            # Columns are independent: the block's rewards are its episodes' rewards.
            rewards[torch.from_numpy(cols)] = occmatch.transport_rewards(
                plan, block, shaped=True
            ).double()
            if learned:
                # <P, C_w> = sum P - sum_ij P_ij e_i . l_j for unit features e, l: the
                # plan-weighted cosine without a (n_k, L) graph; same gradient as the
                # cost block's wherever the [0, 2] clip is inactive (all but rounding).
                plan = plan.to(ue.dtype)
                objective = objective - (plan.sum() - (ue * (plan @ ul)).sum())
        loss = float("nan")
        if learned:
            objective = objective / len(costs)
            self.optimizer.zero_grad()
            objective.backward()
            self.optimizer.step()
            loss = float(objective.detach())
        dist = res.values.detach().double().numpy()
        info = {
            "distance": float(dist.mean()),
            "critic_loss": loss,
            "converged": float(np.mean(res.converged)),
            "distances": dist,
        }
        return rewards.double().numpy(), info

    def update(self, expert, batch: EpisodeBatch, *, normalizer=None, rng=0) -> dict:
        """Reward-model interface: pair, solve, compute rewards, step the critic.

        Parameters
        ----------
        expert : list of arrays (n_k, d)
        batch : EpisodeBatch
        normalizer : RunningNormalizer
            The expert's frozen normaliser (required).
        rng : int or numpy.random.Generator
            Seeds the pairing.

        Returns
        -------
        dict
            As ``info`` of :meth:`step`, plus ``pairing``.
        """
        if normalizer is None:
            raise ValueError("normalizer (the expert's frozen normaliser) is required")
        pairing = occmatch.pair_episodes(len(batch), len(expert), rng=rng)
        rewards, info = self.step(expert, learner_samples(batch, normalizer), batch.slices, pairing)
        self._cached = (id(batch), rewards)
        info["pairing"] = pairing
        return info

    def rewards(self, batch: EpisodeBatch) -> np.ndarray:
        """The rewards computed by the last :meth:`update` on this same batch.

        Returns
        -------
        numpy.ndarray, shape (batch.n_steps,), float64

        Raises
        ------
        ValueError
            If the last update was not on ``batch``.
        """
        if self._cached is None or self._cached[0] != id(batch):
            raise ValueError("rewards(batch) needs update(expert, batch) on the same batch first")
        return self._cached[1]

    def state_dict(self) -> dict:
        """Critic and optimiser state (None entries for the fixed cost).

        Returns
        -------
        dict
            Keys ``cost``, ``critic``, ``optimizer`` and ``warm`` (the solver's warm
            starts: per cost, expert index to a float64 tensor of row potentials), so
            that a resumed run solves exactly as an uninterrupted one.
        """
        return {
            "cost": self.cost,
            "critic": None if self.critic is None else self.critic.state_dict(),
            "optimizer": None if self.optimizer is None else self.optimizer.state_dict(),
            "warm": {
                key: {k: torch.from_numpy(f.copy()) for k, f in starts.items()}
                for key, starts in self._warm.items()
            },
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore a :meth:`state_dict` (one without ``warm`` starts cold)."""
        if state.get("cost") != self.cost:
            raise ValueError(f"state is for cost {state.get('cost')!r}, model has {self.cost!r}")
        if self.critic is not None:
            self.critic.load_state_dict(state["critic"])
            self.optimizer.load_state_dict(state["optimizer"])
        warm = state.get("warm") or {}
        self._warm = {
            key: {int(k): f.double().numpy().copy() for k, f in warm.get(key, {}).items()}
            for key in ("learned", "fixed")
        }


# ----------------------------------------------------------------------------- logging

CSV_FIELDS = (
    "iteration",
    "env_steps",
    "episodes",
    "return_mean",
    "return_std",
    "length_mean",
    "sinkhorn_learned",
    "sinkhorn_fixed",
    "critic_loss",
    "converged",
    "reward_raw_mean",
    "reward_std",
    "kl",
    "step_fraction",
    "entropy",
    "value_loss",
    "explained_variance",
    "time_collect_s",
    "time_sinkhorn_s",
    "time_monitor_s",
    "time_update_s",
    "time_iteration_s",
    "wall_s",
)


def _fmt(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return str(int(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return f"{float(v):.6g}"


def _read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict) and set(CSV_FIELDS) <= set(row):
            rows.append(row)
    return rows


def _write_logs(run_dir: Path, rows: list[dict]) -> None:
    csv_text = ",".join(CSV_FIELDS) + "\n"
    csv_text += "".join(",".join(_fmt(r[k]) for k in CSV_FIELDS) + "\n" for r in rows)
    atomic_write_bytes(run_dir / "progress.csv", csv_text.encode())
    jsonl = "".join(json.dumps({k: r[k] for k in CSV_FIELDS}) + "\n" for r in rows)
    atomic_write_bytes(run_dir / "progress.jsonl", jsonl.encode())


def plot_sinkhorn(rows: list[dict], output, title: str | None = None) -> Path:
    """Plot the Sinkhorn distances (learned and fixed cost) and the return during training.

    Parameters
    ----------
    rows : list of dict
        Progress rows with ``env_steps``, ``sinkhorn_learned``, ``sinkhorn_fixed``,
        ``return_mean``.
    output : path-like
        PNG file to write.
    title : str, optional

    Returns
    -------
    pathlib.Path
        The written PNG path.
    """
    plt = pyplot()
    if not rows:
        raise ValueError("rows must hold at least one progress row")
    steps = np.array([r["env_steps"] for r in rows], dtype=float) / 1e6
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(9.6, 3.6), dpi=110)
    for key, label in (
        ("sinkhorn_fixed", "fixed cosine cost"),
        ("sinkhorn_learned", "learned cost"),
    ):
        y = np.array([r[key] for r in rows], dtype=float)
        if np.isfinite(y).any():
            ax.plot(steps, y, label=label)
    ax.set_xlabel("environment steps (millions)")
    ax.set_ylabel("Sinkhorn distance (training pairs)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right")
    ax2.plot(steps, [r["return_mean"] for r in rows], color="tab:green")
    ax2.set_xlabel("environment steps (millions)")
    ax2.set_ylabel("environment return (monitoring)")
    ax2.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, output)


# ----------------------------------------------------------------------------- training


def _check_resume_config(saved: SILConfig, cfg: SILConfig) -> None:
    diffs = [
        f"{f.name}: checkpoint {getattr(saved, f.name)!r} vs given {getattr(cfg, f.name)!r}"
        for f in dataclasses.fields(SILConfig)
        if f.name not in SILConfig.RUN_CONTROL and getattr(saved, f.name) != getattr(cfg, f.name)
    ]
    if diffs:
        raise ValueError("resume config differs from the checkpoint's: " + "; ".join(diffs))


def train_sil(cfg: SILConfig) -> dict:
    """Train (or resume) SIL; see the module docstring for the loop and the run directory.

    Returns
    -------
    dict
        ``run_dir`` (str), ``iteration`` (last finished, int), ``env_steps`` (int),
        ``wall_s`` (float), ``final_return_mean`` (training return of the last iteration,
        float or None) and ``final_sinkhorn_fixed`` (float or None).
    """
    cfg.validate()
    torch.set_num_threads(cfg.threads)
    run_dir = cfg.resolved_run_dir()
    ckpt_path = run_dir / "checkpoint.pt"
    if ckpt_path.exists() and not cfg.resume:
        raise ValueError(
            f"run_dir {str(run_dir)!r} already holds a checkpoint; pass resume=True "
            "(--resume) to continue it or choose another run_dir"
        )
    envs = make_env_group(cfg.env_id, cfg.num_envs)
    demos = load_demonstrations(
        cfg.demos_path(), env_id=cfg.env_id, obs_dim=envs.obs_dim, act_dim=envs.act_dim
    )
    if cfg.trajectories > demos.n_episodes:
        raise ValueError(
            f"trajectories={cfg.trajectories} but {str(cfg.demos_path())!r} holds only "
            f"{demos.n_episodes} demonstrations"
        )
    normalizer = demos.normalizer()
    expert = expert_trajectories(demos, cfg.trajectories, every=cfg.subsample_every, seed=cfg.seed)
    in_dim = envs.obs_dim + envs.act_dim

    torch.manual_seed(cfg.seed)
    policy = GaussianPolicy(envs.obs_dim, envs.act_dim, cfg.hidden_sizes)
    value_fn = ValueFunction(envs.obs_dim, cfg.hidden_sizes)
    v_opt = make_value_optimizer(value_fn, cfg)
    model = SinkhornRewardModel(
        in_dim,
        cost=cfg.cost,
        critic_hidden=cfg.critic_hidden,
        critic_features=cfg.critic_features,
        critic_lr=cfg.critic_lr,
        reg=cfg.reg,
    )
    scaler = RewardScaler(clip=cfg.reward_clip)
    gen = torch.Generator().manual_seed(cfg.seed)
    start, steps, wall = 0, 0, 0.0
    rows: list[dict] = []

    run_dir.mkdir(parents=True, exist_ok=True)
    if cfg.resume and ckpt_path.exists():
        state = load_checkpoint(ckpt_path)
        if state.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"{str(ckpt_path)!r} is not a SIL checkpoint")
        _check_resume_config(config_from_json(SILConfig, state["config"]), cfg)
        policy.load_state_dict(state["policy"])
        value_fn.load_state_dict(state["value"])
        if v_opt is not None:
            v_opt.load_state_dict(state["value_optimizer"])
        model.load_state_dict(state["reward_model"])
        scaler.load_state_dict(state["reward_scaler"])
        gen.set_state(state["torch_rng"])
        start = int(state["iteration"]) + 1
        steps, wall = int(state["env_steps"]), float(state["wall_s"])
        rows = [r for r in _read_rows(run_dir / "progress.jsonl") if r["iteration"] < start]
    _write_logs(run_dir, rows)
    atomic_write_bytes(run_dir / "config.json", (config_to_json(cfg) + "\n").encode())

    trpo_cfg = cfg.trpo()
    n_iter = cfg.n_iterations()
    label = f"sil-{cfg.cost} {cfg.env_id}"
    bar = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=n_iter, initial=min(start, n_iter), desc=label)
    for it in range(start, n_iter):
        if cfg.max_env_steps is not None:
            last_batch = 0
            if rows:
                last_batch = rows[-1]["env_steps"] - (rows[-2]["env_steps"] if len(rows) > 1 else 0)
            expected = max(last_batch, cfg.steps_per_iteration)
            if steps + expected > cfg.max_env_steps:
                break
        t0 = time.perf_counter()
        batch = collect_episodes(
            envs,
            policy,
            normalizer,
            steps=cfg.steps_per_iteration,
            seed=episode_seed(cfg.seed, it),
            generator=gen,
            update_normalizer=False,
        )
        t1 = time.perf_counter()
        learner = learner_samples(batch, normalizer)
        pairing = iteration_pairing(len(batch), len(expert), seed=cfg.seed, iteration=it)
        raw, info = model.step(expert, learner, batch.slices, pairing)
        rewards = scaler(raw)
        t2 = time.perf_counter()
        if cfg.cost == "learned":
            fixed = model.distances(expert, learner, batch.slices, pairing, learned=False)
            sinkhorn_fixed, sinkhorn_learned = float(fixed.mean()), info["distance"]
        else:
            sinkhorn_fixed, sinkhorn_learned = info["distance"], float("nan")
        t3 = time.perf_counter()
        stats = trpo_update(policy, value_fn, batch, rewards, trpo_cfg, v_opt, gen)
        t4 = time.perf_counter()
        steps += batch.n_steps
        wall += t4 - t0
        row = {
            "iteration": it,
            "env_steps": steps,
            "episodes": len(batch),
            "return_mean": float(batch.returns.mean()),
            "return_std": float(batch.returns.std()),
            "length_mean": float(batch.lengths.mean()),
            "sinkhorn_learned": sinkhorn_learned,
            "sinkhorn_fixed": sinkhorn_fixed,
            "critic_loss": info["critic_loss"],
            "converged": info["converged"],
            "reward_raw_mean": float(raw.mean()),
            "reward_std": scaler.std,
            "kl": stats["kl"],
            "step_fraction": stats["step_fraction"],
            "entropy": stats["entropy"],
            "value_loss": stats["value_loss"],
            "explained_variance": stats["explained_variance"],
            "time_collect_s": t1 - t0,
            "time_sinkhorn_s": t2 - t1,
            "time_monitor_s": t3 - t2,
            "time_update_s": t4 - t3,
            "time_iteration_s": t4 - t0,
            "wall_s": wall,
        }
        rows.append(row)
        _write_logs(run_dir, rows)
        save_checkpoint(
            ckpt_path,
            {
                "format": CHECKPOINT_FORMAT,
                "env_id": cfg.env_id,
                "hidden_sizes": list(cfg.hidden_sizes),
                "config": config_to_json(cfg),
                "iteration": it,
                "env_steps": steps,
                "wall_s": wall,
                "policy": policy.state_dict(),
                "value": value_fn.state_dict(),
                "value_optimizer": None if v_opt is None else v_opt.state_dict(),
                "reward_model": model.state_dict(),
                "reward_scaler": scaler.state_dict(),
                "normalizer": normalizer.state_dict(),
                "torch_rng": gen.get_state(),
            },
        )
        if cfg.plot_every and (it + 1) % cfg.plot_every == 0:
            plot_sinkhorn(rows, run_dir / "sinkhorn.png", title=label)
        if bar is not None:
            bar.write(
                f"it {it:4d} steps {steps:8d} return {row['return_mean']:8.1f} "
                f"sinkhorn learned {sinkhorn_learned:.4f} fixed {sinkhorn_fixed:.4f} "
                f"critic_loss {info['critic_loss']:.4f} kl {stats['kl']:.4f} "
                f"entropy {stats['entropy']:.3f} "
                f"sinkhorn_s {t2 - t1:.2f}/{t4 - t0:.2f}"
            )
            bar.update(1)
    if bar is not None:
        bar.close()
    envs.close()

    if ckpt_path.exists():
        final = load_checkpoint(ckpt_path)
        save_checkpoint(
            run_dir / "policy.pt",
            {
                "format": EXPERT_FORMAT,
                "env_id": cfg.env_id,
                "hidden_sizes": list(cfg.hidden_sizes),
                "iteration": int(final["iteration"]),
                "policy": final["policy"],
                "normalizer": final["normalizer"],
            },
        )
    if rows:
        plot_sinkhorn(rows, run_dir / "sinkhorn.png", title=label)
    last = rows[-1] if rows else None
    return {
        "run_dir": str(run_dir),
        "iteration": int(last["iteration"]) if last else start - 1,
        "env_steps": steps,
        "wall_s": wall,
        "final_return_mean": None if last is None else last["return_mean"],
        "final_sinkhorn_fixed": None if last is None else last["sinkhorn_fixed"],
    }


@register_command("sil", SILConfig, "Sinkhorn Imitation Learning from demonstrations.")
def _run(cfg: SILConfig) -> int:
    result = train_sil(cfg)
    print(json.dumps(result, indent=2))
    return 0


def plot_sil_runs(run_dirs, output, labels=None, title: str | None = None) -> Path:
    """Overlay several SIL runs: Sinkhorn distance (fixed cost) and return against steps.

    Parameters
    ----------
    run_dirs : sequence of path-like
        Run directories holding ``progress.jsonl``.
    output : path-like
        PNG file to write.
    labels : sequence of str, optional
        Legend labels (default: directory names).
    title : str, optional

    Returns
    -------
    pathlib.Path
        The written PNG path.
    """
    plt = pyplot()
    run_dirs, labels = paths_and_labels(run_dirs, labels, "run_dirs", lambda d: d.name)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10.4, 3.8), dpi=110)
    for d, label in zip(run_dirs, labels, strict=True):
        rows = _read_rows(d / "progress.jsonl")
        if not rows:
            raise ValueError(f"{str(d / 'progress.jsonl')!r} has no complete rows")
        steps = np.array([r["env_steps"] for r in rows], dtype=float) / 1e6
        ax.plot(steps, [r["sinkhorn_fixed"] for r in rows], label=label)
        ax2.plot(steps, [r["return_mean"] for r in rows], label=label)
    ax.set_xlabel("environment steps (millions)")
    ax.set_ylabel("Sinkhorn distance, fixed cosine cost")
    ax.set_yscale("log")
    ax2.set_xlabel("environment steps (millions)")
    ax2.set_ylabel("environment return (training episodes)")
    for a in (ax, ax2):
        a.grid(alpha=0.3)
    ax2.legend(loc="lower right", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, output)


@dataclass
class PlotSILConfig:
    """Overlay SIL runs: training Sinkhorn distance (fixed cost) and return."""

    runs: tuple[str, ...] = _help(
        "SIL run directories.", default=("runs/sil/Hopper-v5-learned-traj4-seed0",)
    )
    output: str = _help("PNG file to write.", default="runs/sil/sinkhorn-runs.png")
    labels: tuple[str, ...] = _help(
        "Legend labels, one per run (default: directory names).", default=()
    )
    title: str | None = _help("Figure title.", default=None)


@register_command("plot-sil", PlotSILConfig, "Overlay the training curves of SIL runs.")
def _plot_runs(cfg: PlotSILConfig) -> int:
    print(plot_sil_runs(cfg.runs, cfg.output, cfg.labels, cfg.title))
    return 0
