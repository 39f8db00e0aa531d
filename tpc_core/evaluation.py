"""Evaluation: mean and std of the return of the noise-free mode policy over N episodes, on the train and
the held-out test clip sets (paper sec. 5.2 evaluates on natural videos the agent was not trained on)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .agent import Agent
from .config import CLIP_BACKGROUNDS, EnvConfig
from .rollout import env_from_config, run_episodes

SPLITS = ("train", "test")


@dataclass(frozen=True, eq=False)
class EvalResult:
    """Returns of ``len(returns)`` episodes of one (background, split); ``std`` is the population std."""

    background: str
    split: str
    returns: np.ndarray  # (N,)
    mean: float
    std: float

    @staticmethod
    def of(background: str, split: str, returns: np.ndarray | list[float]) -> EvalResult:
        r = np.asarray(returns, np.float64)
        return EvalResult(background, split, r, float(r.mean()), float(r.std()))

    def summary(self) -> dict[str, object]:
        return {"background": self.background, "split": self.split, "episodes": int(len(self.returns)),
                "mean": self.mean, "std": self.std, "returns": self.returns.tolist()}


def evaluate_returns(agent: Agent, env_cfg: EnvConfig, episodes: int, background: str | None = None,
                     split: str = "test", seed: int = 0, progress: bool = False) -> EvalResult:
    """Undiscounted returns of ``episodes`` whole episodes (seeded env sequence) of the mode policy."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if split not in SPLITS:
        raise ValueError(f"split must be train or test, got {split!r}")
    env = env_from_config(env_cfg, background, split, seed)
    desc = f"evaluating ({env.background}, {split})" if progress else None
    returns = [ret for _, ret in run_episodes(env, agent, episodes, progress=desc)]
    return EvalResult.of(env.background, split, returns)


def evaluate_splits(agent: Agent, env_cfg: EnvConfig, episodes: int, background: str | None = None,
                    seed: int = 0, progress: bool = False) -> dict[str, EvalResult]:
    """Train and test split results. Backgrounds without clip sets (none, motion) look the same on both
    splits, so they are evaluated once and reported for both."""
    bg = env_cfg.background if background is None else background
    train = evaluate_returns(agent, env_cfg, episodes, bg, "train", seed, progress)
    if bg not in CLIP_BACKGROUNDS:
        return {"train": train, "test": EvalResult.of(bg, "test", train.returns)}
    return {"train": train, "test": evaluate_returns(agent, env_cfg, episodes, bg, "test", seed, progress)}
