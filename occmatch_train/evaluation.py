"""Test-time evaluation of a trained policy: return and the paper's Sinkhorn metric.

:func:`evaluate_run` rolls out test episodes with deterministic (mean) actions and
reports, next to the return:

- the paper's Sinkhorn metric (Table 1): each *full* learner episode against one random
  subsampled expert trajectory, fixed cosine cost on ``[normalised state, action]``,
  epsilon 0.01; mean and standard deviation over episodes (:func:`occmatch.evaluate`),
  with a bootstrap interval of the mean;
- the same distance averaged over all expert trajectories (no pairing randomness);
- the exact Wasserstein distance (:func:`occmatch.wasserstein_distance`) and the squared
  MMD (:func:`occmatch.mmd`) between the pooled expert points and a seeded random subset
  of the pooled learner samples.

The target is a SIL run directory (its ``policy.pt``, else its ``checkpoint.pt``; the
expert trajectories are the ones the run trained on, same demonstrations, count,
subsampling and seed), an expert directory such as the bundled
``occmatch_train/data/hopper-v5`` (the sanity check: the expert against its own
demonstrations), or an expert / checkpoint file.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import occmatch

from .checkpoint import atomic_write_bytes
from .cli import config_from_json, register_command
from .demos import load_demonstrations
from .envs import make_env_group
from .experts import bundled_expert_dir, evaluate_policy, load_expert
from .rollout import episode_seed

__all__ = [
    "EVALUATION_FIELDS",
    "EvaluateConfig",
    "SummarizeConfig",
    "evaluate_run",
    "markdown_table",
    "summarize_runs",
]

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
    "wasserstein_pooled",
    "mmd_pooled",
    "pool_points",
    "expert",
    "reg",
    "seed",
    "iteration",
    "env_steps",
    "train_wall_s",
    "eval_wall_s",
)


def _help(text: str, **kw):
    return field(metadata={"help": text}, **kw)


@dataclass
class EvaluateConfig:
    """Evaluate a SIL run (or an expert) on test episodes: return and Sinkhorn metric."""

    run_dir: str = field(
        default="runs/sil/Hopper-v5-learned-traj4-seed0",
        metadata={
            "help": "SIL run directory, expert directory or expert/checkpoint file "
            "(also accepted as the positional RUN_DIR).",
            "positional": True,
        },
    )
    episodes: int = _help("Test episodes (deterministic actions).", default=50)
    seed: int = _help(
        "Seed of the test episodes' resets, the pairing and the learner-pool subset.",
        default=12345,
    )
    demos: str | None = _help(
        "Demonstrations file (default: the run's, else the bundled demos).", default=None
    )
    trajectories: int | None = _help(
        "Expert trajectories compared against (default: the run's, else all).", default=None
    )
    subsample_every: int | None = _help(
        "Expert subsampling step (default: the run's, else 20).", default=None
    )
    subsample_seed: int | None = _help(
        "Seed of the expert subsampling offsets (default: the run's seed, else 0).",
        default=None,
    )
    reg: float = _help("Entropic regularisation of the metric.", default=0.01)
    pool_points: int = _help(
        "Learner samples drawn from the pooled episodes for Wasserstein and MMD.", default=2000
    )
    bootstrap: int = _help("Bootstrap resamples for the metric's interval (0 = off).", default=1000)
    num_envs: int = _help("Environments stepped in process per policy call.", default=8)
    output: str | None = _help(
        "JSON file to write (default: evaluation.json in the run directory, or next to "
        "the file evaluated).",
        default=None,
    )

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        checks = {
            "episodes": self.episodes >= 1,
            "seed": self.seed >= 0,
            "trajectories": self.trajectories is None or self.trajectories >= 1,
            "subsample_every": self.subsample_every is None or self.subsample_every >= 1,
            "subsample_seed": self.subsample_seed is None or self.subsample_seed >= 0,
            "reg": self.reg > 0,
            "pool_points": self.pool_points >= 2,
            "bootstrap": self.bootstrap >= 0,
            "num_envs": self.num_envs >= 1,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"invalid evaluate setting {name}={getattr(self, name)!r}")


def _run_config(path: Path):
    """The SILConfig of a run directory, or None."""
    from .algos.sil import SILConfig

    cfg_path = path / "config.json" if path.is_dir() else path.parent / "config.json"
    if not cfg_path.is_file():
        return None
    try:
        return config_from_json(SILConfig, cfg_path.read_text())
    except (ValueError, TypeError):
        return None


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
        Size of the learner-pool subset for Wasserstein and MMD.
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
        ``sinkhorn_all_trajectories``, ``wasserstein_pooled``, ``mmd_pooled`` (floats),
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
    from .algos.sil import expert_trajectories, learner_samples
    from .checkpoint import load_checkpoint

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

    if demos is None:
        demos = run_cfg.demos_path() if run_cfg else bundled_expert_dir(expert.env_id) / "demos.npz"
    envs = make_env_group(expert.env_id, num_envs)
    data = load_demonstrations(
        demos, env_id=expert.env_id, obs_dim=envs.obs_dim, act_dim=envs.act_dim
    )
    n_traj = trajectories or (run_cfg.trajectories if run_cfg else data.n_episodes)
    every = subsample_every or (run_cfg.subsample_every if run_cfg else 20)
    if subsample_seed is None:
        subsample_seed = run_cfg.seed if run_cfg else 0
    experts = expert_trajectories(data, n_traj, every=every, seed=subsample_seed)

    batch = evaluate_policy(
        envs, expert.policy, expert.normalizer, episodes, episode_seed(seed, 10**6)
    )
    envs.close()
    cost_norm = data.normalizer()
    learner = learner_samples(batch, cost_norm)
    episodes_xs = [learner[s] for s in batch.slices]
    ev = occmatch.evaluate(
        experts, episodes_xs, cost="cosine", reg=reg, seed=seed, pooled=False, bootstrap=bootstrap
    )
    rng = np.random.default_rng([seed, 7])
    pool = learner[rng.choice(len(learner), size=min(pool_points, len(learner)), replace=False)]
    expert_pool = np.concatenate(experts)
    w = occmatch.wasserstein_distance(
        expert_pool.astype(np.float64), pool.astype(np.float64), cost="cosine"
    )
    m = occmatch.mmd(expert_pool.astype(np.float64), pool.astype(np.float64))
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
        "wasserstein_pooled": float(w),
        "mmd_pooled": float(m),
        "pool_points": len(pool),
        "expert": {
            "demos": Path(demos).name,
            "trajectories": int(n_traj),
            "subsample_every": int(every),
            "subsample_seed": int(subsample_seed),
            "points": len(expert_pool),
        },
        "reg": float(reg),
        "seed": int(seed),
        "iteration": meta.get("iteration"),
        "env_steps": meta.get("env_steps"),
        "train_wall_s": meta.get("wall_s"),
        "eval_wall_s": time.perf_counter() - t0,
    }
    out = Path(output) if output is not None else base / "evaluation.json"
    atomic_write_bytes(out, (json.dumps(result, indent=2) + "\n").encode())
    result["output"] = str(out)
    return result


@register_command("evaluate", EvaluateConfig, "Evaluate a run or an expert: return and metric.")
def _run(cfg: EvaluateConfig) -> int:
    cfg.validate()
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
    keys = (
        "return_mean",
        "return_std",
        "sinkhorn_mean",
        "sinkhorn_std",
        "sinkhorn_all_trajectories",
        "wasserstein_pooled",
        "mmd_pooled",
        "output",
    )
    print(json.dumps({k: result[k] for k in keys}, indent=2))
    return 0


def summarize_runs(run_dirs) -> list[dict]:
    """One summary row per evaluated run: test metrics, budget and Sinkhorn overhead.

    Parameters
    ----------
    run_dirs : sequence of path-like
        SIL run directories holding ``evaluation.json`` and ``progress.jsonl``.

    Returns
    -------
    list of dict
        Per run: ``run`` (directory name), ``cost``, ``seed``, ``trajectories``,
        ``return_mean``, ``return_std``, ``sinkhorn_mean``, ``sinkhorn_std``,
        ``sinkhorn_all_trajectories``, ``wasserstein_pooled``, ``mmd_pooled``,
        ``iterations``, ``env_steps``, ``wall_s`` (training time as logged),
        ``overhead`` (total ``time_sinkhorn_s`` over total ``time_iteration_s``) and
        ``overhead_last`` (the same over the last 10 iterations).

    Raises
    ------
    FileNotFoundError
        If a directory lacks ``evaluation.json`` or ``progress.jsonl``.
    """
    rows = []
    for d in map(Path, run_dirs):
        for name in ("evaluation.json", "progress.jsonl", "config.json"):
            if not (d / name).is_file():
                raise FileNotFoundError(f"{str(d / name)!r} does not exist")
        ev = json.loads((d / "evaluation.json").read_text())
        cfg = json.loads((d / "config.json").read_text())
        prog = [json.loads(line) for line in (d / "progress.jsonl").read_text().splitlines()]
        if not prog:
            raise ValueError(f"{str(d / 'progress.jsonl')!r} has no rows")
        sink = np.array([r["time_sinkhorn_s"] for r in prog])
        total = np.array([r["time_iteration_s"] for r in prog])
        rows.append(
            {
                "run": d.name,
                "cost": cfg["cost"],
                "seed": cfg["seed"],
                "trajectories": cfg["trajectories"],
                "return_mean": ev["return_mean"],
                "return_std": ev["return_std"],
                "sinkhorn_mean": ev["sinkhorn_mean"],
                "sinkhorn_std": ev["sinkhorn_std"],
                "sinkhorn_all_trajectories": ev["sinkhorn_all_trajectories"],
                "wasserstein_pooled": ev["wasserstein_pooled"],
                "mmd_pooled": ev["mmd_pooled"],
                "iterations": len(prog),
                "env_steps": prog[-1]["env_steps"],
                "wall_s": prog[-1]["wall_s"],
                "overhead": float(sink.sum() / total.sum()),
                "overhead_last": float(sink[-10:].sum() / total[-10:].sum()),
            }
        )
    return rows


def markdown_table(rows: list[dict]) -> str:
    """A markdown table of :func:`summarize_runs` rows.

    Returns
    -------
    str
        Header, separator and one line per row.
    """
    head = (
        "| run | cost | seed | return | Sinkhorn metric | all-traj. | Wasserstein | MMD "
        "| iterations | env steps | train wall | Sinkhorn share (all / last 10) |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = [
        f"| {r['run']} | {r['cost']} | {r['seed']} | {r['return_mean']:.1f} +- "
        f"{r['return_std']:.1f} | {r['sinkhorn_mean']:.4f} +- {r['sinkhorn_std']:.4f} | "
        f"{r['sinkhorn_all_trajectories']:.4f} | {r['wasserstein_pooled']:.4f} | "
        f"{r['mmd_pooled']:.4f} | {r['iterations']} | {r['env_steps']:,} | "
        f"{r['wall_s'] / 60:.1f} min | {100 * r['overhead']:.1f}% / "
        f"{100 * r['overhead_last']:.1f}% |\n"
        for r in rows
    ]
    return head + "".join(lines)


@dataclass
class SummarizeConfig:
    """Print a markdown table of evaluated SIL runs (return, metric, budget, overhead)."""

    runs: tuple[str, ...] = _help(
        "Evaluated SIL run directories.", default=("runs/sil/Hopper-v5-learned-traj4-seed0",)
    )


@register_command("summarize", SummarizeConfig, "Markdown table of evaluated SIL runs.")
def _summarize(cfg: SummarizeConfig) -> int:
    print(markdown_table(summarize_runs(cfg.runs)), end="")
    return 0
