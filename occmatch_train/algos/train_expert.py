"""Train a TRPO expert on the environment's true reward.

The loop, top to bottom: collect whole episodes with the current policy (updating the
running observation statistics), one TRPO step on the environment rewards, log a row,
write the checkpoint. ``--resume`` continues with the next iteration, so a kill loses
at most the iteration in flight. Every ``snapshot_every`` iterations an expert file is
kept in ``snapshots/`` for model selection; :mod:`occmatch_train.expert_files` loads
and exports expert files.

Run directory layout::

    config.json        the full ExpertConfig
    progress.csv       one row per finished iteration (columns: ``COLUMNS``)
    progress.jsonl     the same rows as JSON objects
    checkpoint.pt      latest state (policy, value, value optimiser, normaliser, RNG)
    snapshots/iter_NNNNN.pt   expert files (policy + normaliser)
    policy.pt          the final policy as an expert file
    eval.json          final deterministic evaluation
"""

from __future__ import annotations

import json

import torch

from ..checkpoint import atomic_write_bytes
from ..config import ExpertConfig
from ..envs import RunningNormalizer, make_env_group
from ..expert_files import evaluate_policy
from ..rewards import EnvironmentReward
from ..rollout import episode_seed
from ..run import Run, columns_of
from ..threads import limit_threads
from ..trpo import TRPOAgent
from .common import run_iterations

__all__ = ["CHECKPOINT_FORMAT", "COLUMNS", "ExpertConfig", "main", "train_expert"]

CHECKPOINT_FORMAT = "occmatch_train.expert-checkpoint/1"
#: The progress columns of an expert run.
COLUMNS = columns_of(EnvironmentReward.columns)


def train_expert(cfg: ExpertConfig) -> dict:
    """Train (or resume) a TRPO expert; see the module docstring for the run directory.

    Returns
    -------
    dict
        ``run_dir`` (str), ``iteration`` (last finished, int), ``env_steps`` (int),
        ``wall_s`` (float), ``final_return_mean`` (training return of the last
        iteration, float or None) and ``eval`` (deterministic evaluation or None).
    """
    limit_threads(cfg.threads)
    run = Run.open(cfg, CHECKPOINT_FORMAT, columns=EnvironmentReward.columns)
    envs = make_env_group(cfg.env_id, cfg.num_envs)
    torch.manual_seed(cfg.seed)
    agent, reward = TRPOAgent(envs.obs_dim, envs.act_dim, cfg), EnvironmentReward()
    normalizer = RunningNormalizer(envs.obs_dim, clip=cfg.obs_clip)
    run.restore(agent, reward, normalizer=normalizer)
    run_iterations(run, envs, agent, reward, normalizer, cfg, update_normalizer=True)
    result = run.close(export_policy=True)
    result["eval"] = None
    if cfg.eval_episodes and run.rows and not run.finished:
        result["eval"] = _evaluate(cfg, envs, agent.policy, normalizer, run)
    envs.close()
    return result


def _evaluate(cfg: ExpertConfig, envs, policy, normalizer, run: Run) -> dict:
    """Deterministic episodes of the final policy under frozen statistics (eval.json)."""
    frozen = RunningNormalizer(envs.obs_dim, clip=cfg.obs_clip)
    frozen.load_state_dict(normalizer.state_dict())
    frozen.freeze()
    seed = episode_seed(cfg.seed, 10**6)
    batch = evaluate_policy(envs, policy, frozen, cfg.eval_episodes, seed)
    evaluation = {
        "episodes": cfg.eval_episodes,
        "deterministic": True,
        "return_mean": float(batch.returns.mean()),
        "return_std": float(batch.returns.std()),
        "length_mean": float(batch.lengths.mean()),
        "iteration": int(run.rows[-1]["iteration"]),
    }
    atomic_write_bytes(run.dir / "eval.json", (json.dumps(evaluation, indent=2) + "\n").encode())
    return evaluation


def main(cfg: ExpertConfig) -> int:
    """The ``expert`` command: train, then print the result as JSON.

    Returns
    -------
    int
        0.
    """
    print(json.dumps(train_expert(cfg), indent=2))
    return 0
