"""The measurements of docs/results.md ("Metric variants") on saved Hopper-v5 rollouts.

Reads the rollouts written by ``benchmarks/hopper_variants_data.py`` (``--data``,
default runs/hopper-variants: expert.npz with 300 expert episodes, noisy-0.1,
noisy-0.33, noisy-0.34 and noisy-1.5 with 50 episodes each) and the bundled
demonstrations (32 expert trajectories, subsampled every 20 steps), and prints

1. the paper's and the termination-aware metric of the near-expert (noisy-0.1)
   and the early-ending (noisy-1.5) policy;
2. ``occmatch.compare`` of 50 expert episodes against each weaker policy;
3. ``--trials`` null trials: two disjoint sets of 50 episodes drawn (seeded) from
   the 300 expert episodes, compared with seed = trial; the number of trials
   without a significant difference (p >= 0.01, and p >= 0.05).

Usage::

    OPENBLAS_NUM_THREADS=1 python benchmarks/metric_variants_hopper.py --trials 100
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import occmatch
from occmatch.io import read_episodes

DEMOS = Path(__file__).resolve().parents[1] / "occmatch_train" / "data" / "hopper-v5" / "demos.npz"


def features(path, stats):
    mean, std, clip = stats
    f = read_episodes(path)
    return [
        {
            "observations": np.clip((e["observations"] - mean) / std, -clip, clip),
            "actions": e["actions"],
            "terminations": e["terminations"],
        }
        for e in f.episodes
    ]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--data", type=Path, default=Path("runs/hopper-variants"))
    parser.add_argument("--trials", type=int, default=100)
    args = parser.parse_args()
    demos = read_episodes(DEMOS)
    stats = (demos.obs_mean, demos.obs_std, demos.obs_clip)
    experts = features(DEMOS, stats)
    sets = {
        name: features(args.data / f"{name}.npz", stats)
        for name in ("expert", "noisy-0.1", "noisy-0.33", "noisy-0.34", "noisy-1.5")
    }
    opts = dict(subsample_every=20, pooled=False, all_trajectories=False, bootstrap=0)
    for name in ("noisy-0.1", "noisy-1.5"):
        paper = occmatch.evaluate(experts, sets[name], **opts)
        term = occmatch.evaluate(experts, sets[name], horizon=1000, **opts)
        lengths = np.mean([len(e["actions"]) for e in sets[name]])
        print(
            f"{name}: mean length {lengths:.1f}  paper {paper.mean:.4f}  "
            f"termination-aware {term.mean:.4f}",
            flush=True,
        )
    expert50 = sets["expert"][:50]
    for name in ("noisy-0.33", "noisy-0.34", "noisy-1.5"):
        for extra in ({}, {"horizon": 1000}):
            c = occmatch.compare(experts, sets[name], expert50, seed=0, subsample_every=20, **extra)
            print(
                f"compare({name}, expert 50) {extra or 'paper'}: difference {c.difference:+.4f} "
                f"ci [{c.ci[0]:+.4f}, {c.ci[1]:+.4f}] p {c.p_value:.4f}",
                flush=True,
            )
    pool = sets["expert"]
    t0 = time.perf_counter()
    p_values = []
    for trial in range(args.trials):
        idx = np.random.default_rng(1000 + trial).permutation(len(pool))
        a, b = [pool[i] for i in idx[:50]], [pool[i] for i in idx[50:100]]
        c = occmatch.compare(experts, a, b, seed=trial, subsample_every=20, n_boot=1000)
        p_values.append(c.p_value)
        if trial % 10 == 9:
            print(f"  {trial + 1} trials, {time.perf_counter() - t0:.0f} s", flush=True)
    p = np.array(p_values)
    print(
        f"null trials: {len(p)}; not significant at 0.01: {(p >= 0.01).sum()}, "
        f"at 0.05: {(p >= 0.05).sum()}; p-values min {p.min():.4f} median {np.median(p):.3f}"
    )


if __name__ == "__main__":
    main()
