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
  points and a seeded random subset of the pooled learner samples;
- the return and the metric of perturbed test episodes from the same initial states
  (:data:`PERTURBATIONS`): actions sampled from the stochastic policy, and the mean
  action plus Gaussian noise of 0.1 and 0.2 of the action half-range. A policy that
  copies demonstrated states without matching the occupancy drifts off it under noise.

The expert trajectories scored against are, by default, the **held-out pool** of the
demonstrations (:func:`occmatch_train.occupancy.demo_pools`: the second half of the file,
trajectories 16-31 of the bundled sets), which no run trains on (every run draws its
demonstrations from the first half), subsampled every 20 steps as the paper does; a run
that trained on one of them is refused. ``in_sample`` scores against the trajectories the
run trained on (its ``expert_set.npz``), labelled ``"in-sample"`` in the result. The
target is a run directory (its ``policy.pt``, else its ``checkpoint.pt``), an expert
directory such as the bundled ``occmatch_train/data/hopper-v5`` (the expert's floor: its
own test episodes against the held-out demonstrations), or an expert / checkpoint file.

:func:`evaluate_policy_file` scores a policy that is not a run (a Stable-Baselines3
``.zip``, a TorchScript file or ``module:function``, :mod:`occmatch_train.policy_files`)
by the same protocol and code, against the held-out pool of the bundled demonstrations,
beside the bundled expert's return and metric floor.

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
import torch

import occmatch

from .checkpoint import atomic_write_bytes
from .config import EvaluateConfig, bundled_data_dir, config_values
from .demos import load_demonstrations
from .envs import make_env_group
from .expert_files import evaluate_policy, load_expert
from .occupancy import heldout_expert_set, learner_samples, load_expert_set, make_expert_set
from .rollout import episode_seed
from .run_state import (
    CONFIG_FILE,
    EVALUATION_FILE,
    HEADLINE_FIELDS,
    policy_file,
    run_config,
    trained_progress,
)
from .threads import limit_threads

__all__ = [
    "EVALUATION_FIELDS",
    "HEADLINE_FIELDS",
    "PERTURBATIONS",
    "POLICY_EVALUATION_FIELDS",
    "evaluate_policy_file",
    "evaluate_run",
    "main",
]

#: Keys of the evaluation dict (and of ``evaluation.json``).
EVALUATION_FIELDS = (
    "target",
    "env_id",
    "episodes",
    "deterministic",
    "protocol",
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
    "train_expert",
    "train_expert_samples",
    "perturbed",
    "reg",
    "seed",
    "converged",
    "max_marginal_error",
    "iteration",
    "env_steps",
    "train_wall_s",
    "eval_wall_s",
)


def _config_field(cfg: dict, name: str, kind: type, path: Path):
    if name not in cfg or not isinstance(cfg[name], kind) or isinstance(cfg[name], bool):
        raise ValueError(f"{str(path)!r}: config.json lacks a valid {name!r}")
    return cfg[name]


def _train_spec(base: Path, run_cfg: dict | None) -> dict | None:
    """What the run at ``base`` trained on: its expert set's spec, with ``indices``.

    Runs written before the pools existed trained on their file's first
    ``trajectories`` demonstrations, which the spec then says.
    """
    if run_cfg is None:
        return None
    recorded = load_expert_set(base)
    cfg_path = base / CONFIG_FILE
    if recorded is not None:
        spec = dict(recorded.spec)
    else:
        spec = {
            "trajectories": _config_field(run_cfg, "trajectories", int, cfg_path),
            "subsample_every": _config_field(run_cfg, "subsample_every", int, cfg_path),
            "subsample_seed": _config_field(run_cfg, "seed", int, cfg_path),
        }
    spec.setdefault("indices", list(range(int(spec["trajectories"]))))
    spec.setdefault("demos", Path(run_cfg.get("demos") or "demos.npz").name)
    return spec


def _expert_points(base, run_cfg, data, demos_path, cfg: EvaluateConfig, train_spec):
    """The expert trajectories to score against, their description and the protocol.

    Held out (the default): the held-out pool of the demonstrations (all of it, or its
    first ``cfg.trajectories``), subsampled every ``cfg.subsample_every`` (20) steps from
    offsets seeded by ``cfg.subsample_seed`` (0); refused if the run trained on any of
    them. In sample (``cfg.in_sample``): the run's recorded ``expert_set.npz``, else
    the set its ``config.json`` describes (the first ``trajectories`` demonstrations).
    """
    every = cfg.subsample_every or 20
    seed = 0 if cfg.subsample_seed is None else cfg.subsample_seed
    if cfg.in_sample:
        if run_cfg is None:
            raise ValueError(
                "in_sample scores a run against the trajectories it trained on, but "
                f"{str(base)!r} is not a run directory (no config.json)"
            )
        recorded = load_expert_set(base)
        if recorded is not None and cfg.subsample_every is None and cfg.subsample_seed is None:
            return recorded.trajectories, {**recorded.spec, "pool": "in-sample"}, "in-sample"
        made = make_expert_set(
            data, demos_path, train_spec["indices"],
            every=cfg.subsample_every or train_spec["subsample_every"],
            seed=train_spec["subsample_seed"] if cfg.subsample_seed is None else seed,
            pool="in-sample",
        )  # fmt: skip
        return made.trajectories, made.spec, "in-sample"
    made = heldout_expert_set(data, demos_path, every=every, seed=seed)
    indices = made.spec["indices"]
    if cfg.trajectories is not None:
        if cfg.trajectories > len(indices):
            raise ValueError(
                f"trajectories={cfg.trajectories} but the held-out pool of "
                f"{str(demos_path)!r} holds {len(indices)} demonstrations"
            )
        made = make_expert_set(
            data, demos_path, indices[: cfg.trajectories], every=every, seed=seed,
            pool="held-out",
        )  # fmt: skip
    if train_spec is not None and train_spec.get("demos") == Path(demos_path).name:
        seen = sorted(set(train_spec["indices"]) & set(made.spec["indices"]))
        if seen:
            raise ValueError(
                f"the run trained on demonstrations {seen} of {str(demos_path)!r}, which "
                "are in its held-out pool: a held-out score would be in sample (give "
                "in_sample to score in sample, or demos of other trajectories)"
            )
    return made.trajectories, made.spec, "held-out"


#: The perturbed evaluations: mode -> (deterministic, action noise share of the half-range).
PERTURBATIONS = {
    "stochastic": (False, 0.0),
    "noise_0.1": (True, 0.1),
    "noise_0.2": (True, 0.2),
}


def _score(batch, experts, cost_norm, *, reg, seed, bootstrap, horizon, full: bool) -> dict:
    """The paper's metric of a batch of test episodes (and, with ``full``, the rest).

    Returns
    -------
    dict
        ``return_mean``, ``return_std``, ``returns``, ``length_mean``, ``sinkhorn_mean``,
        ``sinkhorn_std``, ``sinkhorn_ci``, ``sinkhorn_per_episode``, ``pairing``,
        ``sinkhorn_termination_aware``, ``converged``, ``max_marginal_error``; with
        ``full`` also ``sinkhorn_all_trajectories``, ``sinkhorn_pooled``,
        ``wasserstein_pooled``, ``mmd_pooled``, ``pool_points``, ``learner_points``
        (``pool_points`` is then read from the caller's entry ``"pool_points"``).
    """
    learner = learner_samples(batch, cost_norm)
    episodes_xs = [learner[s] for s in batch.slices]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", occmatch.ConvergenceWarning)
        ev = occmatch.evaluate(
            experts, episodes_xs, cost="cosine", reg=reg, seed=seed, pooled=full,
            all_trajectories=full, bootstrap=bootstrap,
        )  # fmt: skip
        # the same pairs with each fall's remaining occupancy on an absorbing point
        term = occmatch.evaluate(
            experts, episodes_xs, cost="cosine", reg=reg, seed=seed, pooled=False,
            all_trajectories=False, bootstrap=0, horizon=horizon,
            learner_terminated=[bool(t) for t in batch.terminated], pairing=ev.pairing,
        )  # fmt: skip
    unconverged = [w for w in caught if issubclass(w.category, occmatch.ConvergenceWarning)]
    out = {
        "return_mean": float(batch.returns.mean()),
        "return_std": float(batch.returns.std()),
        "returns": [float(r) for r in batch.returns],
        "length_mean": float(batch.lengths.mean()),
        "sinkhorn_mean": ev.mean,
        "sinkhorn_std": ev.std,
        "sinkhorn_ci": None if ev.ci is None else [ev.ci[0], ev.ci[1]],
        "sinkhorn_per_episode": [float(v) for v in ev.per_episode],
        "pairing": [int(k) for k in ev.pairing],
        "sinkhorn_termination_aware": term.mean,
        "converged": bool(ev.converged and term.converged and not unconverged),
        "max_marginal_error": max(ev.max_marginal_error, term.max_marginal_error),
    }
    if full:
        out["sinkhorn_all_trajectories"] = ev.all_trajectories
        out["sinkhorn_pooled"] = ev.pooled
        out["learner"] = learner
    return out


#: Keys of :func:`_protocol_scores` that the result places after the expert sets.
_SCORES_TAIL = ("perturbed", "perturbed_skipped", "converged", "max_marginal_error")


def _protocol_scores(
    envs, policy, normalizer, experts, cost_norm, *, episodes, seed, perturbed, reg,
    pool_points, bootstrap, no_sampling: str | None = None,
) -> dict:  # fmt: skip
    """Roll out a policy's test episodes and score them by the paper's protocol.

    The deterministic episodes from ``episode_seed(seed, 10**6)`` and, with
    ``perturbed``, the :data:`PERTURBATIONS` from the same initial states, each scored
    against ``experts`` on ``[cost_norm(state), action]`` rows; then the exact
    Wasserstein distance and the MMD of the pooled samples. ``envs`` is closed.

    Parameters
    ----------
    envs : EnvGroup
    policy, normalizer
        What :func:`~occmatch_train.expert_files.evaluate_policy` acts with (a
        :class:`~occmatch_train.policy_files.FilePolicy` with ``normalizer`` None).
    experts : list of numpy.ndarray
        The expert trajectories scored against, each (L_k, obs_dim + act_dim).
    cost_norm : RunningNormalizer
        Normalises the learner's states for the cost (the demonstrations' statistics).
    no_sampling : str, optional
        Why the policy cannot sample: the perturbations with sampled actions are then
        skipped, with this reason.

    Returns
    -------
    dict
        The deterministic episodes' keys of :func:`_score` (with ``full``, less
        ``converged`` and ``max_marginal_error``), then ``horizon``,
        ``wasserstein_pooled``, ``mmd_pooled``, ``pool_points``, ``learner_points``,
        ``perturbed`` (mode -> dict), ``perturbed_skipped`` (mode -> reason),
        ``converged`` and ``max_marginal_error`` (over every evaluation).
    """
    horizon = envs.max_episode_steps

    def rollout(deterministic=True, noise=0.0):
        generator = torch.Generator().manual_seed(int(seed))
        return evaluate_policy(
            envs, policy, normalizer, episodes, episode_seed(seed, 10**6),
            deterministic=deterministic, action_noise=noise, generator=generator,
        )  # fmt: skip

    try:
        batch = rollout()
        horizon = int(horizon or batch.lengths.max())
        kw = dict(reg=reg, seed=seed, bootstrap=bootstrap, horizon=horizon)
        main = _score(batch, experts, cost_norm, full=True, **kw)
        extra, skipped = {}, {}
        for mode, (deterministic, noise) in PERTURBATIONS.items() if perturbed else ():
            if not deterministic and no_sampling is not None:
                skipped[mode] = no_sampling
                continue
            extra[mode] = {
                "deterministic": deterministic,
                "action_noise": noise,
                **_score(rollout(deterministic, noise), experts, cost_norm, full=False, **kw),
            }
    finally:
        envs.close()
    learner = main.pop("learner")
    rng = np.random.default_rng([seed, 7])
    pool = learner[rng.choice(len(learner), size=min(pool_points, len(learner)), replace=False)]
    expert_pool = np.concatenate(experts)
    w = occmatch.wasserstein_distance(
        expert_pool.astype(np.float64), pool.astype(np.float64), cost="cosine"
    )
    m = occmatch.mmd(expert_pool.astype(np.float64), learner.astype(np.float64))
    return {
        **{k: v for k, v in main.items() if k not in ("converged", "max_marginal_error")},
        "horizon": horizon,
        "wasserstein_pooled": float(w),
        "mmd_pooled": float(m),
        "pool_points": len(pool),
        "learner_points": len(learner),
        "perturbed": extra,
        "perturbed_skipped": skipped,
        "converged": main["converged"] and all(e["converged"] for e in extra.values()),
        "max_marginal_error": max(
            [main["max_marginal_error"], *(e["max_marginal_error"] for e in extra.values())]
        ),
    }


def evaluate_run(
    path,
    *,
    episodes: int = 50,
    seed: int = 12345,
    demos=None,
    trajectories: int | None = None,
    subsample_every: int | None = None,
    subsample_seed: int | None = None,
    in_sample: bool = False,
    perturbed: bool = True,
    reg: float = 0.01,
    pool_points: int = 2000,
    bootstrap: int = 1000,
    num_envs: int = 8,
    output=None,
) -> dict:
    """Evaluate a run or an expert and write the result as JSON.

    Parameters
    ----------
    path : path-like
        A run directory, an expert directory, or an expert / checkpoint file.
    episodes : int, default 50
        Test episodes of each evaluation.
    seed : int, default 12345
        Seeds the test resets (``episode_seed(seed, 10**6)``: the same initial states
        for every run and mode), the pairing, the learner-pool subset and the noise of
        the perturbed evaluations.
    demos : path-like, optional
        Demonstrations (default: the run's ``demos``, else the environment's bundled file).
    trajectories : int, optional
        Score against the first ``trajectories`` of the held-out pool (default: all of
        it). Not with ``in_sample``.
    subsample_every, subsample_seed : int, optional
        Subsampling of the expert trajectories scored against: every
        ``subsample_every`` (default 20, the paper's) steps from offsets seeded by
        ``subsample_seed`` (default 0); in sample, the run's own by default.
    in_sample : bool, default False
        Score against the trajectories the run trained on (labelled ``"in-sample"``)
        instead of the demonstrations' held-out pool, which no run trains on.
    perturbed : bool, default True
        Also roll out and score :data:`PERTURBATIONS`: episodes sampled from the
        stochastic policy, and deterministic episodes with Gaussian action noise of
        0.1 and 0.2 of the action half-range, from the same initial states.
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
        Keys :data:`EVALUATION_FIELDS`: of the deterministic test episodes,
        ``return_mean``, ``return_std`` (population std over episodes), ``returns``
        (list, one per episode), ``sinkhorn_mean``, ``sinkhorn_std``, ``sinkhorn_ci``
        ([low, high] or None), ``sinkhorn_per_episode`` and ``pairing`` (lists, one per
        episode), ``sinkhorn_all_trajectories``, ``sinkhorn_termination_aware`` (with
        ``horizon``, the environment's time limit), ``sinkhorn_pooled`` and
        ``mmd_pooled`` (all expert points against all ``learner_points`` learner
        samples), ``wasserstein_pooled`` (against ``pool_points`` of them) (floats);
        ``protocol`` (``"held-out"`` or ``"in-sample"``), ``expert`` (dict: demos file,
        trajectories, indices, pool, subsample_every, subsample_seed, points: what was
        scored against), ``train_expert`` (the same of what the run trained on, None for
        an expert) and ``train_expert_samples`` (its points); ``perturbed`` (mode ->
        dict of the per-episode keys above and ``converged``; empty without
        ``perturbed``); and provenance (``iteration``, ``env_steps``, ``train_wall_s``
        where known, ``eval_wall_s``).

    Raises
    ------
    ValueError
        Invalid options, demonstrations that do not match the policy's environment, or
        a held-out pool that the run trained on.
    FileNotFoundError
        If ``path`` holds no policy.
    """
    cfg = EvaluateConfig(
        run_dir=str(path), episodes=episodes, seed=seed,
        demos=None if demos is None else str(demos), trajectories=trajectories,
        subsample_every=subsample_every, subsample_seed=subsample_seed, in_sample=in_sample,
        perturbed=perturbed, reg=reg, pool_points=pool_points, bootstrap=bootstrap,
        num_envs=num_envs, output=None if output is None else str(output),
    )  # fmt: skip
    cfg.validate()
    t0 = time.perf_counter()
    path = Path(path)
    policy_path = policy_file(path)
    expert = load_expert(policy_path)
    run_cfg = run_config(path)
    base = path if path.is_dir() else path.parent
    meta = trained_progress(policy_path, base)
    if demos is None and run_cfg is not None and run_cfg.get("demos"):
        demos = run_cfg["demos"]
    demos = Path(demos) if demos is not None else bundled_data_dir(expert.env_id) / "demos.npz"
    envs = make_env_group(expert.env_id, num_envs)
    data = load_demonstrations(
        demos, env_id=expert.env_id, obs_dim=envs.obs_dim, act_dim=envs.act_dim
    )
    train_spec = _train_spec(base, run_cfg)
    experts, spec, protocol = _expert_points(base, run_cfg, data, demos, cfg, train_spec)
    scores = _protocol_scores(
        envs, expert.policy, expert.normalizer, experts, data.normalizer(), episodes=episodes,
        seed=seed, perturbed=perturbed, reg=reg, pool_points=pool_points, bootstrap=bootstrap,
    )  # fmt: skip
    result = {
        "target": str(policy_path),
        "env_id": expert.env_id,
        "episodes": int(episodes),
        "deterministic": True,
        "protocol": protocol,
        **{k: v for k, v in scores.items() if k not in _SCORES_TAIL},
        "expert": spec,
        "train_expert": train_spec,
        "train_expert_samples": None if train_spec is None else train_spec.get("points"),
        "perturbed": scores["perturbed"],
        "reg": float(reg),
        "seed": int(seed),
        "converged": scores["converged"],
        "max_marginal_error": scores["max_marginal_error"],
        "iteration": meta.get("iteration"),
        "env_steps": meta.get("env_steps"),
        "train_wall_s": meta.get("wall_s"),
        "eval_wall_s": time.perf_counter() - t0,
    }
    out = Path(output) if output is not None else base / EVALUATION_FILE
    atomic_write_bytes(out, (json.dumps(result, indent=2) + "\n").encode())
    result["output"] = str(out)
    return result


#: Keys of the evaluation of a policy of another library (:func:`evaluate_policy_file`):
#: :data:`EVALUATION_FIELDS` and what it adds.
POLICY_EVALUATION_FIELDS = (
    *EVALUATION_FIELDS,
    "policy",
    "perturbed_skipped",
    "expert_return_mean",
    "return_pct_of_expert",
    "expert_floor",
    "expert_floor_ci",
)


def _bundled_demos(env_id: str) -> Path:
    """The bundled demonstrations of ``env_id``, or a FileNotFoundError saying what to do."""
    path = bundled_data_dir(env_id) / "demos.npz"
    if path.is_file():
        return path
    generate = (
        f"python -m occmatch_train demos --env {env_id} --episodes 32 --output "
        f"runs/demos/{env_id}.npz writes them from the bundled expert"
        if (bundled_data_dir(env_id) / "policy.pt").is_file()
        else "the demos command writes them from an expert"
    )
    raise FileNotFoundError(
        f"no bundled demonstrations for {env_id!r}: give demos ({generate}; a policy is "
        "then scored against that file's held-out half)"
    )


def evaluate_policy_file(
    policy,
    env_id: str,
    *,
    policy_kind: str = "auto",
    vec_normalize=None,
    episodes: int = 50,
    seed: int = 12345,
    demos=None,
    trajectories: int | None = None,
    subsample_every: int | None = None,
    subsample_seed: int | None = None,
    perturbed: bool = True,
    reg: float = 0.01,
    pool_points: int = 2000,
    bootstrap: int = 1000,
    num_envs: int = 8,
    output=None,
) -> dict:
    """Evaluate a policy of another library as :func:`evaluate_run` evaluates a run.

    The policy (:func:`occmatch_train.policy_files.load_policy`: a Stable-Baselines3
    ``.zip``, a TorchScript file or ``module:function``) acts on the raw observations
    of ``env_id`` (an SB3 policy, with ``vec_normalize``, on its own normalised ones). It
    is rolled out and scored by the same protocol and the same code as a run: the same
    initial states, the held-out pool of the demonstrations, the same pairing, the
    perturbed evaluations (the ``stochastic`` one only for a policy that can sample:
    skipped, with its reason, for TorchScript and callables), and the result is put
    beside the bundled expert's return and its metric floor
    (``occmatch_train/data/<env>/metric-floor-heldout.json``, the expert's own test
    episodes scored the same way) where they exist. torch runs on one thread.

    Parameters
    ----------
    policy : str or path-like
        A Stable-Baselines3 ``.zip``, a TorchScript file or ``module:function``.
    env_id : str
        The Gymnasium environment it acts in.
    policy_kind : {"auto", "sb3", "torchscript", "callable"}
    vec_normalize : path-like, optional
        SB3 ``VecNormalize`` statistics of the policy (a pickle: loading it runs code).
    episodes, seed, demos, trajectories, subsample_every, subsample_seed : optional
        As for :func:`evaluate_run` (``demos`` default: the bundled demonstrations of
        ``env_id``).
    perturbed, reg, pool_points, bootstrap, num_envs : optional
        As for :func:`evaluate_run`.
    output : path-like, optional
        JSON file (default ``STEM.evaluation.json`` beside the policy file, or
        ``MODULE.FUNCTION.evaluation.json`` in the working directory for a callable).

    Returns
    -------
    dict
        Keys :data:`POLICY_EVALUATION_FIELDS` and ``output``: those of
        :func:`evaluate_run` (``train_expert``, ``train_expert_samples``,
        ``iteration`` and ``train_wall_s`` None; ``env_steps`` an SB3 file's
        ``num_timesteps``, else None), and ``policy`` (dict: ``kind``, ``source``, the
        file's ``sha256``, for SB3 ``policy_class``, ``sb3_version``, ``vec_normalize``),
        ``perturbed_skipped`` (mode -> why it was not rolled out), ``expert_return_mean``
        and ``return_pct_of_expert`` (floats, None without a bundled expert),
        ``expert_floor`` (float) and ``expert_floor_ci`` ([low, high]): the bundled
        expert's metric against the same expert trajectories, None where none is
        recorded for them (other demonstrations, other subsampling or trajectories).

    Raises
    ------
    FileNotFoundError
        A missing policy, statistics or demonstrations file.
    ValueError
        Invalid options, a policy of no known kind or one that does not fit ``env_id``
        (see :func:`~occmatch_train.policy_files.load_policy`), or demonstrations of
        another environment.
    """
    from .policy_files import load_policy

    cfg = EvaluateConfig(
        policy=str(policy), env_id=env_id, policy_kind=policy_kind,
        vec_normalize=None if vec_normalize is None else str(vec_normalize), episodes=episodes,
        seed=seed, demos=None if demos is None else str(demos), trajectories=trajectories,
        subsample_every=subsample_every, subsample_seed=subsample_seed, perturbed=perturbed,
        reg=reg, pool_points=pool_points, bootstrap=bootstrap, num_envs=num_envs,
        output=None if output is None else str(output),
    )  # fmt: skip
    cfg.validate()
    limit_threads(1)
    t0 = time.perf_counter()
    loaded = load_policy(policy, env_id, kind=policy_kind, vec_normalize=vec_normalize)
    demos_path = Path(demos) if demos is not None else _bundled_demos(env_id)
    envs = make_env_group(env_id, num_envs)
    try:
        data = load_demonstrations(
            demos_path, env_id=env_id, obs_dim=envs.obs_dim, act_dim=envs.act_dim
        )
        experts, spec, protocol = _expert_points(None, None, data, demos_path, cfg, None)
    except BaseException:
        envs.close()
        raise
    scores = _protocol_scores(
        envs, loaded, None, experts, data.normalizer(), episodes=episodes, seed=seed,
        perturbed=perturbed, reg=reg, pool_points=pool_points, bootstrap=bootstrap,
        no_sampling=loaded.no_sampling,
    )  # fmt: skip
    result = {
        "target": str(policy),
        "policy": loaded.info,
        "env_id": env_id,
        "episodes": int(episodes),
        "deterministic": True,
        "protocol": protocol,
        **{k: v for k, v in scores.items() if k not in _SCORES_TAIL},
        "expert": spec,
        "train_expert": None,
        "train_expert_samples": None,
        "perturbed": scores["perturbed"],
        "perturbed_skipped": scores["perturbed_skipped"],
        "reg": float(reg),
        "seed": int(seed),
        "converged": scores["converged"],
        "max_marginal_error": scores["max_marginal_error"],
        "iteration": None,
        "env_steps": loaded.info.get("num_timesteps"),
        "train_wall_s": None,
        "eval_wall_s": time.perf_counter() - t0,
        **_beside_the_expert(env_id, demos_path, protocol, spec, scores["return_mean"]),
    }
    if output is not None:
        out = Path(output)
    elif loaded.kind == "callable":
        out = Path(str(policy).replace(":", ".") + ".evaluation.json")
    else:
        out = Path(policy).with_name(Path(policy).stem + ".evaluation.json")
    atomic_write_bytes(out, (json.dumps(result, indent=2) + "\n").encode())
    result["output"] = str(out)
    return result


def _beside_the_expert(env_id: str, demos_path: Path, protocol: str, spec: dict, ret) -> dict:
    """The bundled expert's return and, for the same expert trajectories, its floor."""
    from .run_summary import expert_reference, floor_of

    ref = expert_reference(env_id) or {}
    bundled = bundled_data_dir(env_id) / "demos.npz"
    same_file = bundled.is_file() and Path(demos_path).resolve() == bundled.resolve()
    floor = floor_of(ref, {"protocol": protocol, "expert": spec}) if same_file else None
    expert_return = ref.get("return_mean")
    return {
        "expert_return_mean": expert_return,
        "return_pct_of_expert": None if not expert_return else 100 * ret / expert_return,
        "expert_floor": None if floor is None else floor["sinkhorn_mean"],
        "expert_floor_ci": None if floor is None else floor.get("sinkhorn_ci"),
    }


#: The options of ``evaluate`` that :func:`evaluate_run` and :func:`evaluate_policy_file`
#: both take, under the same names.
_SCORING_OPTIONS = (
    "episodes",
    "seed",
    "demos",
    "trajectories",
    "subsample_every",
    "subsample_seed",
    "perturbed",
    "reg",
    "pool_points",
    "bootstrap",
    "num_envs",
)


def main(cfg: EvaluateConfig) -> int:
    """The ``evaluate`` command: evaluate, print the headline numbers as JSON.

    A run or expert (``cfg.run_dir``) by :func:`evaluate_run`; a policy of another
    library (``cfg.policy``) by :func:`evaluate_policy_file`, printed beside the
    expert's return and floor, and in words on stderr.

    Returns
    -------
    int
        0, or 3 when a Sinkhorn solve behind the metric did not converge (the result
        is written all the same, with ``converged: false``).
    """
    if cfg.policy:
        return _policy_main(cfg)
    limit_threads(1)
    output = cfg.output if cfg.output is not None else _default_output(cfg.run_dir, cfg.replace)
    result = evaluate_run(
        cfg.run_dir, in_sample=cfg.in_sample, output=output, **config_values(cfg, _SCORING_OPTIONS)
    )
    keys = (*HEADLINE_FIELDS, "sinkhorn_termination_aware", "converged", "output")
    print(json.dumps({k: result[k] for k in keys}, indent=2))
    if output is not None and cfg.output is None:
        print(
            f"{Path(output).parent / 'evaluation.json'} exists and is kept: wrote {output} "
            "(--replace overwrites evaluation.json)",
            file=sys.stderr,
        )
    return _unconverged_status(result)


def _default_output(target, replace: bool) -> Path | None:
    """Where ``evaluate`` writes when no ``--output`` is given.

    Returns
    -------
    pathlib.Path or None
        None (``evaluate_run``'s own default, ``evaluation.json`` beside the target) when
        that file does not exist yet or ``replace``; else the first free
        ``evaluation-N.json`` (N = 2, 3, ...) beside it.
    """
    path = Path(target)
    base = path if path.is_dir() else path.parent
    if replace or not (base / EVALUATION_FILE).exists():
        return None
    n = 2
    while (base / f"evaluation-{n}.json").exists():
        n += 1
    return base / f"evaluation-{n}.json"


def _unconverged_status(result: dict) -> int:
    """0, or 3 with a warning on stderr when a solve behind the metric did not converge."""
    if not result["converged"]:
        print(
            f"WARNING: a Sinkhorn solve of the metric did not converge (worst marginal error "
            f"{result['max_marginal_error']}); the values in {result['output']} are "
            "approximate: raise the solver's max_iter or reg.",
            file=sys.stderr,
        )
        return 3
    return 0


def _policy_main(cfg: EvaluateConfig) -> int:
    """``evaluate --policy``: evaluate, print the score beside the expert's floor.

    Prints a JSON object on stdout: the return beside the expert's and the metric beside
    the expert's floor and its interval, the pooled distances, each perturbed mode's
    return and metric and the skipped modes; then the same in words on stderr.
    """
    options = config_values(cfg, ("policy_kind", "vec_normalize", *_SCORING_OPTIONS, "output"))
    result = evaluate_policy_file(cfg.policy, cfg.env_id, **options)
    keys = (
        "target", "env_id", "protocol", "episodes", "return_mean", "return_std",
        "expert_return_mean", "return_pct_of_expert", "sinkhorn_mean", "sinkhorn_std",
        "sinkhorn_ci", "expert_floor", "expert_floor_ci", "sinkhorn_all_trajectories",
        "sinkhorn_termination_aware", "wasserstein_pooled", "mmd_pooled",
    )  # fmt: skip
    printed = {k: result[k] for k in keys}
    printed["perturbed"] = {
        mode: {k: ev[k] for k in ("return_mean", "sinkhorn_mean")}
        for mode, ev in result["perturbed"].items()
    }
    printed.update({k: result[k] for k in ("perturbed_skipped", "converged", "output")})
    print(json.dumps(printed, indent=2))
    print(_in_words(result), file=sys.stderr)
    return _unconverged_status(result)


def _in_words(result: dict) -> str:
    """The evaluation of a policy beside the expert, in a few lines."""
    lines = [f"{result['target']} on {result['episodes']} deterministic test episodes:"]
    ret = f"  return          {result['return_mean']:8.1f}"
    if result["expert_return_mean"]:
        ret += (
            f"  = {result['return_pct_of_expert']:.0f}% of the bundled expert's "
            f"{result['expert_return_mean']:.0f}"
        )
    lines.append(ret)
    metric = f"  Sinkhorn metric {result['sinkhorn_mean']:8.4f} ({result['protocol']})"
    if result["sinkhorn_ci"]:
        metric += f" [{result['sinkhorn_ci'][0]:.4f}, {result['sinkhorn_ci'][1]:.4f}]"
    if result["expert_floor"] is not None:
        ci = result["expert_floor_ci"]
        within = f" [{ci[0]:.4f}, {ci[1]:.4f}]" if ci else ""
        metric += (
            f"; the expert's own test episodes against the same demos: "
            f"{result['expert_floor']:.4f}{within} (lower is closer)"
        )
    else:
        metric += "; no expert floor is recorded for these expert trajectories"
    lines.append(metric)
    for mode, reason in result["perturbed_skipped"].items():
        lines.append(f"  {mode}: skipped ({reason})")
    lines.append(f"Details: {result['output']}.")
    return "\n".join(lines)
