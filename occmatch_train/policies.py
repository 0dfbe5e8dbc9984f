"""Gaussian MLP policy and MLP value function (the reference's 128-128 ReLU networks)."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch
from torch import nn

__all__ = ["GaussianPolicy", "ValueFunction", "gaussian_kl", "gaussian_log_prob", "mlp"]


def mlp(in_dim: int, hidden_sizes: Sequence[int], out_dim: int) -> nn.Sequential:
    """Build a ReLU multilayer perceptron with a linear output layer.

    Returns
    -------
    torch.nn.Sequential
        Maps (..., in_dim) to (..., out_dim).
    """
    for name, value in (("in_dim", in_dim), ("out_dim", out_dim)):
        if not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive int, got {value!r}")
    sizes = [in_dim, *hidden_sizes]
    if any((not isinstance(h, int)) or h < 1 for h in hidden_sizes):
        raise ValueError(f"hidden_sizes must be positive ints, got {tuple(hidden_sizes)!r}")
    layers: list[nn.Module] = []
    for a, b in itertools.pairwise(sizes):
        layers += [nn.Linear(a, b), nn.ReLU()]
    layers.append(nn.Linear(sizes[-1], out_dim))
    return nn.Sequential(*layers)


class GaussianPolicy(nn.Module):
    """Diagonal Gaussian policy: MLP mean, state-independent learned log-std.

    Parameters
    ----------
    obs_dim, act_dim : int
    hidden_sizes : sequence of int, default (128, 128)
    init_log_std : float, default 0.0
    mean_init_scale : float, default 0.1
        The mean head's initial weights and bias are multiplied by this factor, so the
        initial policy acts close to zero.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden_sizes: Sequence[int] = (128, 128),
        init_log_std: float = 0.0,
        mean_init_scale: float = 0.1,
    ):
        super().__init__()
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.mean_net = mlp(obs_dim, hidden_sizes, act_dim)
        with torch.no_grad():
            head = self.mean_net[-1]
            head.weight.mul_(mean_init_scale)
            head.bias.mul_(mean_init_scale)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(init_log_std)))

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and log-std of the action distribution.

        Returns
        -------
        mean : torch.Tensor, shape (n, act_dim)
        log_std : torch.Tensor, shape (n, act_dim)
        """
        mean = self.mean_net(obs)
        return mean, self.log_std.expand_as(mean)

    def log_prob(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Log-density of ``actions`` under the policy at ``obs``.

        Returns
        -------
        torch.Tensor, shape (n,)
        """
        mean, log_std = self(obs)
        return gaussian_log_prob(mean, log_std, actions)

    @torch.no_grad()
    def act(
        self,
        obs: torch.Tensor,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Sample actions (or return the mean when ``deterministic``).

        Returns
        -------
        torch.Tensor, shape (n, act_dim)
            Unclipped actions.
        """
        mean, log_std = self(obs)
        if deterministic:
            return mean
        noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype)
        return mean + noise * log_std.exp()


def gaussian_log_prob(mean: torch.Tensor, log_std: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Log-density of a diagonal Gaussian, summed over the last axis.

    Returns
    -------
    torch.Tensor, shape mean.shape[:-1]
    """
    z = (x - mean) * torch.exp(-log_std)
    return (-0.5 * z.pow(2) - log_std - 0.5 * torch.log(torch.tensor(2 * torch.pi))).sum(-1)


def gaussian_kl(
    mean_p: torch.Tensor, log_std_p: torch.Tensor, mean_q: torch.Tensor, log_std_q: torch.Tensor
) -> torch.Tensor:
    """KL(p || q) between diagonal Gaussians, summed over the last axis.

    Returns
    -------
    torch.Tensor, shape mean_p.shape[:-1]
    """
    var_p = torch.exp(2 * log_std_p)
    var_q = torch.exp(2 * log_std_q)
    kl = log_std_q - log_std_p + (var_p + (mean_p - mean_q).pow(2)) / (2 * var_q) - 0.5
    return kl.sum(-1)


class ValueFunction(nn.Module):
    """State-value MLP.

    Parameters
    ----------
    obs_dim : int
    hidden_sizes : sequence of int, default (128, 128)
    """

    def __init__(self, obs_dim: int, hidden_sizes: Sequence[int] = (128, 128)):
        super().__init__()
        self.obs_dim = obs_dim
        self.net = mlp(obs_dim, hidden_sizes, 1)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """State values.

        Returns
        -------
        torch.Tensor, shape (n,)
        """
        return self.net(obs).squeeze(-1)
