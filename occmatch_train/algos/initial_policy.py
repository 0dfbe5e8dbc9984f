"""The starting policy of an imitation run, before its first iteration.

- :func:`pretrain` (``--init-from-bc``): behavioural cloning on the run's expert data,
  with :class:`~occmatch_train.config.BCConfig`'s default settings;
- :func:`warm_start` (``--init-policy FILE``): the weights of a given policy, checked
  against the run's environment, layer sizes and observation statistics.

:func:`~occmatch_train.algos.common.train_imitation` calls them on a new run; what they
return is written to the run directory as ``bc.json`` and ``init.json``.
"""

from __future__ import annotations

from ..config import BCConfig
from ..policies import GaussianPolicy
from .bc import BCTrainer, bc_pairs

__all__ = ["pretrain", "warm_start"]


def pretrain(policy: GaussianPolicy, demos, expert, cfg) -> dict:
    """Initialise ``policy`` by behavioural cloning (``--init-from-bc``), the bc defaults.

    Trains on the pairs of the run's expert data ``expert`` (an
    :class:`~occmatch_train.occupancy.ExpertSet`) with :class:`BCConfig`'s default
    settings and leaves ``policy`` at its best held-out state.

    Returns
    -------
    dict
        ``epochs``, ``best_val_nll`` and the settings used.
    """
    bc = BCConfig(env_id=cfg.env_id, seed=cfg.seed, trajectories=cfg.trajectories)
    train, val = bc_pairs(demos, expert, val_fraction=bc.val_fraction, seed=bc.seed)
    trainer = BCTrainer(policy, lr=bc.lr, batch_size=bc.batch_size, seed=bc.seed)
    epochs = 0
    while epochs < bc.n_iterations() and not (bc.patience and trainer.stale >= bc.patience):
        trainer.epoch(train, val)
        epochs += 1
    policy.load_state_dict(trainer.best_state)
    return {
        "epochs": epochs,
        "best_val_nll": trainer.best_val,
        "lr": bc.lr,
        "batch_size": bc.batch_size,
        "val_fraction": bc.val_fraction,
        "patience": bc.patience,
    }


def warm_start(policy, cfg, normalizer) -> dict:
    """Load ``cfg.init_policy``'s weights into ``policy`` (``--init-policy``).

    Parameters
    ----------
    policy : GaussianPolicy
        The run's fresh policy, overwritten.
    cfg : ImitationConfig
    normalizer : RunningNormalizer
        The run's (the demonstrations') frozen statistics, which the loaded policy's
        must equal: a policy fed differently normalised states would act otherwise.

    Returns
    -------
    dict
        ``init_policy`` (the path), its ``env_id`` and, where its file records them,
        ``iteration`` and ``env_steps``: what ``init.json`` records.

    Raises
    ------
    ValueError
        Another environment, other hidden sizes or other observation statistics.
    """
    import numpy as np

    from ..expert_files import load_expert

    start = load_expert(cfg.init_policy)
    where = f"init_policy {cfg.init_policy!r}"
    if start.env_id != cfg.env_id:
        raise ValueError(f"{where} is a policy of {start.env_id}, not of {cfg.env_id}")
    state = start.policy.state_dict()
    own = policy.state_dict()
    if {k: tuple(v.shape) for k, v in state.items()} != {k: tuple(v.shape) for k, v in own.items()}:
        raise ValueError(f"{where} has other layer sizes than hidden_sizes={cfg.hidden_sizes}")
    a, b = start.normalizer.state_dict(), normalizer.state_dict()
    if not all(
        np.allclose(np.asarray(a[k]), np.asarray(b[k]), rtol=1e-6, atol=1e-8)
        for k in ("mean", "var")
    ):
        raise ValueError(
            f"{where} normalises observations with other statistics than the "
            "demonstrations' (it was trained against other demonstrations)"
        )
    policy.load_state_dict(state)
    return {
        "init_policy": str(cfg.init_policy),
        "env_id": start.env_id,
        **{k: start.info[k] for k in ("iteration", "env_steps") if k in start.info},
    }
