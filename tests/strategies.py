"""Hypothesis strategies shared by the tests of ``occmatch``.

Import them as ``from tests.strategies import sample_pairs, problems, ...``.

The composite strategies draw sizes and one integer seed, then build their
arrays with numpy from that seed: examples stay cheap to generate and shrink
towards small sizes, and a failing example is reproduced by its printed draws.

Generators with a known answer build the answer in:

- :func:`planted_problems` starts from a plan ``P`` and potentials ``f, g`` and
  sets ``C_ij = f_i + g_j - reg log(P_ij / (a_i b_j))`` on the support, with
  ``a, b`` the marginals of ``P``. The optimality conditions of entropic OT
  then hold at ``P``, so ``P`` is the unique entropic plan of
  ``(a, b, C, reg)``, and its value and objective follow.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from hypothesis import strategies as st

from occmatch.costs import COSTS
from occmatch.mmd import KERNELS

MAX_SIDE = 40
"""The largest number of points on one side that the generators draw by default."""

MAX_SEED = 2**32 - 1


# --------------------------------------------------------------------------- scalars


def seeds() -> st.SearchStrategy[int]:
    """Seeds for ``np.random.default_rng``, the whole 32-bit range."""
    return st.integers(0, MAX_SEED)


def cost_names() -> st.SearchStrategy[str]:
    """The names of the built-in ground costs (``"cosine"``, ``"euclidean"``, ...)."""
    return st.sampled_from(sorted(COSTS))


def kernel_names() -> st.SearchStrategy[str]:
    """The names of the built-in MMD kernels (``"laplacian"``, ``"rbf"``)."""
    return st.sampled_from(sorted(KERNELS))


@st.composite
def sides(draw, max_side: int = MAX_SIDE, min_side: int = 1) -> tuple[int, int]:
    """The sizes ``(n, m)`` of two sample sets, each in ``[min_side, max_side]``."""
    return draw(st.integers(min_side, max_side)), draw(st.integers(min_side, max_side))


# --------------------------------------------------------------------------- weights


def random_weights(rng: np.random.Generator, n: int, zero_fraction: float = 0.0) -> np.ndarray:
    """A probability vector of length ``n`` drawn from ``rng``.

    Entries are uniform in [0.1, 1] before normalisation; each is set to zero
    with probability ``zero_fraction``, but one entry always keeps its mass.
    """
    w = rng.uniform(0.1, 1.0, n)
    zero = rng.random(n) < zero_fraction
    zero[rng.integers(n)] = False
    w[zero] = 0.0
    return w / w.sum()


@st.composite
def weight_vectors(draw, n: int, zero_fractions=(0.0, 0.3)) -> np.ndarray:
    """A probability vector of length ``n``, with some zeros when the drawn
    fraction (one of ``zero_fractions``) is positive."""
    rng = np.random.default_rng(draw(seeds()))
    return random_weights(rng, n, draw(st.sampled_from(zero_fractions)))


# --------------------------------------------------------------------------- sample sets


@st.composite
def point_sets(
    draw, max_n: int = MAX_SIDE, max_d: int = 6, scales=(1e-3, 1.0, 1e3)
) -> tuple[np.ndarray, np.ndarray]:
    """Two standard normal sample sets ``(x, y)`` of shapes ``(n, d)`` and ``(m, d)``.

    ``n, m`` lie in ``[1, max_n]`` and ``d`` in ``[1, max_d]``; both sets are
    multiplied by one scale drawn from ``scales``.
    """
    n, m = draw(st.integers(1, max_n)), draw(st.integers(1, max_n))
    d = draw(st.integers(1, max_d))
    rng = np.random.default_rng(draw(seeds()))
    scale = draw(st.sampled_from(scales))
    return rng.normal(size=(n, d)) * scale, rng.normal(size=(m, d)) * scale


@st.composite
def sample_pairs(draw, max_n: int = MAX_SIDE, weighted: bool = True):
    """Expert and learner sets with optional weights: ``(x, y, a, b)``.

    ``x`` and ``y`` are standard normal, of ``n, m`` in ``[1, max_n]`` points in
    ``d`` in ``[1, 6]`` dimensions, ``y`` shifted by a constant in [-1, 1].
    With ``weighted``, ``a`` and ``b`` are half of the time probability vectors
    (with zeros in some examples) and ``None`` (uniform) otherwise; without it
    they are always ``None``.
    """
    n, m = draw(st.integers(1, max_n)), draw(st.integers(1, max_n))
    d = draw(st.integers(1, 6))
    rng = np.random.default_rng(draw(seeds()))
    x = rng.normal(size=(n, d))
    y = rng.normal(size=(m, d)) + draw(st.floats(-1.0, 1.0))
    a = b = None
    if weighted and draw(st.booleans()):
        zero_fraction = draw(st.sampled_from([0.0, 0.3]))
        a, b = random_weights(rng, n, zero_fraction), random_weights(rng, m, zero_fraction)
    return x, y, a, b


@st.composite
def episodes(draw, max_episodes: int = 4, max_length: int = 12):
    """A few episodes of random lengths as ``(observations, actions, pooled)``.

    ``observations[k]`` has one row more than ``actions[k]`` (the final
    observation, as Minari stores it); ``pooled`` stacks the rows
    ``[observation_t, action_t]`` of every episode in order.
    """
    d_obs, d_act = draw(st.integers(1, 4)), draw(st.integers(1, 3))
    lengths = draw(st.lists(st.integers(1, max_length), min_size=1, max_size=max_episodes))
    rng = np.random.default_rng(draw(seeds()))
    observations = [rng.normal(size=(length + 1, d_obs)) for length in lengths]
    actions = [rng.normal(size=(length, d_act)) for length in lengths]
    pooled = np.concatenate(
        [np.hstack([o[:-1], a]) for o, a in zip(observations, actions, strict=True)]
    )
    return observations, actions, pooled


# --------------------------------------------------------------------------- OT problems


@dataclass
class Problem:
    """Marginals ``a, b``, a cost matrix ``C`` and a regularisation ``reg``."""

    a: np.ndarray
    b: np.ndarray
    C: np.ndarray
    reg: float


@dataclass
class Planted(Problem):
    """A problem with its known entropic solution.

    ``plan`` is the entropic plan, ``value`` its transport cost ``<plan, C>``,
    ``objective`` the entropic objective ``value + reg KL(plan | a b^T)``, and
    ``fg`` the matrix ``f_i + g_j`` of optimal potentials (up to one constant).
    """

    plan: np.ndarray
    value: float
    objective: float
    fg: np.ndarray


def _cost_matrix(draw, rng: np.random.Generator, n: int, m: int, scale: float) -> np.ndarray:
    """Uniform entries or normalised squared distances (a drawn choice), times ``scale``."""
    if draw(st.booleans()):
        C = rng.random((n, m))
    else:
        d = draw(st.integers(1, 6))
        x, y = rng.normal(size=(n, d)), rng.normal(size=(m, d))
        C = ((x[:, None, :] - y[None, :, :]) ** 2).sum(axis=2)
        C /= max(C.max(), 1e-12)
    return C * scale


@st.composite
def cost_matrices(draw, max_side: int = MAX_SIDE, scales=(1e-2, 1.0, 30.0)) -> np.ndarray:
    """A nonnegative ``(n, m)`` cost matrix whose entries reach about one scale of
    ``scales``: uniform entries, or normalised squared distances of normal points."""
    n, m = draw(sides(max_side))
    rng = np.random.default_rng(draw(seeds()))
    return _cost_matrix(draw, rng, n, m, draw(st.sampled_from(scales)))


@st.composite
def problems(draw, zeros: bool = True, max_side: int = MAX_SIDE) -> Problem:
    """A :class:`Problem` on a cost like those of :func:`cost_matrices`, ``reg`` in
    [0.05, 1] times the cost's scale, and random weights (some zero if ``zeros``)."""
    n, m = draw(sides(max_side))
    rng = np.random.default_rng(draw(seeds()))
    scale = draw(st.sampled_from([1e-2, 1.0, 30.0]))
    C = _cost_matrix(draw, rng, n, m, scale)
    reg = draw(st.floats(0.05, 1.0)) * scale
    zero_fraction = draw(st.sampled_from([0.0, 0.0, 0.3])) if zeros else 0.0
    a, b = random_weights(rng, n, zero_fraction), random_weights(rng, m, zero_fraction)
    return Problem(a, b, C, reg)


@st.composite
def planted_problems(draw, zeros: bool = True, max_side: int = MAX_SIDE) -> Planted:
    """A :class:`Planted` problem: its plan, value, objective and potentials are known.

    ``reg`` lies in [0.05, 1]. With ``zeros``, some rows and columns of the plan
    are empty (points of zero weight); their cost entries are arbitrary and do
    not change the solution.
    """
    n, m = draw(sides(max_side))
    rng = np.random.default_rng(draw(seeds()))
    reg = draw(st.floats(0.05, 1.0))
    plan = rng.uniform(0.05, 1.0, (n, m))
    zero_fraction = draw(st.sampled_from([0.0, 0.25])) if zeros else 0.0
    rows = random_weights(rng, n, zero_fraction) > 0
    cols = random_weights(rng, m, zero_fraction) > 0
    support = np.outer(rows, cols)
    plan[~support] = 0.0
    plan /= plan.sum()
    a, b = plan.sum(axis=1), plan.sum(axis=0)
    f, g = rng.uniform(-1.0, 1.0, n), rng.uniform(-1.0, 1.0, m)
    fg = f[:, None] + g[None, :]
    log_ratio = np.zeros((n, m))
    log_ratio[support] = np.log(plan[support] / np.outer(a, b)[support])
    C = rng.uniform(0.0, 3.0, (n, m))  # off the support, any cost will do
    C[support] = (fg - reg * log_ratio)[support]
    shift = C.min()  # a constant shift of C moves the potentials only
    C -= shift
    value = float((plan * C).sum())
    kl = float((plan[support] * log_ratio[support]).sum())
    return Planted(a, b, C, reg, plan, value, value + reg * kl, fg - shift)
