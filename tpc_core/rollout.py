"""Running a policy (or random actions) through an environment, collecting what training and analysis need."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np
import torch

from .agent import Agent
from .config import EnvConfig


def env_from_config(env_cfg: EnvConfig, background: str | None = None, split: str = "train", seed: int = 0):
    """A :class:`~tpc_core.envs.PixelEnv` with a config's env settings, optionally another background."""
    from .envs import make_env

    return make_env(env_cfg.task, env_cfg.background if background is None else background,
                    image_size=env_cfg.image_size, action_repeat=env_cfg.action_repeat, seed=seed, split=split,
                    video_dir=env_cfg.video_dir, mask_mode=env_cfg.mask_mode, episode_steps=env_cfg.episode_steps,
                    clips=env_cfg.clips, jump_p=env_cfg.jump_p, obs=env_cfg.obs)


def to_env_action(action: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Map an action in [-1, 1] to the environment's bounds."""
    return low + (np.clip(action, -1.0, 1.0) + 1.0) * 0.5 * (high - low)


def run_episode(env, agent: Agent | None, explore: bool, rng: np.random.Generator | None = None,
                physics: bool = False, on_step: Callable[[int, np.ndarray, float], None] | None = None
                ) -> tuple[dict[str, np.ndarray], float]:
    """One whole episode. ``agent=None`` acts uniformly at random (prefill) with ``rng``.

    Returns the replay episode (``obs``, ``action``, ``reward``, ``mask``; see :mod:`tpc_core.replay`, plus
    ``physics``, the full physics state of every step, when asked) and the undiscounted return.
    ``on_step(t, obs, return_so_far)`` is called after the reset and after every step (e.g. to stream
    frames; raising from it stops the episode).
    """
    rng = rng if rng is not None else np.random.default_rng()
    step = env.reset()
    zero = np.zeros(env.action_dim, np.float32)
    obs, masks, actions, rewards = [step.obs], [step.mask], [zero], [0.0]
    states = [env.physics_state()] if physics else None
    if on_step is not None:
        on_step(0, step.obs, 0.0)
    state = None
    while not step.last:
        if agent is None:
            action = rng.uniform(-1.0, 1.0, env.action_dim).astype(np.float32)
        else:
            obs_t = torch.as_tensor(step.obs[None])
            action_t, state, _ = agent.act(obs_t, state, explore=explore)
            action = action_t[0].cpu().numpy().astype(np.float32)
        step = env.step(to_env_action(action, env.action_low, env.action_high))
        obs.append(step.obs)
        masks.append(step.mask)
        actions.append(action)
        rewards.append(step.reward)
        if states is not None:
            states.append(env.physics_state())
        if on_step is not None:
            on_step(len(obs) - 1, step.obs, float(np.sum(rewards)))
    episode = {"obs": np.stack(obs), "action": np.stack(actions), "reward": np.asarray(rewards, np.float32),
               "mask": np.stack(masks)}
    if states is not None:
        episode["physics"] = np.stack(states)
    return episode, float(np.sum(rewards))


def run_episodes(env, agent: Agent | None, episodes: int, explore: bool = False,
                 rng: np.random.Generator | None = None, physics: bool = False, progress: str | None = None
                 ) -> Iterator[tuple[dict[str, np.ndarray], float]]:
    """:func:`run_episode` ``episodes`` times (a tqdm bar titled ``progress`` when given); closes ``env``."""
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes, desc=progress, unit="episode")
    try:
        for _ in range(episodes):
            yield run_episode(env, agent, explore, rng, physics)
            if bar is not None:
                bar.update(1)
    finally:
        env.close()
        if bar is not None:
            bar.close()
