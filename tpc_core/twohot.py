"""DreamerV3's symlog two-hot heads (Hafner et al. 2023; not in the TPC paper): a head predicts a categorical
over fixed bins in symlog space, its target is the two-hot encoding of ``symlog(y)`` (the two neighbouring bins,
weighted by nearness), its loss the cross-entropy, and its prediction ``symexp`` of the expected bin. The
gradient is bounded whatever the scale of ``y`` (returns of 1 or of 1,000 train the same way).
"""

from __future__ import annotations

import torch

#: DreamerV3's bins: 255, evenly spaced in symlog space over [-20, 20].
BINS = 255
LOW, HIGH = -20.0, 20.0


def symlog(x: torch.Tensor) -> torch.Tensor:
    """``sign(x) log(1 + |x|)``."""
    return torch.sign(x) * torch.log1p(x.abs())


def symexp(x: torch.Tensor) -> torch.Tensor:
    """``sign(x) (exp(|x|) - 1)``, the inverse of :func:`symlog`."""
    return torch.sign(x) * torch.expm1(x.abs())


def bins(like: torch.Tensor, n: int = BINS) -> torch.Tensor:
    return torch.linspace(LOW, HIGH, n, device=like.device, dtype=torch.float32)


def encode(y: torch.Tensor, n: int = BINS) -> torch.Tensor:
    """The two-hot target of ``symlog(y)``: ``(..., n)`` weights on the two bins around it (summing to 1),
    clipped to the outer bins."""
    b = bins(y, n)
    x = symlog(y.float()).clamp(LOW, HIGH)
    hi = torch.searchsorted(b, x.contiguous(), right=False).clamp(1, n - 1)
    lo = hi - 1
    w_hi = ((x - b[lo]) / (b[hi] - b[lo])).clamp(0, 1)
    out = torch.zeros(*y.shape, n, device=y.device, dtype=torch.float32)
    out.scatter_(-1, lo[..., None], (1 - w_hi)[..., None])
    out.scatter_add_(-1, hi[..., None], w_hi[..., None])
    return out


def decode(logits: torch.Tensor) -> torch.Tensor:
    """The head's prediction: ``symexp`` of the softmax-expected bin, ``(...)`` from ``(..., n)`` logits."""
    probs = torch.softmax(logits.float(), -1)
    return symexp((probs * bins(logits, logits.shape[-1])).sum(-1))


def log_prob(logits: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """``log p(y)`` of the head: the two-hot target's cross-entropy with the head's softmax, negated."""
    return (encode(y.detach(), logits.shape[-1]) * torch.log_softmax(logits.float(), -1)).sum(-1)
