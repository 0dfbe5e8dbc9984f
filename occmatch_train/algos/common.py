"""The iteration every TRPO-trained algorithm runs, and the loop of the imitation learners.

:func:`trpo_iteration` is one iteration, three timed phases::

    collect  whole episodes with the current policy (a step budget, every episode in
             flight finished)
    reward   reward.update(batch, iteration): the reward model learns from the batch
             and computes its rewards (SIL's critic step, a discriminator pass, nothing
             for the environment reward)
    update   agent.update(batch, reward.rewards(batch)): one TRPO step and a value fit

:func:`train_imitation` is the whole run of an imitation learner (SIL, GAIL, AIRL), which
differ only in their reward model::

    run = Run.open(cfg)                        # or resume; refuses a mismatched config
    demos, expert set, frozen normaliser       # the expert set is written to the run
    agent, reward = TRPOAgent(...), make_reward(...)
    optional behavioural-cloning start         # --init-from-bc, before iteration 0
    or a given policy                          # --init-policy FILE
    for it in run.iterations():
        batch, stats = trpo_iteration(it, ...)
        run.log(it, batch, stats); run.checkpoint(it, agent, reward)
    policy.pt, evaluation.json and a summary beside the expert
"""

from __future__ import annotations

import json
from collections.abc import Callable

import torch

from ..checkpoint import atomic_write_bytes
from ..demos import load_demonstrations
from ..envs import make_env_group
from ..occupancy import save_expert_set, training_expert_set
from ..rollout import collect_episodes, episode_seed
from ..run import Iteration, Run
from ..threads import limit_threads
from ..trpo import TRPOAgent
from .initial_policy import pretrain, warm_start
from .results import final_evaluation

__all__ = [
    "discriminator_reward",
    "run_iterations",
    "train_adversarial",
    "train_imitation",
    "trpo_iteration",
]


def trpo_iteration(it: Iteration, envs, agent, reward, normalizer, cfg, *, update_normalizer):
    """Collect a batch, update the reward model, take a TRPO step (see the module doc).

    Parameters
    ----------
    it : Iteration
        Its phases ``collect``, ``reward`` and ``update`` are timed.
    envs : EnvGroup
    agent : TRPOAgent
    reward : RewardModel
    normalizer : RunningNormalizer
    cfg : TrainConfig
        ``steps_per_iteration`` and ``seed`` (episode resets ``episode_seed(seed, it)``).
    update_normalizer : bool
        Whether collection updates the observation statistics (experts) or keeps them
        frozen (imitation learners use the expert's).

    Returns
    -------
    batch : EpisodeBatch
    stats : dict
        The reward model's statistics and :func:`~occmatch_train.trpo.trpo_update`'s.
    """
    with it.phase("collect"):
        batch = collect_episodes(
            envs,
            agent.policy,
            normalizer,
            steps=cfg.steps_per_iteration,
            seed=episode_seed(cfg.seed, it.index),
            generator=agent.generator,
            update_normalizer=update_normalizer,
        )
    with it.phase("reward"):
        stats = reward.update(batch, iteration=it.index)
    with it.phase("update"):
        stats |= agent.update(batch, reward.rewards(batch))
    return batch, stats


def run_iterations(
    run: Run,
    envs,
    agent,
    reward,
    normalizer,
    cfg,
    *,
    update_normalizer: bool,
    after_iteration: Callable | None = None,
) -> None:
    """Run the iterations left to ``run``: each a :func:`trpo_iteration`, logged, checkpointed.

    After every ``cfg.snapshot_every`` iterations (0 = never) the policy is also kept as
    the expert file ``snapshots/iter_NNNNN.pt`` (:meth:`Run.export_policy`, N the
    iteration's index).

    Parameters
    ----------
    run : Run
    envs, agent, reward, normalizer, cfg, update_normalizer
        As for :func:`trpo_iteration`.
    after_iteration : callable, optional
        ``after_iteration(run, it)`` after each iteration's checkpoint and snapshot.

    Returns
    -------
    None
        The run's rows and checkpoint hold the result.
    """
    for it in run.iterations():
        batch, stats = trpo_iteration(
            it, envs, agent, reward, normalizer, cfg, update_normalizer=update_normalizer
        )
        run.log(it, batch, stats)
        run.checkpoint(it, agent, reward, normalizer=normalizer)
        if cfg.snapshot_every and (it.index + 1) % cfg.snapshot_every == 0:
            snapshot = run.dir / "snapshots" / f"iter_{it.index:05d}.pt"
            weights, statistics = agent.policy.state_dict(), normalizer.state_dict()
            run.export_policy(snapshot, weights, statistics, it.index)
        if after_iteration is not None:
            after_iteration(run, it)


def train_imitation(
    cfg,
    fmt: str,
    reward_columns: tuple[str, ...],
    make_reward: Callable,
    *,
    after_iteration: Callable | None = None,
) -> tuple[Run, dict]:
    """Train (or resume) an imitation learner whose reward model ``make_reward`` builds.

    Parameters
    ----------
    cfg : ImitationConfig
    fmt : str
        The checkpoint format.
    reward_columns : tuple of str
        The reward model's progress columns.
    make_reward : callable
        ``make_reward(demos, expert_set, normalizer, agent) -> RewardModel``, called after
        the agent is built (so the seeded initialisation order is fixed).
    after_iteration : callable, optional
        ``after_iteration(run, it)`` after each checkpoint (SIL redraws its plot).

    Returns
    -------
    run : Run
        Closed.
    result : dict
        :meth:`Run.close`'s dict plus ``evaluation`` (the final evaluation's summary or
        None) and ``summary`` (its text or None).
    """
    limit_threads(cfg.threads)
    # the inputs first: a missing or bad demonstrations file leaves no run directory behind
    envs = make_env_group(cfg.env_id, cfg.num_envs)
    demos_file = cfg.demos_path()
    demos = load_demonstrations(
        demos_file, env_id=cfg.env_id, obs_dim=envs.obs_dim, act_dim=envs.act_dim
    )
    expert = training_expert_set(demos, demos_file, cfg)
    run = Run.open(cfg, fmt, columns=reward_columns)
    save_expert_set(run.dir, expert)
    normalizer = demos.normalizer()
    torch.manual_seed(cfg.seed)
    agent = TRPOAgent(envs.obs_dim, envs.act_dim, cfg)
    reward = make_reward(demos, expert, normalizer, agent)
    fresh = run.restore(agent, reward) == 0
    if fresh and cfg.init_from_bc:
        record = pretrain(agent.policy, demos, expert, cfg)
        atomic_write_bytes(run.dir / "bc.json", (json.dumps(record, indent=2) + "\n").encode())
    elif fresh and cfg.init_policy:
        record = warm_start(agent.policy, cfg, normalizer)
        atomic_write_bytes(run.dir / "init.json", (json.dumps(record, indent=2) + "\n").encode())
    run_iterations(
        run, envs, agent, reward, normalizer, cfg, update_normalizer=False,
        after_iteration=after_iteration,
    )  # fmt: skip
    envs.close()
    result = run.close(export_policy=True)
    result["evaluation"] = result["summary"] = None
    if cfg.final_eval_episodes and run.rows and not run.finished:
        result["evaluation"], result["summary"] = final_evaluation(cfg, run.dir)
    return run, result


def discriminator_reward(cfg, demos, expert, normalizer, build: Callable, *, absorbing=False):
    """A GAIL or AIRL reward model as trained: monitored, then scaled and clipped.

    Parameters
    ----------
    cfg : AdversarialConfig
    demos : Demonstrations
    expert : ExpertSet
        The run's expert data: the discriminator's expert transitions are at its steps,
        and the monitoring distance is against its points.
    normalizer : RunningNormalizer
    build : callable
        ``build(transitions, **settings) -> model``, given
        :func:`~occmatch_train.rewards.expert_transitions` of the steps of ``expert``
        (the same samples SIL and BC train on) and ``hidden_sizes``, ``lr``,
        ``batch_size`` and ``seed`` from ``cfg``.
    absorbing : bool, default False
        Build the expert transitions with absorbing states (AIRL's option).

    Returns
    -------
    ScaledReward
        Around a :class:`~occmatch_train.rewards.MonitoredReward` around the model.
    """
    from ..rewards import MonitoredReward, ScaledReward, expert_transitions

    data = expert_transitions(demos, expert, normalizer, absorbing=absorbing)
    model = build(
        data, hidden_sizes=cfg.disc_hidden, lr=cfg.disc_lr, batch_size=cfg.disc_batch,
        seed=cfg.seed,
    )  # fmt: skip
    model = MonitoredReward(model, expert.trajectories, normalizer, seed=cfg.seed)
    return ScaledReward(model, clip=cfg.reward_clip)


def train_adversarial(
    cfg, fmt: str, reward_columns: tuple[str, ...], build: Callable, *, absorbing: bool = False
) -> dict:
    """Train (or resume) GAIL or AIRL: :func:`train_imitation` with a :func:`discriminator_reward`.

    Parameters
    ----------
    cfg : AdversarialConfig
    fmt, reward_columns
        As for :func:`train_imitation`.
    build : callable
        ``build(transitions, normalizer, agent, **settings) -> model``: the ``build`` of
        :func:`discriminator_reward`, also given the run's normaliser and its agent (built
        first, as for :func:`train_imitation`'s ``make_reward``).
    absorbing : bool, default False
        As for :func:`discriminator_reward`.

    Returns
    -------
    dict
        :func:`train_imitation`'s result.
    """

    def make_reward(demos, expert, normalizer, agent):
        def model(data, **settings):
            return build(data, normalizer, agent, **settings)

        return discriminator_reward(cfg, demos, expert, normalizer, model, absorbing=absorbing)

    return train_imitation(cfg, fmt, reward_columns, make_reward)[1]
