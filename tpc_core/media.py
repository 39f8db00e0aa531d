"""Browser-playable H.264 videos from small frames, shared by the demo, the analysis and the app.

H.264 through the ffmpeg binary that the ``imageio-ffmpeg`` wheel carries (``libx264``, ``yuv420p``,
``+faststart``): Chromium plays it, unlike OpenCV's ``mp4v``. Frames are upscaled nearest-neighbour first,
so pixels stay crisp instead of being smeared by the encoder and the browser.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

UPSCALE = 4  # 64x64 -> 256x256 on screen


def upscale(image: np.ndarray, factor: int = UPSCALE) -> np.ndarray:
    """Nearest-neighbour upscale of an (H, W, C) or (H, W) image by an integer factor."""
    return np.repeat(np.repeat(image, factor, axis=0), factor, axis=1)


def write_mp4(frames: Sequence[np.ndarray] | np.ndarray, path: str | os.PathLike, fps: int = 25,
              factor: int = UPSCALE) -> Path:
    """Write uint8 RGB frames (T, H, W, 3) as an H.264 MP4 that browsers play; returns the path."""
    import imageio_ffmpeg

    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or len(frames) == 0:
        raise ValueError(f"frames must be a non-empty (T, H, W, 3) array, got shape {frames.shape}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames.shape[1] * factor, frames.shape[2] * factor
    writer = imageio_ffmpeg.write_frames(
        str(path), (w, h), fps=fps, codec="libx264", pix_fmt_in="rgb24", pix_fmt_out="yuv420p",
        macro_block_size=1, output_params=["-movflags", "+faststart", "-crf", "18"])
    writer.send(None)  # start the encoder
    try:
        for frame in frames:
            writer.send(np.ascontiguousarray(upscale(frame.astype(np.uint8), factor)))
    finally:
        writer.close()
    return path
