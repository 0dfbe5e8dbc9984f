r"""Adversarial reward models: GAIL's discriminator and AIRL's.

Both train a discriminator between the learner's batch and the expert's pairs, one pass
over the batch per iteration in minibatches (Adam), and then give the batch its rewards
from the discriminator *after* that pass. Inputs are ``[normalised state, action]`` rows
normalised with the expert's frozen statistics, as for every method.

**GAIL** (Ho and Ermon 2016). ``D(s, a) = sigmoid(z(s, a))`` is the probability that a
pair is the *learner's* (the reference code's labels: learner 1, expert 0); the loss is
the binary cross-entropy of those labels and the reward is
:math:`-\log D(s, a) = \mathrm{softplus}(-z)`, positive and large where the pair looks
like the expert's. The reference code's "AIRL" is this discriminator with the reward
:math:`\log D_E - \log(1 - D_E) = -z` (``D_E = 1 - D``, the expert probability),
clipped to ``+-10``, plus a constant survival bonus of 11 (``form="logit_bonus"``).

**AIRL** (Fu et al. 2018). :math:`f(s, a, s') = g(s, a) + \gamma h(s') - h(s)` with MLPs
``g`` and ``h``; :math:`h(s') = 0` after a termination (not after a truncation, whose
next state is real). The discriminator is
:math:`D = e^{f} / (e^{f} + \pi(a \mid s))`, whose logit is :math:`f - \log\pi(a \mid s)`
under the current policy; the loss is the cross-entropy with the expert labelled 1, and
the reward is :math:`\log D - \log(1 - D) = f - \log\pi(a \mid s)`.

**Absorbing states** (``absorbing=True``, after Kostrikov et al. 2019, DAC). A terminated
episode does not stop: its last transition leads to an absorbing state ``s_a`` that
repeats forever. The discriminator sees ``s_a`` as a state of its own (an indicator
feature, states and actions zeroed), learns its reward from one ``s_a -> s_a``
transition per terminated episode (of the learner, and of the expert if it terminated),
and the last step of a terminated learner episode is rewarded
:math:`f(s, a, s_a) - \log\pi(a \mid s) + \frac{\gamma}{1 - \gamma} f(s_a, \cdot, s_a)`
(the discounted value of staying absorbed; no policy acts there, so no ``log pi``).
Without it, AIRL's reward is negative wherever the learner is told apart from the
expert, so ending an episode early is worth more than surviving, and a learner can
settle on falling at once (measured on Hopper-v5).
"""

from __future__ import annotations

import abc

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from ..occupancy import expert_steps_of, learner_samples
from ..rollout import EpisodeBatch
from .base import BatchRewardModel

__all__ = ["AIRLReward", "GAILReward", "expert_transitions", "tanh_mlp"]


def tanh_mlp(in_dim: int, hidden_sizes, out_dim: int = 1) -> nn.Sequential:
    """A tanh MLP ``in_dim -> hidden... -> out_dim`` with a linear output.

    Returns
    -------
    torch.nn.Sequential
    """
    layers, d = [], in_dim
    for h in hidden_sizes:
        layers += [nn.Linear(d, h), nn.Tanh()]
        d = h
    layers.append(nn.Linear(d, out_dim))
    return nn.Sequential(*layers)


def _with_absorbing(rows, nxt, done) -> dict:
    """Transitions with absorbing-state flags: a termination leads into ``s_a``, and one
    ``s_a -> s_a`` transition is appended per termination (states and actions zeroed)."""
    k = int(done.sum())
    zeros = np.zeros
    return {
        "rows": np.concatenate([rows, zeros((k, rows.shape[1]), np.float32)]),
        "next_obs": np.concatenate([nxt, zeros((k, nxt.shape[1]), np.float32)]),
        "done": zeros(len(rows) + k, np.float32),
        "absorbing": np.concatenate([zeros(len(rows), np.float32), np.ones(k, np.float32)]),
        "next_absorbing": np.concatenate([done, np.ones(k, np.float32)]).astype(np.float32),
    }


def _transitions(rows, nxt, done, absorbing: bool) -> dict:
    if absorbing:
        return _with_absorbing(rows, nxt, done)
    zeros = np.zeros(len(rows), np.float32)
    return {"rows": rows, "next_obs": nxt, "done": done, "absorbing": zeros,
            "next_absorbing": zeros}  # fmt: skip


def expert_transitions(demos, expert, normalizer, *, absorbing: bool = False) -> dict:
    """The expert's transitions at the steps of a run's expert data, as training data.

    Parameters
    ----------
    demos : Demonstrations
    expert : ExpertSet
        The run's expert data (:func:`~occmatch_train.occupancy.training_expert_set`):
        one transition per point, the samples SIL's points and BC's pairs hold.
    normalizer : RunningNormalizer
        The expert's frozen normaliser.
    absorbing : bool, default False
        Lead terminations into an absorbing state (see the module docstring).

    Returns
    -------
    dict
        ``rows`` (float32 ``(N, obs_dim + act_dim)``: normalised state, action, with
        ``N == expert.spec["points"]``), ``next_obs`` (float32 ``(N, obs_dim)``:
        normalised next state), ``done`` (float32 ``(N,)``: 1 on a terminal transition,
        always 0 with ``absorbing``), ``absorbing`` and ``next_absorbing`` (float32
        ``(N,)``: whether the state, the next state, is the absorbing state; all 0
        without ``absorbing``); with ``absorbing``, one ``s_a -> s_a`` transition is
        appended per kept terminal transition.
    """
    rows, nxt, done = [], [], []
    for i, keep in zip(expert.spec["indices"], expert_steps_of(expert, demos), strict=True):
        ep = demos.episode(int(i))
        obs = normalizer.normalize(ep.observations).astype(np.float32)
        rows.append(np.concatenate([obs[:-1], ep.actions.astype(np.float32)], axis=1)[keep])
        nxt.append(obs[1:][keep])
        done.append(ep.terminations.astype(np.float32)[keep])
    return _transitions(np.concatenate(rows), np.concatenate(nxt), np.concatenate(done), absorbing)


def _learner_transitions(batch: EpisodeBatch, normalizer, absorbing: bool = False) -> dict:
    rows = learner_samples(batch, normalizer)
    nxt = np.concatenate(
        [normalizer.normalize(np.concatenate([e.obs[1:], e.final_obs[None]])) for e in batch]
    ).astype(np.float32)
    term, _ = batch.step_flags()
    return _transitions(rows, nxt, term.astype(np.float32), absorbing)


class _Discriminator(BatchRewardModel, abc.ABC):
    """One pass of minibatch Adam over the learner batch against expert minibatches."""

    columns = ("disc_loss", "disc_acc_learner", "disc_acc_expert", "time_disc_s")

    def __init__(self, expert: dict, normalizer, *, lr, batch_size, seed):
        self.expert = {k: torch.as_tensor(v) for k, v in expert.items()}
        self.normalizer = normalizer
        self.batch_size = int(batch_size)
        self.generator = torch.Generator().manual_seed(int(seed) + 17)
        self.optimizer = torch.optim.Adam(self.parameters(), lr=lr, betas=(0.0, 0.999))

    #: +1 where the discriminator's logit is positive on expert pairs (AIRL), -1 where
    #: it is positive on learner pairs (GAIL's D is the probability of "learner").
    expert_sign: float = 1.0
    #: The attributes holding the discriminator's networks, in the order of its state.
    networks: tuple[str, ...] = ()

    @abc.abstractmethod
    def parameters(self):
        """The discriminator's trainable parameters."""

    @abc.abstractmethod
    def _logits(self, data: dict) -> torch.Tensor:
        """The discriminator's logit of each pair of ``data``, shape (n,)."""

    @abc.abstractmethod
    def _reward(self, learner: dict) -> torch.Tensor:
        """The reward of each real learner transition, shape (n_steps,)."""

    def _train(self, learner: dict) -> dict:
        """One pass over ``learner`` in minibatches, each against as many expert pairs."""
        import time

        t0 = time.perf_counter()
        n, m = len(learner["rows"]), len(self.expert["rows"])
        order = torch.randperm(n, generator=self.generator)
        sign = self.expert_sign
        losses, acc_l, acc_e = [], [], []
        for start in range(0, n, self.batch_size):
            idx = order[start : start + self.batch_size]
            eidx = torch.randint(0, m, (len(idx),), generator=self.generator)
            zl = self._logits({k: v[idx] for k, v in learner.items()})
            ze = self._logits({k: v[eidx] for k, v in self.expert.items()})
            # labels: expert 1 and learner 0 (AIRL), or learner 1 and expert 0 (GAIL)
            loss = F.softplus(-sign * ze).mean() + F.softplus(sign * zl).mean()
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
            losses.append(float(loss.detach()))
            acc_l.append(float(((sign * zl) < 0).float().mean()))
            acc_e.append(float(((sign * ze) > 0).float().mean()))
        return {
            "disc_loss": float(np.mean(losses)),
            "disc_acc_learner": float(np.mean(acc_l)),
            "disc_acc_expert": float(np.mean(acc_e)),
            "time_disc_s": time.perf_counter() - t0,
        }

    def update(self, batch: EpisodeBatch, *, iteration: int) -> dict:
        """One discriminator pass on ``batch``, then the batch's rewards from the result.

        Returns
        -------
        dict
            ``disc_loss`` (mean minibatch loss), ``disc_acc_learner`` and
            ``disc_acc_expert`` (shares classified correctly, during the pass) and
            ``time_disc_s``.
        """
        learner = {k: torch.as_tensor(v) for k, v in self._learner_data(batch).items()}
        stats = self._train(learner)
        with torch.no_grad():
            self._keep(batch, self._reward(learner).double().numpy())
        return stats

    def state_dict(self) -> dict:
        """The networks' (:attr:`networks`), optimiser's and generator's state.

        Returns
        -------
        dict
            One entry per network, by its name, then ``optimizer`` and ``generator``.
        """
        return {
            **{name: getattr(self, name).state_dict() for name in self.networks},
            "optimizer": self.optimizer.state_dict(),
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, state: dict, path=None) -> None:
        """Restore :meth:`state_dict` (errors name ``path``)."""
        from ..checkpoint import load_state_dict_checked, require_keys, restore_rng

        path = path or "checkpoint"
        require_keys(state, (*self.networks, "optimizer", "generator"), path, "reward_model")
        for name in self.networks:
            net = getattr(self, name)
            load_state_dict_checked(net, state[name], f"reward_model.{name}", path)
        load_state_dict_checked(self.optimizer, state["optimizer"], "reward_model.optimizer", path)
        restore_rng(self.generator, state["generator"], path, "reward_model.generator")

    def _learner_data(self, batch: EpisodeBatch) -> dict:
        return {"rows": learner_samples(batch, self.normalizer)}


class GAILReward(_Discriminator):
    """GAIL's discriminator reward (see the module docstring).

    Parameters
    ----------
    expert : dict
        :func:`expert_transitions` (only ``rows`` is used).
    normalizer : RunningNormalizer
        The expert's frozen normaliser.
    hidden_sizes : sequence of int, default (128, 128)
    lr : float, default 3e-4
        Adam, betas (0, 0.999).
    batch_size : int, default 1024
    seed : int, default 0
        Seeds the minibatch order and the expert draws.
    form : {"gail", "logit_bonus"}
        ``-log D`` or the reference code's ``clip(-z, -10, 10) + 11``.
    """

    expert_sign = -1.0  # D is the probability of "learner"
    networks = ("net",)

    def __init__(
        self,
        expert: dict,
        normalizer,
        *,
        hidden_sizes=(128, 128),
        lr: float = 3e-4,
        batch_size: int = 1024,
        seed: int = 0,
        form: str = "gail",
    ):
        if form not in ("gail", "logit_bonus"):
            raise ValueError(f"form must be 'gail' or 'logit_bonus', got {form!r}")
        self.form = form
        self.net = tanh_mlp(expert["rows"].shape[1], hidden_sizes)
        super().__init__(
            {"rows": expert["rows"]}, normalizer, lr=lr, batch_size=batch_size, seed=seed
        )

    def parameters(self):
        """The discriminator's parameters."""
        return self.net.parameters()

    def _logits(self, data: dict) -> torch.Tensor:
        return self.net(data["rows"]).squeeze(-1)

    def _reward(self, learner: dict) -> torch.Tensor:
        z = self._logits(learner)
        if self.form == "gail":
            return F.softplus(-z)  # -log sigmoid(z) = -log D
        return (-z).clamp(-10.0, 10.0) + 11.0


class AIRLReward(_Discriminator):
    """AIRL's reward ``f(s, a, s') - log pi(a|s)`` (see the module docstring).

    Parameters
    ----------
    expert : dict
        :func:`expert_transitions`.
    normalizer : RunningNormalizer
        The expert's frozen normaliser.
    policy : GaussianPolicy
        The learner's current policy (its log-probabilities enter the discriminator).
    gamma : float
        The discount of the shaping term (the TRPO discount).
    hidden_sizes : sequence of int, default (128, 128)
        Of both ``g`` and ``h``.
    lr, batch_size, seed
        As for :class:`GAILReward`.
    absorbing : bool, default False
        Lead terminations into a learned absorbing state (see the module docstring);
        ``expert`` must then come from ``expert_transitions(..., absorbing=True)``.
    """

    networks = ("g", "h")

    def __init__(
        self,
        expert: dict,
        normalizer,
        policy,
        *,
        gamma: float,
        hidden_sizes=(128, 128),
        lr: float = 3e-4,
        batch_size: int = 1024,
        seed: int = 0,
        absorbing: bool = False,
    ):
        obs_dim = expert["next_obs"].shape[1]
        self.policy, self.gamma, self.obs_dim = policy, float(gamma), obs_dim
        self.absorbing = bool(absorbing)
        self.g = tanh_mlp(expert["rows"].shape[1] + 1, hidden_sizes)
        self.h = tanh_mlp(obs_dim + 1, hidden_sizes)
        super().__init__(expert, normalizer, lr=lr, batch_size=batch_size, seed=seed)

    def parameters(self):
        """The parameters of ``g`` and ``h``."""
        return [*self.g.parameters(), *self.h.parameters()]

    def _learner_data(self, batch: EpisodeBatch) -> dict:
        return _learner_transitions(batch, self.normalizer, self.absorbing)

    @staticmethod
    def _flagged(x: torch.Tensor, flag: torch.Tensor) -> torch.Tensor:
        return torch.cat([x * (1.0 - flag)[:, None], flag[:, None]], dim=1)

    def f(self, data: dict) -> torch.Tensor:
        """``g(s, a) + gamma (1 - done) h(s') - h(s)`` for transitions ``data``.

        Parameters
        ----------
        data : dict of torch.Tensor
            ``rows`` (n, obs_dim + act_dim), ``next_obs`` (n, obs_dim), ``done``,
            ``absorbing`` and ``next_absorbing`` (n,) as :func:`expert_transitions`
            gives them; ``g`` and ``h`` see an absorbing state as its indicator alone.

        Returns
        -------
        torch.Tensor, shape (n,)
        """
        here, there = data["absorbing"], data["next_absorbing"]
        s = data["rows"][:, : self.obs_dim]
        g = self.g(self._flagged(data["rows"], here)).squeeze(-1)
        h_next = self.h(self._flagged(data["next_obs"], there)).squeeze(-1)
        h_next = h_next * (1.0 - data["done"])
        return g + self.gamma * h_next - self.h(self._flagged(s, here)).squeeze(-1)

    def log_pi(self, data: dict) -> torch.Tensor:
        """``log pi(a|s)`` under the current policy, without gradient (0 in ``s_a``).

        Returns
        -------
        torch.Tensor, shape (n,)
        """
        s, a = data["rows"][:, : self.obs_dim], data["rows"][:, self.obs_dim :]
        with torch.no_grad():
            return self.policy.log_prob(s, a) * (1.0 - data["absorbing"])

    def _logits(self, data: dict) -> torch.Tensor:
        return self.f(data) - self.log_pi(data)

    def _reward(self, learner: dict) -> torch.Tensor:
        """One reward per real learner transition (absorbing ones folded into the last)."""
        logits = self._logits(learner)
        real = learner["absorbing"] == 0
        reward = logits[real]
        if self.absorbing and (~real).any():
            # each termination leads into s_a, worth gamma / (1 - gamma) f(s_a, s_a)
            stay = logits[~real]
            ends = torch.nonzero(learner["next_absorbing"][real] == 1).squeeze(-1)
            reward = reward.clone()
            reward[ends] += self.gamma / (1.0 - self.gamma) * stay
        return reward
