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

from ..config import SILConfig
from ..rewards import ScaledReward, SinkhornReward
from ..run import columns_of
from ..run_summary import plot_sinkhorn
from .common import train_imitation
from .results import print_result

__all__ = ["CHECKPOINT_FORMAT", "COLUMNS", "SILConfig", "main", "sinkhorn_reward", "train_sil"]

CHECKPOINT_FORMAT = "occmatch_train.sil-checkpoint/1"
#: The reward model's progress columns, and all progress columns of a SIL run.
REWARD_COLUMNS = (*SinkhornReward.columns, "reward_raw_mean", "reward_std")
REWARD_COLUMNS += ("reward_raw_std", "reward_scaled_mean", "reward_clip_fraction")
COLUMNS = columns_of(REWARD_COLUMNS)


def sinkhorn_reward(cfg: SILConfig, expert, normalizer) -> ScaledReward:
    """SIL's reward model for ``cfg``: the Sinkhorn reward, scaled (``cfg.reward_scale``).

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
        reward_form=cfg.reward_form,
        horizon=cfg.horizon,
        pairing=cfg.expert_pairing,
        reward_cost=cfg.reward_cost,
    )
    factor = cfg.horizon / 2 if cfg.reward_scale == "fixed" else None
    return ScaledReward(model, clip=cfg.reward_clip, factor=factor, diagnostics=True)


def train_sil(cfg: SILConfig) -> dict:
    """Train (or resume) SIL; see the module docstring for the loop and the run directory.

    Returns
    -------
    dict
        ``run_dir`` (str), ``iteration`` (last finished, int), ``env_steps`` (int),
        ``wall_s`` (float), ``final_return_mean`` (training return of the last iteration,
        float or None), ``final_sinkhorn_fixed`` (float or None), ``evaluation`` (the
        final evaluation's summary, or None) and ``summary`` (its text, or None).
    """

    def make_reward(demos, expert, normalizer, agent):
        return sinkhorn_reward(cfg, expert.trajectories, normalizer)

    def plot(run, it):
        if cfg.plot_every and (it.index + 1) % cfg.plot_every == 0:
            plot_sinkhorn(run.rows, run.dir / "sinkhorn.png", title=run.label)

    run, result = train_imitation(
        cfg, CHECKPOINT_FORMAT, REWARD_COLUMNS, make_reward, after_iteration=plot
    )
    if run.rows:
        plot_sinkhorn(run.rows, run.dir / "sinkhorn.png", title=run.label)
    result["final_sinkhorn_fixed"] = run.rows[-1]["sinkhorn_fixed"] if run.rows else None
    return result


def main(cfg: SILConfig) -> int:
    """The ``sil`` command: train, then print the result as JSON and the summary; returns 0."""
    return print_result(cfg, train_sil(cfg))
