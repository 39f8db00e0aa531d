"""Networks without loss logic: conv encoder, transposed-conv decoder, MLP heads, the actor's distribution."""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.distributions import Distribution, Independent, Normal, TanhTransform, TransformedDistribution, constraints
from torch.distributions.utils import broadcast_all

from .config import ACTOR_DISTS, NORM_ACTS


def glorot_init(module: nn.Module) -> None:
    """Keras defaults, as in the authors' TF code: Glorot-uniform kernels, zero biases, orthogonal GRU
    recurrences. PyTorch's defaults start the codes ~10x less spread across images (measured)."""
    for m in module.modules():
        if isinstance(m, (nn.Linear, nn.Conv2d, nn.ConvTranspose2d)):
            nn.init.xavier_uniform_(m.weight)
            nn.init.zeros_(m.bias)
        elif isinstance(m, nn.GRUCell):
            for w in m.weight_ih.chunk(3, 0):
                nn.init.xavier_uniform_(w)
            for w in m.weight_hh.chunk(3, 0):
                nn.init.orthogonal_(w)
            nn.init.zeros_(m.bias_ih)
            nn.init.zeros_(m.bias_hh)


def preprocess(obs: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """uint8 (..., H, W, 3) -> (..., 3, H, W) in [-0.5, 0.5] (docs/MODEL.md), as ``dtype``.

    The result is a permuted view that keeps the pixels' HWC order in memory, i.e. it is already
    ``channels_last`` for the conv nets: one copy instead of three (under the profiler ~18% of a ``cpu`` update
    went to copying and re-laying out the batch's frames). ``torch.bfloat16`` gives bit for bit what bf16
    autocast makes of the float result (``x - 127.5`` is exact in bf16, then one rounded division), without the
    float copy and the cast: about half the time of this step.
    """
    x = obs.contiguous()
    x = x.float().div_(255.0).sub_(0.5) if dtype == torch.float32 else x.to(dtype).sub_(127.5).div_(255.0)
    return x.permute(*range(obs.dim() - 3), -1, -3, -2)


class ConvEncoder(nn.Module):
    """4 conv layers (depth x 1/2/4/8 channels, kernel 4, stride 2, ReLU) -> flat embedding.

    64x64 input gives a 2x2 map, so the embedding has ``depth * 32`` units (1024 at depth 32).
    """

    def __init__(self, depth: int = 32, image_size: int = 64):
        super().__init__()
        layers: list[nn.Module] = []
        channels = 3
        for i in range(4):
            layers += [nn.Conv2d(channels, depth * 2**i, 4, stride=2), nn.ReLU(inplace=True)]
            channels = depth * 2**i
        self.net = nn.Sequential(*layers)
        size = image_size
        for _ in range(4):
            size = (size - 4) // 2 + 1
        self.embed_dim = channels * size * size
        self.channels_last = False

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """(..., 3, H, W) float -> (..., embed_dim)."""
        lead = image.shape[:-3]
        x = image.reshape(-1, *image.shape[-3:])
        x = x.contiguous(memory_format=torch.channels_last if self.channels_last else torch.contiguous_format)
        return self.net(x).reshape(*lead, -1)


class StateEncoder(nn.Module):
    """Not in the paper, a diagnosis (``env.obs = state``): the task's state vector -> embedding, an MLP of 2
    hidden layers in place of the conv encoder, so the rest of the world model is unchanged."""

    def __init__(self, state_dim: int, units: int, embed_dim: int, norm_act: str = "elu"):
        super().__init__()
        self.net = mlp(state_dim, units, 2, embed_dim, norm_act)
        self.embed_dim = embed_dim
        self.channels_last = False  # read by the world model; an MLP has no memory format to choose

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        """(..., state_dim) float -> (..., embed_dim)."""
        return self.net(state)


class ConvDecoder(nn.Module):
    """Dreamer's decoder: features -> 1x1x(32*depth) -> 4 transposed convs (kernels 5, 5, 6, 6) -> mean image."""

    def __init__(self, feat_dim: int, depth: int = 32):
        super().__init__()
        self.depth = depth
        self.fc = nn.Linear(feat_dim, 32 * depth)
        self.net = nn.Sequential(
            nn.ConvTranspose2d(32 * depth, 4 * depth, 5, stride=2), nn.ReLU(),
            nn.ConvTranspose2d(4 * depth, 2 * depth, 5, stride=2), nn.ReLU(),
            nn.ConvTranspose2d(2 * depth, depth, 6, stride=2), nn.ReLU(),
            nn.ConvTranspose2d(depth, 3, 6, stride=2),
        )
        self.channels_last = False

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        """(..., feat_dim) -> (..., 3, 64, 64) mean of a unit-variance Gaussian."""
        lead = feat.shape[:-1]
        x = self.fc(feat.reshape(-1, feat.shape[-1])).reshape(-1, 32 * self.depth, 1, 1)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        x = self.net(x)
        return x.reshape(*lead, *x.shape[1:])


def hidden_layer(inp: int, units: int, norm_act: str = "elu") -> list[nn.Module]:
    """One hidden layer by ``model.norm_act``: ``Linear, ELU`` (Dreamer, the paper) or ``Linear, LayerNorm,
    SiLU`` (DreamerV3; not in the paper)."""
    if norm_act == "ln_silu":
        return [nn.Linear(inp, units), nn.LayerNorm(units), nn.SiLU()]
    if norm_act != "elu":
        raise ValueError(f"norm_act must be one of {NORM_ACTS}, got {norm_act!r}")
    return [nn.Linear(inp, units), nn.ELU()]


def mlp(inp: int, units: int, layers: int, out: int, norm_act: str = "elu") -> nn.Sequential:
    """``layers`` hidden layers of ``units`` (:func:`hidden_layer`), then a linear output of size ``out``."""
    mods: list[nn.Module] = []
    for _ in range(layers):
        mods += hidden_layer(inp, units, norm_act)
        inp = units
    mods.append(nn.Linear(inp, out))
    return nn.Sequential(*mods)


class LayerNormGRUCell(nn.Module):
    """DreamerV2's GRU cell (not in the paper): one linear map of ``[x, h]`` to the reset, candidate and update
    parts, LayerNorm over them, ``update = sigmoid(u + update_bias)`` with ``update_bias = -1`` (the cell starts
    by keeping its state), ``h' = update * tanh(reset * cand) + (1 - update) * h``."""

    def __init__(self, inp: int, hidden: int, update_bias: float = -1.0):
        super().__init__()
        self.linear = nn.Linear(inp + hidden, 3 * hidden)
        self.norm = nn.LayerNorm(3 * hidden)
        self.update_bias = update_bias

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        reset, cand, update = self.norm(self.linear(torch.cat([x, h], -1))).chunk(3, -1)
        cand = torch.tanh(torch.sigmoid(reset) * cand)
        update = torch.sigmoid(update + self.update_bias)
        return update * cand + (1 - update) * h


MODE_SAMPLES = 100  # draws of behavior.mode = samples (the authors' and Dreamer's SampleDist)
_CDF_EPS = 1e-6


def _normal_pdf(x: torch.Tensor) -> torch.Tensor:
    return torch.exp(-0.5 * x * x) / math.sqrt(2 * math.pi)


class TruncatedNormal(Distribution):
    """``Normal(loc, scale)`` truncated to ``[low, high]``, reparameterised through the inverse CDF: a sample is
    ``loc + scale * Phi^-1(Phi(alpha) + u (Phi(beta) - Phi(alpha)))``, ``u ~ U(0, 1)``, with ``alpha, beta`` the
    standardised bounds (DreamerV2's continuous actor). Element-wise; wrap in ``Independent`` for actions."""

    arg_constraints = {"loc": constraints.real, "scale": constraints.positive}
    has_rsample = True

    def __init__(self, loc: torch.Tensor, scale: torch.Tensor, low: float = -1.0, high: float = 1.0):
        self.loc, self.scale = broadcast_all(loc, scale)
        self.low, self.high = low, high
        super().__init__(self.loc.shape, validate_args=False)

    @constraints.dependent_property
    def support(self) -> constraints.Constraint:
        return constraints.interval(self.low, self.high)

    def _cdf_bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        return (torch.special.ndtr((self.low - self.loc) / self.scale),
                torch.special.ndtr((self.high - self.loc) / self.scale))

    def rsample(self, sample_shape: tuple[int, ...] = ()) -> torch.Tensor:
        lo, hi = self._cdf_bounds()
        u = torch.rand(self._extended_shape(torch.Size(sample_shape)), dtype=self.loc.dtype, device=self.loc.device)
        p = (lo + u * (hi - lo)).clamp(_CDF_EPS, 1 - _CDF_EPS)
        return (self.loc + self.scale * torch.special.ndtri(p)).clamp(self.low, self.high)

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        lo, hi = self._cdf_bounds()
        z = (value - self.loc) / self.scale
        return -0.5 * z * z - self.scale.log() - 0.5 * math.log(2 * math.pi) - (hi - lo).clamp_min(1e-12).log()

    @property
    def mode(self) -> torch.Tensor:
        return self.loc.clamp(self.low, self.high)

    @property
    def mean(self) -> torch.Tensor:
        lo, hi = self._cdf_bounds()
        a, b = (self.low - self.loc) / self.scale, (self.high - self.loc) / self.scale
        return self.loc + self.scale * (_normal_pdf(a) - _normal_pdf(b)) / (hi - lo).clamp_min(1e-12)


class Actor(nn.Module):
    """The action model, by ``kind`` (``model.actor_dist``):

    - ``tanh_normal`` (Dreamer, the paper): tanh-squashed Normal, ``mean = s * tanh(x / s)``, softplus std
      (+1e-4) starting at ``init_std``.
    - ``trunc_normal`` (DreamerV2, not in the paper): a Normal truncated to [-1, 1], ``mean = tanh(x)``,
      ``std = 2 sigmoid(x / 2) + 0.1``: the std stays in [0.1, 2.1], so the actor cannot collapse to a
      saturated bang-bang policy the way a tanh-squashed Normal of unbounded std can.
    """

    def __init__(self, feat_dim: int, action_dim: int, units: int, layers: int,
                 init_std: float = 5.0, mean_scale: float = 5.0, kind: str = "tanh_normal", norm_act: str = "elu"):
        super().__init__()
        if kind not in ACTOR_DISTS:
            raise ValueError(f"actor_dist must be one of {ACTOR_DISTS}, got {kind!r}")
        self.net = mlp(feat_dim, units, layers, 2 * action_dim, norm_act)
        self.raw_init_std = math.log(math.exp(init_std) - 1.0)
        self.mean_scale = mean_scale
        self.kind = kind

    def params(self, feat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mean, std)`` of the distribution: pre-squash ``s * tanh(x / s)`` and ``softplus(x + raw_init_std)
        + 1e-4`` (tanh_normal), or ``tanh(x)`` and ``2 sigmoid(x / 2) + 0.1`` (trunc_normal)."""
        mean, std = self.net(feat).float().chunk(2, -1)
        if self.kind == "trunc_normal":
            return torch.tanh(mean), 2 * torch.sigmoid(std / 2) + 0.1
        mean = self.mean_scale * torch.tanh(mean / self.mean_scale)
        return mean, nn.functional.softplus(std + self.raw_init_std) + 1e-4

    def dist(self, mean: torch.Tensor, std: torch.Tensor) -> Distribution:
        """The action distribution of :meth:`params`' output (over the whole action vector)."""
        if self.kind == "trunc_normal":
            return Independent(TruncatedNormal(mean, std), 1)
        return TransformedDistribution(Independent(Normal(mean, std), 1), [TanhTransform(cache_size=1)])

    def forward(self, feat: torch.Tensor) -> Distribution:
        return self.dist(*self.params(feat))

    def summarize(self, mean: torch.Tensor, std: torch.Tensor) -> dict[str, float]:
        """Saturation diagnostics of :meth:`params`' output: mean |mean| (tanh_normal: pre-squash, 5 = saturated;
        trunc_normal: in [0, 1]), mean std, mean |mode action| (the ``tanh`` mode of :meth:`mode`)."""
        mean, std = mean.detach(), std.detach()
        return {"actor/mean_abs": float(mean.abs().mean()), "actor/std": float(std.mean()),
                "actor/mode_abs": float(self.tanh_mode(mean).abs().mean())}

    def tanh_mode(self, mean: torch.Tensor) -> torch.Tensor:
        """The deterministic action of :meth:`params`' mean: tanh of it (tanh_normal), or the mean clipped to
        [-1, 1] (trunc_normal: its mode)."""
        return mean.clamp(-1, 1) if self.kind == "trunc_normal" else torch.tanh(mean)

    @torch.no_grad()
    def stats(self, feat: torch.Tensor) -> dict[str, float]:
        """:meth:`summarize` of the actor's output on ``feat``."""
        return self.summarize(*self.params(feat))

    def mode(self, feat: torch.Tensor, how: str = "tanh", samples: int = MODE_SAMPLES) -> torch.Tensor:
        """The executed "mode" action (``behavior.mode``): ``tanh``, the deterministic action (tanh_normal: tanh
        of the mean, the median of the squashed Normal; at a wide std its density peaks near +-1 instead;
        trunc_normal: its mode, the mean clipped to [-1, 1]), or ``samples``, the likeliest of ``samples`` draws,
        as the authors' and Dreamer's code approximate the mode."""
        mean, std = self.params(feat)
        if how == "tanh":
            return self.tanh_mode(mean)
        if how != "samples":
            raise ValueError(f"mode must be tanh or samples; got {how!r}")
        dist = self.dist(mean, std)
        draws = dist.sample((samples,))  # (S, ..., A); the transform's cache keeps each draw's pre-image
        best = dist.log_prob(draws).argmax(0)  # (...)
        return draws.gather(0, best[None, ..., None].expand(1, *draws.shape[1:]))[0]
