"""The GPU check: the CUDA tests, then large bounded solves on the GPU beside the CPU path.

    python benchmarks/gpu_check.py                 # about 5 minutes on one GPU
    python benchmarks/gpu_check.py --sizes 32000   # the 32,000-point solve only

On a machine whose torch sees no CUDA device it prints why and exits with status 2,
having run nothing. Otherwise, in order:

1. the CUDA tests of the suite (``pytest -k cuda``; a CUDA test skipped there is a
   failure of the check);
2. for each size (32,000 and 100,000 points a side, d = 14, the isotropic clouds of
   ``bench_large.py``, cosine cost, ``reg`` 0.05 and ``tol`` 1e-9): the bounded solve
   of ``occmatch.sinkhorn`` on a ``SampleCost`` of CUDA tensors (float32 blocks by
   default, float64 with ``--float64``), to convergence: its time, passes, marginal
   error and value;
3. the CPU path on the same data, capped at ``--cpu-passes`` passes (a full CPU solve
   at these sizes takes minutes to hours): its time per pass, and the ratio of the
   CPU's time per pass to the GPU's, with the CPU time the GPU's pass count would take;
4. the float32 GPU value's relative difference to a float64 GPU solve at the smallest
   size (the accuracy float32 blocks give).

Prints one JSON object per line and a summary; exits 1 when a step failed.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def data(n: int, d: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Expert ~ N(0, I) and learner ~ N(0.5, I) samples, each (n, d) float64."""
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, d)), rng.normal(size=(n, d)) + 0.5


def no_gpu_reason() -> str | None:
    """Why this machine cannot run the check, or None where it can."""
    try:
        import torch
    except ImportError:
        return "torch is not installed (pip install -e '.[torch]')"
    if not torch.cuda.is_available():
        return (
            f"torch {torch.__version__} sees no CUDA device (torch.cuda.is_available() is "
            "False): run this on a machine with a GPU and a CUDA build of torch"
        )
    return None


def solve(x, y, reg: float, tol: float, memory: str, max_iter: int) -> dict:
    """One bounded solve of ``occmatch.sinkhorn`` on ``SampleCost(x, y)``: time and result."""
    import torch

    import occmatch

    on_gpu = isinstance(x, torch.Tensor) and x.is_cuda
    if on_gpu:
        torch.cuda.synchronize()
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", occmatch.ConvergenceWarning)
        res = occmatch.sinkhorn(
            None,
            None,
            occmatch.SampleCost(x, y, "cosine"),
            reg=reg,
            tol=tol,
            memory=memory,
            max_iter=max_iter,
        )
    if on_gpu:
        torch.cuda.synchronize()
    seconds = time.perf_counter() - start
    return {
        "seconds": seconds,
        "passes": int(res.n_iter),
        "seconds_per_pass": seconds / max(1, int(res.n_iter)),
        "converged": bool(res.converged),
        "error": float(res.error),
        "value": float(res.value),
    }


def run_tests() -> dict:
    """The suite's CUDA tests; a skipped one fails the check."""
    cmd = [sys.executable, "-m", "pytest", "-q", "-rs", "-k", "cuda", "tests/occmatch"]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    tail = out.stdout.strip().splitlines()[-1] if out.stdout.strip() else out.stderr[-500:]
    return {
        "step": "cuda tests",
        "ok": out.returncode == 0 and "skipped" not in tail,
        "summary": tail,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[32_000, 100_000])
    p.add_argument("--d", type=int, default=14)
    p.add_argument("--reg", type=float, default=0.05)
    p.add_argument("--tol", type=float, default=1e-9)
    p.add_argument("--memory", default="8GB", help="the solves' memory budget")
    p.add_argument("--cpu-passes", type=int, default=3, help="passes of the CPU reference")
    p.add_argument("--float64", action="store_true", help="float64 blocks on the GPU")
    p.add_argument("--skip-tests", action="store_true")
    args = p.parse_args(argv)
    reason = no_gpu_reason()
    if reason is not None:
        print(f"gpu_check: nothing run: {reason}", file=sys.stderr)
        return 2

    import torch

    print(json.dumps({"device": torch.cuda.get_device_name(0), "torch": torch.__version__}))
    ok = True
    if not args.skip_tests:
        tests = run_tests()
        print(json.dumps(tests))
        ok &= tests["ok"]
    dtype = torch.float64 if args.float64 else torch.float32
    for n in args.sizes:
        x, y = data(n, args.d)
        xg, yg = torch.from_numpy(x).to("cuda", dtype), torch.from_numpy(y).to("cuda", dtype)
        gpu = solve(xg, yg, args.reg, args.tol, args.memory, 100_000)
        cpu = solve(x, y, args.reg, args.tol, args.memory, args.cpu_passes)
        ratio = cpu["seconds_per_pass"] / gpu["seconds_per_pass"]
        row = {
            "step": f"solve {n} x {n}",
            "gpu_dtype": str(dtype).removeprefix("torch."),
            "gpu": gpu,
            "cpu_capped": cpu,
            "cpu_over_gpu_per_pass": ratio,
            "cpu_projected_seconds": cpu["seconds_per_pass"] * gpu["passes"],
        }
        print(json.dumps(row))
        ok &= gpu["converged"] and bool(np.isfinite(gpu["value"]))
    if not args.float64:
        n = min(args.sizes)
        x, y = data(n, args.d)
        ref = solve(torch.from_numpy(x).cuda(), torch.from_numpy(y).cuda(), args.reg,
                    args.tol, args.memory, 100_000)  # fmt: skip
        f32 = solve(torch.from_numpy(x).to("cuda", torch.float32),
                    torch.from_numpy(y).to("cuda", torch.float32), args.reg, args.tol,
                    args.memory, 100_000)  # fmt: skip
        rel = abs(f32["value"] - ref["value"]) / abs(ref["value"])
        print(json.dumps({"step": f"float32 accuracy at {n}", "relative_difference": rel,
                          "float64_seconds": ref["seconds"]}))  # fmt: skip
    print(f"gpu_check: {'passed' if ok else 'FAILED'}", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
