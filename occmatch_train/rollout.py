"""Whole-episode rollouts.

:func:`collect_episodes` steps an :class:`~occmatch_train.envs.EnvGroup` with a policy
until a step budget (or an episode count) is met, *finishing every episode in flight*,
because the SIL reward of a sample depends on the whole episode. Each environment is
reset by the collector itself, so there are no autoreset slots: every stored transition
is a real ``(s, a, r, s')`` sample. Termination (an absorbing state, value 0) and
time-limit truncation (bootstrap from the final next-observation) are kept apart.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import torch

from .envs import EnvGroup, RunningNormalizer
from .policies import GaussianPolicy

__all__ = ["Episode", "EpisodeBatch", "collect_episodes", "episode_seed"]


@dataclass(frozen=True, eq=False)
class Episode:
    """One complete episode.

    Attributes
    ----------
    obs : numpy.ndarray, shape (T, obs_dim), float64
        Raw observations ``s_0 .. s_{T-1}``.
    obs_norm : numpy.ndarray, shape (T, obs_dim), float32
        The same observations normalised with the statistics the policy acted on.
    actions : numpy.ndarray, shape (T, act_dim), float32
        Actions as sampled by the policy, before clipping to the action bounds.
    rewards : numpy.ndarray, shape (T,), float64
        Environment rewards.
    terminated : bool
        The last transition entered a terminal state (no bootstrap).
    truncated : bool
        The episode was cut by a time limit (bootstrap from ``final_obs``).
    final_obs : numpy.ndarray, shape (obs_dim,), float64
        The raw next-observation after the last action.
    final_obs_norm : numpy.ndarray, shape (obs_dim,), float32
    """

    obs: np.ndarray
    obs_norm: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminated: bool
    truncated: bool
    final_obs: np.ndarray
    final_obs_norm: np.ndarray

    def __post_init__(self):
        t = self.obs.shape[0]
        if t < 1:
            raise ValueError("an episode needs at least one step")
        for name in ("obs_norm", "actions", "rewards"):
            if getattr(self, name).shape[0] != t:
                raise ValueError(f"{name} has {getattr(self, name).shape[0]} rows, obs has {t}")
        if self.terminated and self.truncated:
            raise ValueError("an episode cannot be both terminated and truncated")
        if not (self.terminated or self.truncated):
            raise ValueError("an episode must end terminated or truncated")

    @property
    def length(self) -> int:
        """Number of samples ``T``."""
        return int(self.obs.shape[0])

    @property
    def ret(self) -> float:
        """Undiscounted return, the sum of ``rewards``."""
        return float(self.rewards.sum())

    @property
    def next_obs(self) -> np.ndarray:
        """Raw next-observations ``s_1 .. s_T``, shape (T, obs_dim)."""
        return np.concatenate([self.obs[1:], self.final_obs[None]], axis=0)


class EpisodeBatch:
    """An ordered collection of complete episodes with flat, concatenated views.

    Flat arrays concatenate the episodes in order; ``slices[i]`` selects episode ``i``.

    Parameters
    ----------
    episodes : sequence of Episode
    """

    def __init__(self, episodes):
        episodes = tuple(episodes)
        if not episodes:
            raise ValueError("episodes must contain at least one Episode")
        if not all(isinstance(e, Episode) for e in episodes):
            raise TypeError("episodes must all be Episode instances")
        self.episodes = episodes

    def __len__(self) -> int:
        return len(self.episodes)

    def __iter__(self):
        return iter(self.episodes)

    def __getitem__(self, i) -> Episode:
        return self.episodes[i]

    @cached_property
    def lengths(self) -> np.ndarray:
        """Episode lengths, shape (n_episodes,), int64."""
        return np.array([e.length for e in self.episodes], dtype=np.int64)

    @cached_property
    def returns(self) -> np.ndarray:
        """Undiscounted episode returns, shape (n_episodes,), float64."""
        return np.array([e.ret for e in self.episodes], dtype=np.float64)

    @property
    def n_steps(self) -> int:
        """Total number of samples."""
        return int(self.lengths.sum())

    @cached_property
    def slices(self) -> list[slice]:
        """``slices[i]`` selects episode ``i`` in the flat arrays."""
        ends = np.cumsum(self.lengths)
        starts = ends - self.lengths
        return [slice(int(a), int(b)) for a, b in zip(starts, ends, strict=True)]

    @cached_property
    def obs(self) -> np.ndarray:
        """Raw observations, shape (n_steps, obs_dim), float64."""
        return np.concatenate([e.obs for e in self.episodes])

    @cached_property
    def obs_norm(self) -> np.ndarray:
        """Normalised observations, shape (n_steps, obs_dim), float32."""
        return np.concatenate([e.obs_norm for e in self.episodes])

    @cached_property
    def actions(self) -> np.ndarray:
        """Actions, shape (n_steps, act_dim), float32."""
        return np.concatenate([e.actions for e in self.episodes])

    @cached_property
    def rewards(self) -> np.ndarray:
        """Environment rewards, shape (n_steps,), float64."""
        return np.concatenate([e.rewards for e in self.episodes])

    @cached_property
    def terminated(self) -> np.ndarray:
        """Per-episode termination flags, shape (n_episodes,), bool."""
        return np.array([e.terminated for e in self.episodes], dtype=bool)

    @cached_property
    def truncated(self) -> np.ndarray:
        """Per-episode truncation flags, shape (n_episodes,), bool."""
        return np.array([e.truncated for e in self.episodes], dtype=bool)

    @cached_property
    def final_obs_norm(self) -> np.ndarray:
        """Normalised final next-observations, shape (n_episodes, obs_dim), float32."""
        return np.stack([e.final_obs_norm for e in self.episodes])

    def step_flags(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-sample termination and truncation flags (true only on an episode's last step).

        Returns
        -------
        terminations, truncations : numpy.ndarray, shape (n_steps,), bool
        """
        term = np.zeros(self.n_steps, dtype=bool)
        trunc = np.zeros(self.n_steps, dtype=bool)
        last = np.cumsum(self.lengths) - 1
        term[last] = self.terminated
        trunc[last] = self.truncated
        return term, trunc

    def split_per_episode(self, flat: np.ndarray) -> list[np.ndarray]:
        """Split a flat per-sample array into a list of per-episode arrays.

        Returns
        -------
        list of numpy.ndarray
            Entry ``i`` has shape (lengths[i], ...).
        """
        flat = np.asarray(flat)
        if flat.shape[0] != self.n_steps:
            raise ValueError(f"flat has {flat.shape[0]} rows, the batch has {self.n_steps}")
        return [flat[s] for s in self.slices]


def episode_seed(seed: int, *keys: int) -> int:
    """Derive a reset seed from a base seed and integer keys (iteration, episode index).

    Returns
    -------
    int
        A 32-bit seed, a deterministic function of ``(seed, *keys)``.
    """
    ss = np.random.SeedSequence([int(seed), *[int(k) for k in keys]])
    return int(ss.generate_state(1, dtype=np.uint32)[0])


def make_actor(policy, deterministic: bool, generator):
    """A fast ``obs_norm (n, obs_dim) float32 -> actions (n, act_dim) float32`` function.

    The policy is fixed during a collection, so its MLP is evaluated with numpy on copies
    of the weights (torch's per-call overhead dominates for 8 rows). Noise comes from a
    numpy generator seeded by one draw from ``generator`` (or torch's global generator),
    so a collection is reproducible from the torch RNG state. Policies whose mean network
    is not a plain Linear/ReLU stack fall back to :meth:`GaussianPolicy.act`. Any other
    policy object acts through its own ``make_actor(deterministic, generator)``.
    """
    if not isinstance(policy, torch.nn.Module) and callable(getattr(policy, "make_actor", None)):
        return policy.make_actor(deterministic, generator)
    seed = int(torch.randint(0, 2**62, (1,), generator=generator).item())
    rng = np.random.default_rng(seed)
    layers = []
    for m in getattr(policy, "mean_net", ()):
        if isinstance(m, torch.nn.Linear):
            w = m.weight.detach().numpy().astype(np.float32).T.copy()
            layers.append(("linear", w, m.bias.detach().numpy().astype(np.float32).copy()))
        elif isinstance(m, torch.nn.ReLU):
            layers.append(("relu", None, None))
        else:
            layers = None
            break
    std = policy.log_std.detach().exp().numpy().astype(np.float32)

    if not layers or type(policy).forward is not GaussianPolicy.forward:

        def torch_actor(obs_norm):
            mean, log_std = policy(torch.from_numpy(obs_norm))
            if deterministic:
                return mean.detach().numpy()
            noise = rng.standard_normal(mean.shape, dtype=np.float32)
            return (mean + torch.from_numpy(noise) * log_std.exp()).detach().numpy()

        return torch_actor

    def numpy_actor(obs_norm):
        x = obs_norm
        for kind, w, b in layers:
            x = x @ w + b if kind == "linear" else np.maximum(x, 0.0)
        if deterministic:
            return x
        return x + rng.standard_normal(x.shape, dtype=np.float32) * std

    return numpy_actor


class _Builder:
    """The steps of one episode in flight, and its place in the order of starting."""

    __slots__ = ("actions", "obs", "obs_norm", "order", "rewards")

    def __init__(self, order):
        self.order = order
        self.obs, self.obs_norm, self.actions, self.rewards = [], [], [], []

    def episode(self, final_obs, terminated, normalizer) -> Episode:
        """The finished episode: terminated, else truncated, with its final observation."""
        return Episode(
            obs=np.asarray(self.obs, dtype=np.float64),
            obs_norm=np.asarray(self.obs_norm, dtype=np.float32),
            actions=np.asarray(self.actions, dtype=np.float32),
            rewards=np.asarray(self.rewards, dtype=np.float64),
            terminated=bool(terminated),
            truncated=not terminated,
            final_obs=final_obs,
            final_obs_norm=(
                final_obs.astype(np.float32)
                if normalizer is None
                else normalizer.normalize(final_obs)
            ),
        )


def _episode_limit(envs, normalizer, steps, episodes, max_episode_steps, action_noise) -> int:
    """The longest episode of a collection, after checking :func:`collect_episodes`' options."""
    if (steps is None) == (episodes is None):
        raise ValueError("give exactly one of steps and episodes")
    if steps is not None and (not isinstance(steps, int) or steps < 1):
        raise ValueError(f"steps must be a positive int, got {steps!r}")
    if episodes is not None and (not isinstance(episodes, int) or episodes < 1):
        raise ValueError(f"episodes must be a positive int, got {episodes!r}")
    if not isinstance(envs, EnvGroup):
        raise TypeError(f"envs must be an EnvGroup, got {type(envs).__name__}")
    if normalizer is not None and normalizer.dim != envs.obs_dim:
        raise ValueError(f"normalizer.dim is {normalizer.dim}, envs.obs_dim is {envs.obs_dim}")
    limit = max_episode_steps if max_episode_steps is not None else envs.max_episode_steps
    if limit is None:
        raise ValueError("max_episode_steps is required for environments without a time limit")
    if isinstance(action_noise, bool) or not isinstance(action_noise, (int, float)):
        raise TypeError(f"action_noise must be a float, got {action_noise!r}")
    if not 0 <= action_noise < float("inf"):
        raise ValueError(f"action_noise must be finite and nonnegative, got {action_noise!r}")
    return limit


def _noisy(actor, envs, action_noise: float, seed: int):
    """``actor`` plus Gaussian noise of ``action_noise`` action half-ranges, seeded by ``seed``."""
    scale = (action_noise * (envs.action_high - envs.action_low) / 2).astype(np.float32)
    noise_rng = np.random.default_rng(np.random.SeedSequence([int(seed), 13]))

    def noisy_actor(obs_norm):
        act = actor(obs_norm)
        return act + noise_rng.standard_normal(act.shape, dtype=np.float32) * scale

    return noisy_actor


def collect_episodes(
    envs: EnvGroup,
    policy,
    normalizer: RunningNormalizer | None,
    *,
    steps: int | None = None,
    episodes: int | None = None,
    seed: int = 0,
    deterministic: bool = False,
    generator: torch.Generator | None = None,
    update_normalizer: bool = True,
    max_episode_steps: int | None = None,
    action_noise: float = 0.0,
) -> EpisodeBatch:
    """Collect complete episodes until a step budget or an episode count is met.

    With ``steps``, an environment starts a new episode only while fewer than ``steps``
    samples (finished plus in flight) exist; episodes in flight are always finished, so
    the batch holds at least ``steps`` samples. With ``episodes``, exactly that many
    episodes are started and finished. Episode ``k`` (in order of starting) is reset with
    seed ``episode_seed(seed, k)``, so a collection is reproducible.

    Parameters
    ----------
    envs : EnvGroup
    policy : GaussianPolicy or object with ``make_actor``
        Acts on normalised observations. Any other object with a method
        ``make_actor(deterministic, generator)`` returning a function from an
        observation batch (n, obs_dim) to actions (n, act_dim) acts through that
        function (a policy from another library,
        :func:`occmatch_train.policy_files.load_policy`).
    normalizer : RunningNormalizer or None
        Normalises observations for the policy. With ``update_normalizer`` (and when not
        frozen) it is updated once, after collection, with every raw observation, so the
        stored ``obs_norm`` are exactly what the policy saw. None: the policy gets the
        raw observations (float64) and ``obs_norm`` holds them as float32.
    steps : int, optional
        Minimum number of samples. Exactly one of ``steps`` and ``episodes`` is given.
    episodes : int, optional
        Number of episodes.
    seed : int
        Base seed for environment resets.
    deterministic : bool
        Act with the policy mean.
    generator : torch.Generator, optional
        Source of action noise.
    update_normalizer : bool
    max_episode_steps : int, optional
        Truncate episodes at this length; defaults to the environments' time limit.
        Required when the environments have none.
    action_noise : float, default 0.0
        Add Gaussian noise of standard deviation ``action_noise * (high - low) / 2`` (a
        share of the action box's half-width) to every action the policy chose, drawn
        from a generator seeded by ``seed``; the noisy action is the one stored and
        stepped (clipped to the box when stepped). 0 adds nothing and draws nothing, so
        the collection is exactly the one without noise.

    Returns
    -------
    EpisodeBatch
        Episodes in the order they were started.

    Raises
    ------
    ValueError
        Invalid options, or a policy whose actions are not finite or not of shape
        (n, act_dim) for a batch of n observations.
    """
    limit = _episode_limit(envs, normalizer, steps, episodes, max_episode_steps, action_noise)
    actor = make_actor(policy, deterministic, generator)
    if action_noise > 0:
        actor = _noisy(actor, envs, action_noise, seed)
    n_env = envs.num_envs
    started = 0
    samples = 0
    finished: list[tuple[int, Episode]] = []

    def may_start() -> bool:
        return samples < steps if steps is not None else started < episodes

    builders: list[_Builder | None] = [None] * n_env
    current = np.zeros((n_env, envs.obs_dim), dtype=np.float64)
    for i in range(n_env):
        if may_start():
            current[i] = envs.reset(i, episode_seed(seed, started))
            builders[i] = _Builder(started)
            started += 1

    while any(b is not None for b in builders):
        active = [i for i in range(n_env) if builders[i] is not None]
        obs = current[active]
        if normalizer is None:
            obs_norm = obs.astype(np.float32)
            act = _checked(actor(obs.copy()), len(active), envs)
        else:
            obs_norm = normalizer.normalize(obs)
            act = _checked(actor(obs_norm), len(active), envs)
        for j, i in enumerate(active):
            b = builders[i]
            next_obs, reward, terminated, truncated = envs.step(i, act[j].astype(np.float64))
            b.obs.append(obs[j])
            b.obs_norm.append(obs_norm[j])
            b.actions.append(act[j])
            b.rewards.append(reward)
            samples += 1
            if not terminated and len(b.rewards) >= limit:
                truncated = True
            if terminated or truncated:
                finished.append((b.order, b.episode(next_obs, terminated, normalizer)))
                builders[i] = None
                if may_start():
                    current[i] = envs.reset(i, episode_seed(seed, started))
                    builders[i] = _Builder(started)
                    started += 1
            else:
                current[i] = next_obs

    finished.sort(key=lambda item: item[0])
    batch = EpisodeBatch(ep for _, ep in finished)
    if update_normalizer and normalizer is not None:
        normalizer.update(batch.obs)
    return batch


def _checked(act, n: int, envs: EnvGroup) -> np.ndarray:
    """The actions of ``n`` observations as float32 (n, act_dim), or a ValueError."""
    act = np.asarray(act)
    if act.shape != (n, envs.act_dim):
        env = f" of {envs.env_id}" if envs.env_id else ""
        raise ValueError(
            f"the policy returned actions of shape {act.shape} for {n} observations; the "
            f"action space{env} needs ({n}, {envs.act_dim})"
        )
    if act.dtype != np.float32:
        act = act.astype(np.float32)
    if not np.all(np.isfinite(act)):
        raise ValueError("the policy returned an action that is not finite (NaN or inf)")
    return act
