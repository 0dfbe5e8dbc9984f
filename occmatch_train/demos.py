"""Demonstration files: a single ``.npz`` with Minari's field names.

File format (``format = "occmatch_train.demos/1"``), all arrays, loaded with
``np.load(allow_pickle=False)``. ``N`` is the number of episodes, ``T_i`` their lengths,
``S = sum T_i``:

===================  =====================  ===========================================
key                  shape, dtype           meaning
===================  =====================  ===========================================
``format``           (), str                format tag and version
``observations``     (S + N, obs_dim), f4   raw observations; episode ``i`` has
                                            ``T_i + 1`` rows, the last being the final
                                            next-observation (Minari's convention)
``actions``          (S, act_dim), f4       actions as produced by the policy
``rewards``          (S,), f8               environment rewards
``terminations``     (S,), bool             true on a terminal transition
``truncations``      (S,), bool             true on a time-limit cut
``episode_lengths``  (N,), i8               ``T_i``
``episode_starts``   (N,), i8               offset of episode ``i`` in ``actions``
                                            (its observations start at
                                            ``episode_starts[i] + i``)
``obs_mean``         (obs_dim,), f8         frozen normaliser mean of the expert
``obs_std``          (obs_dim,), f8         frozen normaliser scale of the expert
``obs_clip``         (), f8                 clip of normalised observations
``metadata``         (), str                JSON object (env_id, seed, returns, ...)
===================  =====================  ===========================================

The normalised observation used by SIL's cost is
``clip((obs - obs_mean) / obs_std, -obs_clip, obs_clip)``
(:meth:`Demonstrations.normalized_observations`).

Real Minari datasets can be written and read with :func:`to_minari` and
:func:`from_minari` when the optional ``minari`` package is installed.
"""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from occmatch.io import DEFAULT_MAX_BYTES, ArchiveError, open_arrays

from .checkpoint import atomic_write_bytes
from .envs import RunningNormalizer
from .rollout import EpisodeBatch

__all__ = [
    "DEMOS_FORMAT",
    "DemoEpisode",
    "Demonstrations",
    "from_minari",
    "load_demonstrations",
    "main",
    "save_demonstrations",
    "to_minari",
    "write_demonstrations",
]

DEMOS_FORMAT = "occmatch_train.demos/1"
_KEYS = (
    "format",
    "observations",
    "actions",
    "rewards",
    "terminations",
    "truncations",
    "episode_lengths",
    "episode_starts",
    "obs_mean",
    "obs_std",
    "obs_clip",
    "metadata",
)


@dataclass(frozen=True)
class DemoEpisode:
    """One demonstration episode (Minari's ``EpisodeData`` fields).

    Attributes
    ----------
    observations : numpy.ndarray, shape (T + 1, obs_dim)
    actions : numpy.ndarray, shape (T, act_dim)
    rewards, terminations, truncations : numpy.ndarray, shape (T,)
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray

    @property
    def length(self) -> int:
        """Number of transitions ``T``."""
        return int(self.actions.shape[0])


#: The fields that :meth:`Demonstrations.content_sha256` hashes, in its order: the
#: file's, less its format tag, the derived episode starts and the metadata.
_CONTENT_FIELDS = tuple(k for k in _KEYS if k not in ("format", "episode_starts", "metadata"))


@dataclass(frozen=True, eq=False)
class Demonstrations:
    """Validated demonstrations: flat arrays, episode boundaries, expert statistics.

    Build with :meth:`from_episodes` or :meth:`from_batch`, or load with
    :func:`load_demonstrations`; fields follow the file format in the module docstring.
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray
    episode_lengths: np.ndarray
    obs_mean: np.ndarray
    obs_std: np.ndarray
    obs_clip: float
    metadata: dict

    def __post_init__(self):
        _validate(self)

    @property
    def n_episodes(self) -> int:
        """Number of episodes ``N``."""
        return int(self.episode_lengths.shape[0])

    @property
    def episode_starts(self) -> np.ndarray:
        """Offsets of the episodes in ``actions``, shape (N,), int64."""
        return np.concatenate([[0], np.cumsum(self.episode_lengths)[:-1]]).astype(np.int64)

    @property
    def returns(self) -> np.ndarray:
        """Undiscounted episode returns, shape (N,), float64."""
        return np.add.reduceat(self.rewards, self.episode_starts).astype(np.float64)

    @property
    def env_id(self) -> str | None:
        """The environment id recorded in the metadata, if any."""
        return self.metadata.get("env_id")

    def episode(self, i: int) -> DemoEpisode:
        """Episode ``i``.

        Returns
        -------
        DemoEpisode
        """
        if not 0 <= i < self.n_episodes:
            raise IndexError(f"episode index {i} out of range for {self.n_episodes} episodes")
        a = int(self.episode_starts[i])
        t = int(self.episode_lengths[i])
        return DemoEpisode(
            observations=self.observations[a + i : a + i + t + 1],
            actions=self.actions[a : a + t],
            rewards=self.rewards[a : a + t],
            terminations=self.terminations[a : a + t],
            truncations=self.truncations[a : a + t],
        )

    def content_sha256(self) -> str:
        """SHA-256 of the data, independent of the file that holds it.

        Hashes, in a fixed order, the name, dtype, shape and bytes of ``observations``,
        ``actions``, ``rewards``, ``terminations``, ``truncations``, ``episode_lengths``,
        ``obs_mean``, ``obs_std`` and ``obs_clip`` (as float64), leaving out the
        metadata (it records the rollout's wall time) and the ``.npz`` file's own bytes
        (its zip entries carry the time of writing). Two sets of demonstrations with
        the same digest hold the same samples bit for bit, so a regenerated set can be
        checked against a published digest.

        Returns
        -------
        str
            64 hexadecimal digits.
        """
        import hashlib

        digest = hashlib.sha256()
        for name in _CONTENT_FIELDS:
            value = getattr(self, name)
            a = np.ascontiguousarray(np.float64(value) if name == "obs_clip" else value)
            digest.update(f"{name}:{a.dtype.str}:{a.shape};".encode())
            digest.update(a.tobytes())
        return digest.hexdigest()

    def normalizer(self) -> RunningNormalizer:
        """The expert's frozen observation normaliser.

        Returns
        -------
        RunningNormalizer
            Frozen, with ``mean == obs_mean`` and ``std == obs_std``.
        """
        return RunningNormalizer.from_stats(self.obs_mean, self.obs_std, clip=self.obs_clip)

    def normalized_observations(self, i: int) -> np.ndarray:
        """Episode ``i``'s states ``s_0 .. s_{T-1}`` normalised with the expert statistics.

        Returns
        -------
        numpy.ndarray, shape (T, obs_dim), float32
        """
        obs = self.episode(i).observations[:-1]
        z = (obs.astype(np.float64) - self.obs_mean) / self.obs_std
        return np.clip(z, -self.obs_clip, self.obs_clip).astype(np.float32)

    @classmethod
    def from_episodes(
        cls,
        episodes,
        obs_mean: np.ndarray,
        obs_std: np.ndarray,
        obs_clip: float = 5.0,
        metadata: dict | None = None,
    ) -> Demonstrations:
        """Build from a sequence of :class:`DemoEpisode` (or objects with its fields).

        Returns
        -------
        Demonstrations
        """
        episodes = list(episodes)
        if not episodes:
            raise ValueError("episodes must contain at least one episode")
        return cls(
            observations=np.concatenate([np.asarray(e.observations) for e in episodes]).astype(
                np.float32
            ),
            actions=np.concatenate([np.asarray(e.actions) for e in episodes]).astype(np.float32),
            rewards=np.concatenate([np.asarray(e.rewards) for e in episodes]).astype(np.float64),
            terminations=np.concatenate([np.asarray(e.terminations) for e in episodes]).astype(
                bool
            ),
            truncations=np.concatenate([np.asarray(e.truncations) for e in episodes]).astype(bool),
            episode_lengths=np.array([len(e.actions) for e in episodes], dtype=np.int64),
            obs_mean=np.asarray(obs_mean, dtype=np.float64),
            obs_std=np.asarray(obs_std, dtype=np.float64),
            obs_clip=float(obs_clip),
            metadata=dict(metadata or {}),
        )

    @classmethod
    def from_batch(
        cls, batch: EpisodeBatch, normalizer: RunningNormalizer, metadata: dict | None = None
    ) -> Demonstrations:
        """Build from collected episodes and the (frozen) normaliser they were collected with.

        Returns
        -------
        Demonstrations
        """
        if not isinstance(batch, EpisodeBatch):
            raise TypeError(f"batch must be an EpisodeBatch, got {type(batch).__name__}")
        term, trunc = batch.step_flags()
        eps = []
        for ep, s in zip(batch, batch.slices, strict=True):
            eps.append(
                DemoEpisode(
                    observations=np.concatenate([ep.obs, ep.final_obs[None]]),
                    actions=ep.actions,
                    rewards=ep.rewards,
                    terminations=term[s],
                    truncations=trunc[s],
                )
            )
        return cls.from_episodes(eps, normalizer.mean, normalizer.std, normalizer.clip, metadata)


_PREFIX = "invalid demonstrations: "


def _fail(msg: str):
    raise ValueError(f"{_PREFIX}{msg}")


def _validate(d: Demonstrations) -> None:
    lengths = np.asarray(d.episode_lengths)
    if lengths.ndim != 1 or lengths.size == 0 or np.any(lengths < 1):
        _fail(f"episode_lengths must be a non-empty 1-D array of positive ints, got {lengths}")
    s, n = int(lengths.sum()), int(lengths.size)
    if d.actions.ndim != 2 or d.actions.shape[0] != s:
        _fail(f"actions has shape {d.actions.shape}, expected ({s}, act_dim)")
    if d.observations.ndim != 2 or d.observations.shape[0] != s + n:
        _fail(f"observations has shape {d.observations.shape}, expected ({s + n}, obs_dim)")
    for name in ("rewards", "terminations", "truncations"):
        if getattr(d, name).shape != (s,):
            _fail(f"{name} has shape {getattr(d, name).shape}, expected ({s},)")
    obs_dim = d.observations.shape[1]
    for name in ("obs_mean", "obs_std"):
        if getattr(d, name).shape != (obs_dim,):
            _fail(f"{name} has shape {getattr(d, name).shape}, expected ({obs_dim},)")
    if np.any(d.obs_std <= 0) or not np.all(np.isfinite(d.obs_std)):
        _fail("obs_std must be finite and positive")
    if not d.obs_clip > 0:
        _fail(f"obs_clip must be positive, got {d.obs_clip}")
    for name in ("observations", "actions", "rewards", "obs_mean"):
        if not np.all(np.isfinite(getattr(d, name))):
            _fail(f"{name} contains non-finite values")
    ends = np.cumsum(lengths) - 1
    flags = d.terminations | d.truncations
    inner = np.ones(s, dtype=bool)
    inner[ends] = False
    if np.any(flags[inner]):
        _fail("terminations/truncations are set before the last step of an episode")
    if np.any(d.terminations[ends] & d.truncations[ends]):
        _fail("an episode is marked both terminated and truncated")
    if not isinstance(d.metadata, dict):
        _fail("metadata must be a dict")


def save_demonstrations(path: str | os.PathLike, demos: Demonstrations) -> Path:
    """Write demonstrations to a compressed ``.npz`` atomically.

    Returns
    -------
    pathlib.Path
        The written path.
    """
    if not isinstance(demos, Demonstrations):
        raise TypeError(f"demos must be Demonstrations, got {type(demos).__name__}")
    buf = io.BytesIO()
    np.savez_compressed(
        buf,
        format=np.array(DEMOS_FORMAT),
        observations=demos.observations,
        actions=demos.actions,
        rewards=demos.rewards,
        terminations=demos.terminations,
        truncations=demos.truncations,
        episode_lengths=demos.episode_lengths,
        episode_starts=demos.episode_starts,
        obs_mean=demos.obs_mean,
        obs_std=demos.obs_std,
        obs_clip=np.float64(demos.obs_clip),
        metadata=np.array(json.dumps(demos.metadata, sort_keys=True)),
    )
    return atomic_write_bytes(path, buf.getvalue())


def load_demonstrations(
    path: str | os.PathLike,
    *,
    env_id: str | None = None,
    obs_dim: int | None = None,
    act_dim: int | None = None,
    max_bytes: int = DEFAULT_MAX_BYTES,
) -> Demonstrations:
    """Load and validate a demonstrations file.

    Every array's header is checked before any array is decompressed: its dtype,
    its shape against the other fields (and ``obs_dim`` / ``act_dim``), and its
    size against ``max_bytes``, so a small file cannot ask for an arbitrary
    allocation.

    Parameters
    ----------
    path : path-like
    env_id, obs_dim, act_dim : optional
        When given, the file must match them.
    max_bytes : int
        The most bytes the file's compressed arrays may declare together (default
        1 GiB); uncompressed ones are bounded by the file's size.

    Returns
    -------
    Demonstrations

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        If ``path`` is not a regular file or not an ``.npz`` archive, is corrupt, declares
        an array larger than the file holds or than ``max_bytes``, lacks a field, has a
        field of the wrong kind (text where numbers belong, a non-scalar ``obs_clip``,
        fractional episode lengths), has inconsistent shapes, or does not match
        ``env_id`` / ``obs_dim`` / ``act_dim``. The message starts with
        ``"invalid demonstrations"`` and names the file and the field.
    """
    path = Path(path)
    where = f"invalid demonstrations in {str(path)!r}"
    if not path.exists():
        raise FileNotFoundError(f"demonstrations file {str(path)!r} does not exist")
    if path.is_dir():
        raise ValueError(f"{where}: it is a directory, not an .npz file")
    if not path.is_file():
        raise ValueError(f"{where}: it is not a regular file")
    data = _read_npz(path, where, obs_dim, act_dim, max_bytes, env_id)
    for name in ("format", "metadata"):
        if data[name].dtype.kind != "U" or data[name].ndim != 0:
            raise ValueError(
                f"{where}: {name} must be a scalar string, got dtype {data[name].dtype} "
                f"and shape {data[name].shape}"
            )
    if str(data["format"]) != DEMOS_FORMAT:
        raise ValueError(f"{where}: format is {str(data['format'])!r}, expected {DEMOS_FORMAT!r}")
    try:
        metadata = json.loads(str(data["metadata"]))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{where}: metadata is not JSON: {exc}") from exc
    if not isinstance(metadata, dict):
        raise ValueError(f"{where}: metadata must be a JSON object")
    for name in ("observations", "actions", "rewards", "obs_mean", "obs_std"):
        _require_real(data[name], name, where)
    for name in ("terminations", "truncations"):
        _require_flags(data[name], name, where)
    episode_lengths = _require_whole(data["episode_lengths"], "episode_lengths", where)
    episode_starts = _require_whole(data["episode_starts"], "episode_starts", where)
    clip = data["obs_clip"]
    if clip.ndim != 0:
        raise ValueError(f"{where}: obs_clip must be a scalar, got shape {clip.shape}")
    _require_real(clip, "obs_clip", where)
    try:
        demos = Demonstrations(
            observations=data["observations"],
            actions=data["actions"],
            rewards=data["rewards"],
            terminations=data["terminations"].astype(bool),
            truncations=data["truncations"].astype(bool),
            episode_lengths=episode_lengths,
            obs_mean=data["obs_mean"].astype(np.float64),
            obs_std=data["obs_std"].astype(np.float64),
            obs_clip=float(clip),
            metadata=metadata,
        )
    except ValueError as exc:
        raise ValueError(f"{where}: {str(exc).removeprefix(_PREFIX)}") from None
    if episode_starts.shape != demos.episode_starts.shape or not np.array_equal(
        episode_starts, demos.episode_starts
    ):
        raise ValueError(f"{where}: episode_starts do not match episode_lengths")
    if env_id is not None and demos.env_id != env_id:
        raise ValueError(
            f"{where}: file was recorded on env_id {demos.env_id!r}, expected {env_id!r}"
        )
    if obs_dim is not None and demos.observations.shape[1] != obs_dim:
        raise ValueError(
            f"{where}: observation dimension is {demos.observations.shape[1]}, expected {obs_dim}"
        )
    if act_dim is not None and demos.actions.shape[1] != act_dim:
        raise ValueError(
            f"{where}: action dimension is {demos.actions.shape[1]}, expected {act_dim}"
        )
    return demos


# An .npz file is a zip archive; np.load reads anything else as a pickle and then
# complains about pickled data, so the leading bytes are checked first.
_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")
_NPY_MAGIC = b"\x93NUMPY"


def _read_npz(
    path: Path,
    where: str,
    obs_dim: int | None,
    act_dim: int | None,
    max_bytes: int,
    env_id: str | None = None,
) -> dict:
    """All fields of an ``.npz`` demonstrations file as arrays, or a clear ValueError.

    The headers are checked (:func:`_check_headers`) before any array is read; with
    ``env_id``, the file's recorded environment is checked first (a file of another
    environment is named as such, not by the dimension it then gets wrong).
    """
    try:
        with path.open("rb") as f:
            head = f.read(6)
    except OSError as exc:
        raise ValueError(f"{where}: it is unreadable: {exc}") from exc
    if head.startswith(_NPY_MAGIC):
        raise ValueError(f"{where}: it is a single array (.npy), not an .npz archive")
    if not head.startswith(_ZIP_MAGIC):
        start = "it is empty" if not head else f"it starts with {head!r}"
        raise ValueError(f"{where}: it is not an .npz archive ({start})")
    hint = "load_demonstrations(max_bytes=...)"
    try:
        with open_arrays(path, (), max_bytes=max_bytes, raise_with=hint) as arrays:
            missing = [k for k in _KEYS if k not in arrays.names]
            if missing:
                raise ValueError(f"{where}: it lacks fields {missing}")
            arrays.check(_KEYS)
            heads = arrays.headers
            # the lengths first, bounded by the actions' rows (one step at least each)
            n_steps = heads["actions"].shape[0] if heads["actions"].shape else 0
            if len(heads["episode_lengths"].shape) != 1 or not (
                0 < heads["episode_lengths"].shape[0] <= n_steps
            ):
                raise ValueError(
                    f"{where}: episode_lengths must be a non-empty 1-D array of at most one "
                    f"entry per action row ({n_steps}), got shape {heads['episode_lengths'].shape}"
                )
            if heads["episode_lengths"].dtype.kind not in "iuf":
                raise ValueError(
                    f"{where}: episode_lengths must hold integers, got dtype "
                    f"{heads['episode_lengths'].dtype}"
                )
            lengths = _require_whole(arrays.read("episode_lengths"), "episode_lengths", where)
            if env_id is not None:
                _check_env(arrays, heads, where, env_id)
            _check_headers(heads, lengths, where, obs_dim, act_dim)
            return {k: arrays.read(k) for k in _KEYS}
    except ArchiveError as exc:
        if exc.field is None:
            raise ValueError(f"{where}: it is unreadable: the file {exc.reason}") from None
        raise ValueError(f"{where}: field {exc.field} {exc.reason}") from None


def _check_env(arrays, heads: dict, where: str, env_id: str) -> None:
    """Refuse a file whose metadata records another environment than ``env_id``."""
    meta = heads["metadata"]
    if meta.dtype.kind != "U" or meta.shape != ():
        return  # the full validation names the bad field
    try:
        recorded = json.loads(str(arrays.read("metadata"))).get("env_id")
    except (ValueError, AttributeError):
        return
    if recorded is not None and recorded != env_id:
        raise ValueError(f"{where}: file was recorded on env_id {recorded!r}, expected {env_id!r}")


def _check_headers(
    heads: dict, lengths: np.ndarray, where: str, obs_dim: int | None, act_dim: int | None
) -> None:
    """Check the fields' dtypes and shapes from their headers (``lengths`` read)."""
    for name in ("format", "metadata"):
        h = heads[name]
        if h.dtype.kind != "U" or h.shape != ():
            raise ValueError(
                f"{where}: {name} must be a scalar string, got dtype {h.dtype} and shape {h.shape}"
            )
    for name in ("observations", "actions", "rewards", "obs_mean", "obs_std", "obs_clip"):
        _require_real(heads[name], name, where)
    for name in ("terminations", "truncations"):
        if heads[name].dtype.kind not in "biuf":
            raise ValueError(
                f"{where}: {name} must hold booleans (or 0/1), got dtype {heads[name].dtype}"
            )
    if np.any(lengths < 1):
        raise ValueError(
            f"{where}: episode_lengths must be a non-empty 1-D array of positive ints, "
            f"got {lengths}"
        )
    s, n = int(lengths.sum()), len(lengths)
    obs, act = heads["observations"].shape, heads["actions"].shape
    if len(act) != 2 or act[0] != s:
        raise ValueError(f"{where}: actions has shape {act}, expected ({s}, act_dim)")
    if len(obs) != 2 or obs[0] != s + n:
        raise ValueError(f"{where}: observations has shape {obs}, expected ({s + n}, obs_dim)")
    if obs_dim is not None and obs[1] != obs_dim:
        raise ValueError(f"{where}: observation dimension is {obs[1]}, expected {obs_dim}")
    if act_dim is not None and act[1] != act_dim:
        raise ValueError(f"{where}: action dimension is {act[1]}, expected {act_dim}")
    want = {
        "rewards": (s,),
        "terminations": (s,),
        "truncations": (s,),
        "episode_starts": (n,),
        "obs_mean": (obs[1],),
        "obs_std": (obs[1],),
    }
    for name, shape in want.items():
        if heads[name].shape != shape:
            raise ValueError(f"{where}: {name} has shape {heads[name].shape}, expected {shape}")
    if heads["obs_clip"].shape != ():
        raise ValueError(f"{where}: obs_clip must be a scalar, got shape {heads['obs_clip'].shape}")


def _require_real(a: np.ndarray, name: str, where: str) -> None:
    if a.dtype.kind not in "iuf":
        raise ValueError(f"{where}: {name} must hold real numbers, got dtype {a.dtype}")


def _require_flags(a: np.ndarray, name: str, where: str) -> None:
    if a.dtype.kind not in "biuf" or not np.all((a == 0) | (a == 1)):
        raise ValueError(f"{where}: {name} must hold booleans (or 0/1), got dtype {a.dtype}")


def _require_whole(a: np.ndarray, name: str, where: str) -> np.ndarray:
    if a.dtype.kind in "iu":
        return a.astype(np.int64)
    if a.dtype.kind != "f":
        raise ValueError(f"{where}: {name} must hold integers, got dtype {a.dtype}")
    bad = ~np.isfinite(a) | (a != np.round(a)) if a.size else np.zeros(0, bool)
    if np.any(bad):
        first = float(a.ravel()[np.flatnonzero(bad.ravel())[0]])
        raise ValueError(f"{where}: {name} must hold whole numbers, got {first!r}")
    return a.astype(np.int64)


def to_minari(demos: Demonstrations, dataset_id: str, **kwargs):
    """Write demonstrations as a Minari dataset (requires the optional ``minari`` package).

    The expert statistics and metadata go into the dataset description as JSON.

    Parameters
    ----------
    demos : Demonstrations
    dataset_id : str
        Minari id such as ``"mujoco/hopper/occmatch-expert-v0"``.
    **kwargs
        Passed to :func:`minari.create_dataset_from_buffers`.

    Returns
    -------
    minari.MinariDataset
    """
    try:
        import minari
        from minari.data_collector import EpisodeBuffer
    except ImportError as exc:
        raise ImportError("to_minari needs the optional package 'minari'") from exc
    if demos.env_id is None:
        raise ValueError("demos.metadata has no env_id, which Minari requires")
    buffers = []
    for i in range(demos.n_episodes):
        ep = demos.episode(i)
        buffers.append(
            EpisodeBuffer(
                id=i,
                observations=list(ep.observations.astype(np.float64)),
                actions=list(ep.actions),
                rewards=list(ep.rewards),
                terminations=list(ep.terminations),
                truncations=list(ep.truncations),
                infos={},
            )
        )
    description = json.dumps(
        {
            "occmatch_train": DEMOS_FORMAT,
            "obs_mean": demos.obs_mean.tolist(),
            "obs_std": demos.obs_std.tolist(),
            "obs_clip": demos.obs_clip,
            "metadata": demos.metadata,
        }
    )
    kwargs.setdefault("algorithm_name", "occmatch_train TRPO expert")
    return minari.create_dataset_from_buffers(
        dataset_id, buffers, env=demos.env_id, description=description, **kwargs
    )


def from_minari(
    dataset_id: str,
    *,
    obs_mean: np.ndarray | None = None,
    obs_std: np.ndarray | None = None,
    obs_clip: float = 5.0,
) -> Demonstrations:
    """Read a Minari dataset (requires the optional ``minari`` package).

    Statistics come from the dataset description when it was written by :func:`to_minari`;
    otherwise pass ``obs_mean`` and ``obs_std`` (or they are computed from the data).

    Returns
    -------
    Demonstrations
    """
    try:
        import minari
    except ImportError as exc:
        raise ImportError("from_minari needs the optional package 'minari'") from exc
    dataset = minari.load_dataset(dataset_id)
    episodes = [
        DemoEpisode(
            observations=np.asarray(e.observations),
            actions=np.asarray(e.actions),
            rewards=np.asarray(e.rewards),
            terminations=np.asarray(e.terminations),
            truncations=np.asarray(e.truncations),
        )
        for e in dataset.iterate_episodes()
    ]
    meta = {"env_id": None, "minari_dataset_id": dataset_id}
    storage = getattr(dataset, "storage", None)
    desc = getattr(storage, "metadata", {}).get("description") if storage is not None else None
    try:
        stored = json.loads(desc) if desc else {}
    except json.JSONDecodeError:
        stored = {}
    if isinstance(stored, dict) and stored.get("occmatch_train") == DEMOS_FORMAT:
        obs_mean = stored["obs_mean"] if obs_mean is None else obs_mean
        obs_std = stored["obs_std"] if obs_std is None else obs_std
        obs_clip = float(stored["obs_clip"])
        meta.update(stored["metadata"])
    env_spec = getattr(dataset.spec, "env_spec", None)
    if meta.get("env_id") is None and env_spec is not None:
        meta["env_id"] = env_spec.id
    if obs_mean is None or obs_std is None:
        allobs = np.concatenate([e.observations[:-1] for e in episodes]).astype(np.float64)
        obs_mean = allobs.mean(axis=0) if obs_mean is None else obs_mean
        obs_std = np.sqrt(allobs.var(axis=0) + 1e-8) if obs_std is None else obs_std
    return Demonstrations.from_episodes(episodes, obs_mean, obs_std, obs_clip, meta)


def write_demonstrations(cfg) -> dict:
    """Roll out an expert with deterministic actions and save its demonstrations.

    Parameters
    ----------
    cfg : DemosConfig
        The expert (default: the bundled one of ``env_id``), episode count, seed and
        output path (default ``runs/demos/<env_id>.npz``).

    Returns
    -------
    dict
        ``output`` (str), ``episodes`` (int), ``return_mean``, ``return_std`` (float),
        ``length_min`` (int), ``content_sha256`` (str, see
        :meth:`Demonstrations.content_sha256`).

    Raises
    ------
    ValueError
        If the expert was trained on another environment than ``cfg.env_id``.
    """
    import hashlib
    import time

    from .envs import make_env_group
    from .expert_files import bundled_expert_dir, evaluate_policy, load_expert
    from .threads import limit_threads

    cfg.validate()
    limit_threads(cfg.threads)
    source = Path(cfg.expert) if cfg.expert else bundled_expert_dir(cfg.env_id)
    expert = load_expert(source)
    if expert.env_id != cfg.env_id:
        raise ValueError(f"expert was trained on {expert.env_id!r}, env_id is {cfg.env_id!r}")
    envs = make_env_group(cfg.env_id, cfg.num_envs)
    t0 = time.perf_counter()
    batch = evaluate_policy(
        envs, expert.policy, expert.normalizer, cfg.episodes, cfg.seed, cfg.deterministic
    )
    envs.close()
    expert_file = source / "policy.pt" if source.is_dir() else source
    metadata = {
        "env_id": cfg.env_id,
        "episodes": cfg.episodes,
        "seed": cfg.seed,
        "deterministic": cfg.deterministic,
        "expert_file": expert_file.name,
        "expert_sha256": hashlib.sha256(expert_file.read_bytes()).hexdigest(),
        "return_mean": float(batch.returns.mean()),
        "return_std": float(batch.returns.std()),
        "length_mean": float(batch.lengths.mean()),
        "rollout_s": time.perf_counter() - t0,
        "observation_dtype": "float32",
    }
    demos = Demonstrations.from_batch(batch, expert.normalizer, metadata)
    output = Path(cfg.output) if cfg.output else Path("runs") / "demos" / f"{cfg.env_id}.npz"
    save_demonstrations(output, demos)
    return {
        "output": str(output),
        "episodes": demos.n_episodes,
        "return_mean": metadata["return_mean"],
        "return_std": metadata["return_std"],
        "length_min": int(batch.lengths.min()),
        "content_sha256": demos.content_sha256(),
    }


def main(cfg) -> int:
    """The ``demos`` command: write the demonstrations, print a JSON summary.

    Returns
    -------
    int
        0.
    """
    print(json.dumps(write_demonstrations(cfg), indent=2))
    return 0
