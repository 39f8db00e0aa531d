"""Image grids for the page; videos come from :mod:`tpc_core.media` (re-exported here)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tpc_core.media import UPSCALE, upscale, write_mp4

__all__ = ["UPSCALE", "upscale", "write_mp4", "grid", "error_image", "with_row_labels"]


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


def with_row_labels(image: np.ndarray, labels: Sequence[str], width: int | None = None) -> np.ndarray:
    """Prepend a white margin with one text label centred on each of ``len(labels)`` equal-height rows (the
    margin fits the longest label, at least 120 pixels)."""
    import cv2

    h = image.shape[0]
    if width is None:
        longest = max((cv2.getTextSize(t, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)[0][0] for t in labels), default=0)
        width = max(120, longest + 12)
    margin = np.full((h, width, 3), 255, np.uint8)
    row = h / max(len(labels), 1)
    for i, text in enumerate(labels):
        y = int(row * i + row / 2) + 5
        cv2.putText(margin, text, (6, y), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (30, 30, 30), 1, cv2.LINE_AA)
    return np.concatenate([margin, image], axis=1)
