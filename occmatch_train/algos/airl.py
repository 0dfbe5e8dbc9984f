"""AIRL (Fu et al. 2018) on the shared imitation loop: ``f(s, a, s') - log pi`` and TRPO.

Each iteration collects a batch, takes one pass of the discriminator
``D = exp f / (exp f + pi(a|s))`` with ``f = g(s, a) + gamma h(s') - h(s)`` (``h(s') = 0``
after a termination, kept after a truncation) over it against as many expert
transitions, gives every learner transition the reward ``log D - log(1 - D) = f - log pi``
under the updated discriminator and the current policy, scales the rewards by their
running standard deviation (clipped) and takes a TRPO step. By default a termination
leads into a learned absorbing state (``--no-absorbing`` ends the episode with
``h(s') = 0`` instead; see :mod:`occmatch_train.rewards.adversarial`). ``--variant reference`` is
the SIL reference code's "AIRL" instead: a GAIL discriminator whose logit
``log D_E - log(1 - D_E)`` is clipped to +-10 and given a survival bonus of 11.
"""

from __future__ import annotations

from ..config import AIRLConfig
from ..rewards import AIRLReward, GAILReward
from ..run import columns_of
from .common import train_adversarial
from .gail import REWARD_COLUMNS
from .results import print_result

__all__ = ["CHECKPOINT_FORMAT", "COLUMNS", "AIRLConfig", "main", "train_airl"]

CHECKPOINT_FORMAT = "occmatch_train.airl-checkpoint/1"
COLUMNS = columns_of(REWARD_COLUMNS)


def train_airl(cfg: AIRLConfig) -> dict:
    """Train (or resume) AIRL (or the reference variant, ``cfg.variant``).

    Parameters
    ----------
    cfg : AIRLConfig
        Its ``variant`` ``"airl"`` trains an :class:`~occmatch_train.rewards.AIRLReward`
        (with an absorbing state where ``absorbing``), ``"reference"`` a
        :class:`~occmatch_train.rewards.GAILReward` of the clipped logit and bonus.

    Returns
    -------
    dict
        As :func:`~occmatch_train.algos.common.train_imitation`'s result.
    """

    def build(data, normalizer, agent, **kw):
        if cfg.variant == "reference":
            return GAILReward(data, normalizer, form="logit_bonus", **kw)
        return AIRLReward(
            data, normalizer, agent.policy, gamma=cfg.gamma, absorbing=cfg.absorbing, **kw
        )

    absorbing = cfg.absorbing and cfg.variant == "airl"
    return train_adversarial(cfg, CHECKPOINT_FORMAT, REWARD_COLUMNS, build, absorbing=absorbing)


def main(cfg: AIRLConfig) -> int:
    """The ``airl`` command: train, then print the result as JSON and the summary; returns 0."""
    return print_result(cfg, train_airl(cfg))
