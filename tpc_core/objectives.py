"""Representation objectives: one short function each, returning named terms to be **maximised**.

The agent weights the terms with ``cfg.objective.scales`` in one line and checks that the key sets match::

    loss = -sum(scales[k] * terms[k] for k in terms)

TPC and SPC differ in one visible place: which distribution scores the candidates in :func:`gaussian_nce`
(the dynamics prior ``p(s_t | h_t)`` for TPC, a fixed-std Gaussian around the code for SPC).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch.distributions import Normal, kl_divergence

from .config import NEGATIVES, ObjectiveConfig
from .rssm import Latent

LOG_2PI = math.log(2 * math.pi)


@dataclass
class ModelOutput:
    """What the world model computed on a batch; time-major ``(T, B, ...)``."""

    states: Latent
    embed: torch.Tensor  # (T, B, E) conv embedding
    image: torch.Tensor  # (T, B, 3, H, W) float in [-0.5, 0.5]
    reward: torch.Tensor  # (T, B) observed rewards
    reward_mean: torch.Tensor  # (T, B) predicted mean of Normal(., 1)
    decode: Callable[[torch.Tensor], torch.Tensor] | None = None  # Dreamer decoder, feat -> image mean
    bilinear: torch.Tensor | None = None  # CVRL critic W, (E, feat_dim)
    reward_logits: torch.Tensor | None = None  # (T, B, bins) of a two-hot reward head (model.reward_head)
    obs_dims: int = 3  # trailing dimensions of one observation in ``image``: 3 (C, H, W), 1 (a state vector)


def gaussian_log_prob(x: torch.Tensor, mean: torch.Tensor, std: torch.Tensor | float) -> torch.Tensor:
    """log N(x; mean, diag(std^2)), summed over the last dimension."""
    std = torch.as_tensor(std, dtype=x.dtype, device=x.device)
    return (-0.5 * ((x - mean) / std) ** 2 - torch.log(std) - 0.5 * LOG_2PI).sum(-1)


def info_nce(scores: torch.Tensor) -> torch.Tensor:
    """InfoNCE bound from a score matrix, paper eq. 4: ``scores[..., i, j] = f(target_i, context_j)``.

    Returns ``scores[i, i] - log (1/K) sum_j exp scores[i, j]`` per ``i`` (positive included in the sum).
    """
    k = scores.shape[-1]
    return torch.diagonal(scores, dim1=-2, dim2=-1) - (torch.logsumexp(scores, -1) - math.log(k))


def gaussian_score_matrix(x: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """``log N(x[..., i, :]; mean[..., j, :], std[..., j, :])`` for every pair ``(i, j)``: ``(..., N, D) ->
    (..., N, N)``, by expanding the square into matmuls (no ``(N, N, D)`` intermediate)."""
    precision = std.pow(-2)
    quad = (x * x) @ precision.transpose(-1, -2) - 2 * x @ (mean * precision).transpose(-1, -2)
    const = (mean * mean * precision).sum(-1) + 2 * torch.log(std).sum(-1) + mean.shape[-1] * LOG_2PI
    return -0.5 * (quad + const[..., None, :])


def gaussian_nce(target: torch.Tensor, mean: torch.Tensor, std: torch.Tensor | float,
                 negatives: str = "step") -> torch.Tensor:
    """InfoNCE with a Gaussian critic: ``score[t, i, j] = log N(target[t, i]; mean[t, j], std[t, j])``.

    ``negatives="step"`` (paper eq. 4): the candidates of row ``i`` are the other sequences of the batch at the
    same step, K = B. ``"batch"`` (not in the paper): every sequence at every step, K = T*B, so that a small
    batch still gives a hard contrastive task. ``(T, B, D) -> (T, B)``.
    """
    if negatives not in NEGATIVES:
        raise ValueError(f"negatives must be one of {NEGATIVES}, got {negatives!r}")
    std = torch.as_tensor(std, dtype=target.dtype, device=target.device).expand_as(mean)
    if negatives == "batch":
        t, b, d = target.shape
        flat = info_nce(gaussian_score_matrix(target.reshape(t * b, d), mean.reshape(t * b, d),
                                              std.reshape(t * b, d)))
        return flat.reshape(t, b)
    scores = gaussian_log_prob(target[:, :, None], mean[:, None], std[:, None])  # (T, B, B)
    return info_nce(scores)


def _noisy(code: torch.Tensor, std: float) -> torch.Tensor:
    return code + std * torch.randn_like(code)


def _reward(out: ModelOutput) -> torch.Tensor:
    """Paper eq. 6: log R(r_t | s_t) with R = Normal(mean, 1); with a two-hot reward head (DreamerV3, not in the
    paper) R is its categorical over symlog bins (:func:`tpc_core.twohot.log_prob`)."""
    if out.reward_logits is not None:
        from .twohot import log_prob

        return log_prob(out.reward_logits, out.reward).mean()
    return gaussian_log_prob(out.reward[..., None], out.reward_mean[..., None], 1.0).mean()


def tpc(out: ModelOutput, cfg: ObjectiveConfig) -> dict[str, torch.Tensor]:
    """TPC (paper section 3): temporal InfoNCE with the prior as critic, consistency, static PC, reward."""
    s, w = out.states, cfg.warmup
    code, prior_mean, prior_std = s.code[w:], s.prior_mean[w:], s.prior_std[w:]
    terms = {
        # eq. 4 with exp f = F(s_t | s_<t, a_<t): negatives are the other sequences' priors at step t
        # (cfg.negatives = "batch", not in the paper: the priors of every sequence at every step).
        "tpc": gaussian_nce(_noisy(code, cfg.target_noise), prior_mean, prior_std, cfg.negatives).mean(),
        # consistency (eq. 5): log F(E(o_t) | E(o_<t), a_<t) of the clean code.
        "consistency": gaussian_log_prob(code, prior_mean, prior_std).mean(),
        # static predictive coding (section 3.3): fixed-std critic around the codes, against map collapse.
        "spc": gaussian_nce(_noisy(s.code, cfg.target_noise), s.code, cfg.spc_std, cfg.negatives).mean(),
        "reward": _reward(out),
    }
    if cfg.center_norm:  # authors' code only: -|| mean_{b,t} s ||^2
        terms["center_norm"] = -(s.code.mean((0, 1)) ** 2).sum()
    return terms


def _kl(s: Latent, free_nats: float, balance: float = 0.0) -> torch.Tensor:
    """Dreamer's KL(q(s_t | h_t, e_t) || p(s_t | h_t)), averaged, then clipped below at free nats.

    ``balance = alpha > 0`` (not in the paper; DreamerV2's KL balancing): ``alpha KL(sg(q) || p) + (1 - alpha)
    KL(q || sg(p))``, each averaged and clipped at free nats: the same value, but the prior learns ``alpha``
    of the gradient and the posterior the rest, so the prior moves toward the posterior faster than the
    posterior is regularised toward a poor prior."""
    def kl(post: tuple[torch.Tensor, torch.Tensor], prior: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        return torch.clamp_min(kl_divergence(Normal(*post), Normal(*prior)).sum(-1).mean(), free_nats)

    post, prior = (s.post_mean, s.post_std), (s.prior_mean, s.prior_std)
    if not balance:
        return -kl(post, prior)
    sg_post, sg_prior = (post[0].detach(), post[1].detach()), (prior[0].detach(), prior[1].detach())
    return -(balance * kl(sg_post, prior) + (1 - balance) * kl(post, sg_prior))


def dreamer(out: ModelOutput, cfg: ObjectiveConfig) -> dict[str, torch.Tensor]:
    """Dreamer (Hafner et al. 2020): Gaussian image reconstruction + KL (free nats) + reward."""
    mean = out.decode(out.states.feat()).float()
    recon = gaussian_log_prob(out.image.flatten(-out.obs_dims), mean.flatten(-out.obs_dims), 1.0)
    return {"recon": recon.mean(), "kl": _kl(out.states, cfg.free_nats, cfg.kl_balance), "reward": _reward(out)}


def cvrl(out: ModelOutput, cfg: ObjectiveConfig) -> dict[str, torch.Tensor]:
    """CVRL (Ma et al. 2020): bilinear critic ``f(s, o) = exp(z^T W s)``, other batch samples as negatives."""
    z = out.embed.flatten(0, 1)  # (N, E)
    feat = out.states.feat().flatten(0, 1)  # (N, F)
    scores = feat @ (z @ out.bilinear).T  # scores[i, j] = z_j^T W s_i
    return {"contrastive": info_nce(scores).mean(), "kl": _kl(out.states, cfg.free_nats, cfg.kl_balance),
            "reward": _reward(out)}


OBJECTIVES: dict[str, Callable[[ModelOutput, ObjectiveConfig], dict[str, torch.Tensor]]] = {
    "tpc": tpc,
    "dreamer": dreamer,
    "cvrl": cvrl,
}


def effective_scales(cfg: ObjectiveConfig, updates: int = 0) -> dict[str, float]:
    """The coefficients in force after ``updates`` world-model updates (authors' extras included if enabled)."""
    scales = dict(cfg.scales)
    if cfg.center_norm:
        scales["center_norm"] = cfg.center_norm
    if cfg.anneal_consistency and "consistency" in scales:
        # authors' schedule, simplified to updates: 0.05, +0.01 every 400 updates, capped at the scale
        scales["consistency"] = min(scales["consistency"], 0.05 + 0.01 * (updates // 400))
    return scales
