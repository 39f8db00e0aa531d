"""Write a PNG grid of observations: rows = tasks, columns = backgrounds (+ the colour-key variant).

    python scripts/env_grid.py [--out assets/env_grid.png] [--tasks cartpole_swingup cheetah_run ...]

Each cell is the observation after a few random steps, upscaled with nearest neighbour; the last
column shows the exact segmentation mask (white = agent) so the foreground can be checked by eye.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from tpc_core.envs import TASKS, make_env  # noqa: E402

COLUMNS = (("none", "segmentation"), ("video", "segmentation"), ("random", "segmentation"),
           ("motion", "segmentation"), ("video", "color_key"))


def cell(task: str, background: str, mask_mode: str, steps: int, seed: int,
         split: str) -> tuple[np.ndarray, np.ndarray]:
    """Observation and mask after ``steps`` random actions (same actions for every background)."""
    with make_env(task, background, seed=seed, mask_mode=mask_mode, split=split,
                  episode_steps=2 * (steps + 1)) as env:
        step = env.reset()
        rng = np.random.default_rng(seed)
        for _ in range(steps):
            step = env.step(rng.uniform(env.action_low, env.action_high))
        return step.obs, step.mask


def grid(tasks: list[str], steps: int = 15, seed: int = 0, split: str = "train", zoom: int = 2) -> np.ndarray:
    """RGB grid image with a header row naming the columns."""
    rows = []
    for task in tasks:
        cells = []
        for background, mask_mode in COLUMNS:
            obs, mask = cell(task, background, mask_mode, steps, seed, split)
            cells.append(obs)
        cells.append(np.repeat(mask[..., None].astype(np.uint8) * 255, 3, axis=2))
        rows.append(np.concatenate([np.pad(c, ((1, 1), (1, 1), (0, 0))) for c in cells], axis=1))
        print(f"  {task}: done", flush=True)
    image = np.concatenate(rows, axis=0).repeat(zoom, 0).repeat(zoom, 1)
    return _with_labels(image, [f"{b}" if m == "segmentation" else f"{b} ({m})" for b, m in COLUMNS]
                        + ["mask"], tasks, zoom)


def _with_labels(image: np.ndarray, columns: list[str], rows: list[str], zoom: int) -> np.ndarray:
    cell_w = image.shape[1] // len(columns)
    cell_h = image.shape[0] // len(rows)
    left = 130
    out = np.full((image.shape[0] + 24, image.shape[1] + left, 3), 255, np.uint8)
    out[24:, left:] = image
    for i, name in enumerate(columns):
        cv2.putText(out, name, (left + i * cell_w + 4, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1,
                    cv2.LINE_AA)
    for j, name in enumerate(rows):
        cv2.putText(out, name, (4, 24 + j * cell_h + cell_h // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (0, 0, 0), 1, cv2.LINE_AA)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="assets/env_grid.png")
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--steps", type=int, default=15, help="random agent steps before the snapshot")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--split", default="train", choices=["train", "test"])
    parser.add_argument("--zoom", type=int, default=2, help="nearest-neighbour upscale factor")
    args = parser.parse_args()
    image = grid(args.tasks, args.steps, args.seed, args.split, args.zoom)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    cv2.imwrite(args.out, cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    print(f"wrote {args.out} ({image.shape[1]}x{image.shape[0]})")


if __name__ == "__main__":
    main()
