"""What the reward weight lambda4 does to a world model (paper appendix A.2 raises it under natural video):
three measures of one checkpoint, read under its own background on held-out episodes.

- ``shift``: :func:`~tpc_core.analysis.latents.background_sensitivity` of the features ``[s_t, h_t]`` the heads
  read, between the policy's episodes under the checkpoint's background and the same states re-rendered under
  another draw of it (other clips of the same split, another noise; for a standard-background run: under the
  video): 0 = the latent ignores which video plays, 1 = switching it moves the latent as far as a jump to a
  random other state;
- ``reward_r2``: R^2 of the reward head's mean on those features against the rewards received, over every step
  of the episodes (none of which the head trained on): whether the latent holds what the reward needs;
- ``state_r2``: R^2 (mean over the task's state dimensions) of a linear state probe
  (:mod:`~tpc_core.analysis.state_probe`) fitted on the first episodes and scored on the last :data:`HELD`.

The episodes are the noise-free policy's, on the held-out test clips where the background has clips, seeded
far from the training seeds, so every checkpoint of a setting is measured on the same clips and starts.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch

from ..agent import Agent
from ..config import CLIP_BACKGROUNDS, EnvConfig
from .rollouts import collect_rollouts, shift_under_redraw
from .state_probe import r2_scores, state_probe_r2, state_targets

#: Episodes measured per checkpoint, and how many of them (the last) score the state probe fitted on the others.
EPISODES, HELD = 6, 2
#: Seed of the measured episodes (the evaluation's, far from the training seeds).
SEED = 10_000


@dataclass(frozen=True)
class WeightEffects:
    """The three measures of one checkpoint (see the module docstring) and what they were measured on."""

    shift: float
    reward_r2: float
    state_r2: float
    background: str  # the checkpoint's own, where the episodes ran
    compared_with: str  # the background of the re-rendered states behind ``shift`` (another draw of it)
    split: str
    episodes: int
    steps: int  # per episode

    def to_dict(self) -> dict:
        return asdict(self)


def weight_effects(agent: Agent, env_cfg: EnvConfig, episodes: int = EPISODES, seed: int = SEED,
                   progress: bool = False) -> WeightEffects:
    """Measure ``agent`` (a world-model agent) under ``env_cfg`` (its training environment)."""
    if not hasattr(agent, "wm"):
        raise ValueError("weight_effects needs a world model with a reward head (a model-free agent has none)")
    if episodes <= HELD:
        raise ValueError(f"episodes must be > {HELD} (the last {HELD} score the state probe), got {episodes}")
    background = env_cfg.background
    split = "test" if background in CLIP_BACKGROUNDS else "train"
    rollout = collect_rollouts(agent, env_cfg, episodes, split=split, seed=seed, progress=progress)
    other = "video" if background == "none" else rollout.background  # the setting, e.g. dial@0.5
    feat = rollout.latents.feat()  # against other clips, starts and noise (seed + 1)
    shift = shift_under_redraw(agent, env_cfg, rollout.physics, rollout.actions, other, split, seed, reference=feat)
    with torch.no_grad():
        x = torch.as_tensor(feat.reshape(-1, feat.shape[-1]), dtype=torch.float32, device=agent.device)
        predicted = agent.wm.reward_mean(x).float().cpu().numpy().reshape(-1, 1)
    reward_r2 = float(r2_scores(predicted.astype(np.float64), rollout.rewards.reshape(-1, 1).astype(np.float64))[0])
    targets = state_targets(env_cfg, rollout.physics).values
    state_r2 = float(np.nanmean(state_probe_r2(feat, targets, np.arange(episodes - HELD),
                                               np.arange(episodes - HELD, episodes))))
    return WeightEffects(float(shift), reward_r2, state_r2, rollout.background, other, split, episodes,
                         int(rollout.shape[1]))
