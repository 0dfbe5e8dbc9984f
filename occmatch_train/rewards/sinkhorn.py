"""SIL's reward proxy: Sinkhorn plans against expert trajectories, learned or fixed cost."""

from __future__ import annotations

import time

import numpy as np
import torch

import occmatch
from occmatch.sinkhorn import transport_rewards

from ..occupancy import iteration_pairing, learner_samples
from ..policies import mlp
from ..rollout import EpisodeBatch
from .base import BatchRewardModel

__all__ = [
    "PAIRINGS",
    "REWARD_COSTS",
    "REWARD_FORMS",
    "MonitoredReward",
    "SinkhornReward",
    "make_critic",
]

#: The reward forms of :class:`SinkhornReward`.
REWARD_FORMS = ("paper", "horizon", "absorbing")
#: How :class:`SinkhornReward` pairs learner episodes with the expert set.
PAIRINGS = ("random", "pooled")
#: Which per-sample cost of a plan :class:`SinkhornReward` turns into rewards.
REWARD_COSTS = ("transported", "potential")
#: Cost from every expert sample to a terminated episode's absorbing point: the
#: maximum of the (learned or fixed) cosine cost.
ABSORBING_COST = 2.0
#: The kinds of solve that keep their own warm starts (see ``SinkhornReward._warm``).
WARM_KINDS = ("learned", "fixed", "monitor")


def make_critic(in_dim: int, hidden_sizes=(128, 128), features: int = 30) -> torch.nn.Module:
    """The SIL critic ``f_w``: ReLU MLP ``in_dim -> hidden... -> features``, linear output.

    Returns
    -------
    torch.nn.Sequential
        Maps (n, in_dim) to (n, features).
    """
    return mlp(in_dim, tuple(hidden_sizes), features)


class SinkhornReward(BatchRewardModel):
    """SIL's reward proxy (Algorithm 1 of the paper), learned or fixed cosine cost.

    ``update(batch, iteration=it)``:

    1. pairs each learner episode with one expert trajectory
       (:func:`~occmatch_train.occupancy.iteration_pairing`, seeded by the iteration);
    2. embeds every point of the iteration in one critic pass
       (:meth:`occmatch.LearnedCosineCost.unit_features`; the fixed cost uses the
       points' own unit rows) and solves all pairs with one
       :func:`occmatch.sinkhorn_batch` call, warm-started per expert trajectory;
    3. computes the shaped rewards ``2 (2/L - c_i)`` from the plans and the critic
       *before* its step (:func:`occmatch.transport_rewards`);
    4. takes one Adam step of the critic on ``-mean <P, C_w>`` with the plans held fixed
       (learned cost only);
    5. with ``monitor=True``, also solves every pair under the fixed cosine cost with
       uniform weights (no gradient), the paper's training-time metric, unless the
       training solves were that already (the fixed cost in the paper or horizon form).

    Parameters
    ----------
    expert : list of numpy.ndarray
        The subsampled expert trajectories ``(n_k, obs_dim + act_dim)``.
    normalizer : RunningNormalizer
        The expert's frozen normaliser (learner states are normalised with it).
    cost : {"learned", "fixed"}
    seed : int
        Seeds the pairing.
    critic_hidden, critic_features, critic_lr
        The critic MLP and its Adam learning rate.
    reg : float
        Entropic regularisation of the solves.
    monitor : bool, default True
        Whether step 5 runs (otherwise ``sinkhorn_fixed`` is nan where it would).
    reward_form : {"paper", "horizon", "absorbing"}, default "paper"
        ``"paper"``: ``2 (2/L - c_i)``, which gives every episode the same undiscounted
        return ``4 - 2 W`` whatever its length ``L``. ``"horizon"``: the same multiplied
        by ``L / T``, so a step earns ``(4 - 2 L c_i) / T`` and surviving longer pays.
        ``"absorbing"``: each episode that *terminated* at ``L < T`` is solved as a
        horizon-``T`` occupancy, its ``L`` samples weighing ``1/T`` each and an
        absorbing point the remaining ``(T - L)/T``, at cost 2 (the cosine cost's
        maximum) from every expert sample; a step earns ``2 (2/T - c_i)`` from that
        plan, so the episode's undiscounted return is ``4 - 2 W_T``, ``W_T`` its
        termination-aware distance (:func:`occmatch.sinkhorn_distance` with
        ``horizon``). Episodes cut short by truncation keep the paper's form. The expert
        trajectories are taken as never terminated.
    horizon : int, default 1000
        The ``T`` of the horizon and absorbing forms.
    pairing : {"random", "pooled"}, default "random"
        ``"random"``: each learner episode is solved against one expert trajectory drawn
        for it (the paper's). ``"pooled"``: against all expert trajectories' points at
        once, uniformly weighted (one expert set of ``sum n_k`` points), so a learner
        sample's reward does not depend on which trajectory its episode was dealt. The
        monitor's ``sinkhorn_fixed`` is then against the pooled set too.
    reward_cost : {"transported", "potential"}, default "transported"
        The per-sample cost ``c_j`` of the rewards. ``"transported"``: the cost the plan
        moves from sample ``j``, ``sum_i P_ij C_ij`` (the paper's). ``"potential"``:
        ``2 b_j (g_j - s)``, the sample's weight times its dual potential ``g_j`` (the
        first variation of the pair's entropic transport cost in the sample's mass),
        shifted by the one constant ``s`` per pair that makes the samples' costs sum to
        what their transported costs sum to (``<P, C>``, less an absorbing point's
        constant cost): an episode's return is the same under both, only its split over
        the steps differs.

    Attributes
    ----------
    columns : tuple of str
        ``sinkhorn_learned`` (mean ``<P, C_w>`` before the step; nan for the fixed
        cost), ``sinkhorn_fixed`` (mean distance of the pairs under the fixed cosine cost
        with uniform weights, the paper's training-time metric, whatever the training
        cost and reward form), ``sinkhorn_trained`` (mean distance of the training
        solves, the one the rewards came from: under the training cost, and in the
        absorbing form termination-aware, the absorbing points included), ``critic_loss``,
        ``converged`` (fraction of converged solves), ``critic_norm_expert`` and
        ``critic_norm_learner`` (mean Euclidean norm of the critic's features before their
        unit scaling; nan for the fixed cost), ``length_p10``, ``length_p50`` and
        ``length_p90`` (percentiles of the batch's episode lengths), ``time_monitor_s``.
    """

    columns = (
        "sinkhorn_learned",
        "sinkhorn_fixed",
        "sinkhorn_trained",
        "critic_loss",
        "converged",
        "critic_norm_expert",
        "critic_norm_learner",
        "length_p10",
        "length_p50",
        "length_p90",
        "time_monitor_s",
    )

    def __init__(
        self,
        expert,
        normalizer,
        *,
        cost: str = "learned",
        seed: int = 0,
        critic_hidden=(128, 128),
        critic_features: int = 30,
        critic_lr: float = 5e-4,
        reg: float = 0.01,
        monitor: bool = True,
        reward_form: str = "paper",
        horizon: int = 1000,
        pairing: str = "random",
        reward_cost: str = "transported",
    ):
        if cost not in ("learned", "fixed"):
            raise ValueError(f"cost must be 'learned' or 'fixed', got {cost!r}")
        if reward_form not in REWARD_FORMS:
            raise ValueError(f"reward_form must be one of {REWARD_FORMS}, got {reward_form!r}")
        if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
            raise ValueError(f"horizon must be a positive int, got {horizon!r}")
        if not reg > 0:
            raise ValueError(f"reg must be positive, got {reg!r}")
        if pairing not in PAIRINGS:
            raise ValueError(f"pairing must be one of {PAIRINGS}, got {pairing!r}")
        if len(expert) == 0:
            raise ValueError("expert must hold at least one trajectory")
        self.expert = [torch.as_tensor(e) for e in expert]
        if reward_cost not in REWARD_COSTS:
            raise ValueError(f"reward_cost must be one of {REWARD_COSTS}, got {reward_cost!r}")
        self.pairing, self.reward_cost = pairing, reward_cost
        if pairing == "pooled":
            # one expert set: every episode is paired with index 0
            self.expert = [torch.cat(self.expert, dim=0)]
        self.normalizer = normalizer
        self.cost, self.seed, self.reg, self.monitor = cost, int(seed), float(reg), monitor
        self.reward_form, self.horizon = reward_form, int(horizon)
        self._norms = (float("nan"), float("nan"))
        self.critic = self.optimizer = self.learned_cost = None
        if cost == "learned":
            in_dim = int(self.expert[0].shape[1])
            self.critic = make_critic(in_dim, critic_hidden, critic_features)
            self.learned_cost = occmatch.LearnedCosineCost(self.critic)
            self.optimizer = torch.optim.Adam(self.critic.parameters(), lr=critic_lr)
        # Warm starts: per kind of solve and expert trajectory, the mean (centred) row
        # potentials of the last solve against that trajectory. The kinds: "learned" and
        # "fixed" (the training cost's solves, and the monitor's under the other cost),
        # and "monitor" (the monitor's plain solves where the training solves under the
        # fixed cost are of the absorbing form, another problem).
        self._warm: dict[str, dict[int, np.ndarray]] = {k: {} for k in WARM_KINDS}

    # ----------------------------------------------------------------- solving

    def _solve(self, costs, pairing, kind: str, weights=None):
        """Batched Sinkhorn of the pairs, warm-started per expert trajectory.

        Each pair starts from the mean row potentials of the last solve against the
        same expert trajectory (the critic and the policy move little per iteration),
        which cuts the iterations by more than half; the solution is the same to the
        solver's tolerance. The starts are then refreshed from this solve.
        """
        warm = self._warm[kind]
        init = [warm.get(int(k)) for k in pairing]
        res = occmatch.sinkhorn_batch(costs, reg=self.reg, b=weights, init_f=init)
        for k in np.unique(pairing):
            # (every pair of trajectory k has its n_k row potentials)
            fs = torch.stack([res.f[i] for i in np.flatnonzero(pairing == k)]).detach()
            fs = fs.double().numpy()
            warm[int(k)] = (fs - fs.mean(axis=1, keepdims=True)).mean(axis=0)
        return res

    def _grouped_costs(self, learner: torch.Tensor, slices, pairing, learned: bool):
        """Cost blocks per expert trajectory and per-pair cost views, one embedding pass.

        For each expert trajectory ``k`` one cosine cost block ``(n_k, sum of its
        episodes' lengths)`` is built, without gradient, from the unit rows of the
        (embedded) points, against the learner episodes paired with it; each pair's cost
        matrix is a view of its block's columns.

        Returns
        -------
        groups : list of (list of int, numpy.ndarray, torch.Tensor, torch.Tensor, torch.Tensor)
            Per expert trajectory in use: its episode indices in column order, the
            learner rows of its block (int64), the cost block without gradient, and the
            unit expert and learner rows (carrying the critic's gradient when learned).
        costs : list of torch.Tensor
            Per-episode cost matrices ``(n_k, L_i)`` in episode order.
        """
        if learned:
            sizes = [e.shape[0] for e in self.expert]
            feats = self.learned_cost.features(torch.cat([*self.expert, learner], dim=0))
            units = occmatch.unit_rows(feats)
            norms = feats.detach().norm(dim=1)
            n_expert = int(sum(sizes))
            self._norms = (float(norms[:n_expert].mean()), float(norms[n_expert:].mean()))
            ends = np.cumsum(sizes)
            ue_all = [units[int(b) - n : int(b)] for b, n in zip(ends, sizes, strict=True)]
            ul_all = units[int(ends[-1]) :]
        else:
            ue_all = [occmatch.unit_rows(e) for e in self.expert]
            ul_all = occmatch.unit_rows(learner)
        groups, costs = [], [None] * len(slices)
        for k in np.unique(pairing):
            members = [int(i) for i in np.flatnonzero(pairing == k)]
            cols = np.concatenate([np.arange(slices[i].start, slices[i].stop) for i in members])
            ue, ul = ue_all[int(k)], ul_all[torch.from_numpy(cols)]
            with torch.no_grad():
                block = occmatch.cosine_cost(ue.detach(), ul.detach())
            groups.append((members, cols, block, ue, ul))
            offset = 0
            for i in members:
                n = slices[i].stop - slices[i].start
                costs[i] = block[:, offset : offset + n]
                offset += n
        return groups, costs

    def _check_pairing(self, slices, pairing) -> np.ndarray:
        pairing = np.asarray(pairing, dtype=np.int64)
        if pairing.shape != (len(slices),):
            raise ValueError(
                f"pairing must have shape ({len(slices)},) for {len(slices)} episodes, "
                f"got {pairing.shape}"
            )
        if pairing.size and (pairing.min() < 0 or pairing.max() >= len(self.expert)):
            raise ValueError(f"pairing indices must lie in [0, {len(self.expert)})")
        return pairing

    def distances(self, learner, slices, pairing, *, learned: bool) -> np.ndarray:
        """Sinkhorn distance of every pair, without gradient or critic step (monitoring).

        Parameters
        ----------
        learner : numpy.ndarray, shape (n_steps, d)
            Learner sample rows (:func:`~occmatch_train.occupancy.learner_samples`).
        slices : list of slice
        pairing : numpy.ndarray of int, shape (n_episodes,)
        learned : bool
            Under the critic's cost (True) or the fixed cosine cost.

        Returns
        -------
        numpy.ndarray, shape (len(pairing),), float64
        """
        if learned and self.critic is None:
            raise ValueError("learned distances need cost='learned'")
        pairing = self._check_pairing(slices, pairing)
        kind = "learned" if learned else "fixed"
        if not learned and self.cost == "fixed" and self.reward_form == "absorbing":
            kind = "monitor"  # (the "fixed" starts are the absorbing solves')
        with torch.no_grad():
            _, costs = self._grouped_costs(torch.as_tensor(learner), slices, pairing, learned)
            res = self._solve(costs, pairing, kind)
        return res.values.double().numpy()

    def _absorbing(self, groups, costs, slices, terminated):
        """Per-pair costs and learner weights of the absorbing form.

        An episode that terminated at ``L < T`` gets one more column, its absorbing
        point, at :data:`ABSORBING_COST` from every expert sample, and the weights
        ``1/T`` on its samples and ``(T - L)/T`` on that point; the other episodes keep
        their costs and uniform weights (None). Per expert block, the absorbing columns
        are placed after their episodes' columns in one extended block, of which each
        pair's cost is a view; the weights are views of one vector.
        """
        T = self.horizon
        if terminated is None:
            raise ValueError("reward_form='absorbing' needs each episode's terminated flag")
        terminated = np.asarray(terminated, dtype=bool)
        if terminated.shape != (len(slices),):
            raise ValueError(
                f"terminated must have shape ({len(slices)},) for {len(slices)} episodes, "
                f"got {terminated.shape}"
            )
        lengths = np.array([s.stop - s.start for s in slices], dtype=np.int64)
        extra = terminated & (lengths < T)
        costs, weights = list(costs), [None] * len(costs)
        if not extra.any():
            return costs, weights
        # One weight vector for all extended pairs: 1/T per sample, then (T - L)/T.
        ext = np.flatnonzero(extra)
        w = np.full(int((lengths[ext] + 1).sum()), 1.0 / T)
        w_ends = np.cumsum(lengths[ext] + 1)
        w[w_ends - 1] = (T - lengths[ext]) / T
        w_parts = np.split(w, w_ends[:-1])
        for i, part in zip(ext, w_parts, strict=True):
            weights[int(i)] = part
        for members, _, block, _, _ in groups:
            members = np.asarray(members, dtype=np.int64)
            if not extra[members].any():
                continue
            L, more = lengths[members], extra[members].astype(np.int64)
            # Column offsets of each episode in the extended block.
            starts = np.concatenate([[0], np.cumsum(L + more)[:-1]])
            cols = np.concatenate([np.arange(n) + s for n, s in zip(L, starts, strict=True)])
            wide = torch.full(
                (block.shape[0], int((L + more).sum())), ABSORBING_COST, dtype=block.dtype
            )
            wide.index_copy_(1, torch.from_numpy(cols), block)
            for i, a, b in zip(
                members.tolist(), starts.tolist(), (starts + L + more).tolist(), strict=True
            ):
                costs[i] = wide[:, a:b]
        return costs, weights

    @staticmethod
    def _potential_rewards(res, i: int, weights, episode: slice) -> torch.Tensor:
        """``2 (2 b_j - c_j)`` of pair ``i``'s samples with the potential costs ``c_j``.

        ``c_j = 2 b_j (g_j - s)``, ``s`` such that the samples' costs sum to what the
        transported costs of the samples sum to: ``<P, C>`` less the absorbing point's
        ``ABSORBING_COST (T - L)/T`` where there is one (every expert sample is at that
        cost from it, so its transported cost is its mass times that).
        """
        n = episode.stop - episode.start
        g = res.g[i].detach().double()
        if weights is None or weights[i] is None:
            b = torch.full_like(g, 1.0 / g.shape[0])
        else:
            b = torch.as_tensor(weights[i], dtype=torch.float64)
        g, b = g[:n], b[:n]
        mass = float(b.sum())
        target = float(res.values[i]) - ABSORBING_COST * (1.0 - mass)
        shift = (float((b * g).sum()) - target / 2.0) / mass
        return 2.0 * (2.0 * b - 2.0 * b * (g - shift))

    def step(self, learner, slices, pairing, terminated=None) -> tuple[np.ndarray, dict]:
        """One reward-and-critic step on learner samples already paired with experts.

        The critic loss is ``-(1/B) sum_i <P_i, C_w,i>`` with every plan held fixed,
        evaluated per expert block as ``sum P - sum_ij P_ij e_i . l_j`` on unit critic
        features rather than through ``B`` separate cost graphs (the same value and
        gradient wherever the cost's ``[0, 2]`` clip is inactive).

        Parameters
        ----------
        learner : numpy.ndarray, shape (n_steps, d)
        slices : list of slice
            ``learner[slices[i]]`` is episode ``i``.
        pairing : numpy.ndarray of int, shape (n_episodes,)
        terminated : numpy.ndarray of bool, shape (n_episodes,), optional
            Whether each episode ended by termination; needed by the absorbing form.

        Returns
        -------
        rewards : numpy.ndarray, shape (n_steps,), float64
            ``2 (2/L_i - c_j)`` per sample, from the critic before the step; in the
            horizon form multiplied by ``L_i / T`` (``(4 - 2 L_i c_j) / T``); in the
            absorbing form ``2 (2/T - c_j)`` for the samples of a terminated episode
            shorter than ``T``, ``c_j`` from its plan with the absorbing point.
        info : dict
            ``distance`` (mean <P, C> before the step: in the absorbing form the
            termination-aware distance, the absorbing point's cost included),
            ``critic_loss`` (nan for the fixed cost), ``converged`` (fraction),
            ``distances`` (per pair).
        """
        pairing = self._check_pairing(slices, pairing)
        learned = self.cost == "learned"
        learner = torch.as_tensor(learner)
        with torch.set_grad_enabled(learned):
            groups, costs = self._grouped_costs(learner, slices, pairing, learned)
        weights = None
        if self.reward_form == "absorbing":
            costs, weights = self._absorbing(groups, costs, slices, terminated)
        res = self._solve(costs, pairing, "learned" if learned else "fixed", weights)
        rewards = torch.empty(len(learner), dtype=torch.float64)
        objective = 0.0
        for members, cols, block, ue, ul in groups:
            # (an absorbing point's column, last in its plan, earns no reward)
            plan = torch.cat(
                [res.plans[i][:, : slices[i].stop - slices[i].start] for i in members], dim=1
            )
            if self.reward_cost == "potential":
                rewards[torch.from_numpy(cols)] = torch.cat(
                    [self._potential_rewards(res, i, weights, slices[i]) for i in members]
                )
            else:
                # (plans and costs finite and of one shape by construction: unchecked)
                rewards[torch.from_numpy(cols)] = transport_rewards(
                    plan, block, shaped=True, check=False
                ).double()
            if learned:
                plan = plan.to(ue.dtype)
                objective = objective - (plan.sum() - (ue * (plan @ ul)).sum())
        loss = float("nan")
        if learned:
            objective = objective / len(costs)
            self.optimizer.zero_grad()
            objective.backward()
            self.optimizer.step()
            loss = float(objective.detach())
        if self.reward_form == "horizon":
            for s in slices:
                rewards[s] *= (s.stop - s.start) / self.horizon
        dist = res.values.detach().double().numpy()
        info = {
            "distance": float(dist.mean()),
            "critic_loss": loss,
            "converged": float(np.mean(res.converged)),
            "distances": dist,
        }
        return rewards.numpy(), info

    # ----------------------------------------------------------------- interface

    def update(self, batch: EpisodeBatch, *, iteration: int) -> dict:
        """Pair, solve, compute the rewards, step the critic, monitor.

        Returns
        -------
        dict
            One value per name in :attr:`columns`.
        """
        learner = learner_samples(batch, self.normalizer)
        pairing = iteration_pairing(
            len(batch), len(self.expert), seed=self.seed, iteration=iteration
        )
        rewards, info = self.step(learner, batch.slices, pairing, batch.terminated)
        self._keep(batch, rewards)
        t0 = time.perf_counter()
        fixed = info["distance"]
        if self.cost == "learned" or self.reward_form == "absorbing":
            fixed = float("nan")
            if self.monitor:
                fixed = float(self.distances(learner, batch.slices, pairing, learned=False).mean())
        p10, p50, p90 = np.percentile(batch.lengths, [10, 50, 90])
        return {
            "sinkhorn_learned": info["distance"] if self.cost == "learned" else float("nan"),
            "sinkhorn_fixed": fixed,
            "sinkhorn_trained": info["distance"],
            "critic_loss": info["critic_loss"],
            "converged": info["converged"],
            "critic_norm_expert": self._norms[0],
            "critic_norm_learner": self._norms[1],
            "length_p10": float(p10),
            "length_p50": float(p50),
            "length_p90": float(p90),
            "time_monitor_s": time.perf_counter() - t0,
        }

    def state_dict(self) -> dict:
        """Critic, optimiser and warm starts (None entries for the fixed cost).

        Returns
        -------
        dict
            Keys ``cost``, ``critic``, ``optimizer`` and ``warm`` (per kind of solve,
            ``"learned"``, ``"fixed"`` and ``"monitor"``, expert index to a float64
            tensor of row potentials), so a resumed run solves exactly as an
            uninterrupted one.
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

    def load_state_dict(self, state: dict, path=None) -> None:
        """Restore a :meth:`state_dict` (one without ``warm`` starts cold)."""
        if state.get("cost") != self.cost:
            raise ValueError(f"state is for cost {state.get('cost')!r}, model has {self.cost!r}")
        if self.critic is not None:
            try:
                self.critic.load_state_dict(state["critic"])
                self.optimizer.load_state_dict(state["optimizer"])
            except (RuntimeError, KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"critic state does not fit this run: {exc}") from exc
        warm = state.get("warm") or {}
        self._warm = {
            key: {int(k): f.double().numpy().copy() for k, f in warm.get(key, {}).items()}
            for key in WARM_KINDS
        }


class MonitoredReward(BatchRewardModel):
    """Another reward model plus the paper's training-time metric of each batch.

    After the inner model's update, every learner episode of the batch is solved against
    its expert trajectory under the fixed cosine cost (the pairing and warm starts of
    :class:`SinkhornReward`), so that baselines log the same ``sinkhorn_fixed`` curve as
    SIL (the paper's Figures 1 and 2). The rewards are the inner model's.

    Parameters
    ----------
    model : RewardModel
    expert : list of numpy.ndarray
        The subsampled expert trajectories.
    normalizer : RunningNormalizer
    seed : int
        Seeds the pairing (as SIL's).
    reg : float, default 0.01
    """

    def __init__(self, model, expert, normalizer, *, seed: int, reg: float = 0.01):
        self.model = model
        self.monitor = SinkhornReward(expert, normalizer, cost="fixed", seed=seed, reg=reg)
        self.columns = (*model.columns, "sinkhorn_fixed", "time_monitor_s")

    def update(self, batch: EpisodeBatch, *, iteration: int) -> dict:
        """The inner model's update, then the fixed-cost distance of the batch.

        Returns
        -------
        dict
            The inner statistics plus ``sinkhorn_fixed`` (mean over the batch's pairs)
            and ``time_monitor_s``.
        """
        stats = self.model.update(batch, iteration=iteration)
        self._keep(batch, self.model.rewards(batch))
        t0 = time.perf_counter()
        mon = self.monitor
        learner = learner_samples(batch, mon.normalizer)
        pairing = iteration_pairing(len(batch), len(mon.expert), seed=mon.seed, iteration=iteration)
        fixed = float(mon.distances(learner, batch.slices, pairing, learned=False).mean())
        return {**stats, "sinkhorn_fixed": fixed, "time_monitor_s": time.perf_counter() - t0}

    def state_dict(self) -> dict:
        """The inner model's state and the monitor's.

        Returns
        -------
        dict
            Keys ``model`` (the inner state) and ``monitor`` (its warm starts).
        """
        return {"model": self.model.state_dict(), "monitor": self.monitor.state_dict()}

    def load_state_dict(self, state: dict, path=None) -> None:
        """Restore both entries (``path`` names the checkpoint in errors)."""
        from ..checkpoint import require_keys

        path = path or "checkpoint"
        require_keys(state, ("model", "monitor"), path, "reward_model")
        self.model.load_state_dict(state["model"], path)
        self.monitor.load_state_dict(state["monitor"], path)
