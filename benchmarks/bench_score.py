"""Time ``python -m occmatch score`` on 50 learner episodes against 32 Hopper trajectories.

The expert file is the bundled Hopper-v5 demonstrations (32 episodes of 1000
steps, subsampled every 20 steps by the command); the learner file holds 50
episodes made from them (episode ``i`` is demonstration ``i mod 32`` with
Gaussian noise of scale 0.05 on observations and actions), written to a
temporary directory. Prints the wall and CPU time of the command in this process
(one learner: the five metrics, no comparison) and of a two-learner run (with
the pairwise comparisons); on a machine shared with other jobs the CPU time is
the one-core time, the wall time is inflated. Usage::

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_score.py
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from occmatch.score import main

DEMOS = Path(__file__).resolve().parents[1] / "occmatch_train" / "data" / "hopper-v5" / "demos.npz"


def _learner(path: Path, seed: int) -> None:
    d = np.load(DEMOS)
    rng = np.random.default_rng(seed)
    lengths, starts = d["episode_lengths"], d["episode_starts"]
    obs, act = [], []
    for i in range(50):
        k = i % len(lengths)
        a, n = int(starts[k]), int(lengths[k])
        obs.append(d["observations"][a + k : a + k + n + 1] + 0.05 * rng.normal(size=(n + 1, 11)))
        act.append(d["actions"][a : a + n] + 0.05 * rng.normal(size=(n, 3)))
    n_steps = sum(len(x) for x in act)
    np.savez(
        path,
        observations=np.concatenate(obs),
        actions=np.concatenate(act),
        terminations=np.zeros(n_steps, bool),
        truncations=np.ones(n_steps, bool),
        episode_lengths=np.array([len(x) for x in act]),
    )


def run() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        a, b = Path(tmp) / "learner-a.npz", Path(tmp) / "learner-b.npz"
        _learner(a, 0)
        _learner(b, 1)
        for files in ([a], [a, b]):
            t0, c0 = time.perf_counter(), time.process_time()
            main([str(DEMOS), *map(str, files), "--output", str(Path(tmp) / "out.json")])
            print(
                f"score, {len(files)} learner file(s) x 50 episodes, 32 expert trajectories: "
                f"{time.perf_counter() - t0:.2f} s wall, {time.process_time() - c0:.2f} s CPU"
            )


if __name__ == "__main__":
    run()
