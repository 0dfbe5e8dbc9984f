"""Trajectory-like sample sets for the benchmarks: the data where convergence costs.

Isotropic Gaussian clouds are easy for Sinkhorn (15-20 iterations at reg 0.05); sets
shaped like occupancy measures are not. :func:`structured` draws them: 14 features,
feature ``k`` (1 to 14) the sinusoid ``sin(k t + phase)`` of a time ``t`` uniform on
``[0, 2 pi)``, plus Gaussian noise of standard deviation 0.1. The expert has phase 0,
the learner 0.4: two noisy copies of one closed curve in 14 dimensions, shifted along
it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["LEARNER_PHASE", "NOISE", "structured", "structured_pair"]

#: The learner's phase shift along the curve.
LEARNER_PHASE = 0.4
#: The standard deviation of the features' noise.
NOISE = 0.1


def structured(n: int, d: int = 14, *, phase: float = 0.0, seed: int = 0) -> np.ndarray:
    """``n`` points on the noisy curve ``(sin(k t + phase))_{k=1..d}``.

    Parameters
    ----------
    n : int
        Points.
    d : int, default 14
        Features (frequencies 1 to ``d``).
    phase : float, default 0.0
        The phase every feature is shifted by.
    seed : int, default 0
        Seed of the times and the noise.

    Returns
    -------
    numpy.ndarray, shape (n, d)
        Float64 samples.
    """
    rng = np.random.default_rng(seed)
    t = rng.uniform(0.0, 2.0 * np.pi, n)
    k = np.arange(1, d + 1)
    return np.sin(np.outer(t, k) + phase) + NOISE * rng.normal(size=(n, d))


def structured_pair(n: int, m: int, d: int = 14, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Expert (phase 0) and learner (phase ``LEARNER_PHASE``) samples, (n, d) and (m, d).

    Returns
    -------
    tuple of numpy.ndarray
        The expert's ``(n, d)`` and the learner's ``(m, d)`` samples, drawn with the
        seeds ``2 seed`` and ``2 seed + 1``.
    """
    return (
        structured(n, d, phase=0.0, seed=2 * seed),
        structured(m, d, phase=LEARNER_PHASE, seed=2 * seed + 1),
    )
