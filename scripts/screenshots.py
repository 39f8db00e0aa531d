"""Screenshots of every view of the study app, taken in headless Debian Chromium through Playwright.

    .venv/bin/python scripts/screenshots.py [--checkpoints checkpoints/] [--out assets/screenshots]

Starts the app in-process on free ports; with no readable checkpoint in the folder it trains three `debug`
ones (tpc, spc, dreamer) into a temporary folder first. Never downloads a browser: /usr/bin/chromium.
"""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--use-angle=swiftshader", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def train_debug(folder: Path, methods: tuple[str, ...] = ("tpc", "spc", "dreamer")) -> None:
    for method in methods:
        run = folder / f"run_{method}"
        subprocess.run([sys.executable, "-m", "tpc_core.train", "--preset", "debug", "--method", method,
                        "--out", str(run), "--no-progress", "--no-tensorboard"], check=True, cwd=ROOT,
                       stdout=subprocess.DEVNULL)
        (run / "checkpoint.safetensors").rename(folder / f"debug_{method}.safetensors")


def shoot(url: str, out: Path) -> list[Path]:
    from playwright.sync_api import sync_playwright

    out.mkdir(parents=True, exist_ok=True)
    shots = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1400, "height": 1000})
        page.goto(url)
        page.wait_for_selector("#tour-question")

        def save(name: str) -> None:
            path = out / f"{name}.png"
            page.screenshot(path=str(path), full_page=True)
            shots.append(path)

        page.wait_for_function("() => document.querySelector('#tour-verdict')?.innerText.includes('Measured')",
                               timeout=120_000)
        page.wait_for_selector("#tour-plot .js-plotly-plot", timeout=60_000)
        save("0_tour")
        page.click("#tour-step label:has-text('Theory')")
        page.wait_for_function("() => document.querySelector('#tour-verdict')?.innerText.includes('InfoNCE term')",
                               timeout=120_000)
        page.wait_for_selector("#tour-plot .js-plotly-plot", timeout=60_000)
        time.sleep(1)
        save("0_tour_theory")
        page.get_by_role("tab", name="Live rollout").click()
        page.wait_for_selector("#rollout-run")
        page.click("#rollout-background label:has-text('video')")
        page.click("#rollout-run")
        page.wait_for_selector("#rollout-video video", timeout=180_000)
        save("1_live_rollout")

        page.get_by_role("tab", name="Imagined vs real").click()  # background none: the shipped probes
        page.click("#imagine-background label:has-text('none')")
        page.click("#imagine-run")
        page.wait_for_selector("#imagine-plot .js-plotly-plot", timeout=300_000)
        page.wait_for_selector("#imagine-grid img", timeout=60_000)
        save("2_imagined_vs_real")

        page.get_by_role("tab", name="Latents").click()
        page.click("#latents-background label:has-text('video')")
        page.wait_for_selector("#latents-plot .js-plotly-plot", timeout=300_000)
        page.frame_locator("#viser-frame").locator("canvas").first.wait_for(timeout=60_000)
        page.set_viewport_size({"width": 1400, "height": 1900})  # Chromium skips drawing off-screen iframes
        page.locator("#viser-frame").scroll_into_view_if_needed()
        close = page.frame_locator("#viser-frame").locator(".mantine-Notification-root button")
        if close.count():
            close.first.click()  # the harmless "software WebGL" notice
        time.sleep(5)  # let the software-WebGL canvas draw the scene
        save("3_latents")

        page.set_viewport_size({"width": 1400, "height": 1000})
        page.get_by_role("tab", name="Probes").click()
        page.click("#probes-background label:has-text('video')")
        page.click("#probes-run")
        page.wait_for_selector("#probes-grid img", timeout=300_000)
        save("4_probes")

        page.get_by_role("tab", name="Reward weight").click()
        page.wait_for_selector("#reward-plot .js-plotly-plot", timeout=60_000)
        save("5_reward_weight")

        page.get_by_role("tab", name="Learning curves").click()
        page.wait_for_selector("#curves-plot .js-plotly-plot", timeout=60_000)
        save("6_learning_curves")
        browser.close()
    return shots


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoints", default="checkpoints")
    parser.add_argument("--out", default=str(ROOT / "assets" / "screenshots"))
    args = parser.parse_args()

    from app.__main__ import create, launch, shutdown
    from app.catalog import Catalog

    checkpoints = Path(args.checkpoints)
    tmp = tempfile.TemporaryDirectory(prefix="tpc-shots-")
    if not Catalog(checkpoints).checkpoints():
        checkpoints = Path(tmp.name) / "checkpoints"
        checkpoints.mkdir()
        print(f"no checkpoints in {args.checkpoints}: training debug ones in {checkpoints}")
        train_debug(checkpoints)
    port = free_port()
    demo, ctx = create(checkpoints, Path(tmp.name) / "runs", viser_port=free_port())
    launch(demo, ctx, "127.0.0.1", port)
    try:
        for path in shoot(f"http://127.0.0.1:{port}/", Path(args.out)):
            print(path)
    finally:
        shutdown(demo, ctx)
        tmp.cleanup()


if __name__ == "__main__":
    main()
