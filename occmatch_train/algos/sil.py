"""Sinkhorn Imitation Learning (SIL, Algorithm 1 of the paper), learned or fixed cost.

One iteration, top to bottom:

1. collect whole learner episodes with the current policy (a step budget, every episode
   in flight finished); observations are normalised with the expert's frozen statistics;
2. :class:`~occmatch_train.rewards.SinkhornReward`: pair each episode with a random
   expert trajectory, solve every pair in one batched Sinkhorn call, compute the
   shaped rewards ``2 (2/L - c_i)`` from the critic *before* its step, take one critic
   step on ``-mean <P, C_w>`` (learned cost only), and monitor the fixed-cost distance;
3. divide the rewards by their running standard deviation and clip them
   (:class:`~occmatch_train.rewards.ScaledReward`);
4. one TRPO step of the policy and a value fit on those rewards.

With ``cost="fixed"`` (the paper's Table 4 ablation) step 2 uses the fixed cosine cost
on ``[normalised state, action]`` and takes no critic step.

Run directory layout::

    config.json      the full SILConfig
    expert_set.npz   the subsampled expert trajectories trained against
    progress.csv     one row per finished iteration (columns: ``COLUMNS``)
    progress.jsonl   the same rows as JSON objects
    checkpoint.pt    latest state (policy, value, critic, optimisers, reward scaler, RNG)
    policy.pt        final policy in the expert-file format
    sinkhorn.png     Sinkhorn distance and return during training
    evaluation.json  the paper's test protocol on the final policy (final_eval_episodes)
"""

from __future__ import annotations

import json

import torch

from ..config import SILConfig
from ..demos import load_demonstrations
from ..envs import make_env_group
from ..occupancy import make_expert_set, save_expert_set
from ..reports import plot_sinkhorn, sil_summary
from ..rewards import ScaledReward, SinkhornReward
from ..rollout import collect_episodes, episode_seed
from ..run import Run, columns_of
from ..trpo import TRPOAgent

__all__ = ["CHECKPOINT_FORMAT", "COLUMNS", "SILConfig", "main", "train_sil"]

CHECKPOINT_FORMAT = "occmatch_train.sil-checkpoint/1"
#: The reward model's progress columns, and all progress columns of a SIL run.
REWARD_COLUMNS = (*SinkhornReward.columns, "reward_raw_mean", "reward_std")
COLUMNS = columns_of(REWARD_COLUMNS)


def sinkhorn_reward(cfg: SILConfig, expert, normalizer) -> ScaledReward:
    """SIL's reward model for ``cfg``: the Sinkhorn reward, scaled and clipped.

    Returns
    -------
    ScaledReward
        Wrapping a :class:`~occmatch_train.rewards.SinkhornReward`.
    """
    model = SinkhornReward(
        expert,
        normalizer,
        cost=cfg.cost,
        seed=cfg.seed,
        critic_hidden=cfg.critic_hidden,
        critic_features=cfg.critic_features,
        critic_lr=cfg.critic_lr,
        reg=cfg.reg,
    )
    return ScaledReward(model, clip=cfg.reward_clip)


def train_sil(cfg: SILConfig) -> dict:
    """Train (or resume) SIL; see the module docstring for the loop and the run directory.

    Returns
    -------
    dict
        ``run_dir`` (str), ``iteration`` (last finished, int), ``env_steps`` (int),
        ``wall_s`` (float), ``final_return_mean`` (training return of the last iteration,
        float or None), ``final_sinkhorn_fixed`` (float or None) and ``evaluation``
        (the final evaluation's summary, or None).
    """
    torch.set_num_threads(cfg.threads)
    run = Run.open(cfg, CHECKPOINT_FORMAT, columns=REWARD_COLUMNS)
    envs = make_env_group(cfg.env_id, cfg.num_envs)
    demos = load_demonstrations(
        cfg.demos_path(), env_id=cfg.env_id, obs_dim=envs.obs_dim, act_dim=envs.act_dim
    )
    expert = make_expert_set(
        demos, cfg.demos_path(), cfg.trajectories, every=cfg.subsample_every, seed=cfg.seed
    )
    save_expert_set(run.dir, expert)
    normalizer = demos.normalizer()
    torch.manual_seed(cfg.seed)
    agent = TRPOAgent(envs.obs_dim, envs.act_dim, cfg)
    reward = sinkhorn_reward(cfg, expert.trajectories, normalizer)
    run.restore(agent, reward)
    for it in run.iterations():
        with it.phase("collect"):
            batch = collect_episodes(
                envs,
                agent.policy,
                normalizer,
                steps=cfg.steps_per_iteration,
                seed=episode_seed(cfg.seed, it.index),
                generator=agent.generator,
                update_normalizer=False,
            )
        with it.phase("reward"):
            stats = reward.update(batch, iteration=it.index)
        with it.phase("update"):
            stats |= agent.update(batch, reward.rewards(batch))
        run.log(it, batch, stats)
        run.checkpoint(it, agent, reward, normalizer=normalizer)
        if cfg.plot_every and (it.index + 1) % cfg.plot_every == 0:
            plot_sinkhorn(run.rows, run.dir / "sinkhorn.png", title=run.label)
    envs.close()
    result = run.close(export_policy=True)
    if run.rows:
        plot_sinkhorn(run.rows, run.dir / "sinkhorn.png", title=run.label)
    result["final_sinkhorn_fixed"] = run.rows[-1]["sinkhorn_fixed"] if run.rows else None
    result["evaluation"] = None
    if cfg.final_eval_episodes and run.rows and not run.finished:
        from ..evaluation import evaluate_run

        ev = evaluate_run(run.dir, episodes=cfg.final_eval_episodes, num_envs=cfg.num_envs)
        result["evaluation"], result["summary"] = sil_summary(cfg, ev)
    return result


def main(cfg: SILConfig) -> int:
    """The ``sil`` command: train, then print the result as JSON.

    Returns
    -------
    int
        0.
    """
    result = train_sil(cfg)
    summary = result.pop("summary", None)
    print(json.dumps(result, indent=2))
    if summary and cfg.progress:
        print(summary)
    return 0
