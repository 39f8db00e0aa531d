"""Episode replay stored on disk (one ``.npz`` per episode), so a killed run resumes with nothing lost.

An episode holds ``obs`` (T, H, W, 3) uint8, ``action`` (T, A) float32 where ``action[t]`` led to ``obs[t]``
(zeros at t = 0), ``reward`` (T,) float32 received on arriving at ``obs[t]`` (0 at t = 0), and ``mask``
(T, H, W) bool foreground masks.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np

from .files import atomic_path

KEYS = ("obs", "action", "reward", "mask")


class Replay:
    """Append-only store of whole episodes with uniform sampling of fixed-length sequences."""

    def __init__(self, directory: str | os.PathLike | None = None):
        self.directory = Path(directory) if directory is not None else None
        self.episodes: list[dict[str, np.ndarray]] = []
        if self.directory is not None:
            self.directory.mkdir(parents=True, exist_ok=True)
            for path in sorted(self.directory.glob("episode_*.npz")):
                try:
                    with np.load(path) as data:
                        self.episodes.append({k: data[k] for k in KEYS if k in data})
                except (OSError, ValueError, zipfile.BadZipFile, EOFError):
                    # a write killed half-way: the episode will be collected again
                    path.unlink()

    def __len__(self) -> int:
        return len(self.episodes)

    @property
    def steps(self) -> int:
        """Agent steps stored (transitions, first frames excluded)."""
        return sum(len(e["reward"]) - 1 for e in self.episodes)

    def add(self, episode: dict[str, np.ndarray]) -> None:
        """Store an episode (and write it to disk atomically)."""
        episode = {k: np.asarray(v) for k, v in episode.items()}
        lengths = {len(v) for v in episode.values()}
        if len(lengths) != 1:
            raise ValueError(f"episode arrays differ in length: { {k: len(v) for k, v in episode.items()} }")
        if self.directory is not None:
            path = self.directory / f"episode_{len(self.episodes):06d}.npz"
            with atomic_path(path) as tmp:
                np.savez_compressed(tmp, **episode)
        self.episodes.append(episode)

    def sample(self, batch: int, length: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """``batch`` sequences of ``length`` steps, each inside one episode, uniform over start points."""
        lengths = np.array([len(e["reward"]) for e in self.episodes])
        valid = np.flatnonzero(lengths >= length)
        if len(valid) == 0:
            raise ValueError(f"no stored episode has {length} steps (longest: {lengths.max(initial=0)})")
        weights = (lengths[valid] - length + 1) / (lengths[valid] - length + 1).sum()
        picks = rng.choice(valid, size=batch, p=weights)
        out: dict[str, list[np.ndarray]] = {k: [] for k in ("obs", "action", "reward")}
        for i in picks:
            start = rng.integers(0, lengths[i] - length + 1)
            for k in out:
                out[k].append(self.episodes[i][k][start:start + length])
        return {k: np.stack(v) for k, v in out.items()}
