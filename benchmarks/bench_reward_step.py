"""SIL's reward step on an early-training batch: many short episodes, few experts.

The workload of SIL's first iterations: 524 learner episodes of 8-40 steps, each
paired with one of 4 expert trajectories of 50 points (14 features), so that one
:func:`occmatch.sinkhorn_batch` call solves some 500 tiny problems. For the paper and
absorbing reward forms it times :meth:`SinkhornReward.step` (solve, rewards, critic
step) and :meth:`SinkhornReward.distances` under the fixed cost (the monitor), after
one warm-up step, printing the median wall and CPU seconds of ``--repeat`` calls each
(the target: a step of at most about 0.33 s, 5% of a training iteration).
``--profile`` adds a cProfile of the last form's steps.

    python benchmarks/bench_reward_step.py --repeat 5 [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import time

import numpy as np
import torch

from occmatch_train.rewards.sinkhorn import SinkhornReward


def workload(seed: int = 0, n_episodes: int = 524):
    """Expert trajectories, learner rows, episode slices, pairing and termination flags."""
    rng = np.random.default_rng(seed)
    expert = [rng.normal(size=(50, 14)) for _ in range(4)]
    lengths = rng.integers(8, 40, size=n_episodes)
    ends = np.cumsum(lengths)
    starts = ends - lengths
    slices = [slice(int(a), int(b)) for a, b in zip(starts, ends, strict=True)]
    learner = rng.normal(size=(int(ends[-1]), 14)) + 0.3
    pairing = rng.integers(0, 4, size=n_episodes)
    terminated = np.ones(n_episodes, dtype=bool)
    return expert, learner, slices, pairing, terminated


def timed(fn, repeat: int) -> tuple[float, float]:
    """Median wall and CPU seconds of ``repeat`` calls of ``fn``."""
    walls, cpus = [], []
    for _ in range(repeat):
        w, c = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return statistics.median(walls), statistics.median(cpus)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    expert, learner, slices, pairing, terminated = workload()
    model = None
    for form in ("paper", "absorbing"):
        model = SinkhornReward(expert, None, cost="learned", critic_lr=2e-4, reward_form=form)
        model.step(learner, slices, pairing, terminated)
        w, c = timed(lambda m=model: m.step(learner, slices, pairing, terminated), args.repeat)
        print(f"{form:9s} step    wall {w:.3f} s  cpu {c:.3f} s")
        w, c = timed(
            lambda m=model: m.distances(learner, slices, pairing, learned=False), args.repeat
        )
        print(f"{form:9s} monitor wall {w:.3f} s  cpu {c:.3f} s")
    if args.profile:
        prof = cProfile.Profile()
        prof.enable()
        for _ in range(args.repeat):
            model.step(learner, slices, pairing, terminated)
        prof.disable()
        pstats.Stats(prof).sort_stats("cumulative").print_stats(30)


if __name__ == "__main__":
    main()
