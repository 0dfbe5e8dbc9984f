"""The process's CPU thread pools: torch's and the BLAS libraries' behind numpy.

Rollouts and the small matrix products of the trainers (the Sinkhorn solves of the
rewards, their Newton steps) gain nothing from more threads, and where another process
holds the other cores each multithreaded BLAS call can wait a scheduler time slice: on a
2-core machine with a second training running, SIL's reward step took 0.6-3.3 s an
iteration with numpy's default two BLAS threads and 0.2-0.4 s with one.
"""

from __future__ import annotations

import torch
from threadpoolctl import threadpool_limits


def limit_threads(threads: int) -> threadpool_limits:
    """Run torch and every BLAS/OpenMP pool of the process on ``threads`` threads.

    Parameters
    ----------
    threads : int
        Threads per pool, at least 1.

    Returns
    -------
    threadpoolctl.threadpool_limits
        The limiter of the BLAS and OpenMP pools; its ``restore_original_limits()``
        gives them back their previous sizes (torch's is not restored).

    Raises
    ------
    ValueError
        If ``threads`` is not an integer of at least 1.
    """
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads must be an integer >= 1, got {threads!r}")
    torch.set_num_threads(threads)
    return threadpool_limits(limits=threads)
