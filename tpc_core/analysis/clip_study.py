"""Which backgrounds break a policy, and what its latent does there: one row per clip.

For a checkpoint and a set of clips (a split of a bundled set, or a user ``video_dir``), each clip is fixed as
the background of

- ``return``: one noise-free episode of the checkpoint's own policy (the same physics seed for every clip);
- ``shift``: :func:`~tpc_core.analysis.latents.background_sensitivity` of the latents of one reference
  trajectory (the policy under the standard background) re-rendered with the clip, against the same states
  without it: 0 = the latent ignores the clip, 1 = it moves as far as a jump to a random other state;
- ``state_r2``: R^2 (mean over the task's position dimensions, e.g. the cart's position and the pole's angle)
  of a linear state probe fitted on the latents of one trajectory seen under the clips the checkpoint trained
  on, and scored on another trajectory under this clip: whether the latent still holds where the agent is, in
  the coordinates the policy's heads learned to read.

So a collapse can be told apart: a latent that stays put (low shift, high R^2) with a policy that fails points
at the policy; a latent thrown off the states it was trained on (shift above 1, R^2 far below 0) points at
the encoder.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..agent import Agent
from ..config import EnvConfig
from ..envs.video import Clip, load_clips
from ..rollout import env_from_config, run_episode
from .latents import background_sensitivity
from .rollouts import collect_rollouts, filter_frames
from .state_probe import fit_state_probe, r2_scores, state_targets


@dataclass(frozen=True)
class ClipRow:
    """One clip's measurements (see the module docstring)."""

    clip: str
    frames: int
    ret: float
    shift: float
    state_r2: float


def _fixed(env, clip: Clip):
    """``env``'s video source showing only ``clip``."""
    from ..envs.backgrounds import VideoBackground

    source = env.source if isinstance(env.source, VideoBackground) else None
    if source is None:
        raise ValueError("clip_study needs an env with the video background")
    source.clips = [clip]
    return env


def _render(env_cfg: EnvConfig, physics: np.ndarray, clip: Clip, seed: int) -> np.ndarray:
    """The states ``(T, S)`` rendered with ``clip`` as the background (start frame drawn from ``seed``)."""
    env = _fixed(env_from_config(env_cfg, "video", "train", seed), clip)
    try:
        env.source.reset(np.random.default_rng(seed))
        source = env.source.snapshot()
        return np.stack([env.render_state(s, source, t).obs for t, s in enumerate(physics)])
    finally:
        env.close()


def clip_study(agent: Agent, env_cfg: EnvConfig, clips: list[Clip], train_clips: list[Clip], seed: int = 0,
               probe_clips: int = 8, progress: bool = True) -> list[ClipRow]:
    """One :class:`ClipRow` per clip of ``clips``; the state probe is fitted under ``probe_clips`` of
    ``train_clips`` (the checkpoint's training clips, evenly spaced)."""
    env_cfg = dataclasses.replace(env_cfg, background="video", video_dir=None)
    reference = collect_rollouts(agent, env_cfg, 2, background="none", seed=seed)
    physics = reference.physics  # (2, T+1, S): episode 0 fits the state probe, episode 1 is scored
    state = state_targets(env_cfg, physics)
    positions = [i for i, name in enumerate(state.names) if name.startswith("position")] or list(
        range(len(state.names)))
    targets = state.values[..., positions]
    actions = reference.actions
    picked = train_clips[:: max(1, len(train_clips) // probe_clips)][:probe_clips]
    fit_frames = np.stack([_render(env_cfg, physics[0], c, seed + k) for k, c in enumerate(picked)])
    fit_latents = filter_frames(agent, fit_frames, np.repeat(actions[:1], len(fit_frames), 0)).feat()
    probe = fit_state_probe(fit_latents, np.repeat(targets[:1], len(fit_frames), 0))
    plain = reference.latents.episodes([1]).feat()[0]
    bar = clips
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(clips, desc="clips", unit="clip")
    rows = []
    for clip in bar:
        frames = _render(env_cfg, physics[1], clip, seed)
        feat = filter_frames(agent, frames, actions[1]).feat()[0]
        shift = background_sensitivity(plain, feat).ratio
        r2 = float(np.nanmean(r2_scores(probe.predict(feat), targets[1])))
        env = _fixed(env_from_config(env_cfg, "video", "test", seed), clip)
        try:
            _, ret = run_episode(env, agent, explore=False)
        finally:
            env.close()
        rows.append(ClipRow(clip.name, len(clip.frames), float(ret), float(shift), r2))
    return rows


def study_clips(env_cfg: EnvConfig, split: str, clips: str = "natural", video_dir: str | None = None
                ) -> list[Clip]:
    """The clips of a split to study: a bundled set's or a user folder's."""
    return load_clips(split, env_cfg.image_size, video_dir, clips=clips)
