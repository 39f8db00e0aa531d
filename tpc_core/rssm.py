"""Recurrent state space model (paper section 3.1): ``h_t = GRU(h_{t-1}, MLP([s_{t-1}, a_{t-1}]))``,
prior ``p(s_t | h_t) = Normal(mu, softplus(std) + min_std)``, and two posteriors:

- ``deterministic`` (TPC): ``s_t = E(o_t)``, the encoder's code; the posterior never looks at ``h_t``.
- ``stochastic`` (Dreamer, CVRL): ``q(s_t | h_t, e_t)``, a Gaussian from the state and the embedding.

Dynamics smoothing (paper section 3.3): the code fed to the GRU and to the heads is
``s_t + eps, eps ~ N(0, sg(sigma_t^2))`` where ``sigma_t`` is the prior std at ``t``.

Time-major tensors throughout: ``(T, B, ...)``. ``action[t]`` is the action that led to observation ``t``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields

import torch
from torch import nn
from torch.nn import functional as F

from .config import GRUS
from .nets import LayerNormGRUCell, hidden_layer, mlp

STD_FLOOR = 1e-4  # numerical guard only (the authors' prior has no minimum std)


@dataclass
class Latent:
    """RSSM state at one or more steps. ``feed`` is what the GRU and the heads see (smoothed code)."""

    deter: torch.Tensor  # (..., deter_dim) h_t
    code: torch.Tensor  # (..., code_dim) s_t: clean code (TPC) or posterior sample (Dreamer)
    feed: torch.Tensor  # (..., code_dim) s_t + eps (smoothing) or s_t
    prior_mean: torch.Tensor  # (..., code_dim)
    prior_std: torch.Tensor  # (..., code_dim)
    post_mean: torch.Tensor | None = None  # stochastic posterior only
    post_std: torch.Tensor | None = None

    def feat(self) -> torch.Tensor:
        """Features for reward, value, actor and decoder: ``[feed, h]``."""
        return torch.cat([self.feed, self.deter], -1)

    def map(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> Latent:
        """Apply ``fn`` to every tensor field."""
        return Latent(**{f.name: None if getattr(self, f.name) is None else fn(getattr(self, f.name))
                         for f in fields(self)})

    @staticmethod
    def stack(items: list[Latent], dim: int = 0) -> Latent:
        out = {}
        for f in fields(Latent):
            vals = [getattr(x, f.name) for x in items]
            out[f.name] = None if vals[0] is None else torch.stack(vals, dim)
        return Latent(**out)


class RSSM(nn.Module):
    """The recurrent dynamics F; objective-agnostic (the objectives read the returned :class:`Latent`)."""

    def __init__(self, code_dim: int, deter_dim: int, hidden: int, action_dim: int, embed_dim: int,
                 posterior: str = "deterministic", min_std: float = 0.0, smoothing: bool = True,
                 norm_act: str = "elu", gru: str = "gru"):
        """``norm_act`` and ``gru`` (``model.norm_act``, ``model.gru``): the paper's ELU layers and GRU, or
        DreamerV3's LayerNorm + SiLU layers and DreamerV2's LayerNorm GRU (:mod:`tpc_core.nets`)."""
        super().__init__()
        if posterior not in ("deterministic", "stochastic"):
            raise ValueError(f"posterior must be deterministic or stochastic, got {posterior!r}")
        if gru not in GRUS:
            raise ValueError(f"gru must be one of {GRUS}, got {gru!r}")
        self.code_dim, self.deter_dim = code_dim, deter_dim
        self.posterior, self.min_std, self.smoothing = posterior, min_std, smoothing
        self.img_in = nn.Sequential(*hidden_layer(code_dim + action_dim, hidden, norm_act))
        self.gru = nn.GRUCell(hidden, deter_dim) if gru == "gru" else LayerNormGRUCell(hidden, deter_dim)
        self.prior_net = mlp(deter_dim, hidden, 1, 2 * code_dim, norm_act)
        if posterior == "deterministic":  # the encoder's code MLP (200 ELU -> 30): part of E, not of q
            self.code_net = mlp(embed_dim, hidden, 1, code_dim, norm_act)
        else:
            self.post_net = mlp(deter_dim + embed_dim, hidden, 1, 2 * code_dim, norm_act)

    @property
    def feat_dim(self) -> int:
        return self.code_dim + self.deter_dim

    def _gauss(self, x: torch.Tensor, min_std: float) -> tuple[torch.Tensor, torch.Tensor]:
        mean, std = x.chunk(2, -1)
        return mean, (F.softplus(std) + min_std).clamp_min(STD_FLOOR)

    def encode_code(self, embed: torch.Tensor) -> torch.Tensor:
        """TPC's deterministic code ``s_t = E(o_t)`` from the conv embedding."""
        return self.code_net(embed)

    def initial(self, batch: int, device: torch.device | str) -> Latent:
        z = torch.zeros(batch, self.code_dim, device=device)
        return Latent(torch.zeros(batch, self.deter_dim, device=device), z, z, z, torch.ones_like(z))

    def img_step(self, prev: Latent, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``h_t`` and the prior ``(mu_t, sigma_t)`` from the previous state and ``a_{t-1}``."""
        x = self.img_in(torch.cat([prev.feed, action], -1))
        deter = self.gru(x, prev.deter)
        mean, std = self._gauss(self.prior_net(deter), self.min_std)
        return deter, mean, std

    def obs_step(self, prev: Latent, action: torch.Tensor, obs_in: torch.Tensor, sample: bool = True,
                 smooth: bool | None = None) -> Latent:
        """One filtering step. ``obs_in``: the code ``s_t`` (deterministic) or the embedding (stochastic)."""
        deter, prior_mean, prior_std = self.img_step(prev, action)
        post_mean = post_std = None
        if self.posterior == "deterministic":
            code = obs_in
        else:
            post_mean, post_std = self._gauss(self.post_net(torch.cat([deter, obs_in], -1)), 0.1)
            code = post_mean + post_std * torch.randn_like(post_std) if sample else post_mean
        smooth = self.smoothing if smooth is None else smooth
        feed = code + prior_std.detach() * torch.randn_like(code) if smooth else code
        return Latent(deter, code, feed, prior_mean, prior_std, post_mean, post_std)

    def observe(self, obs_in: torch.Tensor, action: torch.Tensor, start: Latent | None = None,
                sample: bool = True) -> Latent:
        """Filter a sequence. ``obs_in`` (T, B, code or embed), ``action`` (T, B, A) -> Latent (T, B, ...)."""
        state = start if start is not None else self.initial(action.shape[1], action.device)
        out = []
        for t in range(action.shape[0]):
            state = self.obs_step(state, action[t], obs_in[t], sample)
            out.append(state)
        return Latent.stack(out)

    def imagine(self, start: Latent, policy: Callable[[Latent], torch.Tensor], horizon: int
                ) -> tuple[Latent, torch.Tensor]:
        """Roll the prior forward ``horizon`` steps from ``start`` (N, ...) with ``policy(state) -> action``.

        Codes are reparameterised samples of the prior, so gradients reach the actor through the dynamics.
        Returns states (H, N, ...) for steps 1..H and actions (H, N, A) taken at steps 0..H-1.
        """
        state, states, actions = start, [], []
        for _ in range(horizon):
            action = policy(state)
            deter, mean, std = self.img_step(state, action)
            code = mean + std * torch.randn_like(std)
            state = Latent(deter, code, code, mean, std)
            states.append(state)
            actions.append(action)
        return Latent.stack(states), torch.stack(actions)
