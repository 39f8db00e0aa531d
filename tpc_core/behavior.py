"""Behaviour learning in imagination (paper section 4, as Dreamer): lambda-returns, actor and value losses."""

from __future__ import annotations

import torch


def lambda_return(reward: torch.Tensor, next_value: torch.Tensor, bootstrap: torch.Tensor,
                  gamma: float, lam: float) -> torch.Tensor:
    """``R_t = r_t + gamma * ((1 - lam) * v(s_{t+1}) + lam * R_{t+1})``, with ``R_L = bootstrap = v(s_L)``.

    ``reward`` and ``next_value`` are (L, N): ``next_value[t] = v(s_{t+1})``. This is the paper's V_lambda
    (eq. 8), the lambda-weighted mean of the n-step returns with the horizon capped at L.
    """
    out, last = [], bootstrap
    for t in reversed(range(reward.shape[0])):
        last = reward[t] + gamma * ((1 - lam) * next_value[t] + lam * last)
        out.append(last)
    return torch.stack(out[::-1])


def discount_weights(horizon: int, gamma: float, like: torch.Tensor) -> torch.Tensor:
    """Dreamer code's loss weights ``gamma^t`` (cumulative discount); (horizon, 1)."""
    return (gamma ** torch.arange(horizon, device=like.device, dtype=like.dtype))[:, None]


def actor_loss(returns: torch.Tensor, weights: torch.Tensor | None = None,
               entropy: torch.Tensor | None = None, eta: float = 0.0) -> torch.Tensor:
    """Paper eq. 9 (left): maximise the sum of V_lambda over the imagined states (mean over starts).

    With ``eta > 0`` (not in the paper; DreamerV2's bonus) ``eta * entropy`` is added to every step's return.
    """
    w = 1.0 if weights is None else weights
    objective = returns if entropy is None or not eta else returns + eta * entropy
    return -(w * objective).sum(0).mean()


def value_loss(value: torch.Tensor, returns: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """Paper eq. 9 (right): ``1/2 || v(s_tau) - V_lambda(s_tau) ||^2`` summed over tau, returns detached."""
    w = 1.0 if weights is None else weights
    return (w * 0.5 * (value - returns.detach()) ** 2).sum(0).mean()
