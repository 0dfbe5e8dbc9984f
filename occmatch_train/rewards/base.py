"""The reward-model interface, the environment reward and reward scaling."""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np

from ..rollout import EpisodeBatch

__all__ = [
    "BatchRewardModel",
    "EnvironmentReward",
    "RewardModel",
    "RewardScaler",
    "ScaledReward",
    "check_rewards",
]


@runtime_checkable
class RewardModel(Protocol):
    """Protocol of a batch-level reward model (see the module docstring).

    Attributes
    ----------
    columns : tuple of str
        The progress columns that :meth:`update`'s statistics fill.
    """

    columns: tuple[str, ...]

    def update(self, batch: EpisodeBatch, *, iteration: int) -> dict:
        """Learn from the learner's batch of training iteration ``iteration``.

        Returns
        -------
        dict
            Scalar statistics, one per name in ``columns``.
        """
        ...

    def rewards(self, batch: EpisodeBatch) -> np.ndarray:
        """Per-sample rewards for ``batch``.

        Returns
        -------
        numpy.ndarray, shape (batch.n_steps,)
            Aligned with the batch's flat arrays (``batch.slices[i]`` is episode ``i``).
        """
        ...

    def state_dict(self) -> dict:
        """Checkpoint entries (top-level keys of the run's checkpoint payload)."""
        ...

    def load_state_dict(self, state: dict, path=None) -> None:
        """Restore from a checkpoint payload holding :meth:`state_dict`'s entries.

        ``path`` (the checkpoint file) is named in error messages.
        """
        ...


class BatchRewardModel:
    """Base of the learned reward models: :meth:`rewards` returns what :meth:`update` kept.

    A subclass's ``update(batch, iteration=)`` computes the batch's rewards and calls
    :meth:`_keep`; ``rewards(batch)`` then returns them, and refuses any other batch.
    """

    _kept: tuple[int, np.ndarray] | None = None

    def _keep(self, batch: EpisodeBatch, rewards: np.ndarray) -> None:
        self._kept = (id(batch), check_rewards(batch, rewards))

    def rewards(self, batch: EpisodeBatch) -> np.ndarray:
        """The rewards the last :meth:`update` computed, which must have been on ``batch``.

        Returns
        -------
        numpy.ndarray, shape (batch.n_steps,), float64
        """
        if self._kept is None or self._kept[0] != id(batch):
            raise ValueError("rewards(batch) needs update(batch) on the same batch first")
        return self._kept[1]


class EnvironmentReward:
    """The environment's own reward (used to train experts); ``update`` learns nothing."""

    columns: tuple[str, ...] = ()

    def update(self, batch: EpisodeBatch, *, iteration: int) -> dict:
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
        return check_rewards(batch, batch.rewards)

    def state_dict(self) -> dict:
        """No state.

        Returns
        -------
        dict
            Empty.
        """
        return {}

    def load_state_dict(self, state: dict, path=None) -> None:
        """Nothing to restore."""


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
        return {k: getattr(self, k) for k in ("count", "mean", "var", "clip", "eps")}

    def load_state_dict(self, state: dict, path=None) -> None:
        """Restore statistics written by :meth:`state_dict`."""
        missing = {"count", "mean", "var", "clip", "eps"} - set(state)
        if missing:
            raise ValueError(f"reward scaler state is missing keys {sorted(missing)}")
        for k in ("count", "mean", "var", "clip", "eps"):
            setattr(self, k, float(state[k]))


class ScaledReward(BatchRewardModel):
    """A reward model whose rewards are scaled by a :class:`RewardScaler`.

    ``update`` runs the inner model's update, then scales its rewards for that batch
    (merging them into the running statistics once); ``rewards`` returns the scaled
    rewards. Checkpoint entries: ``reward_model`` (the inner model's state) and
    ``reward_scaler``.

    Parameters
    ----------
    model : RewardModel
    clip : float, default 10.0
    factor : float, optional
        Multiply the rewards by this constant instead, unclipped (for rewards of a known
        range); the running statistics are still merged and logged.
    diagnostics : bool, default False
        Also log ``reward_raw_std``, ``reward_scaled_mean`` and ``reward_clip_fraction``
        (the share of rewards at the clip; 0 with a fixed ``factor``).
    """

    def __init__(
        self, model, clip: float = 10.0, *, factor: float | None = None, diagnostics: bool = False
    ):
        if factor is not None and not (isinstance(factor, int | float) and 0 < factor < math.inf):
            raise ValueError(f"factor must be a positive finite number or None, got {factor!r}")
        self.model = model
        self.scaler = RewardScaler(clip=clip)
        self.factor = None if factor is None else float(factor)
        self.diagnostics = diagnostics
        self.columns = (*model.columns, "reward_raw_mean", "reward_std")
        if diagnostics:
            self.columns += ("reward_raw_std", "reward_scaled_mean", "reward_clip_fraction")

    def update(self, batch: EpisodeBatch, *, iteration: int) -> dict:
        """Update the inner model, then scale its rewards for ``batch``.

        Returns
        -------
        dict
            The inner model's statistics plus ``reward_raw_mean`` (mean unscaled reward)
            and ``reward_std`` (the running std after merging this batch, the scale unless
            a fixed ``factor`` is set), and with
            ``diagnostics`` the three columns above.
        """
        stats = self.model.update(batch, iteration=iteration)
        raw = self.model.rewards(batch)
        if self.factor is None:
            scaled = self.scaler(raw)
        else:
            self.scaler.update(raw)
            scaled = np.asarray(raw, dtype=np.float64) * self.factor
        self._keep(batch, scaled)
        stats = {**stats, "reward_raw_mean": float(raw.mean()), "reward_std": self.scaler.std}
        if self.diagnostics:
            stats["reward_raw_std"] = float(raw.std())
            stats["reward_scaled_mean"] = float(scaled.mean())
            at_clip = (
                0.0 if self.factor is not None else np.mean(np.abs(scaled) >= self.scaler.clip)
            )
            stats["reward_clip_fraction"] = float(at_clip)
        return stats

    def state_dict(self) -> dict:
        """The inner model's state and the scaler's (see the class docstring).

        Returns
        -------
        dict
            Keys ``reward_model`` and ``reward_scaler``.
        """
        return {"reward_model": self.model.state_dict(), "reward_scaler": self.scaler.state_dict()}

    def load_state_dict(self, state: dict, path=None) -> None:
        """Restore both entries from a checkpoint payload (``path`` names it in errors)."""
        from ..checkpoint import load_state_dict_checked, require_keys

        path = path or "checkpoint"
        require_keys(state, ("reward_model", "reward_scaler"), path)
        load_state_dict_checked(self.model, state["reward_model"], "reward_model", path)
        load_state_dict_checked(self.scaler, state["reward_scaler"], "reward_scaler", path)
