"""A short visible demo of the pixel environments: ``python -m tpc_core.envs.demo``.

Runs ~50 random agent steps of one task under every background, prints frames/s and returns as it
goes, and writes ``runs/demo/backgrounds.png`` (rows = time, columns = backgrounds) and
``runs/demo/backgrounds.mp4`` (H.264, the four backgrounds side by side, nearest-neighbour upscaled).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from tpc_core import media
from tpc_core.envs import BACKGROUNDS, TASKS, make_env


def run_background(task: str, background: str, steps: int, seed: int) -> tuple[list[np.ndarray], float, float]:
    """Frames, return and frames/s of ``steps`` uniformly random actions."""
    with make_env(task, background, seed=seed, episode_steps=2 * steps) as env:
        rng = np.random.default_rng(seed)
        frames, total = [env.reset().obs], 0.0
        live = sys.stdout.isatty()
        start = time.perf_counter()
        for i in range(steps):
            step = env.step(rng.uniform(env.action_low, env.action_high))
            frames.append(step.obs)
            total += step.reward
            fps = (i + 1) / (time.perf_counter() - start)
            if (live and (i + 1) % 5 == 0) or i + 1 == steps:
                print(f"\r  {background:7s} step {i + 1:3d}/{steps}  {fps:6.1f} frames/s  return {total:7.2f}",
                      end="" if live and i + 1 < steps else "\n", flush=True)
    return frames, total, fps


def write_grid(path: Path, videos: dict[str, list[np.ndarray]], rows: int = 6, zoom: int = 2) -> None:
    """PNG: one column per background, ``rows`` evenly spaced time steps, labelled."""
    n = min(len(v) for v in videos.values())
    times = np.linspace(0, n - 1, rows).astype(int)
    columns = [np.concatenate([np.pad(v[t], ((1, 1), (1, 1), (0, 0)), constant_values=255) for t in times])
               for v in videos.values()]
    grid = media.upscale(np.concatenate(columns, axis=1), zoom)
    header = np.full((22, grid.shape[1], 3), 255, np.uint8)
    width = grid.shape[1] // len(videos)
    for i, name in enumerate(videos):
        cv2.putText(header, name, (i * width + 4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.imwrite(str(path), cv2.cvtColor(np.concatenate([header, grid]), cv2.COLOR_RGB2BGR))


def write_mp4(path: Path, videos: dict[str, list[np.ndarray]], fps: int = 15, zoom: int = 4) -> None:
    """H.264 mp4 of the backgrounds side by side."""
    n = min(len(v) for v in videos.values())
    media.write_mp4([np.concatenate([v[t] for v in videos.values()], axis=1) for t in range(n)], path, fps, zoom)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Pixel DMC environments with distractor backgrounds.")
    parser.add_argument("--task", default="cartpole_swingup", choices=list(TASKS))
    parser.add_argument("--steps", type=int, default=50, help="random agent steps per background")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="runs/demo", help="output folder")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"{args.task}: {args.steps} random steps under each background ({', '.join(BACKGROUNDS)})")
    videos, summary = {}, []
    for i, background in enumerate(BACKGROUNDS, 1):
        print(f"[{i}/{len(BACKGROUNDS)}] building '{background}' ...", flush=True)
        videos[background], total, fps = run_background(args.task, background, args.steps, args.seed)
        summary.append(f"  {background:7s} {fps:7.1f} frames/s   return {total:7.2f}")
    grid, mp4 = out / "backgrounds.png", out / "backgrounds.mp4"
    write_grid(grid, videos)
    write_mp4(mp4, videos)
    print("summary (same seed and actions, so the returns match: backgrounds never touch the physics)")
    print("\n".join(summary))
    print(f"wrote {grid}\nwrote {mp4}")


if __name__ == "__main__":
    main(sys.argv[1:])
