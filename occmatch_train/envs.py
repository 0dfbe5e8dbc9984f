"""Environments stepped in one process and a freezable running observation normaliser.

Gymnasium's vector environments reset a finished sub-environment on the *next* call to
``step`` and return a dummy transition for that slot. Whole-episode collection does not
need that machinery: :class:`EnvGroup` is a plain list of environments that the collector
steps and resets itself, so no autoreset slot ever exists and every returned transition
is a real sample.

:func:`make_env` refuses an id Gymnasium does not register, or one without a version
(which Gymnasium would resolve to its latest version with a warning, while the bundled
experts and demonstrations are kept under the versioned id), and says which id was most
likely meant. While it creates an environment, the deprecation notices of Gymnasium and
of MuJoCo's model compiler (HalfCheetah-v5's ``settotalmass``) are not shown: they
concern those libraries' next releases, not the user's command.
"""

from __future__ import annotations

import contextlib
import sys
import warnings
from collections.abc import Callable, Iterator, Sequence

import gymnasium as gym
import mujoco
import numpy as np
import torch
from gymnasium.envs.registration import parse_env_id

from .config import suggest_env_id

__all__ = [
    "MUJOCO_ENVS",
    "EnvGroup",
    "MujocoDeprecationWarning",
    "MujocoWarning",
    "RunningNormalizer",
    "make_env",
    "make_env_group",
]

#: The Gymnasium MuJoCo environments the project trains on.
MUJOCO_ENVS = ("Hopper-v5", "HalfCheetah-v5", "Walker2d-v5", "Ant-v5", "Humanoid-v5")


class MujocoWarning(UserWarning):
    """A warning of MuJoCo's C library, raised while :func:`make_env` creates an environment."""


class MujocoDeprecationWarning(MujocoWarning, DeprecationWarning):
    """A deprecation notice of MuJoCo's C library (such as a deprecated compiler attribute)."""


def _mujoco_warning(message: str) -> None:
    # MuJoCo calls this from C in place of printing the message and appending it to
    # MUJOCO_LOG.TXT in the working directory; no exception may escape into C.
    category = MujocoDeprecationWarning if "deprecated" in message else MujocoWarning
    try:
        warnings.warn_explicit(f"MuJoCo: {message}", category, "mujoco", 0, module="mujoco")
    except Exception:  # a filter turned it into an error: report it as MuJoCo would
        print(f"WARNING: {message}", file=sys.stderr)


@contextlib.contextmanager
def _library_deprecations_hidden() -> Iterator[None]:
    """Hide Gymnasium's and MuJoCo's deprecation warnings inside the block, and only those."""
    previous = mujoco.get_mju_user_warning()
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning, module=r"gymnasium(\.|$)")
        warnings.filterwarnings("ignore", category=MujocoDeprecationWarning, module=r"mujoco$")
        mujoco.set_mju_user_warning(_mujoco_warning)
        try:
            yield
        finally:
            mujoco.set_mju_user_warning(previous)


def _did_you_mean(env_id: str) -> str:
    suggestion = suggest_env_id(env_id, gym.registry)
    return f": did you mean {suggestion!r}?" if suggestion else ""


def make_env(env_id: str, **kwargs) -> gym.Env:
    """Create one Gymnasium environment with its registered time limit.

    Parameters
    ----------
    env_id : str
        A registered Gymnasium id with its version, such as ``"Hopper-v5"``.
    **kwargs
        Passed to :func:`gymnasium.make`.

    Returns
    -------
    gymnasium.Env
        The environment, wrapped by :func:`gymnasium.make` (time limit included).

    Raises
    ------
    TypeError
        When ``env_id`` is not a non-empty string.
    ValueError
        When ``env_id`` has no version (``"HalfCheetah"``), is not registered
        (``"HalfCheeta-v5"``, ``"hopper-v5"``), or cannot be created; the message names
        the closest registered id where there is one (``'HalfCheetah-v5'``).
    """
    if not isinstance(env_id, str) or not env_id:
        raise TypeError(f"env_id must be a non-empty string, got {env_id!r}")
    if ":" not in env_id:  # "module:Id" ids register themselves when gym.make imports them
        try:
            versioned = parse_env_id(env_id)[2] is not None
        except gym.error.Error:  # malformed: reported below as not registered
            versioned = True
        if not versioned:
            raise ValueError(
                f"env_id {env_id!r} names no environment version (ids end in -v<N>)"
                + _did_you_mean(env_id)
            )
        if env_id not in gym.registry:
            raise ValueError(
                f"env_id {env_id!r} is not a registered Gymnasium environment"
                + _did_you_mean(env_id)
            )
    try:
        with _library_deprecations_hidden():
            return gym.make(env_id, **kwargs)
    except gym.error.Error as exc:
        raise ValueError(f"env_id {env_id!r} cannot be created: {exc}") from exc


class EnvGroup:
    """A fixed group of environments stepped one by one in the calling process.

    Parameters
    ----------
    env_fns : sequence of callables
        Each callable takes no argument and returns a fresh :class:`gymnasium.Env`.
        All environments must share one observation and one action space shape.

    Attributes
    ----------
    envs : list of gymnasium.Env
    obs_dim : int
        Length of the flat observation vector.
    act_dim : int
        Length of the action vector.
    action_low, action_high : numpy.ndarray, shape (act_dim,)
        Bounds that actions are clipped to before stepping.
    max_episode_steps : int or None
        The registered time limit of the first environment, if any.
    """

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]]):
        if len(env_fns) == 0:
            raise ValueError("env_fns must contain at least one environment factory")
        self.envs = [fn() for fn in env_fns]
        first = self.envs[0]
        obs_space, act_space = first.observation_space, first.action_space
        if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
            raise TypeError(f"observation space must be a 1-D Box, got {obs_space}")
        if not isinstance(act_space, gym.spaces.Box) or len(act_space.shape) != 1:
            raise TypeError(f"action space must be a 1-D Box, got {act_space}")
        for env in self.envs[1:]:
            if env.observation_space.shape != obs_space.shape:
                raise ValueError("env_fns produce different observation shapes")
            if env.action_space.shape != act_space.shape:
                raise ValueError("env_fns produce different action shapes")
        self.obs_dim = int(obs_space.shape[0])
        self.act_dim = int(act_space.shape[0])
        self.action_low = np.asarray(act_space.low, dtype=np.float64)
        self.action_high = np.asarray(act_space.high, dtype=np.float64)
        spec = getattr(first, "spec", None)
        self.max_episode_steps = None if spec is None else spec.max_episode_steps
        self.env_id = None if spec is None else spec.id

    @property
    def num_envs(self) -> int:
        """Number of environments in the group."""
        return len(self.envs)

    def reset(self, index: int, seed: int | None) -> np.ndarray:
        """Reset environment ``index``.

        Returns
        -------
        numpy.ndarray, shape (obs_dim,), float64
            The first observation of the new episode.
        """
        obs, _ = self.envs[index].reset(seed=seed)
        return np.asarray(obs, dtype=np.float64)

    def step(self, index: int, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool]:
        """Step environment ``index`` with ``action`` clipped to the action bounds.

        Returns
        -------
        obs : numpy.ndarray, shape (obs_dim,), float64
            The next observation.
        reward : float
        terminated : bool
            The MDP reached a terminal state (no bootstrap).
        truncated : bool
            The episode was cut by a time limit (bootstrap from ``obs``).
        """
        clipped = np.clip(action, self.action_low, self.action_high)
        obs, reward, terminated, truncated, _ = self.envs[index].step(clipped)
        return np.asarray(obs, dtype=np.float64), float(reward), bool(terminated), bool(truncated)

    def close(self) -> None:
        """Close every environment."""
        for env in self.envs:
            env.close()


def make_env_group(env_id: str, num_envs: int, **kwargs) -> EnvGroup:
    """Create an :class:`EnvGroup` of ``num_envs`` copies of ``env_id``.

    Returns
    -------
    EnvGroup
        ``num_envs`` independent environments.
    """
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
    make_env(env_id, **kwargs).close()  # fail early with a clear message
    return EnvGroup([lambda: make_env(env_id, **kwargs) for _ in range(num_envs)])


class RunningNormalizer:
    """Running mean and standard deviation of observations, with clipping and freezing.

    ``normalize(x) = clip((x - mean) / sqrt(var + eps), -clip, clip)``. Statistics are
    merged batch by batch with the parallel (Chan et al.) update, exactly equal to the
    mean and population variance of every observation seen. Once :meth:`freeze` is
    called, :meth:`update` leaves the statistics unchanged, which is how an expert's
    statistics are reused by every imitator.

    Parameters
    ----------
    dim : int
        Observation dimension.
    clip : float, default 5.0
        Normalised values are clipped to ``[-clip, clip]``.
    eps : float, default 1e-8
        Added to the variance before the square root.
    """

    def __init__(self, dim: int, clip: float = 5.0, eps: float = 1e-8):
        if not isinstance(dim, int) or dim < 1:
            raise ValueError(f"dim must be a positive int, got {dim!r}")
        if not clip > 0:
            raise ValueError(f"clip must be positive, got {clip!r}")
        if not eps > 0:
            raise ValueError(f"eps must be positive, got {eps!r}")
        self.dim = dim
        self.clip = float(clip)
        self.eps = float(eps)
        self.mean = np.zeros(dim, dtype=np.float64)
        self.var = np.ones(dim, dtype=np.float64)
        self.count = 0.0
        self.frozen = False

    @property
    def std(self) -> np.ndarray:
        """Standard deviation used for scaling, ``sqrt(var + eps)``, shape (dim,)."""
        return np.sqrt(self.var + self.eps)

    def freeze(self) -> RunningNormalizer:
        """Stop updating the statistics.

        Returns
        -------
        RunningNormalizer
            ``self``, now frozen.
        """
        self.frozen = True
        return self

    def update(self, x: np.ndarray) -> None:
        """Merge a batch of observations of shape (n, dim) into the statistics.

        Does nothing when the normaliser is frozen or ``n == 0``.
        """
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ValueError(f"x must have shape (n, {self.dim}), got {x.shape}")
        if self.frozen or x.shape[0] == 0:
            return
        n = float(x.shape[0])
        batch_mean = x.mean(axis=0)
        batch_var = x.var(axis=0)
        total = self.count + n
        delta = batch_mean - self.mean
        new_mean = self.mean + delta * (n / total)
        m2 = self.var * self.count + batch_var * n + delta**2 * (self.count * n / total)
        self.mean = new_mean
        self.var = m2 / total
        self.count = total

    def normalize(self, x: np.ndarray) -> np.ndarray:
        """Normalise and clip observations.

        Parameters
        ----------
        x : numpy.ndarray, shape (..., dim)

        Returns
        -------
        numpy.ndarray, same shape as ``x``, float32
        """
        x = np.asarray(x, dtype=np.float64)
        if x.shape[-1:] != (self.dim,):
            raise ValueError(f"x must have last dimension {self.dim}, got shape {x.shape}")
        z = (x - self.mean) / self.std
        return np.clip(z, -self.clip, self.clip).astype(np.float32)

    def state_dict(self) -> dict:
        """Statistics as a dict of float64 tensors and plain numbers (checkpoint-safe).

        Returns
        -------
        dict
            Keys ``mean`` (dim,), ``var`` (dim,), ``count``, ``clip``, ``eps``, ``frozen``.
        """
        return {
            "mean": torch.from_numpy(self.mean.copy()),
            "var": torch.from_numpy(self.var.copy()),
            "count": float(self.count),
            "clip": self.clip,
            "eps": self.eps,
            "frozen": bool(self.frozen),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore statistics written by :meth:`state_dict`."""
        missing = {"mean", "var", "count", "clip", "eps", "frozen"} - set(state)
        if missing:
            raise ValueError(f"normaliser state is missing keys {sorted(missing)}")
        mean = np.asarray(state["mean"], dtype=np.float64)
        var = np.asarray(state["var"], dtype=np.float64)
        if mean.shape != (self.dim,) or var.shape != (self.dim,):
            raise ValueError(
                f"normaliser state has shapes {mean.shape}, {var.shape}; expected ({self.dim},)"
            )
        self.mean, self.var = mean.copy(), var.copy()
        self.count = float(state["count"])
        self.clip = float(state["clip"])
        self.eps = float(state["eps"])
        self.frozen = bool(state["frozen"])

    @classmethod
    def from_stats(
        cls, mean: np.ndarray, std: np.ndarray, clip: float = 5.0, eps: float = 1e-8
    ) -> RunningNormalizer:
        """Build a frozen normaliser whose scale equals ``std`` exactly.

        Returns
        -------
        RunningNormalizer
            Frozen, with ``mean`` and ``sqrt(var + eps) == std``.
        """
        mean = np.asarray(mean, dtype=np.float64)
        std = np.asarray(std, dtype=np.float64)
        if mean.ndim != 1 or std.shape != mean.shape:
            raise ValueError(
                f"mean and std must be 1-D of equal shape, got {mean.shape}, {std.shape}"
            )
        if np.any(std <= 0) or not np.all(np.isfinite(std)):
            raise ValueError("std must be finite and positive")
        norm = cls(int(mean.shape[0]), clip=clip, eps=eps)
        norm.mean = mean.copy()
        norm.var = std**2 - eps
        norm.count = 1.0
        return norm.freeze()
