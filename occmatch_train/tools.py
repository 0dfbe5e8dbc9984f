"""Commands around experts: ``export-expert`` and ``demos``.

``export-expert`` turns a training checkpoint (or snapshot) into a small expert directory
(``policy.pt``, ``normalizer.npz``, ``expert.json`` with a measured return);
``demos`` rolls an expert out with deterministic (mean) actions and writes a
demonstrations file (:mod:`occmatch_train.demos`).
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from .cli import register_command
from .demos import Demonstrations, save_demonstrations
from .envs import make_env_group
from .experts import bundled_expert_dir, evaluate_policy, export_expert, load_expert

__all__ = ["DemosConfig", "ExportExpertConfig", "write_demonstrations"]


def _help(text: str, aliases: tuple[str, ...] = (), **kw):
    return field(metadata={"help": text, "aliases": aliases}, **kw)


@dataclass
class DemosConfig:
    """Roll out an expert with deterministic actions and write a demonstrations .npz."""

    env_id: str = _help(
        "Gymnasium environment id (alias --env); must match the expert.",
        default="Hopper-v5",
        aliases=("--env",),
    )
    expert: str | None = _help(
        "Expert file, expert directory or training checkpoint (default: the bundled "
        "expert for env_id).",
        default=None,
    )
    episodes: int = _help("Number of demonstration episodes.", default=32)
    seed: int = _help("Base seed of the episode resets.", default=1)
    num_envs: int = _help("Environments stepped in process per policy call.", default=8)
    output: str | None = _help("Output .npz path (default: runs/demos/<env_id>.npz).", default=None)
    deterministic: bool = _help("Act with the policy mean (the reference's choice).", default=True)
    threads: int = _help("torch CPU threads.", default=1)

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        for name in ("episodes", "num_envs", "threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"invalid demos setting {name}={getattr(self, name)!r}")


@dataclass
class ExportExpertConfig:
    """Export a checkpoint's policy and statistics with its measured deterministic return."""

    checkpoint: str | None = _help(
        "Training checkpoint, snapshot or expert file to export (required).", default=None
    )
    output: str | None = _help("Output directory (required).", default=None)
    episodes: int = _help("Deterministic evaluation episodes.", default=50)
    seed: int = _help("Base seed of the evaluation resets.", default=12345)
    num_envs: int = _help("Environments stepped in process per policy call.", default=8)
    threads: int = _help("torch CPU threads.", default=1)

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        if not self.checkpoint:
            raise ValueError("checkpoint is required")
        if not self.output:
            raise ValueError("output is required")
        for name in ("episodes", "num_envs", "threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"invalid export-expert setting {name}={getattr(self, name)!r}")


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def write_demonstrations(cfg: DemosConfig) -> dict:
    """Run the ``demos`` command.

    Returns
    -------
    dict
        ``output`` (str), ``episodes`` (int), ``return_mean``, ``return_std`` (float),
        ``length_min`` (int).
    """
    import torch

    cfg.validate()
    torch.set_num_threads(cfg.threads)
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
        "expert_sha256": _sha256(expert_file),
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
    }


@register_command("demos", DemosConfig, "Write expert demonstrations (.npz).")
def _run_demos(cfg: DemosConfig) -> int:
    print(json.dumps(write_demonstrations(cfg), indent=2))
    return 0


@register_command(
    "export-expert", ExportExpertConfig, "Export a checkpoint as an expert directory."
)
def _run_export(cfg: ExportExpertConfig) -> int:
    import torch

    cfg.validate()
    torch.set_num_threads(cfg.threads)
    info = load_expert(cfg.checkpoint).info
    provenance = {k: v for k, v in info.items() if k in ("iteration", "env_steps", "wall_s")}
    if "config" in info:
        provenance["config"] = json.loads(info["config"])
    provenance["source_sha256"] = _sha256(Path(cfg.checkpoint))
    record = export_expert(
        cfg.checkpoint,
        cfg.output,
        episodes=cfg.episodes,
        seed=cfg.seed,
        num_envs=cfg.num_envs,
        provenance=provenance,
    )
    print(json.dumps(record["evaluation"], indent=2))
    return 0
