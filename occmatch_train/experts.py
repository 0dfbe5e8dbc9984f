"""Expert policies: loading, evaluation, export and the bundled experts.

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

from .checkpoint import atomic_write_bytes, load_checkpoint, save_checkpoint
from .envs import EnvGroup, RunningNormalizer, make_env_group
from .policies import GaussianPolicy
from .rollout import EpisodeBatch, collect_episodes

__all__ = [
    "EXPERT_FORMAT",
    "Expert",
    "bundled_expert_dir",
    "evaluate_policy",
    "export_expert",
    "load_expert",
]

EXPERT_FORMAT = "occmatch_train.expert/1"
_DATA = Path(__file__).resolve().parent / "data"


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
    """
    path = Path(path)
    if path.is_dir():
        path = path / "policy.pt"
    payload = load_checkpoint(path)
    missing = {"env_id", "hidden_sizes", "policy", "normalizer"} - set(payload)
    if missing:
        raise ValueError(f"{str(path)!r} is not an expert file: missing keys {sorted(missing)}")
    sd = payload["policy"]
    try:
        obs_dim = int(sd["mean_net.0.weight"].shape[1])
        act_dim = int(sd["log_std"].shape[0])
        policy = GaussianPolicy(obs_dim, act_dim, tuple(payload["hidden_sizes"]))
        policy.load_state_dict(sd)
    except (KeyError, RuntimeError) as exc:
        raise ValueError(f"{str(path)!r} holds an incompatible policy: {exc}") from exc
    normalizer = RunningNormalizer(obs_dim)
    normalizer.load_state_dict(payload["normalizer"])
    normalizer.freeze()
    policy.eval()
    info = {k: v for k, v in payload.items() if isinstance(v, (str, int, float, bool))}
    return Expert(str(payload["env_id"]), policy, normalizer, info)


def evaluate_policy(
    envs: EnvGroup,
    policy: GaussianPolicy,
    normalizer: RunningNormalizer,
    episodes: int,
    seed: int,
    deterministic: bool = True,
) -> EpisodeBatch:
    """Roll out ``episodes`` complete episodes without touching the normaliser.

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
