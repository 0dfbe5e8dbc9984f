r"""Maximum mean discrepancy between sample sets.

The squared MMD (Gretton et al., 2012) of two distributions under a kernel
:math:`k` is the squared distance of their mean embeddings in the kernel's
reproducing kernel Hilbert space,

.. math::

    \mathrm{MMD}^2(p, q) = \mathbb{E}\,k(x, x') + \mathbb{E}\,k(y, y')
        - 2\,\mathbb{E}\,k(x, y), \qquad x, x' \sim p,\ y, y' \sim q.

It needs no transport plan: a cheap, plan-free companion to the Sinkhorn and
Wasserstein distances. Kernel matrices are dense, so memory grows as
:math:`(n + m)^2`.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

import numpy as np

from occmatch import bounded
from occmatch._arrays import is_tensor, to_float64
from occmatch._typing import KernelLike, Samples, Scalar, Terminated
from occmatch.costs import common_scale, cost_matrix
from occmatch.validation import check_int, check_memory, check_pair, check_reg
from occmatch.variants import variant_sides, variants_on

__all__ = ["KERNELS", "median_bandwidth", "mmd"]

#: Pooled points used by the median heuristic before it subsamples.
_MEDIAN_MAX_POINTS = 2000
#: Seed of the median heuristic's subsample (it is deterministic).
_MEDIAN_SEED = 0
#: The smallest positive float64 (subnormal).
_SMALLEST = float(np.nextafter(0.0, 1.0))


def _distances(x: Any, y: Any) -> Any:
    """Euclidean distance matrix (n, m) from coordinate differences.

    Not the ``|x|^2 + |y|^2 - 2 x.y`` expansion: its rounding, about
    ``1e-16 |x|^2``, becomes ``1e-8 |x|`` under the square root, so coinciding
    points would be 1e-8 apart. With torch the gradient at a zero distance is 0.
    """
    if is_tensor(x):
        return sys.modules["torch"].cdist(x, y, compute_mode="donot_use_mm_for_euclid_dist")
    from scipy.spatial.distance import cdist

    return cdist(x, y)


def _exp(z: Any) -> Any:
    return sys.modules["torch"].exp(z) if is_tensor(z) else np.exp(z)


def _rbf(x: Any, y: Any, s: float) -> Any:
    with np.errstate(over="ignore"):  # a distance / s of inf has kernel value 0
        z = _distances(x, y) / s
        return _exp(-0.5 * (z * z))


def _laplacian(x: Any, y: Any, s: float) -> Any:
    with np.errstate(over="ignore"):
        return _exp(-_distances(x, y) / s)


#: Built-in kernels: name -> ``k(x, y, bandwidth) -> (n, m)`` kernel matrix.
KERNELS: dict[str, Callable[[Any, Any, float], Any]] = {"rbf": _rbf, "laplacian": _laplacian}


def _pooled_distances(x: np.ndarray, y: np.ndarray, max_points: int, seed: int) -> np.ndarray:
    """Condensed pairwise Euclidean distances of the pooled float64 samples."""
    from scipy.spatial.distance import pdist

    z = np.concatenate([x, y], axis=0)
    if z.shape[0] > max_points:
        rng = np.random.default_rng(seed)
        z = z[np.sort(rng.choice(z.shape[0], size=max_points, replace=False))]
    return pdist(z)


def _scaled_median(x: np.ndarray, y: np.ndarray, max_points: int, seed: int) -> float | None:
    """The median heuristic of float64 samples already divided by a common scale.

    Returns the median pairwise distance, or the median of the positive ones
    when that is 0, or None when every distance is 0.
    """
    return _median_of(_pooled_distances(x, y, max_points, seed))


def median_bandwidth(
    expert: Samples,
    learner: Samples,
    *,
    max_points: int = _MEDIAN_MAX_POINTS,
    seed: int = _MEDIAN_SEED,
) -> float:
    r"""Median heuristic for a kernel bandwidth: the median pairwise distance.

    .. math::

        s = \operatorname{median}\{\|z_i - z_j\| : i < j\},

    over the pooled samples :math:`z = (x_1, \dots, x_n, y_1, \dots, y_m)`, each
    pair of distinct indices counted once (self-distances are excluded; duplicated
    points at different indices count, with distance 0). Above ``max_points``
    pooled points a uniformly random subset of ``max_points`` of them, drawn with
    the fixed ``seed``, stands in for the whole, so the result is deterministic.

    When the median is 0 (at least half of the pairs coincide) it is replaced by
    the median of the positive distances, which keeps the kernel informative and
    scales with the data. When every distance is 0 (all points identical) it is
    1.0: every kernel value is then 1 whatever the bandwidth, and the MMD is 0.

    Parameters
    ----------
    expert : array_like (n, d), tuple (observations, actions), mapping, or list of episodes
        Expert samples (see :func:`occmatch.as_samples`).
    learner : same forms, (m, d)
        Learner samples, of the same array type and feature dimension.
    max_points : int, default 2000
        Largest number of pooled points used (a subsample above it).
    seed : int, default 0
        Seed of that subsample.

    Returns
    -------
    bandwidth : float
        A positive finite Python float (computed in float64, without gradient).
        Distances are computed from the samples divided by a power of two near
        their largest entry, so they neither overflow nor underflow.

    Raises
    ------
    ValueError
        Invalid samples, ``max_points < 2``, ``seed < 0``, or a median distance
        above the largest float64 (samples near 1e308 of opposite signs).
    TypeError
        Non-numeric data, numpy and torch mixed, or non-integer options.

    Examples
    --------
    >>> import numpy as np
    >>> median_bandwidth(np.array([[0.0], [1.0]]), np.array([[3.0]]))
    2.0
    """
    max_points = check_int(max_points, "max_points", 2)
    seed = check_int(seed, "seed", 0)
    x, y = check_pair(expert, learner)
    x64, y64 = to_float64(x), to_float64(y)
    # Distances of the samples divided by a power of two near their largest
    # entry (exact), so that no squared coordinate difference overflows.
    t = common_scale(x64, y64)
    s = _scaled_median(x64 / t, y64 / t, max_points, seed)
    if s is None:
        return 1.0
    bandwidth = s * t
    if not np.isfinite(bandwidth):
        raise ValueError(
            "expert and learner are too far apart for a float64 bandwidth: their "
            f"median pairwise distance is {s:.6g} * 2**{int(np.log2(t))}, above the "
            "largest float64; rescale the samples (mmd itself computes in scaled form)"
        )
    return bandwidth


def _resolve_kernel(kernel: Any) -> Any:
    if isinstance(kernel, str):
        if kernel not in KERNELS:
            raise ValueError(
                f"unknown kernel {kernel!r}; choose one of {sorted(KERNELS)} or pass a "
                "callable (x, y) -> (n, m) kernel matrix"
            )
        return kernel
    if callable(kernel):
        return kernel
    raise TypeError(f"kernel must be a string or a callable (x, y) -> (n, m), got {kernel!r}")


def _scaled_bandwidth(x: Any, y: Any, bandwidth: Any, t: float) -> float:
    """The bandwidth of samples divided by the common scale ``t``.

    The median heuristic of the scaled samples (1 when every distance is 0), or a
    given positive bandwidth divided by ``t`` (the smallest float64 at worst, so that
    it stays positive).
    """
    if bandwidth == "median":
        s = _scaled_median(to_float64(x) / t, to_float64(y) / t, _MEDIAN_MAX_POINTS, _MEDIAN_SEED)
        return 1.0 if s is None else s
    return max(bandwidth / t, _SMALLEST)


def _scaled_samples(x: Any, y: Any, bandwidth: Any) -> tuple[Any, Any, float]:
    """Float64 samples divided by their common power-of-two scale, and the bandwidth in
    the same units: ``(x (n, d), y (m, d), s)``."""
    x64, y64 = _to64(x), _to64(y)
    t = common_scale(x64, y64)
    s = _scaled_bandwidth(x, y, bandwidth, t)
    return x64 / t, y64 / t, s


def _to64(x: Any) -> Any:
    if is_tensor(x):
        return x.to(sys.modules["torch"].float64)
    return np.asarray(x, dtype=np.float64)


def _sum(K: Any) -> Any:
    return K.sum()


def _trace(K: Any) -> Any:
    return K.diagonal().sum()


def mmd(
    expert: Samples,
    learner: Samples,
    *,
    kernel: KernelLike = "rbf",
    bandwidth: float | str = "median",
    unbiased: bool = True,
    horizon: int | None = None,
    discount: float | None = None,
    expert_terminated: Terminated = None,
    learner_terminated: Terminated = None,
    memory: int | str | None = None,
) -> Scalar:
    r"""Squared maximum mean discrepancy between expert and learner samples.

    With kernel matrices :math:`K^{xx}_{ii'} = k(x_i, x_{i'})`,
    :math:`K^{yy}_{jj'} = k(y_j, y_{j'})` and :math:`K^{xy}_{ij} = k(x_i, y_j)`,
    the unbiased estimator (U-statistic, diagonal terms dropped) is

    .. math::

        \widehat{\mathrm{MMD}}^2_u = \frac{1}{n(n-1)} \sum_{i \ne i'} K^{xx}_{ii'}
            + \frac{1}{m(m-1)} \sum_{j \ne j'} K^{yy}_{jj'}
            - \frac{2}{nm} \sum_{i,j} K^{xy}_{ij},

    whose expectation is exactly :math:`\mathrm{MMD}^2`; it can be negative. The
    biased estimator (V-statistic) keeps the diagonals, averaging each matrix
    over all its entries: it is the squared RKHS distance between the two
    empirical mean embeddings, so it is nonnegative (rounding below 0 is clipped
    for the built-in kernels) and 0 for identical sets.

    Built-in kernels, with bandwidth :math:`s`:

    - ``"rbf"``: :math:`k(x, y) = \exp(-\|x - y\|^2 / (2 s^2))`;
    - ``"laplacian"``: :math:`k(x, y) = \exp(-\|x - y\| / s)`.

    Parameters
    ----------
    expert, learner : samples, (n, d) and (m, d)
        In any form :func:`occmatch.sinkhorn_distance` takes (:func:`occmatch.as_samples`),
        of one array type and feature dimension.
    kernel : {"rbf", "laplacian"} or callable, default "rbf"
        A built-in kernel, or ``kernel(x, y) -> (n, m)`` returning the kernel
        matrix in the inputs' array type (called on the samples as given).
    bandwidth : "median" or float, default "median"
        The built-in kernels' scale :math:`s > 0`; ``"median"`` uses
        :func:`median_bandwidth` of the two sets (held constant under autograd).
        A callable kernel carries its own scale: ``bandwidth`` must then be left at
        ``"median"``, which is ignored.
    unbiased : bool, default True
        The U-statistic (needs at least 2 samples on each side) or, when False,
        the V-statistic.
    horizon, discount, expert_terminated, learner_terminated : optional
        The occupancy variants of :func:`occmatch.sinkhorn_distance`. The
        estimate is then the weighted V-statistic (``unbiased`` must be False) of
        the two weighted measures, each absorbing point a point at infinite
        distance (kernel 0 to every sample, 1 to the other absorbing point):

        .. math::

            a^\top K^{xx} a + b^\top K^{yy} b - 2 a^\top K^{xy} b
            + (m^x_\bot - m^y_\bot)^2,

        with the weights :math:`a, b` and absorbing masses :math:`m_\bot` of
        :mod:`occmatch.variants` (built-in kernels only).
    memory : None, int or str, optional
        Memory budget in bytes or a string such as ``"1GB"``. When the three
        kernel matrices (16 bytes per entry while they are built,
        :math:`n^2 + m^2 + nm` entries) fit it, they are built whole, exactly as
        without this option; otherwise the same sums are accumulated over blocks
        that fit the budget (the same kernel entries; the self-similarity sums of
        the built-in kernels over the blocks on and above the diagonal), without
        gradient (inputs that require one raise ValueError). None: 4 GiB, or a
        quarter of the physical memory where less.

    Returns
    -------
    mmd2 : numpy scalar or 0-d torch.Tensor
        The estimate of :math:`\mathrm{MMD}^2` (the square, not its root), in the
        input's dtype (and device), computed in float64. With torch inputs it
        keeps autograd (through the samples, and through a callable kernel).

    Raises
    ------
    ValueError
        ``unbiased=True`` with fewer than 2 samples on a side; an unknown kernel
        name; a bandwidth that is not positive and finite, or a numeric bandwidth
        with a callable kernel; invalid samples (as in :func:`occmatch.sinkhorn_distance`).
    TypeError
        Non-numeric data, numpy and torch mixed, or a kernel of the wrong kind.

    Examples
    --------
    >>> import numpy as np
    >>> x = np.array([[0.0, 0.0]])
    >>> y = np.array([[3.0, 4.0]])
    >>> v = mmd(x, y, bandwidth=5.0, unbiased=False)  # 2 - 2 exp(-25 / (2 * 25))
    >>> bool(np.isclose(v, 2 - 2 * np.exp(-0.5)))
    True
    >>> rng = np.random.default_rng(0)
    >>> expert, learner = rng.normal(size=(100, 3)), rng.normal(size=(120, 3)) + 1.0
    >>> bool(mmd(expert, learner) > 0.1), bool(abs(mmd(expert, expert[::-1])) < 0.05)
    (True, True)
    """
    kernel, builtin, bandwidth = _check_estimator(kernel, bandwidth, unbiased)
    weighted = variants_on(horizon, discount, expert_terminated, learner_terminated, None)
    wa = wb = None
    alpha = beta = 0.0
    if weighted:
        _check_weighted(unbiased, builtin)
        x, wa, alpha, y, wb, beta = variant_sides(
            expert,
            learner,
            None,
            None,
            horizon,
            discount,
            expert_terminated,
            learner_terminated,
            ("expert", "learner"),
        )
        expert, learner = x, y
    x, y = check_pair(expert, learner)
    n, m = x.shape[0], y.shape[0]
    if weighted:
        wa = np.full(n, (1 - alpha) / n) if wa is None else wa
        wb = np.full(m, (1 - beta) / m) if wb is None else wb
    if unbiased and (n < 2 or m < 2):
        raise ValueError(
            "the unbiased estimator needs at least 2 samples on each side, got expert "
            f"shape {tuple(x.shape)} and learner shape {tuple(y.shape)}; "
            "use unbiased=False for the V-statistic"
        )
    memory = check_memory(memory)
    if bounded.mmd_uses_bounded(n, m, memory):
        bounded.refuse_grad(x, y)
        return _bounded_mmd(
            x, y, kernel, builtin, bandwidth, unbiased, weighted, wa, wb, alpha, beta, memory
        )
    if builtin and not weighted and not is_tensor(x) and n + m <= _MEDIAN_MAX_POINTS:
        # Small numpy sets: one condensed distance vector of the pooled samples
        # gives the median and all three kernel sums (a third of the distances
        # that three kernel matrices need).
        x64, y64 = _to64(x), _to64(y)
        t = common_scale(x64, y64)
        value = _pooled_value(x64 / t, y64 / t, kernel, bandwidth, t, unbiased)
        return np.asarray(value, dtype=x.dtype)[()]
    Kxx, Kyy, Kxy = _kernel_matrices(x, y, kernel, builtin, bandwidth)
    if weighted:
        value = _weighted_value(Kxx, Kyy, Kxy, wa, wb, alpha, beta)
    else:
        value = _dense_value(Kxx, Kyy, Kxy, n, m, builtin, unbiased)
    if is_tensor(x):
        return value.to(x.dtype)
    return np.asarray(value, dtype=x.dtype)[()]


def _check_estimator(kernel: Any, bandwidth: Any, unbiased: Any) -> tuple[Any, bool, Any]:
    """The checked kernel, estimator and bandwidth options of :func:`mmd`.

    Returns
    -------
    kernel : str or callable
        A built-in kernel's name, or the callable as given.
    builtin : bool
        Whether ``kernel`` is a built-in one.
    bandwidth : "median" or float
        ``"median"``, or a positive finite float (built-in kernels only).
    """
    kernel = _resolve_kernel(kernel)
    if not isinstance(unbiased, (bool, np.bool_)):
        raise TypeError(f"unbiased must be a bool, got {unbiased!r}")
    builtin = isinstance(kernel, str)
    if isinstance(bandwidth, str):
        if bandwidth != "median":
            raise ValueError(f"bandwidth must be 'median' or a positive number, got {bandwidth!r}")
    elif not builtin:
        raise ValueError(
            f"bandwidth={bandwidth!r} applies to the built-in kernels only; a callable "
            "kernel carries its own scale"
        )
    else:
        bandwidth = check_reg(bandwidth, "bandwidth")
    return kernel, builtin, bandwidth


def _check_weighted(unbiased: bool, builtin: bool) -> None:
    """Refuse the options the weighted estimate (``horizon`` or ``discount``) does not take.

    Returns
    -------
    None

    Raises
    ------
    ValueError
        ``unbiased=True``, or a callable kernel.
    """
    if unbiased:
        raise ValueError(
            "with horizon or discount, mmd is the weighted V-statistic: pass unbiased=False"
        )
    if not builtin:
        raise ValueError(
            "horizon and discount work with the built-in kernels only (the absorbing "
            "point's kernel values are those of a point at infinite distance)"
        )


def _kernel_matrices(x: Any, y: Any, kernel: Any, builtin: bool, bandwidth: Any) -> tuple:
    """The three dense kernel matrices of :func:`mmd`, in float64.

    Returns
    -------
    Kxx, Kyy, Kxy : numpy.ndarray or torch.Tensor
        Of shapes (n, n), (m, m) and (n, m), in the inputs' array type.
    """
    if builtin:
        # The kernels depend on distance / bandwidth only: both are computed for
        # the samples divided by a power of two near their largest entry, so
        # that no distance overflows (samples near 1e200) or underflows.
        x64, y64, s = _scaled_samples(x, y, bandwidth)
        k = KERNELS[kernel]
        return k(x64, x64, s), k(y64, y64, s), k(x64, y64, s)
    Kxx = _to64(cost_matrix(kernel, x, x, name="kernel"))
    Kyy = _to64(cost_matrix(kernel, y, y, name="kernel"))
    Kxy = _to64(cost_matrix(kernel, x, y, name="kernel"))
    return Kxx, Kyy, Kxy


def _weighted_value(
    Kxx: Any, Kyy: Any, Kxy: Any, wa: Any, wb: Any, alpha: float, beta: float
) -> Any:
    """The weighted V-statistic of :func:`mmd` with the absorbing masses, clipped at 0.

    Returns
    -------
    float or 0-d torch.Tensor
        ``wa^T Kxx wa + wb^T Kyy wb - 2 wa^T Kxy wb + (alpha - beta)^2``, for weights
        ``wa`` (n,) and ``wb`` (m,).
    """
    if is_tensor(Kxx):
        torch = sys.modules["torch"]
        wa, wb = torch.as_tensor(wa), torch.as_tensor(wb)
    value = wa @ Kxx @ wa + wb @ Kyy @ wb - 2.0 * (wa @ Kxy @ wb) + (alpha - beta) ** 2
    return value.clamp(min=0.0) if is_tensor(value) else max(float(value), 0.0)


def _dense_value(
    Kxx: Any, Kyy: Any, Kxy: Any, n: int, m: int, builtin: bool, unbiased: bool
) -> Any:
    """The U- or V-statistic of :func:`mmd` from its kernel matrices (n, n), (m, m), (n, m).

    Returns
    -------
    numpy scalar or 0-d torch.Tensor
        The estimate in float64; the V-statistic of a built-in kernel clipped at 0.
    """
    if unbiased:
        return (
            (_sum(Kxx) - _trace(Kxx)) / (n * (n - 1))
            + (_sum(Kyy) - _trace(Kyy)) / (m * (m - 1))
            - 2.0 * _sum(Kxy) / (n * m)
        )
    value = _sum(Kxx) / (n * n) + _sum(Kyy) / (m * m) - 2.0 * _sum(Kxy) / (n * m)
    if builtin:
        value = value.clamp(min=0.0) if is_tensor(value) else max(value, 0.0)
    return value


def _median_of(d: np.ndarray) -> float | None:
    """The median of condensed distances, of the positive ones when that is 0, or None."""
    s = _median(d)
    if s > 0.0:
        return s
    positive = d[d > 0.0]
    return _median(positive) if positive.size else None


def _median(d: np.ndarray) -> float:
    """``np.median`` of finite values (the same number) by one partition, without its NaN scan.

    The mean of the two middle values of an even count is formed as ``np.median`` forms
    it; four times faster on 500,000 distances.
    """
    k = d.size // 2
    if d.size % 2:
        return float(np.partition(d, k)[k])
    lo, hi = np.partition(d, [k - 1, k])[k - 1 : k + 1]
    return float((lo + hi) / 2.0)


def _pooled_value(
    x: np.ndarray, y: np.ndarray, kernel: str, bandwidth: Any, t: float, unbiased: bool
) -> float:
    """MMD^2 of scaled float64 samples from the condensed distances of ``[x; y]``.

    The condensed vector lists the pairs ``(i, j)``, ``i < j``, row by row; row
    ``i < n`` holds ``n - 1 - i`` expert-expert pairs, then the ``m`` expert-learner
    pairs; the rows ``i >= n`` are the learner-learner pairs. A built-in kernel is 1
    on the diagonal.
    """
    from scipy.spatial.distance import pdist

    n, m = x.shape[0], y.shape[0]
    d = pdist(np.concatenate([x, y], axis=0))
    if bandwidth == "median":
        s = _median_of(d)
        s = 1.0 if s is None else s
    else:
        s = max(bandwidth / t, _SMALLEST)
    K = d  # the distances become kernel values in place
    with np.errstate(over="ignore"):
        np.divide(K, s, out=K)
        if kernel == "rbf":
            np.multiply(K, K, out=K)
            K *= -0.5
        else:
            np.negative(K, out=K)
        np.exp(K, out=K)
    rows = np.arange(n + 1)
    start = rows * (n + m) - rows * (rows + 1) // 2  # where each row i <= n starts
    cross_start = start[:n] + (n - 1 - rows[:n])
    head = K[: start[n]]
    bounds = np.empty(2 * n - 1, dtype=np.int64)
    bounds[0::2], bounds[1::2] = cross_start, start[1:n]
    s_xy = float(np.add.reduceat(head, bounds)[0::2].sum()) if head.size else 0.0
    s_xx = float(head.sum()) - s_xy  # each off-diagonal pair once
    s_yy = float(K[start[n] :].sum())
    if unbiased:
        value = 2.0 * s_xx / (n * (n - 1)) + 2.0 * s_yy / (m * (m - 1)) - 2.0 * s_xy / (n * m)
    else:
        value = (2.0 * s_xx + n) / (n * n) + (2.0 * s_yy + m) / (m * m) - 2.0 * s_xy / (n * m)
        value = max(value, 0.0)
    return value


def _bounded_mmd(x, y, kernel, builtin, bandwidth, unbiased, weighted, wa, wb, alpha, beta, memory):
    """The estimate of :func:`mmd` from kernel sums over blocks (no matrix held whole)."""
    n, m = x.shape[0], y.shape[0]
    if builtin:
        x64, y64, s = _scaled_samples(x, y, bandwidth)
        kfun = KERNELS[kernel]

        def k(p, q):
            return kfun(p, q, s)

        symmetric = True
    else:
        x64, y64 = x, y

        def k(p, q):
            return _to64(cost_matrix(kernel, p, q, name="kernel"))

        symmetric = False
    if weighted:
        if is_tensor(x64):
            torch = sys.modules["torch"]
            wa = torch.as_tensor(wa, dtype=torch.float64, device=x64.device)
            wb = torch.as_tensor(wb, dtype=torch.float64, device=x64.device)
        sxx, _ = bounded.mmd_sums(k, x64, x64, wa, wa, memory, symmetric)
        syy, _ = bounded.mmd_sums(k, y64, y64, wb, wb, memory, symmetric)
        sxy, _ = bounded.mmd_sums(k, x64, y64, wa, wb, memory, False)
        value = max(sxx + syy - 2.0 * sxy + (alpha - beta) ** 2, 0.0)
    else:
        sxx, txx = bounded.mmd_sums(k, x64, x64, None, None, memory, symmetric)
        syy, tyy = bounded.mmd_sums(k, y64, y64, None, None, memory, symmetric)
        sxy, _ = bounded.mmd_sums(k, x64, y64, None, None, memory, False)
        if not symmetric:
            txx = bounded.mmd_trace(k, x64, memory)
            tyy = bounded.mmd_trace(k, y64, memory)
        if unbiased:
            value = (sxx - txx) / (n * (n - 1)) + (syy - tyy) / (m * (m - 1)) - 2.0 * sxy / (n * m)
        else:
            value = sxx / (n * n) + syy / (m * m) - 2.0 * sxy / (n * m)
            if builtin:
                value = max(value, 0.0)
    if is_tensor(x):
        return sys.modules["torch"].as_tensor(value, dtype=x.dtype, device=x.device)
    return np.asarray(value, dtype=x.dtype)[()]
