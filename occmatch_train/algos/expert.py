"""TRPO expert on the environment's true reward.

The loop, top to bottom: collect whole episodes with the current policy (updating the
running observation statistics), run one :func:`~occmatch_train.trpo.trpo_update` on the
environment rewards, append a row to ``progress.csv``, write ``checkpoint.pt``
atomically. ``--resume`` reloads ``checkpoint.pt`` and continues with the next
iteration, so a kill loses at most the iteration in flight. Every ``snapshot_every``
iterations a small expert file is also kept in ``snapshots/``.

Run directory layout::

    config.json        the full ExpertConfig
    progress.csv       one row per finished iteration
    checkpoint.pt      latest state (policy, value, value optimiser, normaliser, RNG)
    snapshots/iter_NNNNN.pt   expert files (policy + normaliser) for model selection
    eval.json          final deterministic evaluation
"""

from __future__ import annotations

import csv
import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch

from ..checkpoint import atomic_write_bytes, load_checkpoint, save_checkpoint
from ..cli import config_from_json, config_to_json, register_command
from ..envs import RunningNormalizer, make_env_group
from ..experts import EXPERT_FORMAT, evaluate_policy
from ..policies import GaussianPolicy, ValueFunction
from ..rewards import EnvironmentReward, check_rewards
from ..rollout import collect_episodes, episode_seed
from ..trpo import TRPOConfig, make_value_optimizer, trpo_update

__all__ = ["CSV_FIELDS", "ExpertConfig", "train_expert"]


def _help(text: str, aliases: tuple[str, ...] = (), **kw):
    return field(metadata={"help": text, "aliases": aliases}, **kw)


@dataclass
class ExpertConfig(TRPOConfig):
    """Train a TRPO expert on the environment reward (writes a run directory)."""

    # Overrides of TRPOConfig defaults for experts (the reference's expert gamma).
    gamma: float = _help("Discount factor for GAE and value targets.", default=0.995)
    max_kl: float = _help("Trust-region bound on the mean KL(old || new).", default=0.02)
    fvp_subsample: int = _help(
        "Use every k-th sample for the Fisher-vector product (1 = all samples).", default=5
    )
    env_id: str = _help(
        "Gymnasium environment id (alias --env).", default="Hopper-v5", aliases=("--env",)
    )
    seed: int = _help("Seed for network initialisation, action noise and resets.", default=0)
    num_envs: int = _help("Environments stepped in process per policy call.", default=8)
    iterations: int = _help("Number of TRPO iterations.", default=50)
    steps_per_iteration: int = _help(
        "Minimum environment steps per iteration (whole episodes are finished).", default=10000
    )
    hidden_sizes: tuple[int, ...] = _help(
        "Hidden layer sizes of the policy and value MLPs.", default=(128, 128)
    )
    obs_clip: float = _help("Clip normalised observations to +-obs_clip.", default=5.0)
    run_dir: str | None = _help(
        "Run directory (default: runs/expert/<env_id>-seed<seed>).", default=None
    )
    resume: bool = _help("Continue from run_dir/checkpoint.pt if it exists.", default=False)
    snapshot_every: int = _help("Keep an expert snapshot every k iterations (0 = off).", default=10)
    eval_episodes: int = _help(
        "Deterministic evaluation episodes after training (0 = skip).", default=10
    )
    threads: int = _help("torch CPU threads (1 is fastest for stepping).", default=1)
    progress: bool = _help("Show a progress bar.", default=True)

    PRESETS: ClassVar[dict[str, dict]] = {
        "small": {"iterations": 400, "steps_per_iteration": 20000, "max_kl": 0.03},
        "paper": {
            "iterations": 500,
            "steps_per_iteration": 50000,
            "gamma": 0.995,
            "lam": 0.97,
            "max_kl": 0.1,
            "fvp_subsample": 1,
        },
    }

    #: Fields that may differ when resuming (they do not change the training state).
    RUN_CONTROL = ("iterations", "resume", "progress", "threads", "eval_episodes", "snapshot_every")

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        super().validate()
        checks = {
            "num_envs": self.num_envs >= 1,
            "iterations": self.iterations >= 0,
            "steps_per_iteration": self.steps_per_iteration >= 1,
            "hidden_sizes": len(self.hidden_sizes) >= 1 and min(self.hidden_sizes) >= 1,
            "obs_clip": self.obs_clip > 0,
            "snapshot_every": self.snapshot_every >= 0,
            "eval_episodes": self.eval_episodes >= 0,
            "threads": self.threads >= 1,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"invalid expert setting {name}={getattr(self, name)!r}")

    def resolved_run_dir(self) -> Path:
        """The run directory.

        Returns
        -------
        pathlib.Path
            ``run_dir``, or ``runs/expert/<env_id>-seed<seed>`` when it is None.
        """
        if self.run_dir:
            return Path(self.run_dir)
        return Path("runs") / "expert" / f"{self.env_id}-seed{self.seed}"

    def trpo(self) -> TRPOConfig:
        """The TRPO part of this config.

        Returns
        -------
        TRPOConfig
        """
        names = [f.name for f in dataclasses.fields(TRPOConfig)]
        return TRPOConfig(**{n: getattr(self, n) for n in names})


CSV_FIELDS = (
    "iteration",
    "env_steps",
    "episodes",
    "return_mean",
    "return_std",
    "return_min",
    "return_max",
    "length_mean",
    "kl",
    "step_fraction",
    "entropy",
    "value_loss",
    "explained_variance",
    "collect_s",
    "update_s",
    "wall_s",
)


def _state(cfg, it, steps, wall, policy, value_fn, v_opt, normalizer, gen) -> dict:
    return {
        "format": "occmatch_train.expert-checkpoint/1",
        "env_id": cfg.env_id,
        "hidden_sizes": list(cfg.hidden_sizes),
        "config": config_to_json(cfg),
        "iteration": it,
        "env_steps": steps,
        "wall_s": wall,
        "policy": policy.state_dict(),
        "value": value_fn.state_dict(),
        "value_optimizer": None if v_opt is None else v_opt.state_dict(),
        "normalizer": normalizer.state_dict(),
        "torch_rng": gen.get_state(),
    }


def _check_resume_config(saved: ExpertConfig, cfg: ExpertConfig) -> None:
    diffs = [
        f"{f.name}: checkpoint {getattr(saved, f.name)!r} vs given {getattr(cfg, f.name)!r}"
        for f in dataclasses.fields(ExpertConfig)
        if f.name not in ExpertConfig.RUN_CONTROL and getattr(saved, f.name) != getattr(cfg, f.name)
    ]
    if diffs:
        raise ValueError("resume config differs from the checkpoint's: " + "; ".join(diffs))


def _complete(row: dict) -> bool:
    """A CSV row is complete when every column is present and the iteration parses."""
    if any(row.get(k) in (None, "") for k in CSV_FIELDS):
        return False
    return row["iteration"].isdigit()


def _truncate_csv(path: Path, last_iteration: int) -> None:
    """Keep only CSV rows with iteration <= last_iteration (drop the iteration in flight)."""
    if not path.exists():
        return
    with path.open(newline="") as f:
        rows = [
            r for r in csv.DictReader(f) if _complete(r) and int(r["iteration"]) <= last_iteration
        ]
    text = ",".join(CSV_FIELDS) + "\n"
    text += "".join(",".join(r[k] for k in CSV_FIELDS) + "\n" for r in rows)
    atomic_write_bytes(path, text.encode())


def train_expert(cfg: ExpertConfig) -> dict:
    """Train (or resume) a TRPO expert; see the module docstring for the run directory.

    Returns
    -------
    dict
        ``run_dir`` (str), ``iteration`` (last finished, int), ``env_steps`` (int),
        ``final_return_mean`` (training return of the last iteration, float or None) and
        ``eval`` (deterministic evaluation dict or None).
    """
    cfg.validate()
    torch.set_num_threads(cfg.threads)
    run_dir = cfg.resolved_run_dir()
    run_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = run_dir / "checkpoint.pt"
    csv_path = run_dir / "progress.csv"

    envs = make_env_group(cfg.env_id, cfg.num_envs)
    torch.manual_seed(cfg.seed)
    policy = GaussianPolicy(envs.obs_dim, envs.act_dim, cfg.hidden_sizes)
    value_fn = ValueFunction(envs.obs_dim, cfg.hidden_sizes)
    v_opt = make_value_optimizer(value_fn, cfg)
    normalizer = RunningNormalizer(envs.obs_dim, clip=cfg.obs_clip)
    gen = torch.Generator().manual_seed(cfg.seed)
    start, steps, wall = 0, 0, 0.0

    if ckpt_path.exists() and not cfg.resume:
        raise ValueError(
            f"run_dir {str(run_dir)!r} already holds a checkpoint; pass resume=True "
            "(--resume) to continue it or choose another run_dir"
        )
    if cfg.resume and ckpt_path.exists():
        state = load_checkpoint(ckpt_path)
        _check_resume_config(config_from_json(ExpertConfig, state["config"]), cfg)
        policy.load_state_dict(state["policy"])
        value_fn.load_state_dict(state["value"])
        if v_opt is not None:
            v_opt.load_state_dict(state["value_optimizer"])
        normalizer.load_state_dict(state["normalizer"])
        gen.set_state(state["torch_rng"])
        start = int(state["iteration"]) + 1
        steps, wall = int(state["env_steps"]), float(state["wall_s"])
        _truncate_csv(csv_path, start - 1)
    else:
        atomic_write_bytes(csv_path, (",".join(CSV_FIELDS) + "\n").encode())
    atomic_write_bytes(run_dir / "config.json", (config_to_json(cfg) + "\n").encode())

    trpo_cfg = cfg.trpo()
    reward_model = EnvironmentReward()
    bar = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.iterations, initial=start, desc=f"expert {cfg.env_id}")
    last_return = None
    for it in range(start, cfg.iterations):
        t0 = time.perf_counter()
        batch = collect_episodes(
            envs,
            policy,
            normalizer,
            steps=cfg.steps_per_iteration,
            seed=episode_seed(cfg.seed, it),
            generator=gen,
        )
        t1 = time.perf_counter()
        rewards = check_rewards(batch, reward_model.rewards(batch))
        stats = trpo_update(policy, value_fn, batch, rewards, trpo_cfg, v_opt, gen)
        t2 = time.perf_counter()
        steps += batch.n_steps
        wall += t2 - t0
        last_return = float(batch.returns.mean())
        row = {
            "iteration": it,
            "env_steps": steps,
            "episodes": len(batch),
            "return_mean": last_return,
            "return_std": float(batch.returns.std()),
            "return_min": float(batch.returns.min()),
            "return_max": float(batch.returns.max()),
            "length_mean": float(batch.lengths.mean()),
            "kl": stats["kl"],
            "step_fraction": stats["step_fraction"],
            "entropy": stats["entropy"],
            "value_loss": stats["value_loss"],
            "explained_variance": stats["explained_variance"],
            "collect_s": t1 - t0,
            "update_s": t2 - t1,
            "wall_s": wall,
        }
        with csv_path.open("a") as f:
            f.write(",".join(_fmt(row[k]) for k in CSV_FIELDS) + "\n")
        save_checkpoint(
            ckpt_path, _state(cfg, it, steps, wall, policy, value_fn, v_opt, normalizer, gen)
        )
        if cfg.snapshot_every and (it + 1) % cfg.snapshot_every == 0:
            save_checkpoint(
                run_dir / "snapshots" / f"iter_{it:05d}.pt",
                {
                    "format": EXPERT_FORMAT,
                    "env_id": cfg.env_id,
                    "hidden_sizes": list(cfg.hidden_sizes),
                    "iteration": it,
                    "policy": policy.state_dict(),
                    "normalizer": normalizer.state_dict(),
                },
            )
        if bar is not None:
            bar.update(1)
            bar.set_postfix(ret=f"{last_return:.0f}", len=f"{row['length_mean']:.0f}")
    if bar is not None:
        bar.close()

    evaluation = None
    if cfg.eval_episodes and ckpt_path.exists():
        frozen = RunningNormalizer(envs.obs_dim, clip=cfg.obs_clip)
        frozen.load_state_dict(normalizer.state_dict())
        frozen.freeze()
        batch = evaluate_policy(
            envs, policy, frozen, cfg.eval_episodes, episode_seed(cfg.seed, 10**6)
        )
        evaluation = {
            "episodes": cfg.eval_episodes,
            "deterministic": True,
            "return_mean": float(batch.returns.mean()),
            "return_std": float(batch.returns.std()),
            "length_mean": float(batch.lengths.mean()),
            "iteration": cfg.iterations - 1,
        }
        text = json.dumps(evaluation, indent=2) + "\n"
        atomic_write_bytes(run_dir / "eval.json", text.encode())
    envs.close()
    return {
        "run_dir": str(run_dir),
        "iteration": max(start, cfg.iterations) - 1,
        "env_steps": steps,
        "final_return_mean": last_return,
        "eval": evaluation,
    }


def _fmt(v) -> str:
    if isinstance(v, bool):
        return str(int(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return f"{float(v):.6g}"


@register_command("expert", ExpertConfig, "Train a TRPO expert on the true reward.")
def _run(cfg: ExpertConfig) -> int:
    result = train_expert(cfg)
    print(json.dumps(result, indent=2))
    return 0
