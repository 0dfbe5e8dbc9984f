"""Trainers built on occmatch: TRPO experts, demonstrations and imitation learners.

The package is organised as a pipeline, one module per stage:

- :mod:`occmatch_train.envs`: Gymnasium MuJoCo environments stepped in one process
  and a running observation normaliser that can be frozen.
- :mod:`occmatch_train.rollout`: whole-episode collection into an :class:`EpisodeBatch`.
- :mod:`occmatch_train.policies`: Gaussian MLP policy and value network.
- :mod:`occmatch_train.trpo`: GAE, conjugate gradient, Fisher-vector product, line
  search, value fit and the TRPO update, which takes per-sample rewards from any
  reward model.
- :mod:`occmatch_train.rewards`: the batch-level reward-model interface.
- :mod:`occmatch_train.checkpoint`: atomic checkpoints loaded without unpickling.
- :mod:`occmatch_train.demos`: demonstration files (.npz with Minari's field names).
- :mod:`occmatch_train.algos`: training loops, one per method of
  :mod:`occmatch_train.methods` (the registry the command line, the sweeps and the
  reports are generated from).
- :mod:`occmatch_train.run_state`: a run directory's state, read in one place.
- :mod:`occmatch_train.__main__`: the command line, generated from config dataclasses.
"""

__all__ = ["__version__"]

__version__ = "0.1.0"
