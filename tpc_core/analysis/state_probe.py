"""State probes: how much of the true physical state a latent holds.

A probe regresses the task's own state observation (dm_control's ``get_observation``: for cartpole the cart
position, cos and sin of the pole angle, and both velocities; see :meth:`PixelEnv.proprio`) from detached
latent features, is fitted on some episodes and scored on held-out ones by R^2 per state dimension
(1 = the dimension is a function of the latent, 0 = no better than its mean). Swinging up and balancing a
pole needs its angle and angular velocity, so a low R^2 there bounds what the actor can learn on top of the
latent, whatever the behaviour learning does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..config import EnvConfig
from ..rollout import env_from_config

PROBE_KINDS = ("linear", "mlp")


@dataclass(frozen=True)
class StateTargets:
    """Per-step state observations ``values (N, T, D)`` and a name per dimension (e.g. ``position[1]``)."""

    values: np.ndarray
    names: tuple[str, ...]


def state_targets(env_cfg: EnvConfig, physics: np.ndarray) -> StateTargets:
    """The task's state observation of every stored physics state ``(N, T, S)`` (see :class:`Rollout`)."""
    if physics.ndim != 3:
        raise ValueError(f"physics must be (episodes, steps, state), got shape {physics.shape}")
    env = env_from_config(env_cfg, "none", "train", 0)
    try:
        first = env.proprio(physics[0, 0])
        names = tuple(f"{k}[{i}]" for k, v in first.items() for i in range(v.size))
        values = np.stack([np.stack([np.concatenate(list(env.proprio(s).values())) for s in ep]) for ep in physics])
    finally:
        env.close()
    return StateTargets(values.astype(np.float64), names)


class StateProbe:
    """A regression from latent features ``(..., F)`` to state observations ``(..., D)``, fitted on
    centred features (one scale for all) and standardised targets: ``linear`` = closed-form ridge (the bias
    unshrunk), ``mlp`` = 2 x 256 ELU fitted by full-batch Adam. Build it with :func:`fit_state_probe`."""

    def __init__(self, kind: str, x_mean: np.ndarray, x_std: np.ndarray, y_mean: np.ndarray, y_std: np.ndarray,
                 weights: np.ndarray | None = None, net: torch.nn.Module | None = None) -> None:
        self.kind, self.x_mean, self.x_std, self.y_mean, self.y_std = kind, x_mean, x_std, y_mean, y_std
        self.weights, self.net = weights, net

    def predict(self, features: np.ndarray) -> np.ndarray:
        lead = features.shape[:-1]
        x = (features.reshape(-1, features.shape[-1]).astype(np.float64) - self.x_mean) / self.x_std
        if self.kind == "linear":
            y = np.concatenate([x, np.ones((len(x), 1))], 1) @ self.weights
        else:
            with torch.no_grad():
                y = self.net(torch.as_tensor(x, dtype=torch.float32)).numpy().astype(np.float64)
        return (y * self.y_std + self.y_mean).reshape(*lead, -1)


def _moments(x: np.ndarray, per_dim: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Mean and scale per column; ``per_dim=False`` gives every column one scale (the root mean variance)."""
    std = x.std(0) if per_dim else np.full(x.shape[1], np.sqrt(x.var(0).mean()))
    return x.mean(0), np.where(std > 1e-8, std, 1.0)


def fit_state_probe(features: np.ndarray, targets: np.ndarray, kind: str = "linear", alpha: float = 1.0,
                    epochs: int = 500, seed: int = 0) -> StateProbe:
    """Fit a probe from ``features (..., F)`` to ``targets (..., D)`` (same leading shape)."""
    if kind not in PROBE_KINDS:
        raise ValueError(f"probe kind must be one of {PROBE_KINDS}, got {kind!r}")
    if features.shape[:-1] != targets.shape[:-1]:
        raise ValueError(f"features {features.shape} and targets {targets.shape} differ in their leading shape")
    x = features.reshape(-1, features.shape[-1]).astype(np.float64)
    y = targets.reshape(-1, targets.shape[-1]).astype(np.float64)
    # features keep their geometry (one scale for all): a per-dim scale would blow up near-constant code
    # dimensions (a TPC code of cartpole has ~3 live dimensions of 30), so that states off that thin manifold,
    # e.g. imagined ones, would read as far out of distribution although the heads barely notice them
    (x_mean, x_std), (y_mean, y_std) = _moments(x, per_dim=False), _moments(y)
    xs, ys = (x - x_mean) / x_std, (y - y_mean) / y_std
    if kind == "linear":
        xb = np.concatenate([xs, np.ones((len(xs), 1))], 1)
        reg = alpha * np.eye(xb.shape[1])
        reg[-1, -1] = 0.0  # the bias is not shrunk
        return StateProbe(kind, x_mean, x_std, y_mean, y_std, weights=np.linalg.solve(xb.T @ xb + reg, xb.T @ ys))
    gen = torch.Generator().manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], 256), torch.nn.ELU(), torch.nn.Linear(256, 256),
                              torch.nn.ELU(), torch.nn.Linear(256, y.shape[1]))
    with torch.no_grad():
        for param in net.parameters():  # seeded init, independent of the global RNG
            scale = 1.0 / np.sqrt(param.shape[-1]) if param.ndim > 1 else 0.0
            param.copy_(torch.randn(param.shape, generator=gen) * scale)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3, weight_decay=1e-4)
    xt, yt = torch.as_tensor(xs, dtype=torch.float32), torch.as_tensor(ys, dtype=torch.float32)
    for _ in range(epochs):
        opt.zero_grad()
        torch.nn.functional.mse_loss(net(xt), yt).backward()
        opt.step()
    return StateProbe(kind, x_mean, x_std, y_mean, y_std, net=net.eval())


def r2_scores(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    """R^2 per column: ``1 - sum((y - yhat)^2) / sum((y - mean y)^2)`` (nan for a constant column)."""
    resid = ((target - pred) ** 2).sum(0)
    total = ((target - target.mean(0)) ** 2).sum(0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(total > 1e-12, 1.0 - resid / total, np.nan)


def state_probe_r2(features: np.ndarray, targets: np.ndarray, fit_episodes: np.ndarray,
                   held_episodes: np.ndarray, kind: str = "linear", alpha: float = 1.0, epochs: int = 500,
                   seed: int = 0) -> np.ndarray:
    """Held-out R^2 per state dimension of a probe from ``features (N, T, F)`` to ``targets (N, T, D)``,
    fitted on the episodes ``fit_episodes`` and scored on ``held_episodes`` (disjoint index arrays)."""
    if features.shape[:2] != targets.shape[:2]:
        raise ValueError(f"features {features.shape[:2]} and targets {targets.shape[:2]} differ in (episodes, steps)")
    fit_episodes, held_episodes = np.asarray(fit_episodes), np.asarray(held_episodes)
    if not len(fit_episodes) or not len(held_episodes) or np.intersect1d(fit_episodes, held_episodes).size:
        raise ValueError("fit and held-out episodes must be non-empty and disjoint")
    probe = fit_state_probe(features[fit_episodes], targets[fit_episodes], kind, alpha, epochs, seed)
    held = targets[held_episodes]
    return r2_scores(probe.predict(features[held_episodes]).reshape(-1, held.shape[-1]),
                     held.reshape(-1, held.shape[-1]))
