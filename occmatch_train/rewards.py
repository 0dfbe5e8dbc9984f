"""The reward-model interface shared by experts and imitation learners.

A reward model turns a whole :class:`~occmatch_train.rollout.EpisodeBatch` into one
reward per sample. The interface is batch-level because SIL's reward of a sample depends
on its whole episode (through the transport plan against an expert trajectory):

- ``update(expert, batch) -> dict``: learn from expert data and the learner's batch
  (a critic or discriminator step); returns scalar diagnostics;
- ``rewards(batch) -> numpy.ndarray`` of shape ``(batch.n_steps,)``: per-sample rewards,
  aligned with the batch's flat arrays (``batch.slices[i]`` selects episode ``i``).

The training loop then calls
``trpo_update(policy, value_fn, batch, reward_model.rewards(batch), config)``.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from .rollout import EpisodeBatch

__all__ = ["EnvironmentReward", "RewardModel", "check_rewards"]


@runtime_checkable
class RewardModel(Protocol):
    """Protocol of a batch-level reward model (see the module docstring)."""

    def update(self, expert: Any, batch: EpisodeBatch) -> dict:
        """Learn from expert data and a learner batch.

        Returns
        -------
        dict
            Scalar diagnostics (losses, accuracies) for logging.
        """
        ...

    def rewards(self, batch: EpisodeBatch) -> np.ndarray:
        """Per-sample rewards for ``batch``.

        Returns
        -------
        numpy.ndarray, shape (batch.n_steps,)
            Aligned with the batch's flat arrays.
        """
        ...


class EnvironmentReward:
    """The environment's own reward (used to train experts); ``update`` learns nothing."""

    def update(self, expert: Any, batch: EpisodeBatch) -> dict:
        """Nothing to learn.

        Returns
        -------
        dict
            Empty.
        """
        return {}

    def rewards(self, batch: EpisodeBatch) -> np.ndarray:
        """The recorded environment rewards.

        Returns
        -------
        numpy.ndarray, shape (batch.n_steps,), float64
        """
        return batch.rewards


def check_rewards(batch: EpisodeBatch, rewards: np.ndarray) -> np.ndarray:
    """Validate a reward model's output against its batch.

    Returns
    -------
    numpy.ndarray, shape (batch.n_steps,), float64

    Raises
    ------
    ValueError
        If the shape is not ``(batch.n_steps,)`` or a value is not finite.
    """
    out = np.asarray(rewards, dtype=np.float64)
    if out.shape != (batch.n_steps,):
        raise ValueError(f"rewards must have shape ({batch.n_steps},), got {out.shape}")
    if not np.all(np.isfinite(out)):
        raise ValueError("rewards contain non-finite values")
    return out
