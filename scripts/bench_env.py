"""Frames per second of the pixel env vs the plain dm_control ``physics.render`` path, same run.

    python scripts/bench_env.py [--tasks cartpole_swingup cheetah_run] [--steps 200] [--seed 0]

For each task both paths start from the same physical state and step the same random actions
(``action_repeat`` physics steps per frame). Columns: agent frames/s of this env ('none' background,
image + segmentation mask + composite), of dm_control's ``physics.render(64, 64, camera_id=0)``, their
ratio, and the fraction of frames' pixels that are identical; the same for ``shadows=True``
(bit-identical to dm_control); then frames/s with the video / random / motion backgrounds.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tpc_core.envs import TASKS, make_env  # noqa: E402, I001  (sets MUJOCO_GL before dm_control loads)
import numpy as np  # noqa: E402
from dm_control import suite  # noqa: E402


def run_env(task: str, background: str, actions: np.ndarray, seed: int, repeat: int,
            shadows: bool = False) -> tuple[float, np.ndarray, np.ndarray]:
    """(frames/s, frames (N, 64, 64, 3), physics state after reset) of this package's env."""
    with make_env(task, background, seed=seed, action_repeat=repeat, shadows=shadows,
                  episode_steps=repeat * (len(actions) + 1)) as env:
        env.reset()
        state = env.physics.get_state()
        frames = []
        start = time.perf_counter()
        for action in actions:
            frames.append(env.step(action).obs)
        fps = len(actions) / (time.perf_counter() - start)
    return fps, np.stack(frames), state


def run_dm_control(task: str, state: np.ndarray, actions: np.ndarray, repeat: int) -> tuple[float, np.ndarray]:
    """(frames/s, frames) of plain dm_control stepping + ``physics.render`` from ``state``."""
    domain, name = TASKS[task]
    env = suite.load(domain, name, task_kwargs={"random": 0, "time_limit": float("inf")})
    env.reset()
    physics = env.physics
    with physics.reset_context():
        physics.set_state(state)
    physics.render(64, 64, camera_id=0)  # creates dm_control's GL context outside the timing
    frames = []
    start = time.perf_counter()
    for action in actions:
        for _ in range(repeat):
            env.step(action)
        frames.append(physics.render(64, 64, camera_id=0))
    fps = len(actions) / (time.perf_counter() - start)
    physics.free()  # frees dm_control's contexts now (avoids its EGL noise at exit)
    return fps, np.stack(frames)


def identical(a: np.ndarray, b: np.ndarray) -> float:
    """Fraction of pixels whose three channels all match."""
    return float((a == b).all(-1).mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["cartpole_swingup", "cheetah_run"], choices=list(TASKS))
    parser.add_argument("--steps", type=int, default=200, help="agent steps per measurement")
    parser.add_argument("--repeat", type=int, default=2, help="action repeat")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-backgrounds", action="store_true", help="skip the video/random/motion rows")
    args = parser.parse_args()

    header = (f"{'task':18s} {'env fps':>8s} {'dm fps':>8s} {'ratio':>6s} {'identical':>9s} "
              f"{'shadows fps':>11s} {'identical':>9s}")
    print(header)
    print("-" * len(header))
    rows = []
    for task in args.tasks:
        probe = make_env(task, seed=args.seed)
        rng = np.random.default_rng(args.seed)
        actions = rng.uniform(probe.action_low, probe.action_high, size=(args.steps, probe.action_dim))
        probe.close()
        fps, frames, state = run_env(task, "none", actions, args.seed, args.repeat)
        shadow_fps, shadow_frames, _ = run_env(task, "none", actions, args.seed, args.repeat, shadows=True)
        dm_fps, dm_frames = run_dm_control(task, state, actions, args.repeat)
        print(f"{task:18s} {fps:8.1f} {dm_fps:8.1f} {fps / dm_fps:5.1f}x {identical(frames, dm_frames):9.4f} "
              f"{shadow_fps:11.1f} {identical(shadow_frames, dm_frames):9.4f}", flush=True)
        rows.append((task, actions))
    if args.no_backgrounds:
        return
    print(f"\n{'task':18s} " + " ".join(f"{b + ' fps':>11s}" for b in ("video", "random", "motion")))
    for task, actions in rows:
        cells = [run_env(task, b, actions, args.seed, args.repeat)[0] for b in ("video", "random", "motion")]
        print(f"{task:18s} " + " ".join(f"{c:11.1f}" for c in cells), flush=True)


if __name__ == "__main__":
    main()
