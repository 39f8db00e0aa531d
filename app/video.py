"""Browser-playable videos and image grids from 64x64 frames.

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


def grid(rows: Sequence[np.ndarray], gap: int = 2, factor: int = 2, fill: int = 255) -> np.ndarray:
    """Tile rows of images (each (N, H, W, 3) uint8, same N and size) into one upscaled picture."""
    rows = [np.asarray(r) for r in rows]
    n, h, w = rows[0].shape[:3]
    out = np.full((len(rows) * (h + gap) - gap, n * (w + gap) - gap, 3), fill, np.uint8)
    for i, row in enumerate(rows):
        for j in range(n):
            out[i * (h + gap): i * (h + gap) + h, j * (w + gap): j * (w + gap) + w] = row[j]
    return upscale(out, factor)


def error_image(real: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    """Per-pixel absolute error (mean over channels) as a white-to-red heat image, same shape as inputs."""
    err = np.abs(real.astype(np.float32) - predicted.astype(np.float32)).mean(-1) / 255.0  # (..., H, W)
    err = np.clip(err * 2.0, 0.0, 1.0)  # saturate at half the range: small errors stay visible
    heat = np.stack([np.ones_like(err), 1 - err, 1 - err], -1)  # white (0) -> red (>= 0.5)
    return (heat * 255).astype(np.uint8)


def with_row_labels(image: np.ndarray, labels: Sequence[str], width: int = 120) -> np.ndarray:
    """Prepend a white margin with one text label centred on each of ``len(labels)`` equal-height rows."""
    import cv2

    h = image.shape[0]
    margin = np.full((h, width, 3), 255, np.uint8)
    row = h / max(len(labels), 1)
    for i, text in enumerate(labels):
        y = int(row * i + row / 2) + 5
        cv2.putText(margin, text[:14], (6, y), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (30, 30, 30), 1, cv2.LINE_AA)
    return np.concatenate([margin, image], axis=1)
