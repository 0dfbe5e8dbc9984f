"""Trust Region Policy Optimisation as small, separately tested functions.

The update :func:`trpo_update` takes an :class:`~occmatch_train.rollout.EpisodeBatch`
*and* the per-sample rewards to optimise, so the same code trains experts on the
environment reward and imitators (SIL, GAIL, AIRL) on learned rewards:
``trpo_update(policy, value_fn, batch, rewards, config)``.

Steps of one update:

1. values of every state and of every truncated episode's final next-state;
2. :func:`gae` per episode (bootstrap on truncation, zero value after termination);
3. advantages normalised over the batch;
4. surrogate gradient ``g``, natural direction ``x ~ F^-1 g`` by :func:`conjugate_gradient`
   with :func:`fisher_vector_product` (KL Hessian plus damping);
5. step ``sqrt(2 max_kl / x^T F x) x`` shortened by :func:`line_search` until the mean KL
   is within ``max_kl`` and the surrogate improves;
6. value fit to the GAE returns (:func:`fit_value_lbfgs` or :func:`fit_value_adam`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import torch
from torch import nn

from .config import TRPOConfig
from .policies import GaussianPolicy, ValueFunction, gaussian_kl, gaussian_log_prob
from .rollout import EpisodeBatch

__all__ = [
    "TRPOAgent",
    "TRPOConfig",
    "compute_advantages",
    "conjugate_gradient",
    "fisher_vector_product",
    "fit_value_adam",
    "fit_value_lbfgs",
    "flat_grad",
    "gae",
    "get_flat_params",
    "line_search",
    "make_value_optimizer",
    "set_flat_params",
    "trpo_update",
]


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    bootstrap_value: float,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimation over one complete episode.

    ``delta_t = r_t + gamma V(s_{t+1}) - V(s_t)`` with ``V(s_T) = bootstrap_value``;
    ``A_t = sum_k (gamma lam)^k delta_{t+k}``. Pass ``bootstrap_value = 0`` for a
    terminated episode and ``V(final next-observation)`` for a truncated one.

    Parameters
    ----------
    rewards : numpy.ndarray, shape (T,)
    values : numpy.ndarray, shape (T,)
        ``V(s_0) .. V(s_{T-1})``.
    bootstrap_value : float
    gamma, lam : float

    Returns
    -------
    advantages : numpy.ndarray, shape (T,), float64
    returns : numpy.ndarray, shape (T,), float64
        ``advantages + values`` (the lambda-returns, the value-fit targets).
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    if rewards.ndim != 1 or values.shape != rewards.shape:
        raise ValueError(
            f"rewards and values must be 1-D of equal shape, got {rewards.shape}, {values.shape}"
        )
    next_values = np.append(values[1:], float(bootstrap_value))
    deltas = rewards + gamma * next_values - values
    adv = np.zeros_like(deltas)
    acc = 0.0
    decay = gamma * lam
    for t in range(len(deltas) - 1, -1, -1):
        acc = deltas[t] + decay * acc
        adv[t] = acc
    return adv, adv + values


def conjugate_gradient(
    matvec: Callable[[torch.Tensor], torch.Tensor],
    b: torch.Tensor,
    iters: int = 10,
    residual_tol: float = 1e-10,
) -> torch.Tensor:
    """Approximately solve ``A x = b`` for symmetric positive-definite ``A``.

    Parameters
    ----------
    matvec : callable
        ``v -> A v`` on vectors of shape (n,).
    b : torch.Tensor, shape (n,)
    iters : int
        Maximum iterations (exact after ``n`` in exact arithmetic).
    residual_tol : float
        Stop when ``|r|^2`` falls below this.

    Returns
    -------
    torch.Tensor, shape (n,)
        The approximate solution, starting from ``x = 0``.
    """
    if b.ndim != 1:
        raise ValueError(f"b must be 1-D, got shape {tuple(b.shape)}")
    if iters < 1:
        raise ValueError(f"iters must be >= 1, got {iters}")
    x = torch.zeros_like(b)
    r = b.clone()
    p = b.clone()
    rr = torch.dot(r, r)
    for _ in range(iters):
        if rr <= residual_tol:
            break
        ap = matvec(p)
        alpha = rr / torch.dot(p, ap)
        x = x + alpha * p
        r = r - alpha * ap
        rr_new = torch.dot(r, r)
        p = r + (rr_new / rr) * p
        rr = rr_new
    return x


def get_flat_params(module: nn.Module) -> torch.Tensor:
    """All parameters of ``module`` concatenated.

    Returns
    -------
    torch.Tensor, shape (n_params,)
    """
    return torch.cat([p.data.reshape(-1) for p in module.parameters()])


def set_flat_params(module: nn.Module, flat: torch.Tensor) -> None:
    """Copy a flat vector of shape (n_params,) into the module's parameters."""
    n = sum(p.numel() for p in module.parameters())
    if flat.shape != (n,):
        raise ValueError(f"flat must have shape ({n},), got {tuple(flat.shape)}")
    i = 0
    for p in module.parameters():
        p.data.copy_(flat[i : i + p.numel()].view_as(p))
        i += p.numel()


def flat_grad(output: torch.Tensor, params: Sequence[torch.Tensor], **kwargs) -> torch.Tensor:
    """Gradient of a scalar ``output`` with respect to ``params``, concatenated.

    Unused parameters get zero gradients.

    Returns
    -------
    torch.Tensor, shape (n_params,)
    """
    grads = torch.autograd.grad(output, params, allow_unused=True, **kwargs)
    return torch.cat(
        [
            (torch.zeros_like(p) if g is None else g).reshape(-1)
            for g, p in zip(grads, params, strict=True)
        ]
    )


def fisher_vector_product(
    policy: GaussianPolicy,
    obs: torch.Tensor,
    vector: torch.Tensor,
    damping: float,
) -> torch.Tensor:
    """Product of the policy's Fisher matrix (KL Hessian) with ``vector``, plus damping.

    Computes ``(H + damping I) v`` where ``H`` is the Hessian at the current parameters of
    the mean over ``obs`` of ``KL(pi_fixed || pi_theta)``, ``pi_fixed`` being the current
    policy with gradients stopped (the Fisher information matrix of the policy).

    Parameters
    ----------
    policy : GaussianPolicy
    obs : torch.Tensor, shape (n, obs_dim)
    vector : torch.Tensor, shape (n_params,)
    damping : float

    Returns
    -------
    torch.Tensor, shape (n_params,)
    """
    params = list(policy.parameters())
    mean, log_std = policy(obs)
    kl = gaussian_kl(mean.detach(), log_std.detach(), mean, log_std).mean()
    grad = flat_grad(kl, params, create_graph=True)
    hvp = flat_grad(torch.dot(grad, vector), params)
    return hvp + damping * vector


def line_search(
    evaluate: Callable[[torch.Tensor], tuple[float, float]],
    x0: torch.Tensor,
    full_step: torch.Tensor,
    max_kl: float,
    backtracks: int = 10,
    backtrack_ratio: float = 0.5,
) -> tuple[torch.Tensor, dict]:
    """Backtracking line search that enforces the KL bound and surrogate improvement.

    Tries ``x0 + ratio^k full_step`` for ``k = 0 .. backtracks - 1`` and accepts the first
    candidate with ``kl <= max_kl`` and ``surrogate > surrogate(x0)``.

    Parameters
    ----------
    evaluate : callable
        ``params -> (surrogate, kl)`` for flat parameters ``params``; ``kl`` is the mean
        KL(old || candidate). ``evaluate(x0)`` gives the baseline surrogate.
    x0 : torch.Tensor, shape (n,)
    full_step : torch.Tensor, shape (n,)
    max_kl : float
    backtracks : int
    backtrack_ratio : float

    Returns
    -------
    params : torch.Tensor, shape (n,)
        The accepted candidate, or ``x0`` when none was accepted.
    info : dict
        ``accepted`` (bool), ``step_fraction`` (float, 0 if rejected), ``surrogate`` and
        ``kl`` of the returned parameters, ``improvement`` (float).
    """
    if x0.shape != full_step.shape:
        raise ValueError(f"x0 {tuple(x0.shape)} and full_step {tuple(full_step.shape)} differ")
    base, _ = evaluate(x0)
    frac = 1.0
    for _ in range(backtracks):
        candidate = x0 + frac * full_step
        surr, kl = evaluate(candidate)
        if math.isfinite(surr) and math.isfinite(kl) and kl <= max_kl and surr > base:
            return candidate, {
                "accepted": True,
                "step_fraction": frac,
                "surrogate": surr,
                "kl": kl,
                "improvement": surr - base,
            }
        frac *= backtrack_ratio
    return x0.clone(), {
        "accepted": False,
        "step_fraction": 0.0,
        "surrogate": base,
        "kl": 0.0,
        "improvement": 0.0,
    }


def fit_value_lbfgs(
    value_fn: ValueFunction,
    obs: torch.Tensor,
    targets: torch.Tensor,
    iters: int = 25,
    l2: float = 1e-3,
) -> float:
    """Fit the value function to ``targets`` by full-batch L-BFGS (the reference's fit).

    Minimises ``mean((V(obs) - targets)^2) + l2 * |theta|^2``.

    Parameters
    ----------
    value_fn : ValueFunction
    obs : torch.Tensor, shape (n, obs_dim)
    targets : torch.Tensor, shape (n,)
    iters, l2 : int and float
        The L-BFGS iterations and the weight of the L2 penalty (``vf_iters`` and
        ``vf_l2`` of :class:`~occmatch_train.config.TRPOConfig`).

    Returns
    -------
    float
        The mean squared error after fitting.
    """
    params = list(value_fn.parameters())
    opt = torch.optim.LBFGS(params, max_iter=iters, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        loss = (value_fn(obs) - targets).pow(2).mean()
        loss = loss + l2 * sum(p.pow(2).sum() for p in params)
        loss.backward()
        return loss

    opt.step(closure)
    with torch.no_grad():
        return float((value_fn(obs) - targets).pow(2).mean())


def make_value_optimizer(value_fn: ValueFunction, config: TRPOConfig):
    """The persistent optimiser of the value fit: Adam for ``vf_method='adam'``, else None.

    Returns
    -------
    torch.optim.Adam or None
    """
    if config.vf_method == "adam":
        return torch.optim.Adam(value_fn.parameters(), lr=config.vf_lr)
    return None


def fit_value_adam(
    value_fn: ValueFunction,
    optimizer: torch.optim.Optimizer,
    obs: torch.Tensor,
    targets: torch.Tensor,
    epochs: int,
    minibatch: int,
    generator: torch.Generator | None = None,
) -> float:
    """Fit the value function by minibatch Adam epochs over the batch.

    Returns
    -------
    float
        The mean squared error after fitting.
    """
    n = obs.shape[0]
    for _ in range(epochs):
        perm = torch.randperm(n, generator=generator)
        for start in range(0, n, minibatch):
            idx = perm[start : start + minibatch]
            optimizer.zero_grad()
            loss = (value_fn(obs[idx]) - targets[idx]).pow(2).mean()
            loss.backward()
            optimizer.step()
    with torch.no_grad():
        return float((value_fn(obs) - targets).pow(2).mean())


def _flat_rewards(batch: EpisodeBatch, rewards) -> np.ndarray:
    if isinstance(rewards, np.ndarray) or torch.is_tensor(rewards):
        flat = np.asarray(rewards, dtype=np.float64)
    else:
        parts = list(rewards)
        if len(parts) != len(batch):
            raise ValueError(f"rewards has {len(parts)} episodes, the batch has {len(batch)}")
        for i, (part, length) in enumerate(zip(parts, batch.lengths, strict=True)):
            if np.shape(part) != (length,):
                raise ValueError(
                    f"rewards[{i}] has shape {np.shape(part)}, episode {i} has length {length}"
                )
        flat = np.concatenate([np.asarray(p, dtype=np.float64) for p in parts])
    if flat.shape != (batch.n_steps,):
        raise ValueError(f"rewards must have shape ({batch.n_steps},), got {flat.shape}")
    if not np.all(np.isfinite(flat)):
        raise ValueError("rewards contain non-finite values")
    return flat


def compute_advantages(
    value_fn: ValueFunction,
    batch: EpisodeBatch,
    rewards: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """GAE advantages and returns for a whole batch with the current value function.

    Returns
    -------
    advantages, returns : numpy.ndarray, shape (n_steps,), float64
    """
    with torch.no_grad():
        values = value_fn(torch.from_numpy(batch.obs_norm)).double().numpy()
        final_values = value_fn(torch.from_numpy(batch.final_obs_norm)).double().numpy()
    adv = np.empty(batch.n_steps)
    ret = np.empty(batch.n_steps)
    for i, s in enumerate(batch.slices):
        boot = final_values[i] if batch.truncated[i] else 0.0
        adv[s], ret[s] = gae(rewards[s], values[s], boot, gamma, lam)
    return adv, ret


def trpo_update(
    policy: GaussianPolicy,
    value_fn: ValueFunction,
    batch: EpisodeBatch,
    rewards,
    config: TRPOConfig,
    value_optimizer: torch.optim.Optimizer | None = None,
    generator: torch.Generator | None = None,
) -> dict:
    """One TRPO policy step followed by a value fit, on any per-sample rewards.

    Parameters
    ----------
    policy : GaussianPolicy
        Updated in place.
    value_fn : ValueFunction
        Updated in place (fitted after the policy step on the GAE returns).
    batch : EpisodeBatch
        Complete episodes collected by the current ``policy``.
    rewards : numpy.ndarray of shape (n_steps,) or sequence of per-episode arrays
        The rewards to optimise: ``batch.rewards`` for an expert, a reward model's
        output for an imitator.
    config : TRPOConfig
    value_optimizer : torch.optim.Optimizer, optional
        Required for ``config.vf_method == 'adam'`` (see :func:`make_value_optimizer`).
    generator : torch.Generator, optional
        Minibatch shuffling for the Adam value fit.

    Returns
    -------
    dict
        Scalars: ``kl``, ``surrogate_improvement``, ``step_fraction``, ``accepted``,
        ``entropy``, ``value_loss``, ``explained_variance``, ``adv_mean``, ``adv_std``.
    """
    config.validate()
    if not isinstance(batch, EpisodeBatch):
        raise TypeError(f"batch must be an EpisodeBatch, got {type(batch).__name__}")
    if config.vf_method == "adam" and value_optimizer is None:
        raise ValueError("value_optimizer is required when config.vf_method == 'adam'")
    flat_r = _flat_rewards(batch, rewards)
    adv, returns = compute_advantages(value_fn, batch, flat_r, config.gamma, config.lam)
    adv_mean, adv_std = float(adv.mean()), float(adv.std())
    if config.normalize_advantages:
        adv = (adv - adv_mean) / (adv_std + 1e-8)

    obs = torch.from_numpy(batch.obs_norm)
    actions = torch.from_numpy(batch.actions)
    adv_t = torch.from_numpy(adv).float()
    params = list(policy.parameters())
    with torch.no_grad():
        old_mean, old_log_std = policy(obs)
        old_logp = gaussian_log_prob(old_mean, old_log_std, actions)

    def surrogate() -> torch.Tensor:
        mean, log_std = policy(obs)
        ratio = torch.exp(gaussian_log_prob(mean, log_std, actions) - old_logp)
        return (ratio * adv_t).mean()

    grad = flat_grad(surrogate(), params)
    fvp_obs = obs[:: config.fvp_subsample]

    def matvec(v):
        return fisher_vector_product(policy, fvp_obs, v, config.damping)

    direction = conjugate_gradient(matvec, grad, config.cg_iters, config.cg_residual_tol)
    shs = float(torch.dot(direction, matvec(direction)))
    x0 = get_flat_params(policy)
    info = {"accepted": False, "step_fraction": 0.0, "kl": 0.0, "improvement": 0.0}
    if shs > 0 and math.isfinite(shs) and torch.isfinite(direction).all():
        full_step = direction * math.sqrt(2.0 * config.max_kl / shs)

        @torch.no_grad()
        def evaluate(flat):
            set_flat_params(policy, flat)
            mean, log_std = policy(obs)
            ratio = torch.exp(gaussian_log_prob(mean, log_std, actions) - old_logp)
            kl = gaussian_kl(old_mean, old_log_std, mean, log_std).mean()
            return float((ratio * adv_t).mean()), float(kl)

        new_params, info = line_search(
            evaluate, x0, full_step, config.max_kl, config.backtracks, config.backtrack_ratio
        )
        set_flat_params(policy, new_params)

    targets = torch.from_numpy(returns).float()
    if config.vf_method == "lbfgs":
        v_loss = fit_value_lbfgs(value_fn, obs, targets, config.vf_iters, config.vf_l2)
    else:
        v_loss = fit_value_adam(
            value_fn,
            value_optimizer,
            obs,
            targets,
            config.vf_epochs,
            config.vf_minibatch,
            generator,
        )
    with torch.no_grad():
        var_t = float(targets.var())
        resid = float((targets - value_fn(obs)).var())
        entropy = float((policy.log_std + 0.5 * math.log(2 * math.pi * math.e)).sum())
    return {
        "kl": float(info["kl"]),
        "surrogate_improvement": float(info["improvement"]),
        "step_fraction": float(info["step_fraction"]),
        "accepted": bool(info["accepted"]),
        "entropy": entropy,
        "value_loss": v_loss,
        "explained_variance": 1.0 - resid / var_t if var_t > 0 else float("nan"),
        "adv_mean": adv_mean,
        "adv_std": adv_std,
    }


class TRPOAgent:
    """The policy, value function and their optimiser state, trained by TRPO.

    Every TRPO-trained algorithm (the expert trainer, SIL, GAIL, AIRL) holds one: it is
    built from the run's config (networks initialised from torch's global generator,
    which the caller seeds), steps on any per-sample rewards and checkpoints its state.

    Parameters
    ----------
    obs_dim, act_dim : int
    config : TrainConfig
        ``hidden_sizes``, ``seed`` (the action-noise and minibatch generator) and the
        TRPO fields.

    Attributes
    ----------
    policy : GaussianPolicy
    value_fn : ValueFunction
    value_optimizer : torch.optim.Adam or None
    generator : torch.Generator
        Action noise during collection and the value fit's minibatches.
    """

    def __init__(self, obs_dim: int, act_dim: int, config) -> None:
        self.policy = GaussianPolicy(obs_dim, act_dim, config.hidden_sizes)
        self.value_fn = ValueFunction(obs_dim, config.hidden_sizes)
        self.value_optimizer = make_value_optimizer(self.value_fn, config)
        self.generator = torch.Generator().manual_seed(config.seed)
        self.trpo_config = config.trpo()

    def update(self, batch: EpisodeBatch, rewards) -> dict:
        """One :func:`trpo_update` of the policy and value function on ``rewards``.

        Returns
        -------
        dict
            As :func:`trpo_update`.
        """
        return trpo_update(
            self.policy,
            self.value_fn,
            batch,
            rewards,
            self.trpo_config,
            self.value_optimizer,
            self.generator,
        )

    def state_dict(self) -> dict:
        """Checkpoint entries ``policy``, ``value``, ``value_optimizer``, ``torch_rng``.

        Returns
        -------
        dict
        """
        opt = self.value_optimizer
        return {
            "policy": self.policy.state_dict(),
            "value": self.value_fn.state_dict(),
            "value_optimizer": None if opt is None else opt.state_dict(),
            "torch_rng": self.generator.get_state(),
        }

    def load_state_dict(self, state: dict, path=None) -> None:
        """Restore the entries written by :meth:`state_dict` from a checkpoint payload.

        Parameters
        ----------
        state : dict
            The checkpoint payload.
        path : path-like, optional
            The checkpoint file, named in error messages.

        Raises
        ------
        ValueError
            If an entry is missing or does not fit the networks (nothing is half-loaded
            into a network whose state does not fit).
        """
        from .checkpoint import load_state_dict_checked, require_keys, restore_rng

        path = path or "checkpoint"
        require_keys(state, ("policy", "value", "value_optimizer", "torch_rng"), path)
        load_state_dict_checked(self.policy, state["policy"], "policy", path)
        load_state_dict_checked(self.value_fn, state["value"], "value", path)
        if self.value_optimizer is not None:
            opt = self.value_optimizer
            load_state_dict_checked(opt, state["value_optimizer"], "value_optimizer", path)
        restore_rng(self.generator, state["torch_rng"], path)
