"""Background sources and compositing.

A source is reset once per episode with the environment's numpy Generator and then answers
``frame(t)`` for agent step ``t`` (0 = the reset observation). ``frame(t)`` is a pure function of the
episode's draws and ``t``, so a stored state can be re-rendered later with the very same background.
The observation is ``composite(foreground, mask, frame(t)) = where(mask, foreground, frame(t))``.

- ``none``: the standard render (``frame`` returns None).
- ``video``: a natural clip (see :mod:`tpc_core.envs.video`), new random clip and start frame each
  episode, one clip frame per agent step, played forward then backward (ping-pong) so it never jumps.
- ``random``: an independent draw per agent step (paper sec. 5.4): a random frame of a random clip of
  the same split, randomly mirrored. Temporally unpredictable, with natural-image statistics.
- ``motion``: a colour checkerboard translating by a fixed integer velocity with wrap-around
  (paper appendix, "simplistic motion"): ``frame(t + 1) == np.roll(frame(t), velocity, axis=(0, 1))``.
"""

from __future__ import annotations

import copy
import os

import numpy as np

from tpc_core.envs.video import Clip, check_split, load_clips

MASK_MODES = ("segmentation", "color_key")


def composite(foreground: np.ndarray, mask: np.ndarray, background: np.ndarray | None) -> np.ndarray:
    """``where(mask, foreground, background)``; the foreground itself when ``background`` is None."""
    if background is None:
        return foreground
    return np.where(mask[..., None], foreground, background)


def color_key_mask(image: np.ndarray) -> np.ndarray:
    """Foreground mask of the published code: background where blue dominates, ``(B > G) & (B > R)``."""
    r, g, b = (image[..., i].astype(np.int16) for i in range(3))
    return ~((b > g) & (b > r))


class BackgroundSource:
    """Base class: ``reset(rng)`` once per episode, then ``frame(t)`` per agent step."""

    name = "base"

    def __init__(self, image_size: int = 64, split: str = "train",
                 video_dir: str | os.PathLike | None = None, clips: str = "natural") -> None:
        check_split(split)
        self.image_size, self.split, self.video_dir, self.clip_set = image_size, split, video_dir, clips

    def reset(self, rng: np.random.Generator) -> None:
        """Draw this episode's randomness from ``rng``."""

    def frame(self, t: int) -> np.ndarray | None:
        """Background ``(S, S, 3) uint8`` for agent step ``t``; None means keep the standard render."""
        raise NotImplementedError

    def snapshot(self) -> BackgroundSource:
        """A copy frozen at this episode's draws (the next ``reset`` of ``self`` does not change it)."""
        return copy.copy(self)


class NoBackground(BackgroundSource):
    """The standard DMC render: sky and floor stay."""

    name = "none"

    def frame(self, t: int) -> None:
        return None


class VideoBackground(BackgroundSource):
    """Natural video: a random clip and start frame per episode, advancing one frame per agent step."""

    name = "video"

    def __init__(self, image_size: int = 64, split: str = "train",
                 video_dir: str | os.PathLike | None = None, clips: str = "natural") -> None:
        super().__init__(image_size, split, video_dir, clips)
        self.clips: list[Clip] = load_clips(split, image_size, video_dir, clips=clips)
        self.clip: Clip | None = None
        self.start = 0

    def reset(self, rng: np.random.Generator) -> None:
        self.clip = self.clips[int(rng.integers(len(self.clips)))]
        self.start = int(rng.integers(len(self.clip.frames)))

    def index(self, t: int) -> int:
        """Clip frame shown at agent step ``t`` (ping-pong playback from ``start``)."""
        n = len(self.clip.frames)
        if n == 1:
            return 0
        i = (self.start + t) % (2 * n - 2)
        return i if i < n else 2 * n - 2 - i

    def frame(self, t: int) -> np.ndarray:
        if self.clip is None:
            raise RuntimeError("VideoBackground.frame called before reset()")
        return self.clip.frames[self.index(t)]


class RandomBackground(BackgroundSource):
    """An independent random natural frame (random clip, frame and mirror) for every agent step."""

    name = "random"

    def __init__(self, image_size: int = 64, split: str = "train",
                 video_dir: str | os.PathLike | None = None, clips: str = "natural") -> None:
        super().__init__(image_size, split, video_dir, clips)
        self.clips: list[Clip] = load_clips(split, image_size, video_dir, clips=clips)
        self._episode_seed: int | None = None

    def reset(self, rng: np.random.Generator) -> None:
        self._episode_seed = int(rng.integers(2**63))

    def frame(self, t: int) -> np.ndarray:
        if self._episode_seed is None:
            raise RuntimeError("RandomBackground.frame called before reset()")
        draw = np.random.default_rng([self._episode_seed, t])  # independent per (episode, step)
        clip = self.clips[int(draw.integers(len(self.clips)))]
        image = clip.frames[int(draw.integers(len(clip.frames)))]
        return image[:, ::-1] if draw.integers(2) else image


class MotionBackground(BackgroundSource):
    """A checkerboard of two colours moving by ``velocity`` pixels (dy, dx) per agent step, wrapping."""

    name = "motion"
    VELOCITIES = ((0, 1), (1, 0), (1, 1), (-1, 1), (0, 2), (2, 1), (-1, 2), (1, -2))
    # cool and neutral colours only, so the orange DMC bodies never blend into the pattern
    PALETTE = np.array([(60, 90, 160), (40, 140, 120), (110, 70, 150), (70, 150, 70), (150, 150, 165),
                        (30, 50, 90), (185, 195, 215), (90, 110, 60)], np.uint8)

    def __init__(self, image_size: int = 64, split: str = "train",
                 video_dir: str | os.PathLike | None = None, clips: str = "natural") -> None:
        super().__init__(image_size, split, video_dir, clips)
        self.velocity: tuple[int, int] = (0, 1)
        self.offset: tuple[int, int] = (0, 0)
        self._base: np.ndarray | None = None

    def reset(self, rng: np.random.Generator) -> None:
        s = self.image_size
        cell = max(2, s // 8)
        yy, xx = np.mgrid[:s, :s]
        checker = ((yy // cell + xx // cell) % 2).astype(bool)
        # stripes inside the light squares make the motion visible along both axes
        stripes = ((yy + xx) // max(1, cell // 2)) % 2 == 0
        colours = self.PALETTE[rng.choice(len(self.PALETTE), size=3, replace=False)]
        base = np.where(checker[..., None], colours[0], np.where(stripes[..., None], colours[1], colours[2]))
        self._base = base.astype(np.uint8)
        self.velocity = self.VELOCITIES[int(rng.integers(len(self.VELOCITIES)))]
        self.offset = (int(rng.integers(s)), int(rng.integers(s)))

    def frame(self, t: int) -> np.ndarray:
        if self._base is None:
            raise RuntimeError("MotionBackground.frame called before reset()")
        shift = (self.offset[0] + self.velocity[0] * t, self.offset[1] + self.velocity[1] * t)
        return np.roll(self._base, shift, axis=(0, 1))


BACKGROUNDS: dict[str, type[BackgroundSource]] = {
    "none": NoBackground,
    "video": VideoBackground,
    "random": RandomBackground,
    "motion": MotionBackground,
}


def make_background(name: str, image_size: int = 64, split: str = "train",
                    video_dir: str | os.PathLike | None = None, clips: str = "natural") -> BackgroundSource:
    """Build the named source; ValueError lists the valid names. ``clips`` names the bundled clip set
    (natural | legacy) used when ``video_dir`` is None."""
    if name not in BACKGROUNDS:
        raise ValueError(f"unknown background {name!r}; valid backgrounds: {', '.join(BACKGROUNDS)}")
    return BACKGROUNDS[name](image_size, split, video_dir, clips)
