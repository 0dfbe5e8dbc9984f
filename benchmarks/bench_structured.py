"""Sinkhorn on trajectory-like data, where convergence, not the pass, is what costs.

    python benchmarks/bench_structured.py              # n = m = 4000, reg 0.05, tol 1e-9
    python benchmarks/bench_structured.py --n 2000 --regs 0.05 0.01

The data (:mod:`structured_data`): two noisy copies of one closed curve in 14
dimensions, the learner's shifted along it, cosine cost. One thread (BLAS and torch),
every solver in this process on the same cost matrix, CPU time
(``time.process_time``), one run each (``--repeat`` for the median of more):

- occmatch's dense solver, ``occmatch.sinkhorn(a, b, C, reg, tol=1e-9)``;
- occmatch's bounded path on the same samples (``SampleCost`` under ``--memory``,
  by default a quarter of what the dense solve needs, so that it takes the bounded
  path: the cost in blocks, never the matrix), with its Newton-CG polish;
- POT's ``ot.sinkhorn`` (Sinkhorn-Knopp on the matrix) at ``stopThr=1e-9``, no
  iteration cap (POT checks the L2 error of the column marginal every 10 iterations,
  occmatch the larger of both marginals' L2 errors);

each with its iterations (the bounded path's are passes over the blocks), its marginal
error measured here on the plan it returns, its value's relative difference to a float64
reference (occmatch's dense solve at tol 1e-12) and its time against occmatch's dense
solve.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import numpy as np  # noqa: E402
from structured_data import structured_pair  # noqa: E402

import occmatch  # noqa: E402


def _cpu(fn, repeat: int):
    times, out = [], None
    for _ in range(repeat):
        t = time.process_time()
        out = fn()
        times.append(time.process_time() - t)
    return statistics.median(times), out


def _marginal_error(P: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    return max(float(np.linalg.norm(P.sum(1) - a)), float(np.linalg.norm(P.sum(0) - b)))


def run(n: int, reg: float, memory: str | None, repeat: int) -> list[dict]:
    """The three solvers on one problem; one dict per solver.

    Returns
    -------
    list of dict
        ``solver``, ``cpu_seconds``, ``iterations``, ``error`` (the returned plan's
        marginal error), ``relative_difference`` (of its value to the reference) and
        ``against_occmatch`` (its time over occmatch's dense solve's).
    """
    import ot

    x, y = structured_pair(n, n)
    C = occmatch.costs.cost_matrix("cosine", x, y)
    a = np.full(n, 1.0 / n)
    ref = float(occmatch.sinkhorn(a, a, C, reg=reg, tol=1e-12).value)
    rows = []
    t, r = _cpu(lambda: occmatch.sinkhorn(a, a, C, reg=reg, tol=1e-9), repeat)
    rows.append(("occmatch dense", t, r.n_iter, _marginal_error(r.plan, a, a), float(r.value)))
    cost = occmatch.SampleCost(x, y, "cosine")
    if memory is None:
        memory = occmatch.bounded.dense_bytes([(n, n)]) // 4
    t, r = _cpu(lambda: occmatch.sinkhorn(a, a, cost, reg=reg, tol=1e-9, memory=memory), repeat)
    rows.append(("occmatch bounded", t, r.n_iter, r.error, float(r.value)))
    t, (P, log) = _cpu(
        lambda: ot.sinkhorn(a, a, C, reg, stopThr=1e-9, numItermax=10**6, log=True), repeat
    )
    pot = ("POT ot.sinkhorn", t, int(log["niter"]), _marginal_error(P, a, a), float((P * C).sum()))
    rows.append(pot)
    base = rows[0][1]
    return [
        {
            "solver": name,
            "cpu_seconds": t,
            "iterations": it,
            "error": err,
            "relative_difference": abs(value - ref) / abs(ref),
            "against_occmatch": t / base,
        }
        for name, t, it, err, value in rows
    ]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=4000, help="points a side")
    p.add_argument("--regs", type=float, nargs="+", default=[0.05])
    p.add_argument(
        "--memory", default=None, help="the bounded path's budget (default: a quarter of dense)"
    )
    p.add_argument("--repeat", type=int, default=1, help="runs per solver (the median)")
    args = p.parse_args()
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except ImportError:
        pass
    print(f"load average at start: {os.getloadavg()}; one thread; n = m = {args.n}, d = 14")
    for reg in args.regs:
        print(f"\n== structured data, cosine, reg {reg}, tol 1e-9")
        print(
            "| solver | CPU time | iterations | marginal error | relative difference "
            "| time / occmatch dense |"
        )
        print("| --- | --- | --- | --- | --- | --- |")
        for r in run(args.n, reg, args.memory, args.repeat):
            print(
                f"| {r['solver']} | {r['cpu_seconds']:.2f} s | {r['iterations']} | "
                f"{r['error']:.1e} | {r['relative_difference']:.1e} | "
                f"{r['against_occmatch']:.2f}x |"
            )
    print(f"\nload average at end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
