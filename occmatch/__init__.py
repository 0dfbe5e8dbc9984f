"""occmatch: distances between occupancy measures (sets of state-action samples).

The metric tier (a scalar per call): :func:`sinkhorn_distance` (the paper's
metric), :func:`sinkhorn_distances` (many pairs in one batched solve),
:func:`sinkhorn_divergence` (debiased) and :func:`sinkhorn_rewards` (the SIL
reward proxy), :func:`wasserstein_distance` (exact optimal transport, POT's
network simplex), :func:`mmd` (squared maximum mean discrepancy, with
:func:`median_bandwidth`). The evaluation protocol of the paper, seeded:
:func:`subsample`, :func:`pair_episodes` and :func:`evaluate` (returning an
:class:`Evaluation`). Beyond the paper: termination-aware and discounted
occupancy weights (the ``horizon`` and ``discount`` options of every distance,
:func:`occupancy_weights`), :func:`compare` (two learners under one pairing, with a
bootstrap interval and a permutation p-value) and :func:`aggregate` (mean,
interquartile mean and stratified bootstrap intervals over training runs);
``python -m occmatch score`` scores data files from the shell. The solver tier:
:func:`sinkhorn` and :func:`sinkhorn_batch` on cost matrices, returning frozen
results with plans, potentials and convergence information; a solve whose
``max_iter`` runs out before its epsilon-scaling reaches ``reg`` raises
:class:`EpsilonScalingError` (``allow_coarser=True`` returns it, labelled). Whole data sets:
problems whose dense solve exceeds a memory budget (``memory=``, by default 4 GiB
or a quarter of the physical memory) are solved in bounded memory, the cost in
blocks (:mod:`occmatch.bounded`, :class:`SampleCost`, :func:`default_memory`).
``import occmatch`` imports neither torch nor POT.
"""

from occmatch._arrays import as_samples
from occmatch.bounded import Progress, SampleCost, default_memory
from occmatch.compare import Aggregate, Comparison, aggregate, compare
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
    EpsilonScalingError,
    SinkhornBatchResult,
    SinkhornResult,
    sinkhorn,
    sinkhorn_batch,
)
from occmatch.variants import OccupancyWeights, occupancy_weights
from occmatch.wasserstein import wasserstein_distance

__version__ = "0.1.0"

__all__ = [
    "Aggregate",
    "Comparison",
    "ConvergenceWarning",
    "EpsilonScalingError",
    "Evaluation",
    "LearnedCosineCost",
    "OccupancyWeights",
    "Progress",
    "SampleCost",
    "SinkhornBatchResult",
    "SinkhornResult",
    "aggregate",
    "as_samples",
    "compare",
    "cosine_cost",
    "default_memory",
    "euclidean_cost",
    "evaluate",
    "median_bandwidth",
    "mmd",
    "occupancy_weights",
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
