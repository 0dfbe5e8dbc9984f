"""Whole-dataset distances in bounded memory: time, peak memory and accuracy.

    python benchmarks/bench_large.py                # n = m = 32,000, d = 14, cosine
    python benchmarks/bench_large.py --n 8000 --mmd-n 20000
    python benchmarks/bench_large.py --skip occmatch floor pot mmd \
        --polish-sizes 2000 4000 --memory 64MB   # the Newton-CG polish, off and on

Everything runs on one thread (BLAS and torch). Each timed case runs in its own
subprocess, so that its peak resident memory (``resource.getrusage``) is its own;
tracemalloc reports the peak of numpy's allocations inside it.

Cases, for each ``reg``:

- occmatch's bounded path (``sinkhorn_distance(..., memory=budget)``): time,
  iterations, peak memory. ``--max-iter`` caps the iterations of the large run (the
  output then says the solve did not converge, and the time per iteration). Where
  numpy's float64 exp runs AVX-512 code the path forms and exponentiates its blocks
  with numpy's kernels, elsewhere with torch's where torch is installed; case
  ``occmatch-numpy`` or ``occmatch-torch`` runs it again with the other route
  (``--numpy-kernels`` makes numpy's the only occmatch case, ``--torch-kernels``
  torch's the default one);
- the machine floor: one BLAS product and one vectorised exponential over the same
  ``n^2`` entries, the fastest of four block sizes (2 MB to 128 MB, each buffer written
  once before it is timed), no solver code, and each pass above as a multiple of it;
- the floor: the same matrix products and exponentials, done once per iteration
  (one pass over the solver's blocks: the product of the factors and the
  exponential of every entry, and the row sums), timed for one pass (with the
  solver's kernels and with numpy's) and multiplied by occmatch's iterations;
- POT's lazy solver (``ot.bregman.empirical_sinkhorn2(..., isLazy=True)``): a few
  iterations timed at the full size and *projected* to occmatch's iteration count
  (POT's lazy solver is plain log-domain Sinkhorn: it needs at least as many);
- accuracy at ``--accuracy-n`` points: occmatch's bounded path (with its Newton-CG
  polish, and Sinkhorn alone) and POT's lazy solver (unless ``--skip pot``) against
  a dense float64 reference (occmatch's dense solver at tol 1e-11).

With ``--polish-sizes``, for each of these sizes and each ``reg``: occmatch's bounded
path with the final stage's Newton-CG polish switched off (Sinkhorn alone, as before
the polish) and on, side by side: passes over the blocks, wall and CPU time, the
ratios and the relative difference of the two values.

Then the MMD at ``--mmd-n`` points per side in bounded memory (time, peak memory).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import numpy as np  # noqa: E402

#: The kind of data (``--data``) the cases draw; set from the arguments in main.
DATA = "isotropic"


def data(n: int, m: int, d: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Expert and learner samples, (n, d) and (m, d), of the kind ``DATA`` names.

    ``isotropic``: expert ~ N(0, I), learner ~ N(0.5, I). ``structured``: two noisy
    copies of one closed curve, the learner's shifted along it
    (:func:`structured_data.structured_pair`), where Sinkhorn needs many more
    iterations.
    """
    if DATA == "structured":
        from structured_data import structured_pair

        return structured_pair(n, m, d, seed=seed)
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, d)), rng.normal(size=(m, d)) + 0.5


def _peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def case_occmatch(args) -> dict:
    import tracemalloc
    import warnings

    import occmatch
    from occmatch import SampleCost, _online

    if args.no_polish:
        _online._POLISH = False
    if args.numpy_kernels:
        _online._TORCH_KERNELS = False
    else:
        if args.torch_kernels:
            _online._TORCH_KERNELS = True
        _online.Ops(np.zeros(1))  # torch's import (about 2 s, 60 MB traced) not timed
    x, y = data(args.n, args.n, args.d)
    tracemalloc.start()
    t = time.perf_counter()
    cpu = time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", occmatch.ConvergenceWarning)
        res = occmatch.sinkhorn(
            None,
            None,
            SampleCost(x, y, "cosine"),
            reg=args.reg,
            memory=args.memory,
            max_iter=args.max_iter,
            progress=True,
        )
    seconds = time.perf_counter() - t
    cpu = time.process_time() - cpu
    _, peak = tracemalloc.get_traced_memory()
    from occmatch import bounded
    from occmatch.validation import check_memory

    return {
        "path": "bounded"
        if bounded.uses_bounded([(args.n, args.n)], check_memory(args.memory))
        else "dense",
        "value": float(res.value),
        "n_iter": res.n_iter,
        "converged": res.converged,
        "error": res.error,
        "seconds": seconds,
        "cpu_seconds": cpu,
        "tracemalloc_peak_mb": peak / 1e6,
        "peak_rss_mb": _peak_rss_mb(),
        "torch_kernels": _online.Ops(x)._tfrom is not None,
    }


#: Entries of the blocks the machine floor tries (2 MB to 128 MB of float64).
MACHINE_BLOCK_SIZES = (2**18, 2**20, 2**22, 2**24)


def case_floor(args) -> dict:
    """One pass of the bounded path's arithmetic: factor products, exponentials, sums.

    In the solver's CPU blocks, with torch's products and exponentials (where torch is
    installed) and with numpy's.
    """
    from occmatch import _online
    from occmatch.costs import unit_rows

    x, y = data(args.n, args.n, args.d)
    U, V = unit_rows(x), unit_rows(y)
    A = np.concatenate([U, np.ones((args.n, 2))], axis=1)
    B = np.concatenate([V / args.reg, np.full((args.n, 2), -1.0 / args.reg)], axis=1)
    entries = min(_online.MAX_BLOCK_ENTRIES, max(_online._CPU_BLOCK_ENTRIES, args.n))
    rows = max(1, entries // args.n)
    out = {}
    for route in (True, False):
        _online._TORCH_KERNELS = route
        ops = _online.Ops(x)
        t = time.perf_counter()
        total = 0.0
        cpu = time.process_time()
        for i0 in range(0, args.n, rows):
            Z = ops.matmul_t(A[i0 : i0 + rows], B)
            ops.exp_(Z)
            total += float(Z.sum())
        key = "numpy_" if route is False else ""
        out[f"{key}seconds_per_pass"] = time.perf_counter() - t
        out[f"{key}cpu_seconds_per_pass"] = time.process_time() - cpu
        out["torch_kernels"] = out.get("torch_kernels", ops._tfrom is not None)
    # The machine's floor: the same n^2 entries as one BLAS product and one in-place
    # vectorised exponential per block, and the sum; no solver code. The fastest of
    # MACHINE_BLOCK_SIZES (blocks in cache, or large enough that the product runs at
    # the BLAS's rate), each block buffer written once before it is timed (a first
    # write to fresh memory costs more than the arithmetic).
    best = None
    for entries in MACHINE_BLOCK_SIZES:
        rows = max(1, min(args.n, entries // args.n))
        Z = np.zeros((rows, args.n))
        t = time.perf_counter()
        cpu = time.process_time()
        total = 0.0
        for i0 in range(0, args.n, rows):
            block = Z[: min(rows, args.n - i0)]
            np.matmul(A[i0 : i0 + rows], B.T, out=block)
            np.exp(block, out=block)
            total += float(block.sum())
        wall, cpu = time.perf_counter() - t, time.process_time() - cpu
        if best is None or cpu < best[1]:
            best = (wall, cpu, rows * args.n)
    out["machine_seconds_per_pass"], out["machine_cpu_seconds_per_pass"] = best[:2]
    out["machine_block_entries"] = best[2]
    out["peak_rss_mb"] = _peak_rss_mb()
    return out


def case_pot(args) -> dict:
    import warnings

    import ot

    x, y = data(args.n, args.n, args.d)
    t = time.perf_counter()
    cpu = time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ot.bregman.empirical_sinkhorn2(
            x,
            y,
            args.reg,
            metric="cosine",
            numIterMax=args.pot_iters,
            stopThr=0.0,
            isLazy=True,
            batchSize=max(1, min(args.n, 2**22 // args.n)),
        )
    seconds = time.perf_counter() - t
    return {
        "iterations": args.pot_iters,
        "seconds_per_iteration": seconds / args.pot_iters,
        "cpu_seconds_per_iteration": (time.process_time() - cpu) / args.pot_iters,
        "peak_rss_mb": _peak_rss_mb(),
        "pot": ot.__version__,
    }


def case_accuracy(args) -> dict:
    import warnings

    import occmatch
    from occmatch import SampleCost, _online
    from occmatch.costs import cosine_cost

    n = args.accuracy_n
    x, y = data(n, n, args.d, seed=1)
    C = cosine_cost(x, y)
    t = time.perf_counter()
    ref = occmatch.sinkhorn(None, None, C, reg=args.reg, tol=1e-11)
    t_ref = time.perf_counter() - t
    out = {"n": n, "reference": float(ref.value), "reference_seconds": t_ref}
    for key, polish in (("occmatch_bounded", True), ("occmatch_sinkhorn_only", False)):
        _online._POLISH = polish
        t = time.perf_counter()
        res = occmatch.sinkhorn(None, None, SampleCost(x, y), reg=args.reg, memory="4MB")
        out[key] = {
            "abs_error": abs(float(res.value) - float(ref.value)),
            "rel_error": abs(float(res.value) / float(ref.value) - 1.0),
            "passes": res.n_iter,
            "seconds": time.perf_counter() - t,
        }
    _online._POLISH = True
    if not args.with_pot:
        return out
    import ot

    t = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # POT's lazy solver returns <P, M> (its "loss"), the quantity compared here.
        v, log = ot.bregman.empirical_sinkhorn2(
            x,
            y,
            args.reg,
            metric="cosine",
            numIterMax=args.pot_max_iter,
            stopThr=1e-9,
            isLazy=True,
            batchSize=max(1, min(n, 2**22 // n)),
            log=True,
        )
    out["pot_lazy"] = {
        "abs_error": abs(float(v) - float(ref.value)),
        "seconds": time.perf_counter() - t,
        "last_l1_marginal_error": float(log["err"][-1]) if log["err"] else None,
        "iterations": int(log["niter"]) + 1,
        "iterations_cap": args.pot_max_iter,
    }
    return out


def case_ott(args) -> dict:
    """OTT-JAX's online Sinkhorn (a point cloud with ``batch_size``), float64, one core.

    Per-iteration time at ``--ott-n`` points (a fixed number of iterations, timed on
    the second call of the jitted solve, so compilation is left out) and, at
    ``--accuracy-n`` points, a solve to ``threshold=1e-9`` (OTT's L1 marginal error)
    against the dense float64 reference: its iterations, time and error.
    """
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    os.environ["XLA_FLAGS"] = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import ott
    from ott.geometry import costs, pointcloud
    from ott.problems.linear import linear_problem
    from ott.solvers.linear import sinkhorn

    import occmatch
    from occmatch.costs import cosine_cost

    def solver(n, iters, threshold):
        def solve(x, y):
            geom = pointcloud.PointCloud(
                x, y, cost_fn=costs.Cosine(ridge=0.0), epsilon=args.reg,
                batch_size=max(1, min(n, 2**22 // n)),
            )  # fmt: skip
            out = sinkhorn.Sinkhorn(
                threshold=threshold, max_iterations=iters,
                min_iterations=iters if threshold == 0 else 0, inner_iterations=10,
            )(linear_problem.LinearProblem(geom))  # fmt: skip
            return out.primal_cost, out.n_iters, out.errors

        return jax.jit(solve)

    n = args.ott_n
    x, y = (jnp.asarray(a) for a in data(n, n, args.d))
    solve = solver(n, args.ott_iters, 0.0)
    jax.block_until_ready(solve(x, y))  # compile
    t = time.perf_counter()
    cpu = time.process_time()
    jax.block_until_ready(solve(x, y))
    per_iter = (time.perf_counter() - t) / args.ott_iters
    out = {
        "n": n,
        "seconds_per_iteration": per_iter,
        "cpu_seconds_per_iteration": (time.process_time() - cpu) / args.ott_iters,
        "ott": ott.__version__,
    }
    na = args.accuracy_n
    xa, ya = data(na, na, args.d, seed=1)
    ref = occmatch.sinkhorn(None, None, cosine_cost(xa, ya), reg=args.reg, tol=1e-11)
    solve = solver(na, args.pot_max_iter, 1e-9)
    jax.block_until_ready(solve(jnp.asarray(xa), jnp.asarray(ya)))  # compile
    t = time.perf_counter()
    value, n_iters, errors = jax.block_until_ready(solve(jnp.asarray(xa), jnp.asarray(ya)))
    errors = np.asarray(errors)
    errors = errors[errors >= 0]
    out["accuracy"] = {
        "n": na,
        "abs_error": abs(float(value) - float(ref.value)),
        "rel_error": abs(float(value) / float(ref.value) - 1.0),
        "iterations": int(n_iters),
        "last_l1_marginal_error": float(errors[-1]) if errors.size else None,
        "iterations_cap": args.pot_max_iter,
        "seconds": time.perf_counter() - t,
    }
    out["peak_rss_mb"] = _peak_rss_mb()
    return out


def case_mmd(args) -> dict:
    import occmatch

    x, y = data(args.mmd_n, args.mmd_n, args.d, seed=2)
    t = time.perf_counter()
    v = occmatch.mmd(x, y, memory=args.memory)
    return {
        "n": args.mmd_n,
        "mmd2": float(v),
        "seconds": time.perf_counter() - t,
        "peak_rss_mb": _peak_rss_mb(),
    }


CASES = {
    "occmatch": case_occmatch,
    "occmatch-numpy": case_occmatch,
    "occmatch-torch": case_occmatch,
    "floor": case_floor,
    "pot": case_pot,
    "accuracy": case_accuracy,
    "mmd": case_mmd,
    "ott": case_ott,
}


def run_case(name: str, args, **over) -> dict:
    """Run one case in a fresh subprocess (its own peak memory); returns its JSON."""
    argv = [sys.executable, __file__, "--case", name]
    for key, value in {**vars(args), **over}.items():
        if key in ("case", "regs", "skip", "polish_sizes"):
            continue
        if isinstance(value, bool):
            argv += [f"--{key.replace('_', '-')}"] if value else []
        elif value is not None:
            argv += [f"--{key.replace('_', '-')}", str(value)]
    out = subprocess.run(argv, capture_output=True, text=True, check=True)
    sys.stderr.write(out.stderr)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=32_000, help="points per side")
    p.add_argument("--d", type=int, default=14, help="feature dimension")
    p.add_argument(
        "--data",
        choices=["isotropic", "structured"],
        default="isotropic",
        help="Gaussian clouds, or trajectory-like curves (benchmarks/structured_data.py)",
    )
    p.add_argument("--regs", type=float, nargs="+", default=[0.05, 0.01])
    p.add_argument("--reg", type=float, default=0.05, help=argparse.SUPPRESS)
    p.add_argument("--memory", default="256MB", help="occmatch's memory budget")
    p.add_argument("--max-iter", type=int, default=100_000, help="cap of the large solve")
    p.add_argument("--pot-iters", type=int, default=2, help="POT iterations timed at n")
    p.add_argument("--pot-max-iter", type=int, default=2000, help="POT's cap at accuracy-n")
    p.add_argument("--accuracy-n", type=int, default=1000)
    p.add_argument("--mmd-n", type=int, default=100_000)
    p.add_argument("--ott-n", type=int, default=8000, help="points a side of OTT's timing")
    p.add_argument("--ott-iters", type=int, default=20, help="OTT iterations timed at ott-n")
    p.add_argument("--skip", nargs="*", default=[], choices=sorted(CASES))
    p.add_argument(
        "--polish-sizes",
        type=int,
        nargs="*",
        default=[],
        help="sizes n = m at which to time the bounded path with its polish off and on",
    )
    p.add_argument("--case", choices=sorted(CASES), help=argparse.SUPPRESS)
    p.add_argument("--no-polish", action="store_true", help=argparse.SUPPRESS)
    p.add_argument(
        "--numpy-kernels",
        action="store_true",
        help="block products and exponentials by numpy (the default where numpy's exp runs "
        "AVX-512)",
    )
    p.add_argument(
        "--torch-kernels",
        action="store_true",
        help="block products and exponentials by torch (the default where numpy's exp lacks "
        "AVX-512)",
    )
    p.add_argument("--with-pot", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    global DATA
    DATA = args.data
    if args.case:
        print(json.dumps(CASES[args.case](args)))
        return
    sizes = f"n = m = {args.n}" if not {"occmatch", "floor", "pot"} <= set(args.skip) else ""
    if args.polish_sizes:
        sizes += f" polish off/on at n = m = {args.polish_sizes}"
    print(
        f"load average at start: {os.getloadavg()}; one thread; {sizes.strip()}, d = {args.d}, "
        f"{args.data} data"
    )
    for reg in args.regs:
        print(f"\n== cosine, reg {reg}")
        res = {}
        # the default route (numpy's kernels where numpy's exp runs AVX-512, else torch's),
        # then the other one
        for case in ("occmatch", "occmatch-numpy", "occmatch-torch"):
            if case in args.skip or (case != "occmatch" and args.numpy_kernels):
                continue
            over = {"numpy_kernels": True} if case == "occmatch-numpy" else {}
            over = {"torch_kernels": True} if case == "occmatch-torch" else over
            default = res.get("occmatch", {}).get("torch_kernels")
            if case != "occmatch" and default is not None and default == (case == "occmatch-torch"):
                continue  # the default route was this one
            o = run_case(case, args, reg=reg, **over)
            if case == "occmatch":
                res["occmatch"] = o
            elif case == "occmatch-torch" and not o["torch_kernels"]:
                continue  # no torch
            state = "converged" if o["converged"] else "NOT converged (--max-iter)"
            exp = "torch's kernels" if o["torch_kernels"] else "numpy's kernels"
            print(
                f"occmatch {o['path']} path (memory {args.memory}, {exp}): {o['seconds']:.1f} s, "
                f"{o['n_iter']} iterations ({state}, marginal error {o['error']:.2e}), "
                f"{o['seconds'] / o['n_iter']:.2f} s per iteration ({o['cpu_seconds']:.1f} s "
                f"CPU in all), peak RSS "
                f"{o['peak_rss_mb']:.0f} MB, tracemalloc peak {o['tracemalloc_peak_mb']:.0f} MB"
            )
        if "floor" not in args.skip:
            fl = run_case("floor", args, reg=reg)
            for key, exp in (("", "torch's kernels"), ("numpy_", "numpy's kernels")):
                if key == "" and not fl["torch_kernels"]:
                    continue
                line = f"floor (products and exponentials once, {exp}): "
                line += (
                    f"{fl[key + 'seconds_per_pass']:.2f} s per pass "
                    f"({fl[key + 'cpu_seconds_per_pass']:.2f} s CPU)"
                )
                if "occmatch" in res:
                    k = res["occmatch"]["n_iter"]
                    line += f", x {k} iterations = {fl[key + 'cpu_seconds_per_pass'] * k:.1f} s CPU"
                print(line)
            machine = fl["machine_cpu_seconds_per_pass"]
            line = (
                "machine floor (one BLAS product and one vectorised exponential over the "
                f"same entries, the fastest of blocks of {MACHINE_BLOCK_SIZES} entries: "
                f"{fl['machine_block_entries']}): "
                f"{fl['machine_seconds_per_pass']:.2f} s per pass ({machine:.2f} s CPU)"
            )
            if "occmatch" in res:
                o = res["occmatch"]
                line += (
                    f"; occmatch's pass {o['cpu_seconds'] / o['n_iter'] / machine:.1f} x it, "
                    f"the solver's own floor {fl['cpu_seconds_per_pass'] / machine:.2f} x it"
                )
            print(line)
        if "pot" not in args.skip:
            pt = run_case("pot", args, reg=reg)
            line = (
                f"POT {pt['pot']} lazy (empirical_sinkhorn2, isLazy=True): "
                f"{pt['seconds_per_iteration']:.2f} s per iteration "
                f"({pt['cpu_seconds_per_iteration']:.2f} s CPU; timed over "
                f"{pt['iterations']}), peak RSS {pt['peak_rss_mb']:.0f} MB"
            )
            if "occmatch" in res:
                line += (
                    f"; PROJECTED to occmatch's {res['occmatch']['n_iter']} iterations: "
                    f"{pt['seconds_per_iteration'] * res['occmatch']['n_iter']:.0f} s"
                )
            print(line)
        for size in args.polish_sizes:
            runs = {
                on: run_case("occmatch", args, reg=reg, n=size, no_polish=not on)
                for on in (False, True)
            }
            for on, o in runs.items():
                state = "converged" if o["converged"] else "NOT converged (--max-iter)"
                print(
                    f"n = m = {size}, polish {'on ' if on else 'off'}: {o['n_iter']:5d} passes, "
                    f"{o['seconds']:7.1f} s ({o['cpu_seconds']:.1f} s CPU), {state}, "
                    f"marginal error {o['error']:.1e}, value {o['value']:.12f}"
                )
            off, on = runs[False], runs[True]
            print(
                f"n = m = {size}, polish on against off: {off['n_iter'] / on['n_iter']:.1f}x "
                f"fewer passes, {off['seconds'] / on['seconds']:.1f}x less time, values "
                f"within {abs(on['value'] / off['value'] - 1.0):.1e} (relative)"
            )
        if "accuracy" not in args.skip:
            acc = run_case("accuracy", args, reg=reg, with_pot="pot" not in args.skip)
            line = (
                f"accuracy at n = m = {acc['n']} against the dense float64 reference "
                f"{acc['reference']:.12f} ({acc['reference_seconds']:.1f} s): occmatch"
            )
            for key, what in (
                ("occmatch_bounded", "bounded"),
                ("occmatch_sinkhorn_only", "bounded without the polish"),
            ):
                o = acc[key]
                line += (
                    f" {what} {o['abs_error']:.1e} ({o['rel_error']:.1e} relative; "
                    f"{o['passes']} passes, {o['seconds']:.1f} s),"
                )
            if "pot_lazy" in acc:
                pl = acc["pot_lazy"]
                line += (
                    f" POT lazy {pl['abs_error']:.1e} ({pl['seconds']:.1f} s, "
                    f"{pl['iterations']} iterations, L1 marginal error "
                    f"{pl['last_l1_marginal_error']}, cap {pl['iterations_cap']} iterations)"
                )
            print(line.rstrip(","))
            if "pot" in res and "pot_lazy" in acc:
                it = acc["pot_lazy"]["iterations"]
                print(
                    f"POT lazy PROJECTED at n = m = {args.n} with the {it} iterations it "
                    f"took at n = m = {acc['n']}: {res['pot']['seconds_per_iteration'] * it:.0f} s"
                )
        if "ott" not in args.skip:
            ot_ = run_case("ott", args, reg=reg)
            a = ot_["accuracy"]
            scale = (args.n / ot_["n"]) ** 2
            line = (
                f"OTT-JAX {ot_['ott']} online (PointCloud batch_size, Cosine, float64, one "
                f"core): {ot_['seconds_per_iteration']:.3f} s per iteration "
                f"({ot_['cpu_seconds_per_iteration']:.3f} s CPU) at n = m = "
                f"{ot_['n']}; at n = m = {a['n']}: {a['iterations']} iterations to "
                f"threshold 1e-9 (L1 marginal error {a['last_l1_marginal_error']}, cap "
                f"{a['iterations_cap']}), {a['seconds']:.1f} s, error {a['abs_error']:.1e} "
                f"({a['rel_error']:.1e} relative) against the dense reference"
            )
            print(line)
            print(
                f"OTT-JAX PROJECTED at n = m = {args.n} (per iteration x {scale:.1f} for the "
                f"entries, x {a['iterations']} iterations): "
                f"{ot_['seconds_per_iteration'] * scale * a['iterations']:.0f} s"
            )
    if "mmd" not in args.skip:
        mm = run_case("mmd", args)
        print(
            f"\nMMD (rbf, median bandwidth) at n = m = {mm['n']}: {mm['seconds']:.1f} s, "
            f"peak RSS {mm['peak_rss_mb']:.0f} MB (memory {args.memory})"
        )
    print(f"load average at end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
