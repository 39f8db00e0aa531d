"""Open-loop imagination (the dreamerv3 ``report()`` / Dreamer ``video_pred`` check): observe ``k`` frames,
then roll the learned dynamics F forward ``H`` steps with the *recorded* actions and compare the imagined
codes with the codes the encoder assigns to the real frames (paper sec. 3.1: TPC trains the prior
p(s_t | h_t) to predict E(o_t); "without dynamics smoothing imagined rollouts drift", appendix).

Per window: filter frames ``start .. start+k-1`` from the initial state (``context="window"``, as training
sequences start; ``context="episode"`` instead starts from the full-episode posterior at ``start+k-1``, which
has seen every earlier frame), then for j = 0..H-1: ``h, mu, sigma = img_step(state, a[start+k+j])`` and
the code is the prior mean ``mu`` (``sample=False``, the default: the best point prediction) or a sample
``mu + sigma * eps``. The target is the posterior code of the full-episode filter at the same step (the
encoder's E(o_t) for TPC).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from ..agent import Agent
from ..rssm import Latent
from .rollouts import Latents, posterior_inputs


@dataclass(frozen=True, eq=False)
class OpenLoop:
    """Imagined vs encoded latents and rewards for W windows (episode, start), horizon step j = 0..H-1
    being time ``start + observe + j``. Errors are averaged over windows (and code dims)."""

    observe: int
    horizon: int
    sample: bool
    context: str
    episode: np.ndarray  # (W,) episode index of each window
    start: np.ndarray  # (W,) first observed step
    imagined_code: np.ndarray  # (W, H, C)
    encoded_code: np.ndarray  # (W, H, C)
    imagined_feat: np.ndarray  # (W, H, F) [code, h] of the imagined states (decode them with a probe)
    context_feat: np.ndarray  # (W, k, F) posterior features of the observed steps
    imagined_reward: np.ndarray  # (W, H) reward head on imagined states
    real_reward: np.ndarray  # (W, H)
    latent_mse: np.ndarray  # (H,) mean squared code error
    latent_nmse: np.ndarray  # (H,) latent_mse / mean per-dim variance of the encoded codes (1 ~ uninformed)
    reward_mae: np.ndarray  # (H,) mean |imagined - real| reward

    def summary(self) -> dict[str, object]:
        return {"observe": self.observe, "horizon": self.horizon, "sample": self.sample, "context": self.context,
                "windows": int(len(self.start)), "latent_mse": self.latent_mse.tolist(),
                "latent_nmse": self.latent_nmse.tolist(), "reward_mae": self.reward_mae.tolist()}


def window_starts(steps: int, observe: int, horizon: int, stride: int | None = None) -> list[int]:
    """Window starts ``0, stride, ...`` that fit in an episode of ``steps`` frames (one window when
    ``stride`` is None). ValueError when ``observe``/``horizon`` are out of range."""
    if observe < 1:
        raise ValueError(f"observe (k) must be >= 1, got {observe}")
    if horizon < 1:
        raise ValueError(f"horizon (H) must be >= 1, got {horizon}")
    if observe + horizon > steps:
        raise ValueError(f"observe + horizon = {observe + horizon} exceeds the {steps} frames of an episode")
    last = steps - observe - horizon
    if stride is None:
        return [0]
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    return list(range(0, last + 1, stride))


def open_loop(agent: Agent, latents: Latents, actions: np.ndarray, rewards: np.ndarray, observe: int = 5,
              horizon: int = 15, starts: Sequence[int] | None = None, sample: bool = False, seed: int = 0,
              context: str = "window") -> OpenLoop:
    """Open-loop prediction error of ``agent``'s dynamics on filtered episodes (module docstring).

    ``latents`` (N, T, ...) from :func:`~tpc_core.analysis.filter_frames`; ``actions (N, T, A)``;
    ``rewards (N, T)``; ``starts``: first observed step of each window in every episode (default ``[0]``).
    """
    n, steps = latents.code.shape[:2]
    if actions.shape[:2] != (n, steps) or rewards.shape[:2] != (n, steps):
        raise ValueError(f"actions {actions.shape[:2]} / rewards {rewards.shape[:2]} do not match latents {(n, steps)}")
    window_starts(steps, observe, horizon)  # range checks
    if context not in ("window", "episode"):
        raise ValueError(f"context must be window or episode, got {context!r}")
    starts = [0] if starts is None else [int(s) for s in starts]
    if not starts or min(starts) < 0 or max(starts) + observe + horizon > steps:
        raise ValueError(f"window starts {starts} must lie in [0, {steps - observe - horizon}] "
                         f"(observe {observe} + horizon {horizon} of {steps} frames)")
    ep = np.repeat(np.arange(n), len(starts))
    st = np.tile(np.asarray(starts), n)
    obs_in = posterior_inputs(agent, latents)
    ctx_idx = st[:, None] + np.arange(observe)  # (W, k)
    img_idx = st[:, None] + observe + np.arange(horizon)  # (W, H)
    rssm, device = agent.wm.rssm, agent.device

    def tens(x: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(x, dtype=torch.float32, device=device)

    ctx_in, ctx_act = tens(obs_in[ep[:, None], ctx_idx]), tens(actions[ep[:, None], ctx_idx])
    img_act = tens(actions[ep[:, None], img_idx])
    gen = torch.Generator(device=device).manual_seed(seed)
    observed, imagined = [], []
    with torch.no_grad():
        if context == "window":
            state = rssm.initial(len(ep), device)
            for t in range(observe):
                state = rssm.obs_step(state, ctx_act[:, t], ctx_in[:, t], sample=False, smooth=False)
                observed.append(state)
            ctx_feat = Latent.stack(observed, 1).feat().cpu().numpy()
        else:
            last = st + observe - 1
            state = Latent(*(tens(getattr(latents, k)[ep, last]) for k in ("deter", "code", "feed", "prior_mean",
                                                                           "prior_std")))
            ctx_feat = latents.feat()[ep[:, None], ctx_idx]
        for j in range(horizon):
            deter, mean, std = rssm.img_step(state, img_act[:, j])
            code = mean + std * torch.randn(std.shape, generator=gen, device=device) if sample else mean
            state = Latent(deter, code, code, mean, std)
            imagined.append(state)
        img = Latent.stack(imagined, 1)  # (W, H, ...)
        img_feat = img.feat()
        img_reward = agent.wm.reward_mean(img_feat)
    imagined_code = img.code.cpu().numpy()
    encoded = latents.code[ep[:, None], img_idx]
    real_reward = rewards[ep[:, None], img_idx].astype(np.float32)
    sq = (imagined_code - encoded) ** 2  # (W, H, C)
    mse = sq.mean((0, 2))
    var = float(latents.code.reshape(-1, latents.code.shape[-1]).var(0).mean())
    imagined_reward = img_reward.cpu().numpy()
    return OpenLoop(observe, horizon, sample, context, ep, st, imagined_code, encoded, img_feat.cpu().numpy(),
                    ctx_feat, imagined_reward, real_reward, mse,
                    mse / var if var > 0 else np.full_like(mse, np.nan),
                    np.abs(imagined_reward - real_reward).mean(0))
