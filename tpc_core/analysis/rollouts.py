"""Rollouts for analysis: frames, masks, actions, rewards and physics states of whole episodes, and the
posterior latents of any frame sequence filtered through an agent's world model.

Arrays are batch-major ``(N episodes, T steps, ...)``; ``actions[:, t]`` led to ``frames[:, t]`` (zeros at
t = 0), ``rewards[:, t]`` was received on arriving at ``frames[:, t]`` (0 at t = 0), as in the replay.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch

from ..agent import Agent
from ..config import EnvConfig
from ..nets import preprocess
from ..rollout import env_from_config, run_episodes
from ..rssm import Latent
from .latents import background_sensitivity

POLICIES = ("agent", "random")


@dataclass(frozen=True, eq=False)
class Latents:
    """Posterior RSSM states of episodes (numpy, ``(N, T, ...)``), filtered without smoothing noise.

    ``code`` is s_t: the encoder's code E(o_t) for TPC, the posterior mean for Dreamer/CVRL; ``feed`` is what
    the GRU and the heads saw (equal to ``code`` here); ``embed`` is the conv encoder's output.
    """

    deter: np.ndarray  # (N, T, D) h_t
    code: np.ndarray  # (N, T, C) s_t
    feed: np.ndarray  # (N, T, C)
    prior_mean: np.ndarray  # (N, T, C) mean of p(s_t | h_t)
    prior_std: np.ndarray  # (N, T, C)
    embed: np.ndarray | None = None  # (N, T, E) conv embedding of the frame

    def feat(self) -> np.ndarray:
        """``[feed, h]``: the features the reward, actor and value heads (and Dreamer's decoder) read."""
        return np.concatenate([self.feed, self.deter], -1)

    def features(self, kind: str = "code") -> np.ndarray:
        """``code`` (s_t), ``deter`` (h_t) or ``feat`` ([s_t, h_t])."""
        if kind == "feat":
            return self.feat()
        if kind in ("code", "deter"):
            return getattr(self, kind)
        raise ValueError(f"latent kind must be code, deter or feat, got {kind!r}")

    def arrays(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if getattr(self, f.name) is not None}

    def episodes(self, index: slice | list[int] | np.ndarray) -> Latents:
        """A subset of episodes."""
        return Latents(**{k: v[index] for k, v in self.arrays().items()})


@dataclass(frozen=True, eq=False)
class Rollout:
    """Whole episodes of one environment setting (see the module docstring for the alignment)."""

    frames: np.ndarray  # (N, T, H, W, 3) uint8 observations
    masks: np.ndarray  # (N, T, H, W) bool, True = agent (foreground)
    actions: np.ndarray  # (N, T, A) float32 in [-1, 1]
    rewards: np.ndarray  # (N, T) float32
    physics: np.ndarray  # (N, T, S) float64 env.physics_state() at each frame
    returns: np.ndarray  # (N,) undiscounted episode returns
    task: str
    background: str
    split: str
    policy: str
    seed: int
    latents: Latents | None = None  # the agent's posterior latents of ``frames`` when an agent was given

    @property
    def shape(self) -> tuple[int, int]:
        """(episodes, steps)."""
        return self.frames.shape[0], self.frames.shape[1]

    def episodes(self, index: slice | list[int] | np.ndarray) -> Rollout:
        arrays = {k: getattr(self, k)[index] for k in ("frames", "masks", "actions", "rewards", "physics", "returns")}
        latents = self.latents.episodes(index) if self.latents is not None else None
        return dataclasses.replace(self, **arrays, latents=latents)


def collect_rollouts(agent: Agent | None, env_cfg: EnvConfig, episodes: int, *, background: str | None = None,
                     split: str = "train", policy: str = "agent", seed: int = 0, progress: bool = False) -> Rollout:
    """Run ``episodes`` whole episodes with the agent's noise-free mode policy (``policy="agent"``) or uniform
    random actions (``policy="random"``, seeded by ``seed``), recording physics states for re-rendering.

    With an agent (either policy) the frames are also filtered through its world model (``Rollout.latents``).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if policy not in POLICIES:
        raise ValueError(f"policy must be one of {POLICIES}, got {policy!r}")
    if agent is None and policy == "agent":
        raise ValueError("policy='agent' needs an agent (pass policy='random' to act at random)")
    if agent is not None:
        require_pixels(agent)
    rng = np.random.default_rng(seed)
    env = env_from_config(env_cfg, background, split, seed)
    data: dict[str, list] = {k: [] for k in ("frames", "masks", "actions", "rewards", "physics")}
    actor = agent if policy == "agent" else None
    keys = {"frames": "obs", "masks": "mask", "actions": "action", "rewards": "reward", "physics": "physics"}
    desc = f"rollouts ({env.background}, {split})" if progress else None
    for episode, _ in run_episodes(env, actor, episodes, rng=rng, physics=True, progress=desc):
        for key, name in keys.items():
            data[key].append(episode[name])
    arrays = {k: np.stack(v) for k, v in data.items()}
    latents = filter_frames(agent, arrays["frames"], arrays["actions"]) if agent is not None else None
    return Rollout(**arrays, returns=arrays["rewards"].sum(1).astype(np.float64), task=env_cfg.task,
                   background=env.setting, split=split, policy=policy, seed=seed, latents=latents)


def rerender(env_cfg: EnvConfig, physics: np.ndarray, background: str, split: str = "train", seed: int = 0
             ) -> tuple[np.ndarray, np.ndarray]:
    """The same physical states seen under another background: ``physics (N, T, S)`` -> frames
    ``(N, T, H, W, 3)`` and masks ``(N, T, H, W)`` via ``env.render_state(state, background, t)``."""
    if physics.ndim != 3:
        raise ValueError(f"physics must be (episodes, steps, state), got shape {physics.shape}")
    env = env_from_config(env_cfg, background, split, seed)
    try:
        out = [[env.render_state(s, background, t) for t, s in enumerate(ep)] for ep in physics]
    finally:
        env.close()
    frames = np.stack([np.stack([f.obs for f in ep]) for ep in out])
    masks = np.stack([np.stack([f.mask for f in ep]) for ep in out])
    return frames, masks


def shift_under_redraw(agent: Agent, env_cfg: EnvConfig, physics: np.ndarray, actions: np.ndarray,
                       background: str, split: str, seed: int, reference: np.ndarray | None = None) -> float:
    """How far ``agent``'s features ``[s_t, h_t]`` move when the same states ``physics (N, T, S)`` (reached by
    ``actions``) are rendered under another draw of ``background`` (seed ``seed + 1``), relative to how far
    apart different states lie (:func:`~tpc_core.analysis.latents.background_sensitivity`'s ratio; 0 = ignores
    the background). The reference is ``reference`` (features already filtered, e.g. of the rollout itself),
    else a render under ``seed``."""

    def feat(s: int) -> np.ndarray:
        return filter_frames(agent, rerender(env_cfg, physics, background, split, s)[0], actions).feat()

    ref = feat(seed) if reference is None else reference
    return float(background_sensitivity(ref, feat(seed + 1), seed=seed).ratio)


def require_pixels(agent: Agent) -> None:
    """ValueError for an agent that sees the task's state vector (``env.obs = state``, a diagnosis): what the
    analyses filter, re-render and reconstruct are frames."""
    if agent.cfg.env.obs == "state":
        raise ValueError("this agent sees the task's state vector (env.obs = state, a diagnosis of the behaviour "
                         "learner), not frames: the latent analyses, probes and re-rendering need a pixel agent")


def obs_inputs(agent: Agent, frames: np.ndarray, chunk: int = 1024) -> tuple[np.ndarray, np.ndarray]:
    """Conv embeddings ``(..., E)`` and posterior inputs ``(..., X)`` (the code E(o_t) for a deterministic
    posterior, the embedding for a stochastic one) of uint8 frames ``(..., H, W, 3)`` (a pixel agent: its caller,
    :func:`filter_frames`, checks)."""
    flat = frames.reshape(-1, *frames.shape[-3:])
    embeds, inputs = [], []
    with torch.no_grad():
        for i in range(0, len(flat), chunk):
            block = flat[i:i + chunk]  # cached frames are memory-mapped read-only: torch gets its own copy
            x = torch.as_tensor(block if block.flags.writeable else block.copy(), device=agent.device)
            embed = agent.wm.embed(preprocess(x))
            embeds.append(embed.cpu().numpy())
            inputs.append(agent.wm.obs_input(embed).cpu().numpy())
    lead = frames.shape[:-3]
    return (np.concatenate(embeds).reshape(*lead, -1).astype(np.float32),
            np.concatenate(inputs).reshape(*lead, -1).astype(np.float32))


def filter_inputs(agent: Agent, inputs: np.ndarray, actions: np.ndarray, embed: np.ndarray | None = None
                  ) -> Latents:
    """Filter posterior inputs ``(N, T, X)`` (see :func:`obs_inputs`) with ``actions (N, T, A)`` from the
    initial state: posterior means, no smoothing noise (as :meth:`Agent.act` does)."""
    if inputs.shape[:2] != actions.shape[:2]:
        raise ValueError(f"inputs {inputs.shape[:2]} and actions {actions.shape[:2]} differ in (episodes, steps)")
    rssm, device = agent.wm.rssm, agent.device
    # copies: the arrays may be memory-mapped read-only cache entries
    obs_in = torch.tensor(np.asarray(inputs), dtype=torch.float32, device=device).transpose(0, 1)
    act = torch.tensor(np.asarray(actions), dtype=torch.float32, device=device).transpose(0, 1)
    out = []
    with torch.no_grad():
        state = rssm.initial(obs_in.shape[1], device)
        for t in range(obs_in.shape[0]):
            state = rssm.obs_step(state, act[t], obs_in[t], sample=False, smooth=False)
            out.append(state)
    seq = Latent.stack(out, 1)  # (N, T, ...)
    return Latents(seq.deter.cpu().numpy(), seq.code.cpu().numpy(), seq.feed.cpu().numpy(),
                   seq.prior_mean.cpu().numpy(), seq.prior_std.cpu().numpy(), embed)


def filter_frames(agent: Agent, frames: np.ndarray, actions: np.ndarray) -> Latents:
    """Posterior latents of arbitrary frames ``(N, T, H, W, 3)`` (e.g. re-rendered ones) given the actions
    ``(N, T, A)`` that led to them. A single episode ``(T, H, W, 3)`` with ``(T, A)`` is accepted too."""
    require_pixels(agent)
    if frames.ndim == 4:
        frames, actions = frames[None], actions[None]
    if frames.ndim != 5 or frames.dtype != np.uint8:
        raise ValueError(f"frames must be uint8 (N, T, H, W, 3), got {frames.dtype} {frames.shape}")
    if not hasattr(agent, "wm"):  # the model-free baselines (tpc_core.sac): the encoder's features, no RSSM
        return model_free_latents(agent, frames)
    embed, inputs = obs_inputs(agent, frames)
    return filter_inputs(agent, inputs, actions, embed)


def model_free_latents(agent: torch.nn.Module, frames: np.ndarray) -> Latents:
    """:class:`Latents` of a model-free agent (CURL, DBC): its encoder's features of the stacked frames are the
    code and the features; there is no recurrent state (``deter`` has no dimensions) and no prior (the prior
    fields repeat the code, with zero std), so nothing can be imagined from them."""
    feat = agent.features(torch.as_tensor(np.ascontiguousarray(frames))).cpu().numpy().astype(np.float32)
    empty = np.zeros((*feat.shape[:2], 0), np.float32)
    return Latents(empty, feat, feat, feat, np.zeros_like(feat), feat)


def posterior_inputs(agent: Agent, latents: Latents) -> np.ndarray:
    """What the posterior consumed at each step: the code (deterministic) or the stored embedding."""
    if agent.wm.rssm.posterior == "deterministic":
        return latents.code
    if latents.embed is None:
        raise ValueError("a stochastic-posterior agent needs Latents.embed (use filter_frames)")
    return latents.embed
