"""The model-free baselines the paper compares TPC with (sec. 5, appendix): SAC from stacked pixel frames, with

- **CURL** (Laskin, Srinivas, Abbeel 2020): a contrastive term between two random crops of the same observation,
  the query from the online encoder, the key from a momentum (EMA) target encoder without gradient, the
  similarity bilinear, ``logits = q W k^T`` (minus the row max), the positive on the diagonal
  (:func:`curl_logits`);
- **DBC** (Zhang, McAllister, Calandra, Gal, Levine 2021): the bisimulation metric in the encoder's features, the
  L1 distance of two codes regressed onto the reward distance plus the discounted 2-Wasserstein distance of
  their predicted next-code Gaussians, with a learned probabilistic transition model and reward decoder
  (:func:`bisim_target`).

No world model and no imagination: the encoder's features are their latent. The agent keeps the interface the
training loop, checkpoints and evaluation use (``train_step`` on replay windows of ``frame_stack + 1`` frames,
``act`` with the last frames as its state). The published recipes are in docs/MODEL.md; where the authors'
code and the papers differ, :class:`tpc_core.config.SacConfig` and the presets say which is followed.
"""

from __future__ import annotations

import copy
import math
import warnings

import torch
from torch import nn
from torch.nn import functional as F

from .behavior import ema_update as soft_update  # target <- (1 - tau) target + tau source
from .config import Config, validate
from .nets import preprocess
from .precision import Precision


def stack(obs: torch.Tensor) -> torch.Tensor:
    """``(N, K, H, W, 3)`` uint8 frames -> ``(N, 3K, H, W)`` float in [-0.5, 0.5], the frames on the channels."""
    x = preprocess(obs)  # (N, K, 3, H, W)
    return x.reshape(x.shape[0], -1, *x.shape[-2:])


def random_crop(x: torch.Tensor, pad: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """CURL's augmentation at this project's 64x64 frames (as DrQ does it): pad each side by ``pad`` edge pixels
    and crop back to the input's size at an independent random offset per sample. Shapes are kept."""
    if pad <= 0:
        return x
    n, _, h, w = x.shape
    padded = F.pad(x, (pad, pad, pad, pad), mode="replicate")
    oy = torch.randint(0, 2 * pad + 1, (n,), device=x.device, generator=generator)
    ox = torch.randint(0, 2 * pad + 1, (n,), device=x.device, generator=generator)
    rows = (oy[:, None] + torch.arange(h, device=x.device))[:, None, :, None]  # (N, 1, H, 1)
    cols = (ox[:, None] + torch.arange(w, device=x.device))[:, None, None, :]  # (N, 1, 1, W)
    idx = torch.arange(n, device=x.device)[:, None, None, None]
    ch = torch.arange(x.shape[1], device=x.device)[None, :, None, None]
    return padded[idx, ch, rows, cols]


class PixelEncoder(nn.Module):
    """CURL's and DBC's encoder: 3x3 convs (the first stride 2, the rest stride 1), ReLU, then Linear to
    ``feature_dim`` and LayerNorm (no tanh, as DBC)."""

    def __init__(self, in_channels: int, channels: int, layers: int, feature_dim: int, image_size: int = 64):
        super().__init__()
        convs: list[nn.Module] = []
        size = image_size
        for i in range(layers):
            convs += [nn.Conv2d(in_channels if i == 0 else channels, channels, 3, stride=2 if i == 0 else 1),
                      nn.ReLU()]
            size = (size - 3) // 2 + 1 if i == 0 else size - 2
        if size < 1:
            raise ValueError(f"{layers} conv layers leave nothing of a {image_size}x{image_size} frame")
        self.convs = nn.Sequential(*convs)
        self.fc = nn.Linear(channels * size * size, feature_dim)
        self.norm = nn.LayerNorm(feature_dim)
        self.feature_dim = feature_dim

    def forward(self, x: torch.Tensor, detach_convs: bool = False) -> torch.Tensor:
        h = self.convs(x).flatten(1)
        return self.norm(self.fc(h.detach() if detach_convs else h))


def _mlp(inp: int, hidden: int, out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inp, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, out))


class SacActor(nn.Module):
    """SAC's tanh-squashed Gaussian policy on encoder features, ``log std`` rescaled from tanh into
    ``[log_std_min, log_std_max]``."""

    def __init__(self, feature_dim: int, action_dim: int, hidden: int, log_std_min: float, log_std_max: float):
        super().__init__()
        self.net = _mlp(feature_dim, hidden, 2 * action_dim)
        self.log_std_min, self.log_std_max = log_std_min, log_std_max

    def forward(self, feat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(tanh(mu), a sample tanh(mu + std eps), its log-probability)``; the sample is reparameterised."""
        mu, log_std = self.net(feat).chunk(2, -1)
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (torch.tanh(log_std) + 1)
        eps = torch.randn_like(mu)
        pre = mu + eps * log_std.exp()
        log_prob = (-0.5 * eps.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        action = torch.tanh(pre)
        log_prob = log_prob - torch.log(F.relu(1 - action.pow(2)) + 1e-6).sum(-1)  # the tanh's Jacobian
        return torch.tanh(mu), action, log_prob


class DoubleQ(nn.Module):
    """Two Q heads on ``[features, action]`` (clipped double Q)."""

    def __init__(self, feature_dim: int, action_dim: int, hidden: int):
        super().__init__()
        self.q1 = _mlp(feature_dim + action_dim, hidden, 1)
        self.q2 = _mlp(feature_dim + action_dim, hidden, 1)

    def forward(self, feat: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([feat, action], -1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)


class Transition(nn.Module):
    """DBC's probabilistic transition model: ``(mu, sigma)`` of the next code from ``[code, action]``,
    ``sigma = 1e-4 + (10 - 1e-4) sigmoid(.)``."""

    MIN_SIGMA, MAX_SIGMA = 1e-4, 10.0

    def __init__(self, feature_dim: int, action_dim: int, hidden: int):
        super().__init__()
        self.trunk = nn.Sequential(nn.Linear(feature_dim + action_dim, hidden), nn.LayerNorm(hidden), nn.ReLU())
        self.mu = nn.Linear(hidden, feature_dim)
        self.sigma = nn.Linear(hidden, feature_dim)

    def forward(self, code: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.trunk(torch.cat([code, action], -1))
        sigma = self.MIN_SIGMA + (self.MAX_SIGMA - self.MIN_SIGMA) * torch.sigmoid(self.sigma(h))
        return self.mu(h), sigma


def curl_logits(query: torch.Tensor, key: torch.Tensor, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """CURL's logits ``q W k^T`` minus each row's max (numerically, the same softmax) and its labels: sample i's
    positive is key i, the other keys of the batch are its negatives."""
    logits = query @ w @ key.T
    logits = logits - logits.max(1, keepdim=True).values
    return logits, torch.arange(query.shape[0], device=query.device)


def bisim_target(reward: torch.Tensor, perm: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor,
                 discount: float) -> torch.Tensor:
    """DBC's target distance between sample i and sample ``perm[i]``, per code dimension:
    ``smooth_l1(r_i, r_j) + discount * W2(N(mu_i, sigma_i), N(mu_j, sigma_j))``, the 2-Wasserstein distance of
    diagonal Gaussians taken per dimension, ``sqrt((mu_i - mu_j)^2 + (sigma_i - sigma_j)^2)``."""
    r_dist = F.smooth_l1_loss(reward, reward[perm], reduction="none")
    w2 = torch.sqrt((mu - mu[perm]).pow(2) + (sigma - sigma[perm]).pow(2))
    return r_dist[:, None] + discount * w2


class SACAgent(nn.Module):
    """SAC from pixels with CURL's or DBC's auxiliary loss (``cfg.objective.name``), one update per call of
    :meth:`train_step` on a batch of replay windows."""

    def __init__(self, cfg: Config, action_dim: int, device: torch.device | str | None = None,
                 precision: str | None = None):
        """``precision`` is accepted for the interface of :class:`tpc_core.agent.Agent`; these nets run fp32."""
        super().__init__()
        from .agent import resolve_device

        validate(cfg)
        self.cfg, self.action_dim = cfg, action_dim
        s, kind = cfg.sac, cfg.objective.name
        if kind not in ("curl", "dbc"):
            raise ValueError(f"SACAgent trains curl or dbc, got objective {kind!r}")
        self.kind = kind
        device = resolve_device(cfg.train.device) if device is None else torch.device(device)
        self.precision = Precision("fp32")
        self.encoder = PixelEncoder(3 * s.frame_stack, s.conv_channels, s.conv_layers, s.feature_dim,
                                    cfg.env.image_size)
        self.critic = DoubleQ(s.feature_dim, action_dim, s.hidden)
        self.actor = SacActor(s.feature_dim, action_dim, s.hidden, s.log_std_min, s.log_std_max)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(s.init_temperature)))
        if kind == "curl":
            self.w = nn.Parameter(torch.rand(s.feature_dim, s.feature_dim))  # CURL: uniform init
        else:
            self.transition = Transition(s.feature_dim, action_dim, s.transition_hidden)
            self.reward_decoder = nn.Sequential(nn.Linear(s.feature_dim, s.transition_hidden),
                                                nn.LayerNorm(s.transition_hidden), nn.ReLU(),
                                                nn.Linear(s.transition_hidden, 1))
        self.encoder_target = copy.deepcopy(self.encoder).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.to(device)
        self.target_entropy = -float(action_dim)
        self.optims = {
            "critic": torch.optim.Adam([*self.encoder.parameters(), *self.critic.parameters()], lr=s.critic_lr),
            "actor": torch.optim.Adam(self.actor.parameters(), lr=s.actor_lr),
            "alpha": torch.optim.Adam([self.log_alpha], lr=s.alpha_lr, betas=(s.alpha_beta, 0.999)),
            # the encoder's own step for the auxiliary loss (CURL's and DBC's code hold it in a second optimiser)
            "encoder": torch.optim.Adam(self.encoder.parameters(), lr=s.encoder_lr),
        }
        if kind == "curl":  # CURL's code: W and, a second time, the encoder (two Adam steps per update)
            self.optims["aux"] = torch.optim.Adam([self.w, *self.encoder.parameters()], lr=s.encoder_lr)
        else:
            self.optims["aux"] = torch.optim.Adam([*self.transition.parameters(),
                                                   *self.reward_decoder.parameters()],
                                                  lr=s.encoder_lr, weight_decay=s.decoder_weight_decay)
        self.updates = 0
        self.skipped_updates = 0

    @property
    def device(self) -> torch.device:
        return self.log_alpha.device

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp()

    def _augment(self, x: torch.Tensor) -> torch.Tensor:
        """CURL's random crop during training (off for DBC, whose published runs use none)."""
        return random_crop(x, self.cfg.sac.crop_pad) if self.kind == "curl" else x

    def _step(self, names: tuple[str, ...], loss: torch.Tensor) -> bool:
        """Backward once, then step each named optimiser; skipped (and counted) when the loss is non-finite."""
        for n in names:
            self.optims[n].zero_grad(set_to_none=True)
        if not torch.isfinite(loss):
            return False
        loss.backward()
        for n in names:
            self.optims[n].step()
        return True

    def train_step(self, batch: dict[str, torch.Tensor], behave: bool = True) -> dict[str, float]:
        """One SAC update on replay windows ``obs (B, K+1, H, W, 3)``, ``action``, ``reward`` ``(B, K+1, ...)``:
        the stacked first K frames are the state, the last K the next state, ``action[:, K]`` and
        ``reward[:, K]`` the transition between them. Then the auxiliary loss (CURL's or DBC's)."""
        s, k = self.cfg.sac, self.cfg.sac.frame_stack
        obs, next_obs = stack(batch["obs"][:, :k]), stack(batch["obs"][:, 1:])
        action, reward = batch["action"][:, k], batch["reward"][:, k]
        scales = self.cfg.objective.scales
        ok = True
        # critic: the soft Bellman target from the target encoder and critics (no terminal states in DMC)
        x, x_next = self._augment(obs), self._augment(next_obs)
        with torch.no_grad():
            _, next_action, next_logp = self.actor(self.encoder(x_next))
            tq1, tq2 = self.critic_target(self.encoder_target(x_next), next_action)
            target = reward + s.discount * (torch.min(tq1, tq2) - self.alpha * next_logp)
        q1, q2 = self.critic(self.encoder(x), action)
        critic_loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
        ok &= self._step(("critic",), critic_loss)
        metrics = {"loss/critic": float(critic_loss.detach()), "sac/q": float(q1.detach().mean())}
        # actor and temperature, on detached features
        if self.updates % s.actor_every == 0:
            feat = self.encoder(x).detach()
            _, pi, logp = self.actor(feat)
            aq1, aq2 = self.critic(feat, pi)
            actor_loss = (self.alpha.detach() * logp - torch.min(aq1, aq2)).mean()
            ok &= self._step(("actor",), actor_loss)
            alpha_loss = (self.alpha * (-logp.detach() - self.target_entropy)).mean()
            ok &= self._step(("alpha",), alpha_loss)
            metrics.update({"loss/actor": float(actor_loss.detach()), "sac/alpha": float(self.alpha.detach()),
                            "sac/entropy": float(-logp.detach().mean())})
        if self.updates % s.target_every == 0:
            soft_update(self.critic_target, self.critic, s.critic_tau)
            soft_update(self.encoder_target, self.encoder, s.encoder_tau)
        terms = self._aux_terms(obs, next_obs, action, reward)
        aux_loss = sum(scales[n] * v for n, v in terms.items())
        ok &= self._step(("encoder", "aux"), aux_loss)
        metrics.update({f"term/{n}": float(v.detach()) for n, v in terms.items()})
        if not ok:
            self.skipped_updates += 1
            warnings.warn(f"non-finite loss at update {self.updates}: step skipped ({self.skipped_updates} so far)",
                          RuntimeWarning, stacklevel=2)
        metrics["skipped_updates"] = float(self.skipped_updates)
        self.updates += 1
        return metrics

    def _aux_terms(self, obs: torch.Tensor, next_obs: torch.Tensor, action: torch.Tensor, reward: torch.Tensor
                   ) -> dict[str, torch.Tensor]:
        """The auxiliary losses (minimised), named as ``objective.scales``."""
        if self.kind == "curl":
            query = self.encoder(self._augment(obs))  # the anchor: one crop
            with torch.no_grad():
                key = self.encoder_target(self._augment(obs))  # the positive: another crop, momentum encoder
            logits, labels = curl_logits(query, key, self.w)
            return {"curl": F.cross_entropy(logits, labels)}
        h = self.encoder(obs)
        with torch.no_grad():
            next_h = self.encoder(next_obs)
        mu, sigma = self.transition(h, action)
        transition = (0.5 * ((mu - next_h) / sigma).pow(2) + sigma.log()).mean()
        pred_next = mu + sigma * torch.randn_like(sigma)
        reward_loss = F.mse_loss(self.reward_decoder(pred_next).squeeze(-1), reward)
        perm = torch.randperm(h.shape[0], device=h.device)
        with torch.no_grad():
            t_mu, t_sigma = self.transition(h.detach(), action)
            target = bisim_target(reward, perm, t_mu, t_sigma, self.cfg.sac.discount)
        z_dist = F.smooth_l1_loss(h, h[perm], reduction="none")
        return {"bisim": 0.5 * (z_dist - target).pow(2).mean(), "transition": transition, "reward": reward_loss}

    @torch.no_grad()
    def features(self, frames: torch.Tensor, chunk: int = 512) -> torch.Tensor:
        """The encoder's features ``(N, T, F)`` of episodes ``(N, T, H, W, 3)`` uint8, each step seeing its
        last ``frame_stack`` frames as :meth:`act` does (the first frame repeated at the start): the latent
        of the model-free agents in the analysis views."""
        k = self.cfg.sac.frame_stack
        frames = frames.to(self.device)
        padded = torch.cat([frames[:, :1].expand(-1, k - 1, *frames.shape[2:]), frames], 1)
        windows = padded.unfold(1, k, 1).permute(0, 1, 5, 2, 3, 4)  # (N, T, K, H, W, 3)
        flat = windows.reshape(-1, *windows.shape[2:])
        out = torch.cat([self.encoder(stack(flat[i:i + chunk])) for i in range(0, len(flat), chunk)])
        return out.reshape(*frames.shape[:2], -1)

    # ------------------------------------------------------------------------------------ acting
    @torch.no_grad()
    def act(self, obs: torch.Tensor, state: torch.Tensor | None = None, explore: bool = False
            ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The deterministic ``tanh(mu)`` (a sample while exploring) for frames ``obs (N, H, W, 3)`` uint8;
        ``state`` holds the previous ``frame_stack - 1`` frames (None at a reset: the first frame repeated, as
        CURL's frame stack). Returns the action, the next state, and the encoder's features (the latent)."""
        obs = obs.to(self.device)
        k = self.cfg.sac.frame_stack
        frames = obs[:, None].expand(-1, k - 1, *obs.shape[1:]) if state is None else state
        window = torch.cat([frames, obs[:, None]], 1)
        feat = self.encoder(stack(window))
        mode, sample, _ = self.actor(feat)
        return (sample if explore else mode), window[:, 1:], feat
