"""Digests of seeded solver problems and of a seeded SIL run, to show a restructuring exact.

Run from the repository root, before and after a change that should not change any
result; the two outputs must be equal line for line:

    python docs/results/bit-identity/bit_identity.py > before.json
    ... change ...
    python docs/results/bit-identity/bit_identity.py > after.json
    diff before.json after.json

Each entry is the SHA-256 of the float64 bytes (and iteration counts) of one result:

- 200 solver problems, 50 of each kind, their sizes, dimensions, costs and
  regularisations drawn from one seeded generator: ``dense`` (``occmatch.sinkhorn`` on
  a cost matrix: value, potentials, iterations), ``batch`` (``occmatch.sinkhorn_batch``,
  five problems a call), ``bounded`` (``occmatch.sinkhorn`` on a ``SampleCost`` under a
  small ``memory``, the blockwise path) and ``variants`` (``sinkhorn_distance`` and
  ``sinkhorn_divergence`` with a horizon, termination flags and the absorbing point,
  beside ``wasserstein_distance`` and ``mmd``);
- a seeded SIL run of 20 short iterations (``--sil`` only, about a minute): every numeric
  column of its ``progress.csv`` but the timings, and its final policy's parameters.

One BLAS and one torch thread, as the trainers run (a reduction split over threads may
round differently).
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np


def _digest(*parts) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(np.ascontiguousarray(np.asarray(p, dtype=np.float64)).tobytes())
    return h.hexdigest()[:16]


def _problem(rng: np.random.Generator):
    n, m, d = (int(v) for v in rng.integers([5, 5, 2], [61, 61, 11]))
    x = rng.normal(size=(n, d))
    y = rng.normal(size=(m, d)) * rng.uniform(0.5, 1.5) + rng.uniform(-0.5, 0.5)
    cost = ("cosine", "sqeuclidean")[int(rng.integers(2))]
    reg = float((0.1, 0.05, 0.01)[int(rng.integers(3))])
    return x, y, cost, reg


def solver_digests(seed: int = 0) -> dict[str, str]:
    """The 200 problems' digests, by ``kind-index``."""
    import occmatch
    from occmatch import bounded
    from occmatch.bounded import SampleCost
    from occmatch.costs import cost_matrix

    rng = np.random.default_rng(seed)
    out = {}
    for k in range(50):
        x, y, cost, reg = _problem(rng)
        C = cost_matrix(cost, x, y)
        r = occmatch.sinkhorn(None, None, C / C.max(), reg=reg)
        out[f"dense-{k}"] = _digest(r.value, r.f, r.g, r.n_iter)
    for k in range(10):
        costs = []
        for _ in range(5):
            x, y, cost, reg = _problem(rng)
            C = cost_matrix(cost, x, y)
            costs.append(C / C.max())
        r = occmatch.sinkhorn_batch(costs, reg=0.05)
        for j in range(5):
            out[f"batch-{5 * k + j}"] = _digest(r.values[j], r.f[j], r.g[j], r.n_iter[j])
    for k in range(50):
        _, _, _, reg = _problem(rng)
        n, m = (int(v) for v in rng.integers(100, 201, size=2))  # past 200 kB dense
        x, y = rng.normal(size=(n, 6)), rng.normal(size=(m, 6)) + 0.3
        assert bounded.uses_bounded([(n, m)], 200_000)
        r = occmatch.sinkhorn(None, None, SampleCost(x, y, "cosine"), reg=reg, memory="200kB")
        out[f"bounded-{k}"] = _digest(r.value, r.f, r.g, r.n_iter)
    for k in range(50):
        x, y, cost, _ = _problem(rng)
        kw = {"horizon": 100, "expert_terminated": False, "learner_terminated": True}
        values = [
            occmatch.sinkhorn_distance(x, y, cost="cosine", **kw),
            occmatch.sinkhorn_divergence(x, y, cost="cosine", **kw),
            occmatch.wasserstein_distance(x, y, cost=cost),
            occmatch.mmd(x, y),
        ]
        out[f"variants-{k}"] = _digest(*[float(v) for v in values])
    return out


def sil_digests(seed: int = 0) -> dict[str, str]:
    """A seeded 20-iteration SIL run's digests: its progress columns and final policy."""
    import torch

    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "occmatch_train", "sil", "--iterations", "20",
               "--steps-per-iteration", "2000", "--num-envs", "2", "--seed", str(seed),
               "--final-eval-episodes", "0", "--plot-every", "0", "--run-dir", str(run),
               "--no-progress"]  # fmt: skip
        subprocess.run(cmd, check=True, capture_output=True)
        rows = list(csv.DictReader((run / "progress.csv").open()))
        out = {}
        for col in rows[0]:
            if col.startswith("time") or col == "wall_s":
                continue
            try:
                out[f"sil-progress-{col}"] = _digest([float(r[col]) for r in rows])
            except ValueError:
                continue
        state = torch.load(run / "policy.pt", map_location="cpu", weights_only=True)
        tensors = {k: v for k, v in _flatten(state).items() if torch.is_tensor(v)}
        out["sil-policy"] = _digest(*[tensors[k].double().numpy() for k in sorted(tensors)])
        return out


def _flatten(d, prefix=""):
    flat = {}
    for k, v in d.items():
        if isinstance(v, dict):
            flat.update(_flatten(v, f"{prefix}{k}."))
        else:
            flat[f"{prefix}{k}"] = v
    return flat


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sil", action="store_true", help="also the seeded SIL run")
    args = parser.parse_args()
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    import torch

    torch.set_num_threads(1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # (an unconverged solve's digest is compared too)
        out = solver_digests()
    if args.sil:
        out.update(sil_digests())
    out["all"] = hashlib.sha256(json.dumps(out, sort_keys=True).encode()).hexdigest()[:16]
    print(json.dumps(out, indent=1, sort_keys=True))


if __name__ == "__main__":
    main()
