"""Test-time evaluation of a trained policy: return and the paper's Sinkhorn metric.

:func:`evaluate_run` rolls out test episodes with deterministic (mean) actions and
reports, next to the return:

- the paper's Sinkhorn metric (Table 1): each *full* learner episode against one random
  subsampled expert trajectory, fixed cosine cost on ``[normalised state, action]``,
  epsilon 0.01; mean and standard deviation over episodes (:func:`occmatch.evaluate`),
  with a bootstrap interval of the mean;
- the same distance averaged over all expert trajectories (no pairing randomness);
- the termination-aware distance of the same pairs (:func:`occmatch.evaluate` with the
  environment's time limit as ``horizon``): an episode that fell at ``L`` spends its
  remaining ``(T - L) / T`` of occupancy on an absorbing point at cost 2, so falling
  shows in the number (the paper's metric weighs every episode's samples ``1/L``);
- the Sinkhorn distance and the squared MMD (:func:`occmatch.mmd`) between all expert
  points pooled and all learner samples pooled (both on the memory-bounded path where
  their dense forms would not fit), and the exact Wasserstein distance
  (:func:`occmatch.wasserstein_distance`, a linear program) between the pooled expert
  points and a seeded random subset of the pooled learner samples.

The target is a run directory (its ``policy.pt``, else its ``checkpoint.pt``; the
expert trajectories are the ones the run trained on: its ``expert_set.npz``, or for
runs without one the same demonstrations, count, subsampling and seed as its
``config.json``), an expert directory such as the bundled
``occmatch_train/data/hopper-v5`` (the sanity check: the expert against its own
demonstrations), or an expert / checkpoint file.

Every Sinkhorn solve behind the metric is checked: ``converged`` and
``max_marginal_error`` are part of the result, and the ``evaluate`` command exits
with status 3 (after writing ``evaluation.json``) when a solve did not converge.
"""

from __future__ import annotations

import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import occmatch

from .checkpoint import atomic_write_bytes, load_checkpoint
from .config import EvaluateConfig, bundled_data_dir
from .demos import load_demonstrations
from .envs import make_env_group
from .expert_files import evaluate_policy, load_expert
from .occupancy import learner_samples, load_expert_set, make_expert_set
from .rollout import episode_seed

__all__ = ["EVALUATION_FIELDS", "HEADLINE_FIELDS", "evaluate_run", "main"]

#: The headline numbers of an evaluation (printed by ``evaluate``, tabled by ``summarize``).
HEADLINE_FIELDS = (
    "return_mean",
    "return_std",
    "sinkhorn_mean",
    "sinkhorn_std",
    "sinkhorn_all_trajectories",
    "wasserstein_pooled",
    "mmd_pooled",
)

#: Keys of the evaluation dict (and of ``evaluation.json``).
EVALUATION_FIELDS = (
    "target",
    "env_id",
    "episodes",
    "deterministic",
    "return_mean",
    "return_std",
    "returns",
    "length_mean",
    "sinkhorn_mean",
    "sinkhorn_std",
    "sinkhorn_ci",
    "sinkhorn_per_episode",
    "pairing",
    "sinkhorn_all_trajectories",
    "sinkhorn_termination_aware",
    "horizon",
    "sinkhorn_pooled",
    "wasserstein_pooled",
    "mmd_pooled",
    "pool_points",
    "learner_points",
    "expert",
    "reg",
    "seed",
    "converged",
    "max_marginal_error",
    "iteration",
    "env_steps",
    "train_wall_s",
    "eval_wall_s",
)


def _run_config(path: Path) -> dict | None:
    """The ``config.json`` of a run directory (or of a file's directory) as a dict.

    Returns
    -------
    dict or None
        None where there is no ``config.json`` (an expert directory or file).

    Raises
    ------
    ValueError
        If ``config.json`` exists but is not a readable JSON object: scoring the run
        with default settings instead would compare it against the wrong expert set.
    """
    cfg_path = path / "config.json" if path.is_dir() else path.parent / "config.json"
    if not cfg_path.is_file():
        return None
    try:
        cfg = json.loads(cfg_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{str(cfg_path)!r} is unreadable ({exc}); fix or remove it") from exc
    if not isinstance(cfg, dict):
        raise ValueError(f"{str(cfg_path)!r} does not hold a config object; fix or remove it")
    return cfg


def _config_field(cfg: dict, name: str, kind: type, path: Path):
    if name not in cfg or not isinstance(cfg[name], kind) or isinstance(cfg[name], bool):
        raise ValueError(f"{str(path)!r}: config.json lacks a valid {name!r}")
    return cfg[name]


def _expert_points(base, run_cfg, data, demos_path, explicit, trajectories, every, seed):
    """The expert trajectories to score against, and their description.

    Explicit options win; otherwise a run's recorded ``expert_set.npz``, else the set
    its ``config.json`` describes; for an expert, all the demonstrations.
    """
    recorded = None if explicit or run_cfg is None else load_expert_set(base)
    if recorded is not None:
        return recorded.trajectories, recorded.spec
    cfg_path = base / "config.json"
    if run_cfg is not None:
        trajectories = trajectories or _config_field(run_cfg, "trajectories", int, cfg_path)
        every = every or _config_field(run_cfg, "subsample_every", int, cfg_path)
        seed = _config_field(run_cfg, "seed", int, cfg_path) if seed is None else seed
    n, every, seed = trajectories or data.n_episodes, every or 20, 0 if seed is None else seed
    made = make_expert_set(data, demos_path, n, every=every, seed=seed)
    return made.trajectories, made.spec


def _policy_file(path: Path) -> Path:
    if path.is_dir():
        for name in ("policy.pt", "checkpoint.pt"):
            if (path / name).is_file():
                return path / name
        raise FileNotFoundError(f"{str(path)!r} holds neither policy.pt nor checkpoint.pt")
    if not path.is_file():
        raise FileNotFoundError(f"{str(path)!r} does not exist")
    return path


def evaluate_run(
    path,
    *,
    episodes: int = 50,
    seed: int = 12345,
    demos=None,
    trajectories: int | None = None,
    subsample_every: int | None = None,
    subsample_seed: int | None = None,
    reg: float = 0.01,
    pool_points: int = 2000,
    bootstrap: int = 1000,
    num_envs: int = 8,
    output=None,
) -> dict:
    """Evaluate a SIL run or an expert and write the result as JSON.

    Parameters
    ----------
    path : path-like
        A SIL run directory, an expert directory, or an expert / checkpoint file.
    episodes : int, default 50
        Deterministic test episodes.
    seed : int, default 12345
        Seeds the test resets (``episode_seed(seed, k)``), the pairing and the
        learner-pool subset.
    demos : path-like, optional
        Demonstrations (default: the run's ``demos``, else the environment's bundled file).
    trajectories, subsample_every, subsample_seed : int, optional
        The expert set: the first ``trajectories`` demonstrations, subsampled every
        ``subsample_every`` steps from offsets seeded by ``subsample_seed`` (defaults:
        the run's settings; for an expert all demonstrations, 20 and 0).
    reg : float, default 0.01
    pool_points : int, default 2000
        Size of the learner-pool subset for the exact Wasserstein distance (the pooled
        Sinkhorn distance and the MMD take every learner sample).
    bootstrap : int, default 1000
    num_envs : int, default 8
    output : path-like, optional
        JSON file (default ``evaluation.json`` in the run or expert directory).

    Returns
    -------
    dict
        Keys :data:`EVALUATION_FIELDS`: ``return_mean``, ``return_std`` (population std
        over episodes), ``returns`` (list, one per episode), ``sinkhorn_mean``,
        ``sinkhorn_std``, ``sinkhorn_ci`` ([low, high] or None),
        ``sinkhorn_per_episode`` and ``pairing`` (lists, one per episode),
        ``sinkhorn_all_trajectories``, ``sinkhorn_termination_aware`` (with ``horizon``,
        the environment's time limit), ``sinkhorn_pooled`` and ``mmd_pooled`` (all
        expert points against all ``learner_points`` learner samples),
        ``wasserstein_pooled`` (against ``pool_points`` of them) (floats),
        ``expert`` (dict: demos file, trajectories, subsample_every, subsample_seed,
        points), and provenance (``iteration``, ``env_steps``, ``train_wall_s`` where
        known, ``eval_wall_s``).

    Raises
    ------
    ValueError
        Invalid options, or demonstrations that do not match the policy's environment.
    FileNotFoundError
        If ``path`` holds no policy.
    """
    cfg = EvaluateConfig(
        run_dir=str(path),
        episodes=episodes,
        seed=seed,
        demos=None if demos is None else str(demos),
        trajectories=trajectories,
        subsample_every=subsample_every,
        subsample_seed=subsample_seed,
        reg=reg,
        pool_points=pool_points,
        bootstrap=bootstrap,
        num_envs=num_envs,
        output=None if output is None else str(output),
    )
    cfg.validate()
    t0 = time.perf_counter()
    path = Path(path)
    policy_path = _policy_file(path)
    expert = load_expert(policy_path)
    run_cfg = _run_config(path)
    base = path if path.is_dir() else path.parent
    meta = {}
    payload = load_checkpoint(policy_path)
    for key in ("iteration", "env_steps", "wall_s"):
        if key in payload:
            meta[key] = payload[key]
    if "env_steps" not in meta and (base / "checkpoint.pt").is_file():
        ck = load_checkpoint(base / "checkpoint.pt")
        meta.update({k: ck[k] for k in ("iteration", "env_steps", "wall_s") if k in ck})

    explicit = demos is not None or trajectories or subsample_every or subsample_seed is not None
    if demos is None and run_cfg is not None and run_cfg.get("demos"):
        demos = run_cfg["demos"]
    demos = Path(demos) if demos is not None else bundled_data_dir(expert.env_id) / "demos.npz"
    envs = make_env_group(expert.env_id, num_envs)
    horizon = envs.max_episode_steps
    data = load_demonstrations(
        demos, env_id=expert.env_id, obs_dim=envs.obs_dim, act_dim=envs.act_dim
    )
    experts, spec = _expert_points(
        base, run_cfg, data, demos, explicit, trajectories, subsample_every, subsample_seed
    )

    batch = evaluate_policy(
        envs, expert.policy, expert.normalizer, episodes, episode_seed(seed, 10**6)
    )
    envs.close()
    horizon = int(horizon or batch.lengths.max())
    cost_norm = data.normalizer()
    learner = learner_samples(batch, cost_norm)
    episodes_xs = [learner[s] for s in batch.slices]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", occmatch.ConvergenceWarning)
        ev = occmatch.evaluate(
            experts, episodes_xs, cost="cosine", reg=reg, seed=seed, pooled=True,
            bootstrap=bootstrap,
        )  # fmt: skip
        # the same pairs with each fall's remaining occupancy on an absorbing point
        term = occmatch.evaluate(
            experts, episodes_xs, cost="cosine", reg=reg, seed=seed, pooled=False,
            all_trajectories=False, bootstrap=0, horizon=horizon,
            learner_terminated=[bool(t) for t in batch.terminated], pairing=ev.pairing,
        )  # fmt: skip
    unconverged = [w for w in caught if issubclass(w.category, occmatch.ConvergenceWarning)]
    converged = ev.converged and term.converged and not unconverged
    rng = np.random.default_rng([seed, 7])
    pool = learner[rng.choice(len(learner), size=min(pool_points, len(learner)), replace=False)]
    expert_pool = np.concatenate(experts)
    w = occmatch.wasserstein_distance(
        expert_pool.astype(np.float64), pool.astype(np.float64), cost="cosine"
    )
    m = occmatch.mmd(expert_pool.astype(np.float64), learner.astype(np.float64))
    result = {
        "target": str(policy_path),
        "env_id": expert.env_id,
        "episodes": int(episodes),
        "deterministic": True,
        "return_mean": float(batch.returns.mean()),
        "return_std": float(batch.returns.std()),
        "returns": [float(r) for r in batch.returns],
        "length_mean": float(batch.lengths.mean()),
        "sinkhorn_mean": ev.mean,
        "sinkhorn_std": ev.std,
        "sinkhorn_ci": None if ev.ci is None else [ev.ci[0], ev.ci[1]],
        "sinkhorn_per_episode": [float(v) for v in ev.per_episode],
        "pairing": [int(k) for k in ev.pairing],
        "sinkhorn_all_trajectories": ev.all_trajectories,
        "sinkhorn_termination_aware": term.mean,
        "horizon": horizon,
        "sinkhorn_pooled": ev.pooled,
        "wasserstein_pooled": float(w),
        "mmd_pooled": float(m),
        "pool_points": len(pool),
        "learner_points": len(learner),
        "expert": spec,
        "reg": float(reg),
        "seed": int(seed),
        "converged": converged,
        "max_marginal_error": max(ev.max_marginal_error, term.max_marginal_error),
        "iteration": meta.get("iteration"),
        "env_steps": meta.get("env_steps"),
        "train_wall_s": meta.get("wall_s"),
        "eval_wall_s": time.perf_counter() - t0,
    }
    out = Path(output) if output is not None else base / "evaluation.json"
    atomic_write_bytes(out, (json.dumps(result, indent=2) + "\n").encode())
    result["output"] = str(out)
    return result


def main(cfg: EvaluateConfig) -> int:
    """The ``evaluate`` command: evaluate, print the headline numbers as JSON.

    Returns
    -------
    int
        0, or 3 when a Sinkhorn solve behind the metric did not converge (the result
        is written all the same, with ``converged: false``).
    """
    result = evaluate_run(
        cfg.run_dir,
        episodes=cfg.episodes,
        seed=cfg.seed,
        demos=cfg.demos,
        trajectories=cfg.trajectories,
        subsample_every=cfg.subsample_every,
        subsample_seed=cfg.subsample_seed,
        reg=cfg.reg,
        pool_points=cfg.pool_points,
        bootstrap=cfg.bootstrap,
        num_envs=cfg.num_envs,
        output=cfg.output,
    )
    keys = (*HEADLINE_FIELDS, "sinkhorn_termination_aware", "converged", "output")
    print(json.dumps({k: result[k] for k in keys}, indent=2))
    if not result["converged"]:
        print(
            f"WARNING: a Sinkhorn solve of the metric did not converge (worst marginal error "
            f"{result['max_marginal_error']}); the values in {result['output']} are "
            "approximate: raise the solver's max_iter or reg.",
            file=sys.stderr,
        )
        return 3
    return 0
