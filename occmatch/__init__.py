"""occmatch: distances between occupancy measures (sets of state-action samples).

The metric tier (a scalar per call): :func:`sinkhorn_distance` (the paper's
metric), :func:`sinkhorn_distances` (many pairs in one batched solve),
:func:`sinkhorn_divergence` (debiased) and :func:`sinkhorn_rewards` (the SIL
reward proxy), :func:`wasserstein_distance` (exact optimal transport, POT's
network simplex), :func:`mmd` (squared maximum mean discrepancy, with
:func:`median_bandwidth`). The evaluation protocol of the paper, seeded:
:func:`subsample`, :func:`pair_episodes` and :func:`evaluate` (returning an
:class:`Evaluation`). The solver tier: :func:`sinkhorn` and :func:`sinkhorn_batch` on
cost matrices, returning frozen results with plans, potentials and convergence
information. ``import occmatch`` imports neither torch nor POT.
"""

from occmatch._arrays import as_samples
from occmatch.costs import (
    LearnedCosineCost,
    cosine_cost,
    euclidean_cost,
    sqeuclidean_cost,
    unit_rows,
)
from occmatch.mmd import median_bandwidth, mmd
from occmatch.protocol import Evaluation, evaluate, pair_episodes, subsample
from occmatch.sinkhorn import (
    sinkhorn_distance,
    sinkhorn_distances,
    sinkhorn_divergence,
    sinkhorn_rewards,
    transport_rewards,
)
from occmatch.solver import (
    ConvergenceWarning,
    SinkhornBatchResult,
    SinkhornResult,
    sinkhorn,
    sinkhorn_batch,
)
from occmatch.wasserstein import wasserstein_distance

__version__ = "0.1.0"

__all__ = [
    "ConvergenceWarning",
    "Evaluation",
    "LearnedCosineCost",
    "SinkhornBatchResult",
    "SinkhornResult",
    "as_samples",
    "cosine_cost",
    "euclidean_cost",
    "evaluate",
    "median_bandwidth",
    "mmd",
    "pair_episodes",
    "sinkhorn",
    "sinkhorn_batch",
    "sinkhorn_distance",
    "sinkhorn_distances",
    "sinkhorn_divergence",
    "sinkhorn_rewards",
    "sqeuclidean_cost",
    "subsample",
    "transport_rewards",
    "unit_rows",
    "wasserstein_distance",
]
