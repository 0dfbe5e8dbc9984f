"""Expert files: loading, evaluation, export (``export-expert``) and the bundled experts.

Training an expert is :mod:`occmatch_train.algos.train_expert`; this module reads and
writes the files it produces.

An *expert file* is a ``torch.save`` dict (loaded with ``weights_only=True``) holding
``format`` (``"occmatch_train.expert/1"``), ``env_id``, ``hidden_sizes``,
``policy`` (a :class:`~occmatch_train.policies.GaussianPolicy` state_dict) and
``normalizer`` (a frozen :class:`~occmatch_train.envs.RunningNormalizer` state). A
training checkpoint holds the same keys, so either can be loaded by :func:`load_expert`.
"""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .checkpoint import (
    EXPERT_FORMAT,
    atomic_write_bytes,
    load_checkpoint,
    load_state_dict_checked,
    require_keys,
    save_checkpoint,
)
from .config import DATA_DIR, config_values
from .envs import EnvGroup, RunningNormalizer, make_env_group
from .policies import GaussianPolicy
from .rollout import EpisodeBatch, collect_episodes
from .run_state import CONFIG_FILE, read_json, read_rows
from .threads import limit_threads

__all__ = [
    "EXPERT_FORMAT",
    "Expert",
    "bundled_expert_dir",
    "evaluate_policy",
    "export_expert",
    "load_expert",
    "main",
    "normalizer_from_checkpoint",
    "policy_from_checkpoint",
]

_DATA = DATA_DIR


@dataclass
class Expert:
    """A loaded expert: policy, frozen normaliser and the environment it was trained on."""

    env_id: str
    policy: GaussianPolicy
    normalizer: RunningNormalizer
    info: dict


def bundled_expert_dir(env_id: str) -> Path:
    """Directory of the expert shipped with the package for ``env_id``.

    Returns
    -------
    pathlib.Path
        ``occmatch_train/data/<env id in lower case>``; contains ``policy.pt``,
        ``normalizer.npz``, ``demos.npz`` and ``expert.json``.

    Raises
    ------
    ValueError
        If no expert is bundled for ``env_id``.
    """
    path = _DATA / env_id.lower()
    if not (path / "policy.pt").is_file():
        available = sorted(p.parent.name for p in _DATA.glob("*/policy.pt"))
        raise ValueError(f"no bundled expert for env_id {env_id!r}; available: {available}")
    return path


def load_expert(path: str | os.PathLike) -> Expert:
    """Load an expert file, a training checkpoint, or a directory holding ``policy.pt``.

    Returns
    -------
    Expert
        The policy in eval mode and its normaliser, frozen.

    Raises
    ------
    FileNotFoundError
        If the file does not exist.
    ValueError
        If it is not a checkpoint, lacks a key, or its policy or normaliser state does
        not fit (the message names the file and the key or parameter).
    """
    path = Path(path)
    if path.is_dir():
        path = path / "policy.pt"
    payload = load_checkpoint(path)
    require_keys(payload, ["env_id", "hidden_sizes", "policy", "normalizer"], path)
    if not isinstance(payload["env_id"], str):
        raise ValueError(
            f"checkpoint {str(path)!r}: env_id must be a string, got {payload['env_id']!r}"
        )
    policy = policy_from_checkpoint(payload, path)
    normalizer = normalizer_from_checkpoint(payload, policy.obs_dim, path)
    policy.eval()
    info = {k: v for k, v in payload.items() if isinstance(v, (str, int, float, bool))}
    return Expert(str(payload["env_id"]), policy, normalizer, info)


def evaluate_policy(
    envs: EnvGroup,
    policy,
    normalizer: RunningNormalizer | None,
    episodes: int,
    seed: int,
    deterministic: bool = True,
    action_noise: float = 0.0,
    generator=None,
) -> EpisodeBatch:
    """Roll out ``episodes`` complete episodes without touching the normaliser.

    ``policy`` is a :class:`~occmatch_train.policies.GaussianPolicy` acting on
    observations normalised by ``normalizer``, or a policy of another library
    (:func:`occmatch_train.policy_files.load_policy`) with ``normalizer`` None, acting on
    the raw observations. ``deterministic`` acts with the policy mean (else samples from
    the policy);
    ``action_noise`` adds Gaussian noise of that share of the action half-range
    (:func:`~occmatch_train.rollout.collect_episodes`); ``generator`` (a
    ``torch.Generator``) seeds the policy's own noise when it samples.

    Returns
    -------
    EpisodeBatch
        ``episodes`` episodes; ``batch.returns`` has shape (episodes,).
    """
    return collect_episodes(
        envs,
        policy,
        normalizer,
        episodes=episodes,
        seed=seed,
        deterministic=deterministic,
        update_normalizer=False,
        action_noise=action_noise,
        generator=generator,
    )


def export_expert(
    checkpoint: str | os.PathLike,
    output_dir: str | os.PathLike,
    *,
    episodes: int = 50,
    seed: int = 12345,
    num_envs: int = 8,
    provenance: dict | None = None,
) -> dict:
    """Export a checkpoint's policy and frozen statistics, with a measured return.

    Writes ``policy.pt`` (expert file), ``normalizer.npz`` (``mean``, ``std``, ``clip``)
    and ``expert.json`` (measured return over ``episodes`` deterministic episodes plus
    ``provenance``) into ``output_dir``.

    Returns
    -------
    dict
        The contents of ``expert.json``.
    """
    expert = load_expert(checkpoint)
    envs = make_env_group(expert.env_id, num_envs)
    batch = evaluate_policy(envs, expert.policy, expert.normalizer, episodes, seed)
    envs.close()
    out = Path(output_dir)
    out.mkdir(parents=True, exist_ok=True)
    save_checkpoint(
        out / "policy.pt",
        {
            "format": EXPERT_FORMAT,
            "env_id": expert.env_id,
            "hidden_sizes": _hidden_sizes(expert.policy),
            "policy": expert.policy.state_dict(),
            "normalizer": expert.normalizer.state_dict(),
        },
    )
    norm = expert.normalizer
    buf = io.BytesIO()
    np.savez(buf, mean=norm.mean, std=norm.std, clip=np.float64(norm.clip))
    atomic_write_bytes(out / "normalizer.npz", buf.getvalue())
    record = {
        "env_id": expert.env_id,
        "evaluation": {
            "episodes": int(episodes),
            "seed": int(seed),
            "deterministic": True,
            "return_mean": float(batch.returns.mean()),
            "return_std": float(batch.returns.std()),
            "return_min": float(batch.returns.min()),
            "length_mean": float(batch.lengths.mean()),
        },
        "provenance": provenance or {},
    }
    atomic_write_bytes(out / "expert.json", (json.dumps(record, indent=2) + "\n").encode())
    return record


def _hidden_sizes(policy: GaussianPolicy) -> list[int]:
    return [m.out_features for m in policy.mean_net if isinstance(m, torch.nn.Linear)][:-1]


def policy_from_checkpoint(
    payload: dict, path: str | os.PathLike, key: str = "policy"
) -> GaussianPolicy:
    """Build a :class:`GaussianPolicy` from a checkpoint's ``hidden_sizes`` and state dict.

    The observation and action dimensions are read from the state dict
    (``mean_net.0.weight`` and ``log_std``); the network is built with
    ``payload["hidden_sizes"]`` and loaded with
    :func:`~occmatch_train.checkpoint.load_state_dict_checked`.

    Parameters
    ----------
    payload : dict
        A loaded expert file or training checkpoint.
    path : path-like
        The file it was loaded from, for the messages.
    key : str
        The key of the policy state dict.

    Returns
    -------
    GaussianPolicy
        In training mode, with the saved parameters.

    Raises
    ------
    ValueError
        If ``hidden_sizes`` or ``key`` is missing, ``hidden_sizes`` is not a list of
        positive ints, or the state dict does not fit the network (the message names the
        file and the parameter).
    """
    require_keys(payload, ["hidden_sizes", key], path)
    where = f"checkpoint {str(path)!r}"
    hidden = payload["hidden_sizes"]
    if not isinstance(hidden, (list, tuple)) or not all(
        isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in hidden
    ):
        raise ValueError(f"{where}: hidden_sizes must be a list of positive ints, got {hidden!r}")
    sd = payload[key]
    require_keys(sd, ["mean_net.0.weight", "log_std"], path, key)
    first, log_std = sd["mean_net.0.weight"], sd["log_std"]
    if not (isinstance(first, torch.Tensor) and first.ndim == 2 and first.shape[1] >= 1):
        raise ValueError(f"{where}, {key}: 'mean_net.0.weight' must be a 2-D tensor")
    if not (isinstance(log_std, torch.Tensor) and log_std.ndim == 1 and log_std.numel() >= 1):
        raise ValueError(f"{where}, {key}: 'log_std' must be a non-empty 1-D tensor")
    policy = GaussianPolicy(int(first.shape[1]), int(log_std.shape[0]), tuple(hidden))
    try:
        load_state_dict_checked(policy, sd, key, path)
    except ValueError as exc:
        raise ValueError(f"{exc} (network built with hidden_sizes {list(hidden)})") from exc
    return policy


def normalizer_from_checkpoint(
    payload: dict, obs_dim: int, path: str | os.PathLike, key: str = "normalizer"
) -> RunningNormalizer:
    """The frozen observation normaliser stored in a checkpoint.

    Parameters
    ----------
    payload : dict
        A loaded expert file or training checkpoint.
    obs_dim : int
        The observation dimension the normaliser must have.
    path : path-like
        The file it was loaded from, for the messages.
    key : str
        The key of the normaliser state.

    Returns
    -------
    RunningNormalizer
        Frozen.

    Raises
    ------
    ValueError
        If the state is missing, lacks a statistic, has the wrong dimension or holds a
        value that is not a number (the message names the file and ``key``).
    """
    require_keys(payload, [key], path)
    normalizer = RunningNormalizer(obs_dim)
    load_state_dict_checked(normalizer, payload[key], key, path)
    normalizer.freeze()
    return normalizer


def _snapshot_provenance(path: Path, iteration) -> dict:
    """For a snapshot in ``RUN_DIR/snapshots/``: its run's config, and the environment
    steps and logged seconds of its iteration (from the run's progress log)."""
    run_dir = path.parent.parent
    if path.parent.name != "snapshots" or not (run_dir / CONFIG_FILE).is_file():
        return {}
    out = {}
    saved = read_json(run_dir / CONFIG_FILE)
    if saved is None:
        return {}
    out["config"] = saved
    try:
        rows = read_rows(run_dir)
    except (OSError, ValueError):
        rows = []
    for row in rows:
        if (
            iteration is not None
            and row.get("iteration") is not None
            and int(row["iteration"]) == int(iteration)
        ):
            out["env_steps"] = int(row["env_steps"])
            out["wall_s"] = float(row["wall_s"])
    return out


def main(cfg) -> int:
    """The ``export-expert`` command: export a checkpoint with its measured return.

    ``cfg`` is an :class:`~occmatch_train.config.ExportExpertConfig`; the evaluation of
    the exported policy is printed as JSON.

    Returns
    -------
    int
        0.
    """
    import hashlib

    cfg.validate()
    limit_threads(cfg.threads)
    info = load_expert(cfg.checkpoint).info
    provenance = {k: v for k, v in info.items() if k in ("iteration", "env_steps", "wall_s")}
    if "config" in info:
        provenance["config"] = json.loads(info["config"])
    else:
        provenance.update(_snapshot_provenance(Path(cfg.checkpoint), info.get("iteration")))
    provenance["source_sha256"] = hashlib.sha256(Path(cfg.checkpoint).read_bytes()).hexdigest()
    options = config_values(cfg, ("episodes", "seed", "num_envs"))
    record = export_expert(cfg.checkpoint, cfg.output, provenance=provenance, **options)
    print(json.dumps(record["evaluation"], indent=2))
    return 0
