"""Side-by-side benchmarks of occmatch's Sinkhorn against POT (and GeomLoss).

Run ``python benchmarks/bench_sinkhorn.py`` (add ``--quick`` for fewer
repetitions). Each benchmark runs the peers on the same data in the same
process and prints medians over repetitions and the ratios:

1. SIL workload: 50 learner episodes of 1000 points against 50-point expert
   trajectories (d = 14, cosine cost, reg 0.01, marginal error 1e-9):
   ``occmatch.sinkhorn_distances`` (one batched call) against a loop of
   ``ot.sinkhorn2`` (the reference implementation's solver).
   1b. Gaussian pairs (``--only gaussian``): 20 random pairs of 50 against
   700-1000 standard normal points (d = 14, the same cost and tolerance), the
   peers alternating within each repetition.
2. Stability: reg 0.01 on float32 data and reg 1e-3 on float64 data, against a
   float64 log-domain reference (POT ``sinkhorn_log``, tight tolerance).
3. Dense n = m = 5000, d = 14: time per iteration against two matrix-vector
   products over a float64 kernel measured here (the memory-bandwidth floor),
   and total time against POT and GeomLoss.
4. GeomLoss values: its ``SamplesLoss("sinkhorn", debias=False)``
   against occmatch's regularised objective on the same cost ``|x - y|^2 / 2``
   and epsilon, for three of GeomLoss's annealing factors (n = 300, d = 5).

The numbers depend on the machine and on what else runs on it; thread settings
are printed with the results.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
import warnings

import numpy as np

import occmatch
from occmatch.__main__ import _gait


def _median_time(fn, repeat: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def _machine() -> str:
    threads = os.environ.get("OPENBLAS_NUM_THREADS", "default")
    return (
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"numpy {np.__version__}, OPENBLAS_NUM_THREADS={threads}"
    )


def _pot_loop(xs, ys, reg: float, tol: float) -> tuple[np.ndarray, list[int]]:
    """POT's ``sinkhorn2`` on each cosine-cost pair, uniform weights, no iteration cap.

    Returns the values (float64, one per pair) and POT's iteration counts.
    """
    import ot

    out, iters = [], []
    for x, y in zip(xs, ys, strict=True):
        C = occmatch.cosine_cost(x, y)
        a, b = np.full(len(x), 1 / len(x)), np.full(len(y), 1 / len(y))
        v, log = ot.sinkhorn2(a, b, C, reg, numItermax=1_000_000, stopThr=tol, log=True)
        out.append(float(v))
        iters.append(log["niter"])
    return np.array(out), iters


def sil_workload(repeat: int, seed: int = 0) -> dict:
    """Benchmark 1: batched occmatch against a loop of POT ``sinkhorn2``."""
    import ot

    rng = np.random.default_rng(seed)
    experts = [_gait(rng, 50, phase_noise=0.0, drift=0.0) for _ in range(16)]
    learners = [_gait(rng, 1000, phase_noise=0.2, drift=0.1) for _ in range(50)]
    pairing = rng.integers(0, len(experts), size=len(learners))
    paired = [experts[k] for k in pairing]
    reg, tol = 0.01, 1e-9

    def occ():
        return occmatch.sinkhorn_distances(paired, learners, reg=reg, tol=tol)

    def pot():
        return _pot_loop(paired, learners, reg, tol)

    t_occ, d_occ = _median_time(occ, repeat)
    t_pot, (d_pot, pot_iters) = _median_time(pot, repeat)
    costs = [occmatch.cosine_cost(e, l) for e, l in zip(paired, learners, strict=True)]
    res = occmatch.sinkhorn_batch(costs, reg=reg, tol=tol)
    rel = float(np.max(np.abs(d_occ - d_pot) / d_pot))

    # The next training iteration: new episodes of the same policy, each pair
    # started from the mean row potentials of this batch's pairs with its expert.
    starts = {
        int(k): np.mean([res.f[i] - res.f[i].mean() for i in np.flatnonzero(pairing == k)], 0)
        for k in np.unique(pairing)
    }
    nxt = [_gait(rng, 1000, phase_noise=0.2, drift=0.1) for _ in range(50)]
    costs2 = [occmatch.cosine_cost(e, l) for e, l in zip(paired, nxt, strict=True)]
    init = [starts[int(k)] for k in pairing]

    def occ_warm():
        return occmatch.sinkhorn_batch(costs2, reg=reg, tol=tol, init_f=init)

    def pot_warm():
        # POT's warm start takes log scalings; its first update overwrites v.
        out, iters = [], []
        for C, f0 in zip(costs2, init, strict=True):
            n, m = C.shape
            a, b = np.full(n, 1 / n), np.full(m, 1 / m)
            start = (np.log(a) + f0 / reg, np.zeros(m))
            P, log = ot.sinkhorn(
                a, b, C, reg, numItermax=1_000_000, stopThr=tol, log=True, warmstart=start
            )
            out.append(float((P * C).sum()))
            iters.append(log["niter"])
        return np.array(out), iters

    t_occ_w, res_w = _median_time(occ_warm, repeat)
    t_pot_w, (d_pot_w, pot_iters_w) = _median_time(pot_warm, repeat)
    res_cold = occmatch.sinkhorn_batch(costs2, reg=reg, tol=tol)
    return {
        "warm_occmatch_s": t_occ_w,
        "warm_pot_s": t_pot_w,
        "warm_speedup": t_pot_w / t_occ_w,
        "warm_max_rel_diff": float(np.max(np.abs(np.asarray(res_w.values) - d_pot_w) / d_pot_w)),
        "warm_occ_iters_median": float(np.median(res_w.n_iter)),
        "warm_occ_cold_iters_median": float(np.median(res_cold.n_iter)),
        "warm_pot_iters_median": float(np.median(pot_iters_w)),
        "occmatch_s": t_occ,
        "pot_s": t_pot,
        "speedup": t_pot / t_occ,
        "max_rel_diff": rel,
        "occ_iters_median": float(np.median(res.n_iter)),
        "occ_iters_total": int(res.n_iter.sum()),
        "pot_iters_median": float(np.median(pot_iters)),
        "pot_iters_total": int(np.sum(pot_iters)),
    }


def gaussian_pairs(n_pairs: int = 20, seed: int = 0) -> tuple[list, list]:
    """Random pairs: 50 standard normal points against 700 to 1000 of them, d = 14."""
    rng = np.random.default_rng(seed)
    xs = [rng.normal(size=(50, 14)) for _ in range(n_pairs)]
    ys = [rng.normal(size=(int(rng.integers(700, 1001)), 14)) for _ in range(n_pairs)]
    return xs, ys


def gaussian_workload(repeat: int, seed: int = 0) -> dict:
    """Benchmark 1b: random Gaussian pairs, batched occmatch against a POT loop.

    Each repetition times both peers back to back (wall and CPU time), so that a
    change in the machine's load hits both; the ratios are of the medians.
    """

    xs, ys = gaussian_pairs(seed=seed)
    reg, tol = 0.01, 1e-9

    def occ():
        return occmatch.sinkhorn_distances(xs, ys, reg=reg, tol=tol)

    def pot():
        return _pot_loop(xs, ys, reg, tol)

    occ(), pot()  # first calls: imports (POT loads its array backends) and allocations
    wall: dict[str, list[float]] = {"occ": [], "pot": []}
    cpu: dict[str, list[float]] = {"occ": [], "pot": []}
    d_occ = d_pot = pot_iters = None
    for _ in range(repeat):
        for name, fn in (("occ", occ), ("pot", pot)):
            t0, c0 = time.perf_counter(), time.process_time()
            out = fn()
            wall[name].append(time.perf_counter() - t0)
            cpu[name].append(time.process_time() - c0)
            if name == "occ":
                d_occ = out
            else:
                d_pot, pot_iters = out
    costs = [occmatch.cosine_cost(x, y) for x, y in zip(xs, ys, strict=True)]
    res = occmatch.sinkhorn_batch(costs, reg=reg, tol=tol)
    med = {k: statistics.median(v) for k, v in wall.items()}
    med_cpu = {k: statistics.median(v) for k, v in cpu.items()}
    return {
        "occmatch_s": med["occ"],
        "pot_s": med["pot"],
        "speedup": med["pot"] / med["occ"],
        "occmatch_cpu_s": med_cpu["occ"],
        "pot_cpu_s": med_cpu["pot"],
        "cpu_speedup": med_cpu["pot"] / med_cpu["occ"],
        "speedups": [p / o for o, p in zip(wall["occ"], wall["pot"], strict=True)],
        "max_rel_diff": float(np.max(np.abs(d_occ - d_pot) / d_pot)),
        "occ_iters_median": float(np.median(res.n_iter)),
        "occ_iters_total": int(res.n_iter.sum()),
        "pot_iters_median": float(np.median(pot_iters)),
        "pot_iters_total": int(np.sum(pot_iters)),
    }


def _print_gaussian(r: dict) -> None:
    print("\n1b. Gaussian pairs (20 x [50 vs 700-1000], d=14, cosine, reg 0.01, tol 1e-9)")
    print(
        f"   occmatch batched : {r['occmatch_s'] * 1e3:8.1f} ms, CPU "
        f"{r['occmatch_cpu_s'] * 1e3:7.1f} ms  (iterations median "
        f"{r['occ_iters_median']:.0f}, total {r['occ_iters_total']})"
    )
    print(
        f"   POT sinkhorn2 loop: {r['pot_s'] * 1e3:8.1f} ms, CPU {r['pot_cpu_s'] * 1e3:7.1f} ms"
        f"  (iterations median {r['pot_iters_median']:.0f}, total {r['pot_iters_total']})"
    )
    each = ", ".join(f"{s:.1f}" for s in r["speedups"])
    print(
        f"   speed-up {r['speedup']:.1f}x (CPU time {r['cpu_speedup']:.1f}x; per repetition "
        f"{each}), max relative difference {r['max_rel_diff']:.1e}"
    )


def stability(seed: int = 0) -> list[dict]:
    """Benchmark 2: small reg in float32 and float64 against a log-domain reference."""
    import ot

    rng = np.random.default_rng(seed)
    rows = []
    # A learner far from the expert (early in training): every cosine cost is
    # above 1, so exp(-C / reg) underflows in float32 at reg 0.01 and in
    # float64 at reg 1e-3 (plain-kernel Sinkhorn then divides 0 by 0).
    for dtype, reg in ((np.float32, 0.01), (np.float64, 1e-3)):
        x = _gait(rng, 50, phase_noise=0.0, drift=0.0).astype(dtype)
        y = (-_gait(rng, 400, phase_noise=0.3, drift=0.2) + 1.0).astype(dtype)
        C64 = occmatch.cosine_cost(x.astype(np.float64), y.astype(np.float64))
        a, b = np.full(len(x), 1 / len(x)), np.full(len(y), 1 / len(y))
        P_ref = ot.sinkhorn(a, b, C64, reg, method="sinkhorn_log", numItermax=20_000, stopThr=1e-10)
        ref = float(np.sum(P_ref * C64))
        ref_err = float(max(np.abs(P_ref.sum(1) - a).sum(), np.abs(P_ref.sum(0) - b).sum()))
        t0 = time.perf_counter()
        d = occmatch.sinkhorn_distance(x, y, reg=reg)
        t_occ = time.perf_counter() - t0
        C = occmatch.cosine_cost(x, y)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with np.errstate(all="ignore"):
                try:
                    pot_default = float(ot.sinkhorn2(a.astype(dtype), b.astype(dtype), C, reg))
                except Exception as exc:  # report whatever POT does, as data
                    pot_default = f"error: {type(exc).__name__}"
        rows.append(
            {
                "case": f"{np.dtype(dtype).name}, reg {reg:g}",
                "reference": ref,
                "reference_marginal_l1": ref_err,
                "occmatch": float(d),
                "occmatch_dtype": str(np.asarray(d).dtype),
                "occmatch_abs_err": abs(float(d) - ref),
                "occmatch_s": t_occ,
                "pot_default": pot_default,
            }
        )
    return rows


def _two_matvecs_time(K: np.ndarray, repeat: int) -> float:
    """Median time of ``K @ (K.T @ u)``: the memory floor of one Sinkhorn iteration."""
    u = np.full(K.shape[0], 1.0 / K.shape[0])
    t, _ = _median_time(lambda: K @ (K.T @ u), repeat)
    return t


def dense(repeat: int, n: int = 5000, seed: int = 0) -> dict:
    """Benchmark 3: one dense n x n problem; per-iteration cost and totals."""
    import ot

    rng = np.random.default_rng(seed)
    x = _gait(rng, n, phase_noise=0.0, drift=0.0)
    y = _gait(rng, n, phase_noise=0.3, drift=0.2)
    reg, tol = 0.01, 1e-9
    C = occmatch.cosine_cost(x, y)
    t_mv = _two_matvecs_time(np.exp(-C / reg), 5 * repeat)
    t_occ, res = _median_time(lambda: occmatch.sinkhorn(None, None, C, reg=reg, tol=tol), repeat)
    a = np.full(n, 1.0 / n)

    def pot():
        return ot.sinkhorn2(a, a, C, reg, numItermax=1_000_000, stopThr=tol, log=True)

    t_pot, (v_pot, log) = _median_time(pot, repeat)
    out = {
        "n": n,
        "two_matvecs_s": t_mv,
        "occmatch_s": t_occ,
        "occmatch_iters": res.n_iter,
        "occmatch_per_iter_s": t_occ / res.n_iter,
        "per_iter_over_floor": t_occ / res.n_iter / t_mv,
        "pot_s": t_pot,
        "pot_iters": log["niter"],
        "pot_per_iter_s": t_pot / log["niter"],
        "speedup_vs_pot": t_pot / t_occ,
        "rel_diff_vs_pot": abs(float(res.value) - float(v_pot)) / float(v_pot),
    }
    try:
        import torch
        from geomloss import SamplesLoss
    except ImportError:
        out["geomloss_s"] = None
        return out
    torch.set_num_threads(int(os.environ.get("OPENBLAS_NUM_THREADS", os.cpu_count() or 1)))
    xt, yt = torch.as_tensor(x), torch.as_tensor(y)
    # GeomLoss's regularised OT (eps-scaling, fixed schedule) with its squared
    # Euclidean cost |x - y|^2 / 2, blur^2 = eps: a timing peer, not the same value.
    loss = SamplesLoss(
        "sinkhorn", p=2, blur=reg**0.5, debias=False, scaling=0.9, backend="tensorized"
    )
    t_geo, _ = _median_time(lambda: loss(xt, yt), repeat)
    C2 = occmatch.sqeuclidean_cost(x, y) / 2
    t_occ2, _ = _median_time(lambda: occmatch.sinkhorn(None, None, C2, reg=reg, tol=1e-6), repeat)
    out["geomloss_s"] = t_geo
    out["occmatch_sqeuclid_tol1e-6_s"] = t_occ2
    return out


def geomloss_values(n: int = 300, reg: float = 0.01) -> dict | None:
    """GeomLoss's regularised OT value against occmatch's converged objective.

    Both use the KL-to-product entropy (occmatch's ``objective``); GeomLoss runs one
    symmetric update per epsilon of its annealing schedule, so its value at the final
    epsilon depends on the annealing factor ``scaling`` and approaches the converged
    objective as ``scaling`` tends to 1.
    """
    try:
        import torch
        from geomloss import SamplesLoss
    except ImportError:
        return None
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(n, 5)), rng.normal(size=(n, 5)) + 0.5
    res = occmatch.sinkhorn(None, None, occmatch.sqeuclidean_cost(x, y) / 2, reg=reg)
    xt, yt = torch.as_tensor(x), torch.as_tensor(y)
    out = {"occmatch_objective": float(res.objective), "geomloss": {}}
    for scaling in (0.5, 0.9, 0.99):
        loss = SamplesLoss(
            "sinkhorn", p=2, blur=reg**0.5, debias=False, scaling=scaling, backend="tensorized"
        )
        out["geomloss"][scaling] = float(loss(xt, yt))
    return out


_BENCHMARKS = ("sil", "gaussian", "stability", "dense", "geomloss")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    parser.add_argument("--skip-dense", action="store_true", help="skip benchmark 3")
    parser.add_argument("--dense-n", type=int, default=5000, help="points a side in benchmark 3")
    parser.add_argument(
        "--only",
        nargs="+",
        choices=_BENCHMARKS,
        default=None,
        help="run only these benchmarks (default: all)",
    )
    parser.add_argument(
        "--repeat", type=int, default=None, help="repetitions (default 7, 3 with --quick)"
    )
    args = parser.parse_args()
    repeat = args.repeat or (3 if args.quick else 7)
    run = set(args.only or _BENCHMARKS)
    if args.skip_dense:
        run.discard("dense")
    print("machine:", _machine())
    if "sil" in run:
        _print_sil(sil_workload(repeat))
    if "gaussian" in run:
        _print_gaussian(gaussian_workload(repeat))
    if "stability" in run:
        _print_stability()
    if "dense" in run:
        _print_dense(dense(1, n=args.dense_n))
    if "geomloss" in run:
        _print_geomloss(geomloss_values())


def _print_sil(r: dict) -> None:
    print("\n1. SIL workload (50 x [50 vs 1000], d=14, cosine, reg 0.01, tol 1e-9)")
    print(
        f"   occmatch batched : {r['occmatch_s'] * 1e3:8.1f} ms  "
        f"(iterations median {r['occ_iters_median']:.0f}, total {r['occ_iters_total']})"
    )
    print(
        f"   POT sinkhorn2 loop: {r['pot_s'] * 1e3:8.1f} ms  "
        f"(iterations median {r['pot_iters_median']:.0f}, total {r['pot_iters_total']})"
    )
    print(f"   speed-up {r['speedup']:.1f}x, max relative difference {r['max_rel_diff']:.1e}")
    print("   next iteration's batch, warm-started from this one's potentials per expert:")
    print(
        f"   occmatch batched : {r['warm_occmatch_s'] * 1e3:8.1f} ms  "
        f"(iterations median {r['warm_occ_iters_median']:.0f}; cold "
        f"{r['warm_occ_cold_iters_median']:.0f})"
    )
    print(
        f"   POT sinkhorn loop: {r['warm_pot_s'] * 1e3:8.1f} ms  "
        f"(iterations median {r['warm_pot_iters_median']:.0f})"
    )
    print(
        f"   speed-up {r['warm_speedup']:.1f}x, max relative difference "
        f"{r['warm_max_rel_diff']:.1e}"
    )


def _print_stability() -> None:
    print("\n2. Stability (log-domain float64 reference)")
    for row in stability():
        print(
            f"   {row['case']:<18} reference {row['reference']:.6f} (marginal L1 "
            f"{row['reference_marginal_l1']:.0e})  occmatch "
            f"{row['occmatch']:.6f} ({row['occmatch_dtype']}, |err| "
            f"{row['occmatch_abs_err']:.1e})  POT default: {row['pot_default']}"
        )


def _print_dense(d: dict) -> None:
    print(f"\n3. Dense n = m = {d['n']}, d = 14, cosine, reg 0.01, tol 1e-9")
    print(f"   two kernel matvecs (floor): {d['two_matvecs_s'] * 1e3:.1f} ms")
    print(
        f"   occmatch: {d['occmatch_s']:.2f} s, {d['occmatch_iters']} iterations, "
        f"{d['occmatch_per_iter_s'] * 1e3:.1f} ms/iter = "
        f"{d['per_iter_over_floor']:.2f}x the floor"
    )
    print(
        f"   POT     : {d['pot_s']:.2f} s, {d['pot_iters']} iterations, "
        f"{d['pot_per_iter_s'] * 1e3:.1f} ms/iter; occmatch {d['speedup_vs_pot']:.1f}x "
        f"faster, relative difference {d['rel_diff_vs_pot']:.1e}"
    )
    if d.get("geomloss_s") is not None:
        print(
            f"   GeomLoss (sqeuclidean/2, eps-scaling, tensorized): {d['geomloss_s']:.2f} s;"
            f" occmatch on the same cost to tol 1e-6: "
            f"{d['occmatch_sqeuclid_tol1e-6_s']:.2f} s"
        )


def _print_geomloss(g: dict | None) -> None:
    if g is None:
        return
    print("\n4. GeomLoss value (n = 300, d = 5, |x - y|^2 / 2, reg 0.01, debias=False)")
    print(f"   occmatch objective (converged, tol 1e-9): {g['occmatch_objective']:.6f}")
    for scaling, v in g["geomloss"].items():
        rel = v / g["occmatch_objective"] - 1
        print(f"   GeomLoss scaling {scaling:<4}: {v:.6f} ({rel:+.2%})")


if __name__ == "__main__":
    main()
