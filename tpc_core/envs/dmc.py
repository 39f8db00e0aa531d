"""Pixel DeepMind Control environments with distractor backgrounds.

``make_env`` reads top to bottom: load the dm_control task with a seeded RandomState, build a
:class:`SceneRenderer` on its model (camera 0, sky + floor as background), build the background source.
Each agent step runs ``action_repeat`` physics steps (rewards summed), renders once and composites.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass

import mujoco
import numpy as np
from dm_control import suite

from tpc_core.config import OBS_KINDS, TASKS
from tpc_core.envs.backgrounds import (
    BACKGROUNDS,
    MASK_MODES,
    BackgroundSource,
    color_key_mask,
    composite,
    make_background,
    parse_setting,
)
from tpc_core.envs.render import SceneRenderer
from tpc_core.envs.video import check_split

# DrQ / Dreamer camera choice: 2 for quadruped, 0 for everything else (dm_control's pixel wrapper).
DEFAULT_CAMERA: dict[str, int] = {"quadruped": 2}
FLOOR_NAMES = ("floor", "ground")
STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS  # time, qpos, qvel, act, plugin state


@dataclass(frozen=True)
class Frame:
    """A rendered observation: ``obs (H, W, 3) uint8`` and ``mask (H, W) bool`` (True = agent)."""

    obs: np.ndarray
    mask: np.ndarray


@dataclass(frozen=True)
class Step:
    """One agent step. ``reward`` is summed over the action repeats (0.0 on reset)."""

    obs: np.ndarray
    mask: np.ndarray
    reward: float
    first: bool
    last: bool


class PixelEnv:
    """A dm_control task seen through a 64x64 camera, with a background source composited in."""

    def __init__(self, task: str, background: str = "none", *, image_size: int = 64,
                 action_repeat: int = 2, seed: int = 0, split: str = "train",
                 video_dir: str | os.PathLike | None = None, mask_mode: str = "segmentation",
                 episode_steps: int = 1000, camera: int | None = None, shadows: bool = False,
                 clips: str = "natural", jump_p: float = 0.5, obs: str = "pixels") -> None:
        if task not in TASKS:
            raise ValueError(f"unknown task {task!r}; valid tasks: {', '.join(TASKS)}")
        setting = background
        background, named_p = parse_setting(background)  # a name, or dial@p
        jump_p = jump_p if named_p is None else named_p
        check_split(split)
        if mask_mode not in MASK_MODES:
            raise ValueError(f"unknown mask_mode {mask_mode!r}; valid modes: {', '.join(MASK_MODES)}")
        if action_repeat < 1 or episode_steps < action_repeat or episode_steps % action_repeat:
            raise ValueError(f"episode_steps ({episode_steps}) must be a positive multiple of "
                             f"action_repeat ({action_repeat})")
        if image_size < 8:
            raise ValueError(f"image_size must be >= 8, got {image_size}")
        if obs not in OBS_KINDS:
            raise ValueError(f"unknown obs {obs!r}; valid kinds: {', '.join(OBS_KINDS)}")
        self.task, self.background, self.split = task, background, split
        self.setting = setting  # the background as named: its name, or dial@p
        self.image_size, self.action_repeat, self.seed = image_size, action_repeat, seed
        self.mask_mode, self.episode_steps, self.video_dir = mask_mode, episode_steps, video_dir
        self.clips, self.jump_p = clips, jump_p
        self.obs_kind = obs
        self.obs_shape = (image_size, image_size, 3) if obs == "pixels" else (state_dim(task),)
        seeds = np.random.SeedSequence(seed).spawn(2)
        domain, name = TASKS[task]
        # dm_control's own time limit is lifted: episodes end after ``episode_steps`` env steps here.
        self._dm = suite.load(domain, name, task_kwargs={
            "random": np.random.RandomState(seeds[0].generate_state(1)[0]),
            "time_limit": float("inf")})
        self._rng = np.random.default_rng(seeds[1])
        self.physics = self._dm.physics
        model = self.physics.model.ptr
        spec = self._dm.action_spec()
        self.action_dim = int(spec.shape[0])
        self.action_low = np.asarray(spec.minimum, np.float32).reshape(self.action_dim)
        self.action_high = np.asarray(spec.maximum, np.float32).reshape(self.action_dim)
        self.camera = DEFAULT_CAMERA.get(domain, 0) if camera is None else camera
        floors = [i for i in range(model.ngeom)
                  if mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, i) in FLOOR_NAMES]
        self._renderer = SceneRenderer(model, image_size, image_size, camera=self.camera,
                                       background_geoms=floors, shadows=shadows)
        self.source: BackgroundSource = make_background(background, image_size, split, video_dir, clips, jump_p)
        self._scratch = mujoco.MjData(model)
        self._proprio_physics = None  # a physics copy for proprio(), made on first use
        self._alt_sources: dict[str, BackgroundSource] = {}
        self._t = -1  # agent steps taken in this episode; -1 = needs reset
        self._env_steps = 0

    def reset(self) -> Step:
        """Start a new episode (physics init and background draws follow the seed's sequence)."""
        self._dm.reset()
        self.source.reset(self._rng)
        self._t, self._env_steps = 0, 0
        frame = self._frame(self.physics.data.ptr, self.source, 0)
        return Step(self._observe(frame), frame.mask, 0.0, True, False)

    def step(self, action: np.ndarray) -> Step:
        """Apply ``action`` (clipped to the bounds) for ``action_repeat`` physics steps."""
        if self._t < 0:
            raise RuntimeError("call reset() before step() (and after an episode's last step)")
        action = np.asarray(action, np.float64).reshape(-1)
        if action.shape != (self.action_dim,):
            raise ValueError(f"action must have shape ({self.action_dim},), got {action.shape}")
        action = np.clip(action, self.action_low, self.action_high)
        reward, last = 0.0, False
        for _ in range(self.action_repeat):
            ts = self._dm.step(action)
            reward += float(ts.reward or 0.0)
            self._env_steps += 1
            if ts.last():  # dm_control termination (none of the listed tasks terminates early)
                last = True
                break
        last = last or self._env_steps >= self.episode_steps
        self._t += 1
        frame = self._frame(self.physics.data.ptr, self.source, self._t)
        step = Step(self._observe(frame), frame.mask, reward, False, last)
        if last:
            self._t = -1
        return step

    def _observe(self, frame: Frame) -> np.ndarray:
        """What the agent sees of the current step: the frame, or (``obs = "state"``) the task's state vector,
        dm_control's observation of the live physics flattened in its order (float32)."""
        if self.obs_kind == "pixels":
            return frame.obs
        return flat_observation(self._dm.task.get_observation(self.physics))

    def physics_state(self) -> np.ndarray:
        """Full physics state (``mj_getState`` with mjSTATE_FULLPHYSICS) of the current step."""
        model, data = self.physics.model.ptr, self.physics.data.ptr
        state = np.empty(mujoco.mj_stateSize(model, STATE_SPEC), np.float64)
        mujoco.mj_getState(model, data, state, STATE_SPEC)
        return state

    def _checked_state(self, state: np.ndarray) -> np.ndarray:
        """``state`` as float64, ValueError unless it is one ``physics_state()`` of this model."""
        state = np.asarray(state, np.float64)
        size = mujoco.mj_stateSize(self.physics.model.ptr, STATE_SPEC)
        if state.shape != (size,):
            raise ValueError(f"state has shape {state.shape}; expected ({size},)")
        return state

    def proprio(self, state: np.ndarray) -> dict[str, np.ndarray]:
        """The task's own state observation (dm_control's proprioceptive ``get_observation``: e.g. cartpole's
        ``position`` = cart x, cos and sin of the pole angle, and ``velocity``) of a stored ``physics_state()``,
        computed on a scratch copy of the physics: the running episode is untouched."""
        model = self.physics.model.ptr
        state = self._checked_state(state)
        if self._proprio_physics is None:
            self._proprio_physics = self.physics.copy(share_model=True)
        scratch = self._proprio_physics
        mujoco.mj_setState(model, scratch.data.ptr, state, STATE_SPEC)
        mujoco.mj_forward(model, scratch.data.ptr)
        return {k: np.asarray(v, np.float64).reshape(-1) for k, v in self._dm.task.get_observation(scratch).items()}

    def render_state(self, state: np.ndarray, background: str | BackgroundSource | None = None,
                     t: int = 0) -> Frame:
        """Re-render a stored ``physics_state()`` without touching the running episode.

        ``background``: None = this env's own source (its current episode's draws) at agent step ``t``;
        a name from BACKGROUNDS = a source of that kind on this env's split, built once per name and
        reset with a Generator from the env's seed (so repeated calls are consistent); or any reset
        BackgroundSource, e.g. ``env.source.snapshot()`` taken during the episode the states come from
        (it survives later resets). Foreground pixels equal the 'none' render.
        """
        model = self.physics.model.ptr
        state = self._checked_state(state)
        mujoco.mj_setState(model, self._scratch, state, STATE_SPEC)
        mujoco.mj_forward(model, self._scratch)
        return self._frame(self._scratch, self._resolve(background), t)

    def _resolve(self, background: str | BackgroundSource | None) -> BackgroundSource:
        if background is None:
            return self.source
        if isinstance(background, BackgroundSource):
            return background
        if background not in self._alt_sources:
            source = make_background(background, self.image_size, self.split, self.video_dir, self.clips,
                                     self.jump_p)
            name = parse_setting(background)[0]  # dial@p: the dial's draws, at its own jump_p
            source.reset(np.random.default_rng([self.seed, 1 + list(BACKGROUNDS).index(name)]))
            self._alt_sources[background] = source
        return self._alt_sources[background]

    def _frame(self, data: mujoco.MjData, source: BackgroundSource, t: int) -> Frame:
        image, mask = self._renderer.render(data)
        if self.mask_mode == "color_key":
            mask = color_key_mask(image)
        return Frame(composite(image, mask, source.frame(t)), mask)

    def close(self) -> None:
        """Free the renderer's GL context."""
        self._renderer.close()

    def __enter__(self) -> PixelEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def flat_observation(observation: dict[str, np.ndarray]) -> np.ndarray:
    """dm_control's observation dict as one float32 vector, its entries in the task's order."""
    return np.concatenate([np.asarray(v, np.float32).reshape(-1) for v in observation.values()])


@functools.cache
def state_dim(task: str) -> int:
    """Length of ``task``'s state vector (``obs = "state"``): dm_control's observation spec, summed."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; valid tasks: {', '.join(TASKS)}")
    domain, name = TASKS[task]
    spec = suite.load(domain, name).observation_spec()
    return int(sum(int(np.prod(v.shape)) for v in spec.values()))


def make_env(task: str, background: str = "none", *, image_size: int = 64, action_repeat: int = 2,
             seed: int = 0, split: str = "train", video_dir: str | os.PathLike | None = None,
             mask_mode: str = "segmentation", episode_steps: int = 1000, camera: int | None = None,
             shadows: bool = False, clips: str = "natural", jump_p: float = 0.5, obs: str = "pixels") -> PixelEnv:
    """Build a :class:`PixelEnv`; see docs/ENVIRONMENTS.md for every argument (``jump_p``: the ``dial``
    background's jump probability per step; ``obs = "state"``: the step's ``obs`` is the task's state vector,
    the frame is still rendered for its mask)."""
    return PixelEnv(task, background, image_size=image_size, action_repeat=action_repeat, seed=seed,
                    split=split, video_dir=video_dir, mask_mode=mask_mode, episode_steps=episode_steps,
                    camera=camera, shadows=shadows, clips=clips, jump_p=jump_p, obs=obs)


def render_with_background(env: PixelEnv, state: np.ndarray,
                           background: str | BackgroundSource | None, t: int = 0) -> Frame:
    """Functional form of :meth:`PixelEnv.render_state`."""
    return env.render_state(state, background, t)
