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
- ``dial``: predictability as a knob (not in the paper; its sec. 3.2 says an optimal TPC encoder may discard
  only what is unpredictable in time): a natural clip plays smoothly, as ``video``, and at every step after
  the first it jumps, with probability ``jump_p`` (``env.jump_p``), to a random frame of a random clip, randomly
  mirrored, and plays on from there. ``jump_p = 0`` is a smooth video, as predictable as the agent;
  ``jump_p = 1`` an independent draw per step, as ``random``.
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


def ping_pong(i: int, n: int) -> int:
    """Frame ``i`` of a clip of ``n`` frames played forward, then backward, and so on (never a jump)."""
    if n == 1:
        return 0
    i %= 2 * n - 2
    return i if i < n else 2 * n - 2 - i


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
        return ping_pong(self.start + t, len(self.clip.frames))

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


def check_jump_p(jump_p: float) -> float:
    """``jump_p`` if it is a probability, else a ``ValueError`` that says what it must be."""
    if isinstance(jump_p, bool) or not isinstance(jump_p, int | float) or not 0.0 <= float(jump_p) <= 1.0:
        raise ValueError(f"jump_p (the dial background's jump probability per step) must be a number from 0 to 1; "
                         f"got {jump_p!r}")
    return float(jump_p)


class DialBackground(BackgroundSource):
    """A clip that plays smoothly and jumps, with probability ``jump_p`` per step, to a random frame of a random
    clip (randomly mirrored). ``frame(t)`` is a pure function of the episode seed and ``t``: the jump flags come
    in fixed blocks of :data:`BLOCK` steps, each block from its own seeded generator, and each segment's clip,
    start and mirror from a generator seeded by the step it starts at."""

    name = "dial"
    BLOCK = 256

    def __init__(self, image_size: int = 64, split: str = "train",
                 video_dir: str | os.PathLike | None = None, clips: str = "natural", jump_p: float = 0.5) -> None:
        super().__init__(image_size, split, video_dir, clips)
        self.jump_p = check_jump_p(jump_p)
        self.clips: list[Clip] = load_clips(split, image_size, video_dir, clips=clips)
        self._episode_seed: int | None = None
        self._starts: list[int] = []  # the step the segment showing step t started at, for t < len

    def reset(self, rng: np.random.Generator) -> None:
        self._episode_seed = int(rng.integers(2**63))
        self._starts = []

    def jumps(self, block: int) -> np.ndarray:
        """Whether the background jumps at each step of ``block`` (steps ``block * BLOCK`` on; never at 0)."""
        flags = np.random.default_rng([self._episode_seed, 0, block]).random(self.BLOCK) < self.jump_p
        if block == 0:
            flags[0] = True  # step 0 starts the first segment
        return flags

    def segment_start(self, t: int) -> int:
        """The step at which the segment shown at step ``t`` started (its last jump)."""
        while len(self._starts) <= t:
            block = len(self._starts) // self.BLOCK
            for i, jump in enumerate(self.jumps(block)):
                step = block * self.BLOCK + i
                self._starts.append(step if jump else self._starts[-1])
        return self._starts[t]

    def schedule(self, t: int) -> tuple[int, int, bool]:
        """``(clip index, frame index, mirrored)`` shown at step ``t``."""
        if self._episode_seed is None:
            raise RuntimeError("DialBackground.frame called before reset()")
        start = self.segment_start(t)
        draw = np.random.default_rng([self._episode_seed, 1, start])
        c = int(draw.integers(len(self.clips)))
        n = len(self.clips[c].frames)
        first, mirror = int(draw.integers(n)), bool(draw.integers(2))
        return c, ping_pong(first + t - start, n), mirror  # played as the video background plays its clip

    def frame(self, t: int) -> np.ndarray:
        c, i, mirror = self.schedule(t)
        image = self.clips[c].frames[i]
        return image[:, ::-1] if mirror else image


BACKGROUNDS: dict[str, type[BackgroundSource]] = {
    "none": NoBackground,
    "video": VideoBackground,
    "random": RandomBackground,
    "motion": MotionBackground,
    "dial": DialBackground,
}


def parse_setting(spec: str) -> tuple[str, float | None]:
    """A background setting, ``name`` or ``dial@p``: the background's name, and the ``jump_p`` that ``@p`` names
    (None without one). Anything else is a ``ValueError`` that says what is valid."""
    if not isinstance(spec, str):
        raise ValueError(f"a background is a name, got {spec!r}")
    name, sep, value = spec.partition("@")
    if name not in BACKGROUNDS:
        raise ValueError(f"unknown background {spec!r}; valid backgrounds: {', '.join(BACKGROUNDS)} "
                         f"(and dial@p, p from 0 to 1)")
    if not sep:
        return name, None
    if name != "dial":
        raise ValueError(f"only the dial background takes @jump_p, got {spec!r}")
    try:
        p = float(value)
    except ValueError:
        raise ValueError(f"dial@p needs a number p from 0 to 1, got {spec!r}") from None
    return name, check_jump_p(p)


def make_background(name: str, image_size: int = 64, split: str = "train",
                    video_dir: str | os.PathLike | None = None, clips: str = "natural",
                    jump_p: float = 0.5) -> BackgroundSource:
    """Build the named source; ValueError lists the valid names. ``clips`` names the bundled clip set
    (natural | legacy) used when ``video_dir`` is None; ``jump_p`` is the dial's jump probability per step (the
    other backgrounds ignore it); ``name`` may be a setting ``dial@p`` (:func:`parse_setting`), whose ``p`` wins."""
    name, named_p = parse_setting(name)
    jump_p = jump_p if named_p is None else named_p
    if name == "dial":
        return DialBackground(image_size, split, video_dir, clips, jump_p)
    check_jump_p(jump_p)
    return BACKGROUNDS[name](image_size, split, video_dir, clips)
