"""Reward models: one batch-level interface for experts, SIL and the baselines.

A reward model turns a whole :class:`~occmatch_train.rollout.EpisodeBatch` into one
reward per sample. The interface is batch-level because SIL's reward of a sample depends
on its whole episode (through the transport plan against an expert trajectory). Every
training loop calls it the same way::

    stats = reward.update(batch, iteration=it)     # learn (critic or discriminator step)
    stats |= agent.update(batch, reward.rewards(batch))

Models:

- :class:`EnvironmentReward`: the environment's reward (experts);
- :class:`SinkhornReward`: SIL's reward proxy, with a learned (adversarial critic) or
  a fixed cosine cost;
- :class:`GAILReward`: GAIL's discriminator reward (and the reference code's logit form);
- :class:`AIRLReward`: AIRL's ``f(s, a, s') - log pi(a|s)``;
- :class:`MonitoredReward`: any model plus the fixed-cost Sinkhorn distance of each batch
  (the paper's training-time metric, logged by the baselines as by SIL);
- :class:`ScaledReward`: any model's rewards divided by a running standard deviation
  and clipped (:class:`RewardScaler`).

Each model names the progress columns its ``update`` statistics fill (``columns``) and
checkpoints its state as top-level entries of the run's checkpoint (``state_dict`` /
``load_state_dict`` on that payload).
"""

from .adversarial import AIRLReward, GAILReward, expert_transitions
from .base import (
    BatchRewardModel,
    EnvironmentReward,
    RewardModel,
    RewardScaler,
    ScaledReward,
    check_rewards,
)
from .sinkhorn import MonitoredReward, SinkhornReward, make_critic

__all__ = [
    "AIRLReward",
    "BatchRewardModel",
    "EnvironmentReward",
    "GAILReward",
    "MonitoredReward",
    "RewardModel",
    "RewardScaler",
    "ScaledReward",
    "SinkhornReward",
    "check_rewards",
    "expert_transitions",
    "make_critic",
]
