"""``python -m occmatch``: print every occmatch distance on sample data.

The sample data stand in for an imitation-learning evaluation: 32 "expert"
trajectories of 50 state-action points on a noisy limit cycle (a gait), and
learner episodes of up to 1000 points from three imitators of decreasing
quality. Everything is seeded, so the printed numbers are reproducible.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import occmatch


def _gait(rng: np.random.Generator, n: int, *, phase_noise: float, drift: float) -> np.ndarray:
    """Points ``(n, 14)`` on a noisy closed curve in 11 state + 3 action dims."""
    t = np.sort(rng.uniform(0, 2 * np.pi, n)) + phase_noise * rng.normal(size=n)
    k = np.arange(1, 15)
    pts = np.sin(np.outer(t, k) + k) + 1.5
    return pts + drift + 0.05 * rng.normal(size=pts.shape)


def sample_data(seed: int = 0) -> tuple[list[np.ndarray], dict[str, list[np.ndarray]]]:
    """Return expert trajectories and learner episodes of three imitators.

    Returns
    -------
    experts : list of 32 arrays (50, 14)
    learners : dict mapping a learner's name to a list of 10 arrays (L, 14)
    """
    rng = np.random.default_rng(seed)
    experts = [_gait(rng, 50, phase_noise=0.0, drift=0.0) for _ in range(32)]
    learners = {
        "close imitator": [_gait(rng, 1000, phase_noise=0.05, drift=0.02) for _ in range(10)],
        "rough imitator": [
            _gait(rng, int(rng.integers(300, 1000)), phase_noise=0.3, drift=0.3) for _ in range(10)
        ],
        "random policy": [rng.normal(size=(int(rng.integers(20, 200)), 14)) for _ in range(10)],
    }
    return experts, learners


def main(argv: list[str] | None = None) -> int:
    """Run the example; returns the process exit code."""
    parser = argparse.ArgumentParser(prog="python -m occmatch", description=__doc__)
    parser.add_argument("--seed", type=int, default=0, help="seed of the sample data")
    args = parser.parse_args(argv)
    experts, learners = sample_data(args.seed)
    expert_pool = np.concatenate(experts)
    header = (
        f"{'learner':<16}{'sinkhorn':>10}{'± std':>8}{'95% CI':>18}{'all-traj':>10}"
        f"{'divergence':>12}{'wasserstein':>13}{'mmd²':>10}"
    )
    print("occmatch", occmatch.__version__, "- distances to 32 expert trajectories (50 points)")
    print("sinkhorn: the paper's metric (cosine cost, reg 0.01), one random expert per episode")
    print(header)
    print("-" * len(header))
    for name, episodes in learners.items():
        t0 = time.perf_counter()
        ev = occmatch.evaluate(experts, episodes, seed=args.seed, pooled=False)
        pool = np.concatenate(episodes)
        sub = pool[:: max(1, len(pool) // 1000)]
        div = occmatch.sinkhorn_divergence(expert_pool, sub, reg=0.05)
        w = occmatch.wasserstein_distance(expert_pool, sub)
        m = occmatch.mmd(expert_pool, sub)
        dt = time.perf_counter() - t0
        ci = f"[{ev.ci[0]:.3f}, {ev.ci[1]:.3f}]"
        print(
            f"{name:<16}{ev.mean:>10.4f}{ev.std:>8.4f}{ci:>18}{ev.all_trajectories:>10.4f}"
            f"{float(div):>12.4f}{float(w):>13.4f}{float(m):>10.4f}   ({dt:.2f} s)"
        )
    r = occmatch.sinkhorn_rewards(experts[0], learners["close imitator"][0], shaped=True)
    print(
        f"SIL shaped rewards of one 1000-step episode: sum {r.sum():.4f} = 4 - 2 W, "
        f"range [{r.min():.2e}, {r.max():.2e}] within [0, 4/L = 4.00e-03]"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
