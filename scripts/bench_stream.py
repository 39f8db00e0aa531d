"""Where the time of one streamed Live-rollout frame goes: the policy, the environment step (physics and the
64x64 render with its background), and the PNG encoding the page's image component does, of the 64x64 frame the
page now receives (it scales it up itself) beside the 256x256 upscaled frame it used to receive, measured side
by side on the same episode; then the frames/s the app can stream on this machine, each way.

    python scripts/bench_stream.py                                   # the default checkpoint, natural video
    python scripts/bench_stream.py checkpoints/tpc_cartpole_none_s0.safetensors --background none --steps 200

Transport to the browser (a few kB per frame over the loopback) is not in it: the page's own status line gives
the rate it saw, "streamed N frames in S s". Run it alone: the 2 cores are shared with anything else running.
"""

from __future__ import annotations

import argparse
import io
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from tpc_core.checkpoint import load_agent  # noqa: E402
from tpc_core.media import upscale  # noqa: E402
from tpc_core.rollout import env_from_config, to_env_action  # noqa: E402


def png_bytes(image: np.ndarray) -> int:
    """Encode as the page's ``gr.Image(format="png")`` does (PIL), returning the size."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    return buf.tell()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", nargs="?", default=str(ROOT / "checkpoints" / "tpc_cartpole_none_s0.safetensors"))
    p.add_argument("--background", default="video")
    p.add_argument("--split", default="test")
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    agent = load_agent(args.checkpoint)
    env = env_from_config(agent.cfg.env, args.background, args.split, seed=0)
    times = {"policy": 0.0, "env step (physics + render)": 0.0, "PNG of the 64x64 frame (sent)": 0.0,
             "upscale x4 + PNG (sent before)": 0.0}
    sizes = []
    step, state, n = env.reset(), None, 0
    try:
        while not step.last and n < args.steps:
            tick = time.perf_counter()
            action, state, _ = agent.act(torch.as_tensor(step.obs[None]), state)
            action = action[0].cpu().numpy()
            t1 = time.perf_counter()
            step = env.step(to_env_action(action, env.action_low, env.action_high))
            t2 = time.perf_counter()
            sizes.append(png_bytes(step.obs))
            t3 = time.perf_counter()
            png_bytes(upscale(step.obs))
            t4 = time.perf_counter()
            for key, dt in zip(times, (t1 - tick, t2 - t1, t3 - t2, t4 - t3), strict=True):
                times[key] += dt
            n += 1
    finally:
        env.close()
    parts = list(times)
    now = sum(times[k] for k in parts[:3])
    before = sum(times[k] for k in (*parts[:2], parts[3]))
    print(f"{args.checkpoint}: {n} steps, background {args.background}, {args.threads} threads, "
          f"precision {agent.precision.name}")
    print(f"{'part':32s} {'ms/frame':>9s} {'share now':>9s}")
    for key, value in times.items():
        share = f"{100 * value / now:8.0f}%" if key != parts[3] else "        -"
        print(f"{key:32s} {1000 * value / n:9.2f} {share}")
    print(f"now: {1000 * now / n:.2f} ms/frame -> {n / now:.1f} frames/s at most; before: {1000 * before / n:.2f} "
          f"ms/frame -> {n / before:.1f} frames/s (the page asks up to 30; PNG {np.mean(sizes) / 1024:.1f} kB)")


if __name__ == "__main__":
    main()
