"""GAIL (Ho and Ermon 2016) on the shared imitation loop: a discriminator reward and TRPO.

Each iteration collects a batch, takes one pass of the discriminator (MLP 128-128 tanh,
sigmoid output, learner labelled 1) over it against as many expert pairs, gives every
learner pair the reward ``-log D(s, a)`` from the updated discriminator, divides the
rewards by their running standard deviation (clipped) and takes a TRPO step
(:mod:`occmatch_train.rewards.adversarial`, :mod:`occmatch_train.algos.common`). The
fixed-cost Sinkhorn distance of every batch is logged as ``sinkhorn_fixed``. The run
directory is SIL's, without ``sinkhorn.png``.
"""

from __future__ import annotations

from ..config import GAILConfig
from ..rewards import GAILReward
from ..run import columns_of
from .common import train_adversarial
from .results import print_result

__all__ = ["CHECKPOINT_FORMAT", "COLUMNS", "GAILConfig", "main", "train_gail"]

CHECKPOINT_FORMAT = "occmatch_train.gail-checkpoint/1"
#: The reward model's progress columns (AIRL's too: both discriminators log the same).
REWARD_COLUMNS = (*GAILReward.columns, "sinkhorn_fixed", "time_monitor_s")
REWARD_COLUMNS += ("reward_raw_mean", "reward_std")
COLUMNS = columns_of(REWARD_COLUMNS)


def train_gail(cfg: GAILConfig) -> dict:
    """Train (or resume) GAIL.

    Returns
    -------
    dict
        As :func:`~occmatch_train.algos.common.train_imitation`'s result.
    """

    def build(data, normalizer, agent, **kw):
        return GAILReward(data, normalizer, **kw)

    return train_adversarial(cfg, CHECKPOINT_FORMAT, REWARD_COLUMNS, build)


def main(cfg: GAILConfig) -> int:
    """The ``gail`` command: train, then print the result as JSON and the summary; returns 0."""
    return print_result(cfg, train_gail(cfg))
