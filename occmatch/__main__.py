"""``python -m occmatch``: the distances on sample data; ``python -m occmatch score``: on files.

Without a subcommand it prints every occmatch distance on seeded sample data
standing in for an imitation-learning evaluation: 32 "expert" trajectories of
1000 state-action points on a noisy limit cycle (a gait), subsampled every 20
steps from seeded offsets as in the paper, and learner episodes from four
imitators of decreasing quality. The *close imitator* walks the expert's gait
for the whole 1000-step horizon; the *rough imitator* walks a distorted,
shifted gait for the whole horizon; the *early faller* walks the expert's gait
but every episode terminates (falls) after 100 to 200 steps; the *random
policy* acts at random and falls within 200 steps. The paper's metric weights
every episode's samples 1/L, so it ranks the faller next to the close imitator;
the termination-aware metric (``horizon=1000``) ranks all four in order of
quality. Everything is seeded, so the printed numbers are reproducible.

``python -m occmatch score EXPERT LEARNER [LEARNER ...]`` scores data files (see
:mod:`occmatch.score`; ``python -m occmatch score --help``).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

import occmatch
from occmatch.wasserstein import numpy_only_pot

#: The horizon of the sample data's episodes.
HORIZON = 1000


def _gait(
    rng: np.random.Generator, n: int, *, phase_noise: float, drift: float, warp: float = 0.0
) -> np.ndarray:
    """Points ``(n, 14)`` on a noisy closed curve in 11 state + 3 action dims.

    ``warp`` shifts the phase of each coordinate's harmonic (a distorted gait)
    and ``drift`` moves the points along a fixed direction of mixed signs.
    """
    t = np.sort(rng.uniform(0, 2 * np.pi, n)) + phase_noise * rng.normal(size=n)
    k = np.arange(1, 15)
    pts = np.sin(np.outer(t, k) + k + warp * np.cos(3 * k)) + 1.5
    return pts + drift * np.sign(np.sin(2 * k)) + 0.05 * rng.normal(size=pts.shape)


def _episode(x: np.ndarray, terminated: bool) -> dict:
    """An episode mapping (Minari's fields) whose last step terminated or not."""
    flags = np.zeros(len(x), dtype=bool)
    flags[-1] = terminated
    return {"observations": x[:, :11], "actions": x[:, 11:], "terminations": flags}


def sample_data(seed: int = 0) -> tuple[list[np.ndarray], dict[str, list[dict]]]:
    """Return expert trajectories and the episodes of four imitators.

    Returns
    -------
    experts : list of 32 arrays (1000, 14)
        Whole expert episodes; the demo subsamples them every 20 steps (seeded
        offsets), as the paper's expert data.
    learners : dict mapping a learner's name to a list of 10 episode mappings
        (``observations`` (L, 11), ``actions`` (L, 3), ``terminations`` (L,)), in
        order of decreasing quality.
    """
    rng = np.random.default_rng(seed)
    experts = [_gait(rng, HORIZON, phase_noise=0.0, drift=0.0) for _ in range(32)]

    def lengths(low: int, high: int) -> list[int]:
        return [int(n) for n in rng.integers(low, high, size=10)]

    learners = {
        "close imitator": [
            _episode(_gait(rng, HORIZON, phase_noise=0.02, drift=0.0), False) for _ in range(10)
        ],
        "rough imitator": [
            _episode(_gait(rng, HORIZON, phase_noise=0.1, drift=0.2, warp=0.8), False)
            for _ in range(10)
        ],
        "early faller": [
            _episode(_gait(rng, n, phase_noise=0.02, drift=0.0), True) for n in lengths(100, 200)
        ],
        "random policy": [_episode(rng.normal(size=(n, 14)), True) for n in lengths(20, 200)],
    }
    return experts, learners


def demo(argv: list[str] | None = None) -> int:
    """Run the example; returns the process exit code."""
    parser = argparse.ArgumentParser(
        prog="python -m occmatch",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the sample data")
    args = parser.parse_args(argv)
    numpy_only_pot()
    experts, learners = sample_data(args.seed)
    rng = np.random.default_rng(args.seed)
    # the pooled distances (divergence, Wasserstein, MMD) compare 8 of the subsampled
    # expert trajectories (400 points) with 200 learner samples, to keep the demo quick
    expert_pool = np.concatenate([occmatch.subsample(e, every=20, rng=rng) for e in experts[:8]])
    header = (
        f"{'learner':<16}{'len':>5}{'sinkhorn':>10}{'95% CI':>18}{'term-aware':>12}"
        f"{'discounted':>12}{'divergence':>12}{'wasserstein':>13}{'mmd²':>9}"
    )
    print(
        "occmatch",
        occmatch.__version__,
        "- distances to 32 expert trajectories (1000 steps, every 20th: 50 points)",
    )
    print("sinkhorn: the paper's metric (cosine cost, reg 0.01), one random expert per episode;")
    print(
        f"term-aware: horizon {HORIZON}, a fall's remaining mass on an absorbing point at cost 2;"
        " discounted: gamma 0.99"
    )
    print("divergence (reg 0.05), wasserstein, mmd²: 8 expert trajectories pooled, 200 samples")
    print(header)
    print("-" * len(header))
    for name, episodes in learners.items():
        t0 = time.perf_counter()
        opts = dict(seed=args.seed, pooled=False, all_trajectories=False, subsample_every=20)
        ev = occmatch.evaluate(experts, episodes, **opts)
        opts["bootstrap"] = 0
        term = occmatch.evaluate(experts, episodes, horizon=HORIZON, **opts)
        disc = occmatch.evaluate(experts, episodes, discount=0.99, **opts)
        pool = occmatch.as_samples(episodes, "episodes")
        sub = pool[:: max(1, len(pool) // 200)]
        div = occmatch.sinkhorn_divergence(expert_pool, sub, reg=0.05)
        w = occmatch.wasserstein_distance(expert_pool, sub)
        m = occmatch.mmd(expert_pool, sub)
        dt = time.perf_counter() - t0
        ci = f"[{ev.ci[0]:.3f}, {ev.ci[1]:.3f}]"
        length = np.mean([len(e["actions"]) for e in episodes])
        print(
            f"{name:<16}{length:>5.0f}{ev.mean:>10.4f}{ci:>18}{term.mean:>12.4f}"
            f"{disc.mean:>12.4f}{float(div):>12.4f}"
            f"{float(w):>13.4f}{float(m):>9.4f}   ({dt:.2f} s)"
        )
    close = learners["close imitator"][0]
    r = occmatch.sinkhorn_rewards(experts[0][::20], close, shaped=True)
    print(
        f"SIL shaped rewards of one 1000-step episode: sum {r.sum():.4f} = 4 - 2 W, "
        f"range [{r.min():.2e}, {r.max():.2e}] within [0, 4/L = 4.00e-03]"
    )
    print(
        "The paper's metric ranks the early faller next to the close imitator (its samples lie "
        "on the gait);\nthe termination-aware metric sees that it falls."
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    """``score ...`` runs the score command; anything else, the demo. Returns the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "score":
        from occmatch.score import main as score_main

        return score_main(argv[1:])
    return demo(argv)


if __name__ == "__main__":
    raise SystemExit(main())
