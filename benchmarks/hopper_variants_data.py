"""Hopper-v5 rollouts for the metric-variant measurements (docs/results.md, "Metric variants").

Rolls out the bundled Hopper expert and perturbed versions of it and saves each set
as a demonstrations ``.npz`` (occmatch_train.demos layout, Minari field names):

- ``expert``: the expert, deterministic (mean) actions;
- ``noisy-<s>``: the expert with Gaussian action noise of scale ``s`` (its own
  log-std replaced by ``log(s)``), sampled actions recorded.

Usage::

    OPENBLAS_NUM_THREADS=1 python benchmarks/hopper_variants_data.py --out runs/hopper-variants \
        --set expert:250 --set noisy-0.1:50 --set noisy-0.6:50

Each ``--set NAME:EPISODES`` writes ``OUT/NAME.npz``. Seeds: episode seeds come from
``--seed`` (one stream per set, spawned from the set's name).
"""

from __future__ import annotations

import argparse
import copy
import math
import time
import zlib
from pathlib import Path

import torch

from occmatch_train.demos import Demonstrations, save_demonstrations
from occmatch_train.envs import make_env_group
from occmatch_train.expert_files import bundled_expert_dir, evaluate_policy, load_expert


def rollout(name: str, episodes: int, seed: int, num_envs: int = 4) -> Demonstrations:
    """Roll out one named policy; returns its episodes as Demonstrations."""
    expert = load_expert(bundled_expert_dir("Hopper-v5"))
    policy, deterministic = expert.policy, True
    if name.startswith("noisy-"):
        policy = copy.deepcopy(expert.policy)
        with torch.no_grad():
            policy.log_std.fill_(math.log(float(name.split("-", 1)[1])))
        deterministic = False
    elif name != "expert":
        raise ValueError(f"unknown policy {name!r}: expert or noisy-<scale>")
    envs = make_env_group("Hopper-v5", num_envs)
    set_seed = seed * 1_000_003 + zlib.crc32(name.encode()) % 1_000_000
    torch.manual_seed(set_seed)
    batch = evaluate_policy(
        envs, policy, expert.normalizer, episodes, seed=set_seed, deterministic=deterministic
    )
    envs.close()
    meta = {"env_id": "Hopper-v5", "policy": name, "seed": seed}
    return Demonstrations.from_batch(batch, expert.normalizer, meta)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/hopper-variants")
    parser.add_argument("--set", action="append", required=True, help="NAME:EPISODES")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for spec in args.set:
        name, n = spec.rsplit(":", 1)
        t0 = time.perf_counter()
        demos = rollout(name, int(n), args.seed)
        save_demonstrations(out / f"{name}.npz", demos)
        ret, lengths = demos.returns, demos.episode_lengths
        print(
            f"{name:<12} {demos.n_episodes:>4} episodes  return {ret.mean():8.1f} +- "
            f"{ret.std():6.1f}  length {lengths.mean():6.1f} (min {lengths.min()})  "
            f"terminated {int(demos.terminations.sum())}  {time.perf_counter() - t0:.1f} s",
            flush=True,
        )


if __name__ == "__main__":
    main()
