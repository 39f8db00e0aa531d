"""Behaviour learning in imagination (paper section 4, as Dreamer): lambda-returns, actor and value losses, and
the options from later Dreamers that the ``cpu`` preset screens (return normalisation, a slow EMA critic)."""

from __future__ import annotations

import torch
from torch import nn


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


def value_loss(value: torch.Tensor, returns: torch.Tensor, weights: torch.Tensor | None = None,
               slow: torch.Tensor | None = None, reg: float = 0.0) -> torch.Tensor:
    """Paper eq. 9 (right): ``1/2 || v(s_tau) - V_lambda(s_tau) ||^2`` summed over tau, returns detached.

    With ``reg > 0`` (not in the paper; DreamerV3) ``reg * 1/2 || v(s_tau) - v_slow(s_tau) ||^2`` is added,
    pulling the critic toward the slow EMA critic's values ``slow``."""
    w = 1.0 if weights is None else weights
    err = 0.5 * (value - returns.detach()) ** 2
    if reg and slow is not None:
        err = err + reg * 0.5 * (value - slow.detach()) ** 2
    return (w * err).sum(0).mean()


def twohot_value_loss(logits: torch.Tensor, returns: torch.Tensor, weights: torch.Tensor | None = None,
                      slow: torch.Tensor | None = None, reg: float = 0.0) -> torch.Tensor:
    """:func:`value_loss` for a symlog two-hot critic (DreamerV3; not in the paper): the cross-entropy to the
    two-hot lambda-return, plus ``reg`` times the cross-entropy to the two-hot of the slow critic's values."""
    from .twohot import log_prob

    w = 1.0 if weights is None else weights
    nll = -log_prob(logits, returns.detach())
    if reg and slow is not None:
        nll = nll - reg * log_prob(logits, slow.detach())
    return (w * nll).sum(0).mean()


class PercentileScale(nn.Module):
    """DreamerV3's return normalisation (Hafner et al. 2023, sec. 3, not in the TPC paper): ``S`` is an EMA
    (decay ``decay``) of the 5th and the 95th percentile of the lambda-returns, and the actor's returns are
    divided by ``max(1, P95 - P5)``: large returns are scaled down, small ones are not scaled up (so the entropy
    bonus keeps its weight where rewards are sparse). The EMA lives in buffers, so it is checkpointed."""

    LOW, HIGH = 0.05, 0.95

    def __init__(self, decay: float = 0.99):
        super().__init__()
        self.decay = decay
        self.register_buffer("low", torch.zeros(()))
        self.register_buffer("high", torch.zeros(()))
        self.register_buffer("count", torch.zeros((), dtype=torch.long))

    @torch.no_grad()
    def update(self, returns: torch.Tensor) -> torch.Tensor:
        """Fold this batch's percentiles into the EMA (the first batch sets it) and return the scale
        ``max(1, high - low)``."""
        flat = returns.detach().float().flatten()
        low, high = torch.quantile(flat, self.LOW), torch.quantile(flat, self.HIGH)
        d = self.decay if int(self.count) else 0.0
        self.low.mul_(d).add_((1 - d) * low)
        self.high.mul_(d).add_((1 - d) * high)
        self.count.add_(1)
        return self.scale()

    def scale(self) -> torch.Tensor:
        return (self.high - self.low).clamp_min(1.0)


@torch.no_grad()
def ema_update(target: nn.Module, source: nn.Module, rate: float) -> None:
    """``target <- (1 - rate) * target + rate * source``, parameter by parameter (DreamerV3's slow critic)."""
    for t, s in zip(target.parameters(), source.parameters(), strict=True):
        t.lerp_(s, rate)
