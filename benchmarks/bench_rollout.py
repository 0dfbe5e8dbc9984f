"""Rollout and TRPO-update throughput.

Measures, in one run and on the same environments:

1. *raw*: an :class:`~occmatch_train.envs.EnvGroup` stepped in lockstep with a fixed,
   pre-recorded action sequence (no policy, no bookkeeping);
2. *collect*: :func:`~occmatch_train.rollout.collect_episodes` with the policy acting
   (forward pass, normalisation, whole-episode bookkeeping) producing those same actions;
3. one :func:`~occmatch_train.trpo.trpo_update` on a batch of ``--update-steps`` samples,
   for several value-fit / Fisher-subsampling settings.

The raw loop replays exactly the episodes (reset seeds and actions) that the collector
produced, so both do the same simulator work and the ratio isolates the collector's
overhead. Usage::

    python benchmarks/bench_rollout.py --env Hopper-v5 --steps 20000 --update-steps 50000
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from occmatch_train.envs import RunningNormalizer, make_env_group
from occmatch_train.expert_files import bundled_expert_dir, load_expert
from occmatch_train.policies import GaussianPolicy, ValueFunction
from occmatch_train.rollout import collect_episodes, episode_seed
from occmatch_train.trpo import TRPOConfig, make_value_optimizer, trpo_update


def _policy(env_id, envs, which):
    if which == "bundled":
        try:
            expert = load_expert(bundled_expert_dir(env_id))
            return expert.policy, expert.normalizer, "bundled expert"
        except ValueError:
            pass
    torch.manual_seed(0)
    return GaussianPolicy(envs.obs_dim, envs.act_dim), RunningNormalizer(envs.obs_dim), "random"


def replay(envs, batch, seed):
    """Step the environments with the batch's recorded actions, episodes in lockstep."""
    n_env = envs.num_envs
    t0 = time.perf_counter()
    for start in range(0, len(batch), n_env):
        group = list(range(start, min(start + n_env, len(batch))))
        for j, k in enumerate(group):
            envs.reset(j, episode_seed(seed, k))
        longest = max(batch[k].length for k in group)
        for t in range(longest):
            for j, k in enumerate(group):
                ep = batch[k]
                if t < ep.length:
                    envs.step(j, ep.actions[t].astype(np.float64))
    return time.perf_counter() - t0


def bench_env(env_id, steps, num_envs, which, repeats):
    envs = make_env_group(env_id, num_envs)
    policy, norm, label = _policy(env_id, envs, which)
    rows = []
    for r in range(repeats):
        t0 = time.perf_counter()
        batch = collect_episodes(
            envs, policy, norm, steps=steps, seed=r, update_normalizer=False,
            generator=torch.Generator().manual_seed(r),
        )  # fmt: skip
        t_collect = time.perf_counter() - t0
        t_raw = replay(envs, batch, r)
        rows.append((batch.n_steps / t_raw, batch.n_steps / t_collect, batch.lengths.mean()))
    envs.close()
    raw, col, length = np.median(np.array(rows), axis=0)
    return {"env": env_id, "policy": label, "raw": raw, "collect": col, "ep_len": length}


def bench_update(env_id, steps, num_envs):
    envs = make_env_group(env_id, num_envs)
    torch.manual_seed(0)
    policy = GaussianPolicy(envs.obs_dim, envs.act_dim)
    norm = RunningNormalizer(envs.obs_dim)
    batch = collect_episodes(envs, policy, norm, steps=steps, seed=0)
    envs.close()
    state = {k: v.clone() for k, v in policy.state_dict().items()}
    results = []
    settings = [
        ("reference: L-BFGS 25, FVP on all samples", {}),
        ("L-BFGS 25, FVP on every 5th sample", {"fvp_subsample": 5}),
        ("Adam 5 epochs x 256, FVP every 5th", {"fvp_subsample": 5, "vf_method": "adam"}),
    ]
    for label, over in settings:
        policy.load_state_dict(state)
        torch.manual_seed(1)
        value_fn = ValueFunction(envs.obs_dim)
        cfg = TRPOConfig(gamma=0.995, **over)
        v_opt = make_value_optimizer(value_fn, cfg)
        t0 = time.perf_counter()
        stats = trpo_update(policy, value_fn, batch, batch.rewards, cfg, v_opt)
        dt = time.perf_counter() - t0
        results.append((label, dt, stats["explained_variance"]))
    return batch.n_steps, results


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", nargs="+", default=["Hopper-v5"], help="environment ids")
    parser.add_argument("--steps", type=int, default=20000, help="samples per collection")
    parser.add_argument("--num-envs", type=int, default=8, help="environments per group")
    parser.add_argument("--repeats", type=int, default=3, help="collections per env (median)")
    parser.add_argument(
        "--policy", choices=["bundled", "random"], default="bundled",
        help="act with the bundled expert when one exists, else a fresh policy",
    )  # fmt: skip
    parser.add_argument("--update-steps", type=int, default=50000, help="TRPO batch size")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    print(f"torch threads: {torch.get_num_threads()}, envs per group: {args.num_envs}")
    print()
    header = f"{'env':<16}{'policy':<16}{'ep len':>8}{'raw st/s':>11}{'collect st/s':>14}"
    print(header + f"{'ratio':>8}")
    for env_id in args.env:
        r = bench_env(env_id, args.steps, args.num_envs, args.policy, args.repeats)
        print(
            f"{r['env']:<16}{r['policy']:<16}{r['ep_len']:>8.0f}{r['raw']:>11.0f}"
            f"{r['collect']:>14.0f}{r['collect'] / r['raw']:>8.2f}"
        )
    print()
    n, results = bench_update(args.env[0], args.update_steps, args.num_envs)
    print(f"one TRPO update on {n} samples of {args.env[0]} (fresh policy, gamma 0.995)")
    base = results[0][1]
    print(f"{'setting':<44}{'seconds':>9}{'vs ref':>8}{'expl. var':>11}")
    for label, dt, ev in results:
        print(f"{label:<44}{dt:>9.2f}{dt / base:>8.2f}{ev:>11.3f}")


if __name__ == "__main__":
    main()
