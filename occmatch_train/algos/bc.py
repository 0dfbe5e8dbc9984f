"""Behavioural cloning: Gaussian maximum likelihood on the expert's state-action pairs.

The policy is the same Gaussian MLP that TRPO trains (mean network and a
state-independent log-std), fed states normalised with the expert's frozen statistics
as every method is. One epoch is one pass of minibatch Adam over the training pairs
minimising the mean negative log-likelihood ``-log pi(a|s)``; after each epoch the
held-out pairs (a seeded random share ``val_fraction``) are scored, and training stops
after ``patience`` epochs without a lower held-out loss; the policy with the lowest
held-out loss is the one exported. ``--preset reference`` is the SIL reference code's
BC (Adam 1e-4, batch 1024, 100 epochs, no held-out split), which is under-trained; it
is offered for comparison with the paper's tables. Both train on the pairs of the run's
expert data, the same samples as every other method (every 20th step by default:
``subsample_every``).

Run directory: ``config.json``, ``expert_set.npz`` (the expert data trained on),
``progress.csv``/``progress.jsonl`` (one row per epoch: ``train_nll``,
``val_nll``, ``best_val_nll``, ``stale_epochs``), ``checkpoint.pt``, ``policy.pt`` (the
best policy as an expert file) and ``evaluation.json``.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import torch

from ..config import BCConfig
from ..demos import load_demonstrations
from ..occupancy import expert_steps_of, save_expert_set, training_expert_set
from ..policies import GaussianPolicy
from ..run import OFFLINE_COLUMNS, Run, columns_of
from ..threads import limit_threads
from .results import final_evaluation, print_result

__all__ = ["COLUMNS", "BCTrainer", "bc_pairs", "main", "train_bc"]

CHECKPOINT_FORMAT = "occmatch_train.bc-checkpoint/1"
MODEL_COLUMNS = ("train_nll", "val_nll", "best_val_nll", "stale_epochs")
#: The progress columns of a BC run (one row per epoch).
COLUMNS = columns_of(MODEL_COLUMNS, OFFLINE_COLUMNS)


def bc_pairs(demos, expert, *, val_fraction: float = 0.2, seed: int = 0):
    """The expert's (normalised state, action) pairs, split into training and held out.

    Parameters
    ----------
    demos : Demonstrations
    expert : ExpertSet
        The run's expert data (:func:`~occmatch_train.occupancy.training_expert_set`):
        the pairs are the state-action pairs of exactly its steps, the samples every
        method trains on.
    val_fraction : float, default 0.2
        Share of the pairs held out for early stopping (a seeded random permutation); 0
        holds none out.
    seed : int, default 0

    Returns
    -------
    train, val : tuple of (torch.Tensor, torch.Tensor)
        ``(states, actions)``: float32 ``(N, obs_dim)`` and ``(N, act_dim)``; ``val`` has
        ``round(val_fraction * total)`` pairs (at least 1 when ``val_fraction > 0``), and
        ``len(train) + len(val) == expert.spec["points"]``.
    """
    indices = expert.spec["indices"]
    steps = expert_steps_of(expert, demos)
    s = np.concatenate(
        [demos.normalized_observations(i)[k] for i, k in zip(indices, steps, strict=True)]
    )
    a = np.concatenate([demos.episode(i).actions[k] for i, k in zip(indices, steps, strict=True)])
    a = a.astype(np.float32)
    order = np.random.default_rng([int(seed), 31]).permutation(len(s))
    k = max(1, round(val_fraction * len(s))) if val_fraction > 0 else 0
    if k >= len(s):
        raise ValueError(f"val_fraction={val_fraction} leaves no training pairs of {len(s)}")
    val, train = order[:k], order[k:]

    def pick(idx):
        return torch.from_numpy(s[idx]), torch.from_numpy(a[idx])

    return pick(train), pick(val)


class BCTrainer:
    """Minibatch Adam on ``-log pi(a|s)`` with held-out early stopping.

    Parameters
    ----------
    policy : GaussianPolicy
        Trained in place.
    lr : float
    batch_size : int
    seed : int
        Seeds the minibatch order.

    Attributes
    ----------
    best_state : dict
        The policy state with the lowest held-out loss so far (the current one without a
        held-out set).
    best_val : float
    stale : int
        Epochs since the held-out loss last fell.
    """

    def __init__(self, policy: GaussianPolicy, *, lr: float, batch_size: int, seed: int):
        self.policy = policy
        self.batch_size = int(batch_size)
        self.optimizer = torch.optim.Adam(policy.parameters(), lr=lr)
        self.generator = torch.Generator().manual_seed(int(seed) + 29)
        self.best_state = copy.deepcopy(policy.state_dict())
        self.best_val, self.stale = math.inf, 0

    def nll(self, states: torch.Tensor, actions: torch.Tensor) -> float:
        """Mean negative log-likelihood of the pairs under the current policy.

        Returns
        -------
        float
        """
        with torch.no_grad():
            return float(-self.policy.log_prob(states, actions).mean()) if len(states) else math.nan

    def epoch(self, train, val) -> dict:
        """One pass over ``train``, then the held-out score and the early-stopping state.

        Returns
        -------
        dict
            ``train_nll`` (mean minibatch loss), ``val_nll`` (nan without a held-out set),
            ``best_val_nll``, ``stale_epochs``.
        """
        states, actions = train
        order = torch.randperm(len(states), generator=self.generator)
        losses = []
        for start in range(0, len(states), self.batch_size):
            idx = order[start : start + self.batch_size]
            loss = -self.policy.log_prob(states[idx], actions[idx]).mean()
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
            losses.append(float(loss.detach()) * len(idx))
        val_nll = self.nll(*val)
        if not len(val[0]) or val_nll < self.best_val:
            self.best_state = copy.deepcopy(self.policy.state_dict())
            self.best_val, self.stale = (val_nll if len(val[0]) else math.inf), 0
        else:
            self.stale += 1
        return {
            "train_nll": sum(losses) / len(states),
            "val_nll": val_nll,
            "best_val_nll": self.best_val if math.isfinite(self.best_val) else math.nan,
            "stale_epochs": self.stale,
        }

    def state_dict(self) -> dict:
        """Checkpoint entries: ``policy`` (the best), ``current_policy``, ``bc``.

        Returns
        -------
        dict
        """
        return {
            "policy": self.best_state,
            "current_policy": self.policy.state_dict(),
            "bc": {
                "optimizer": self.optimizer.state_dict(),
                "generator": self.generator.get_state(),
                "best_val": self.best_val,
                "stale": self.stale,
            },
        }

    def load_state_dict(self, state: dict, path=None) -> None:
        """Restore :meth:`state_dict`'s entries from a checkpoint payload."""
        from ..checkpoint import load_state_dict_checked, require_keys, restore_rng

        path = path or "checkpoint"
        require_keys(state, ("policy", "current_policy", "bc"), path)
        load_state_dict_checked(self.policy, state["current_policy"], "current_policy", path)
        self.best_state = copy.deepcopy(state["policy"])
        bc = state["bc"]
        require_keys(bc, ("optimizer", "generator", "best_val", "stale"), path, "bc")
        load_state_dict_checked(self.optimizer, bc["optimizer"], "bc.optimizer", path)
        restore_rng(self.generator, bc["generator"], path, "bc.generator")
        self.best_val, self.stale = float(bc["best_val"]), int(bc["stale"])


def train_bc(cfg: BCConfig) -> dict:
    """Train (or resume) behavioural cloning; see the module docstring.

    Returns
    -------
    dict
        :meth:`Run.close`'s dict (``iteration`` is the last epoch) plus ``best_val_nll``,
        ``evaluation`` and ``summary`` (None unless ``final_eval_episodes``).
    """
    limit_threads(cfg.threads)
    # the inputs first: a missing or bad demonstrations file leaves no run directory behind
    demos_file = cfg.demos_path()
    demos = load_demonstrations(demos_file, env_id=cfg.env_id)
    expert = training_expert_set(demos, demos_file, cfg)
    run = Run.open(cfg, CHECKPOINT_FORMAT, columns=MODEL_COLUMNS, core=OFFLINE_COLUMNS)
    save_expert_set(run.dir, expert)
    train, val = bc_pairs(demos, expert, val_fraction=cfg.val_fraction, seed=cfg.seed)
    torch.manual_seed(cfg.seed)
    obs_dim, act_dim = demos.obs_mean.shape[0], demos.episode(0).actions.shape[1]
    policy = GaussianPolicy(obs_dim, act_dim, cfg.hidden_sizes)
    trainer = BCTrainer(policy, lr=cfg.lr, batch_size=cfg.batch_size, seed=cfg.seed)
    normalizer = demos.normalizer()
    run.restore(trainer)
    for it in run.iterations():
        if cfg.patience and trainer.stale >= cfg.patience:
            break
        with it.phase("update"):
            stats = trainer.epoch(train, val)
        run.log_values(it, stats)
        run.checkpoint(it, trainer, normalizer=normalizer)
    result = run.close(export_policy=True)
    result["best_val_nll"] = trainer.best_val
    result["evaluation"] = result["summary"] = None
    if cfg.final_eval_episodes and run.rows and not run.finished:
        result["evaluation"], result["summary"] = final_evaluation(cfg, run.dir)
    return result


def main(cfg: BCConfig) -> int:
    """The ``bc`` command: train, then print the result as JSON and the summary; returns 0."""
    return print_result(cfg, train_bc(cfg))
