"""Where the time of one streamed Live-rollout frame goes: the policy, the environment step (physics and the
64x64 render with its background), and the PNG encoding the page's image component does, of the 64x64 frame the
page now receives (it scales it up itself) beside the 256x256 upscaled frame it used to receive, measured side
by side on the same episode; then the frames/s the app can stream on this machine, each way.

    python scripts/bench_stream.py                                   # the default checkpoint, natural video
    python scripts/bench_stream.py checkpoints/tpc_cartpole_none_s0.safetensors --background none --steps 200
    python scripts/bench_stream.py --browser            # then the whole path, into a real page (Debian chromium)

``--browser`` adds the transport: the app served on the loopback with only this checkpoint, the Live rollout run
at ``--fps`` in headless chromium, and the frames the page shows counted as they arrive (each new image source,
timed in the page), beside the rate the server sent them at (its status line, "streamed N frames in S s (R
frames/s, asked F)").
Run it alone: the 2 cores are shared with anything else running.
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


def browser_rate(checkpoint: str, background: str, split: str, steps: int, fps: int) -> None:
    """The Live rollout in a real page: frames received per second there, against the server's own count."""
    import re
    import shutil
    import socket
    import tempfile

    from playwright.sync_api import sync_playwright

    from app.__main__ import create, launch, shutdown

    def free_port() -> int:
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            return sock.getsockname()[1]

    root = Path(tempfile.mkdtemp(prefix="bench-stream-"))
    (root / "checkpoints").mkdir()
    shutil.copy2(checkpoint, root / "checkpoints" / Path(checkpoint).name)
    demo, ctx = create(root / "checkpoints", root / "runs", viser_port=free_port())
    port = free_port()
    launch(demo, ctx, "127.0.0.1", port)
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path="/usr/bin/chromium", headless=True,
                                         args=["--no-sandbox", "--disable-gpu", "--use-angle=swiftshader"])
            page = browser.new_page(viewport={"width": 1300, "height": 1600})
            page.goto(f"http://127.0.0.1:{port}/")
            page.get_by_role("tab", name="Live rollout").click()
            page.wait_for_selector("#rollout-run")
            page.click(f"#rollout-background label:has-text('{background}')")
            if page.locator(f"#rollout-split label:has-text('{split}')").count():
                page.click(f"#rollout-split label:has-text('{split}')")
            page.fill("#rollout-steps input", str(steps))
            page.fill("#rollout-fps input[type=number]", str(fps))
            page.evaluate("""() => { window.arrivals = []; let last = null;
                new MutationObserver(() => { const img = document.querySelector('#rollout-frame img');
                    if (img && img.src !== last) { last = img.src; window.arrivals.push(performance.now()); } })
                .observe(document.body, {subtree: true, childList: true, attributes: true}); }""")
            page.click("#rollout-run")
            page.wait_for_function("() => document.querySelector('#rollout-status')?.innerText.includes('streamed')",
                                   timeout=600_000)
            arrivals = page.evaluate("window.arrivals")
            status = page.inner_text("#rollout-status")
            browser.close()
    finally:
        shutdown(demo, ctx)
        shutil.rmtree(root, ignore_errors=True)
    sent = re.search(r"streamed (\d+) frames in ([\d.]+) s \(([\d.]+) frames/s", status)
    span = (arrivals[-1] - arrivals[0]) / 1000 if len(arrivals) > 1 else float("nan")
    page_rate = (len(arrivals) - 1) / span if span > 0 else float("nan")
    print(f"browser, asked {fps} frames/s: the page showed {len(arrivals)} frames over {span:.1f} s "
          f"({page_rate:.1f} frames/s)", end="")
    if sent:
        n, secs, rate = int(sent.group(1)), float(sent.group(2)), float(sent.group(3))
        print(f"; the server sent {n} in {secs:.1f} s ({rate:.1f} frames/s); shown / sent {len(arrivals) / n:.2f}")
    else:
        print(f"; the status line: {status[:200]}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", nargs="?", default=str(ROOT / "checkpoints" / "tpc_cartpole_none_s0.safetensors"))
    p.add_argument("--background", default="video")
    p.add_argument("--split", default="test")
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--browser", action="store_true", help="Also measure the frames a real page receives.")
    p.add_argument("--fps", type=int, default=30, help="The page's asked rate (--browser).")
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
    if args.browser:
        browser_rate(args.checkpoint, args.background, args.split, args.steps, args.fps)


if __name__ == "__main__":
    main()
