"""The study app in a real headless browser (Debian Chromium driven by Playwright, never a downloaded one):
open the page, run a rollout and see the streamed frames and a playable video, switch the background in the
Latents tab and see the 2D plot and the Viser canvas change, for this visitor only, with no request leaving
127.0.0.1."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--use-angle=swiftshader", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]

pytestmark = [
    pytest.mark.slow,
    pytest.mark.filterwarnings("ignore::Warning:gradio.queueing"),  # gradio's own pandas 3 notices
    pytest.mark.skipif(not Path(CHROMIUM).exists(),
                       reason="Debian chromium is not installed (apt-get install -y chromium chromium-driver)"),
]


@pytest.fixture(scope="module")
def app_server(tmp_path_factory, debug_checkpoints, free_port):
    from app.__main__ import create, launch, shutdown

    root = tmp_path_factory.mktemp("e2e")
    folder = root / "checkpoints"
    debug_checkpoints(folder, ("tpc", "dreamer"))
    demo, ctx = create(folder, root / "runs", viser_port=free_port())
    port = free_port()
    launch(demo, ctx, "127.0.0.1", port)
    yield f"http://127.0.0.1:{port}/", ctx
    shutdown(demo, ctx)


def wait_until(predicate, timeout: float = 60.0, what: str = "condition") -> None:
    deadline = time.time() + timeout
    while not predicate():
        assert time.time() < deadline, f"timed out waiting for {what}"
        time.sleep(0.1)


def test_page_rollout_background_switch_and_viser(app_server):
    sync_api = pytest.importorskip("playwright.sync_api", reason="the playwright Python package is missing")
    url, ctx = app_server
    viewer = ctx.viewer
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1300, "height": 2000})
            requests: list[str] = []
            page.on("request", lambda r: requests.append(r.url))
            page.goto(url)
            page.wait_for_selector("#rollout-run")

            # ---- live rollout: frames stream into the page, then an H.264 video that the browser plays
            page.evaluate("""() => { window.frameSrcs = new Set(); new MutationObserver(() => {
                const img = document.querySelector('#rollout-frame img');
                if (img) window.frameSrcs.add(img.src); }).observe(document.body,
                {subtree: true, childList: true, attributes: true}); }""")
            page.click("#rollout-background label:has-text('motion')")
            page.click("#rollout-run")
            page.wait_for_function("() => document.querySelector('#rollout-status')?.innerText.includes('return')",
                                   timeout=60_000)
            assert page.evaluate("window.frameSrcs.size") >= 5, "frames did not stream while the agent acted"
            page.wait_for_function("""() => { const v = document.querySelector('#rollout-video video');
                return v && v.readyState >= 1 && v.duration > 0 && !v.error; }""", timeout=30_000)

            # ---- latents: switching the background redraws the 2D plot and this visitor's Viser scene
            page.get_by_role("tab", name="Latents").click()
            frame = page.frame_locator("#viser-frame")
            frame.locator("canvas").first.wait_for(timeout=60_000)
            wait_until(lambda: len(viewer._clients) == 1, what="the Viser iframe to connect")
            token = next(iter(viewer._clients.values())).token
            assert token, "the iframe connected without its session token"

            def switch(background: str) -> tuple[str, bytes]:
                before = viewer.draws.get(token, 0)
                page.click(f"#latents-background label:has-text('{background}')")
                page.wait_for_function(f"""() => document.querySelector('#latents-status')?.innerText
                    .includes('and {background}')""", timeout=60_000)
                wait_until(lambda: viewer.draws.get(token, 0) > before, what="the Viser scene to be redrawn")
                page.wait_for_selector("#latents-plot .js-plotly-plot")
                titles = page.evaluate("""() => [...document.querySelectorAll('#latents-plot .annotation-text')]
                    .map(e => e.textContent)""")
                time.sleep(2.5)  # software WebGL draws the new scene
                return " ".join(titles), page.locator("#viser-frame").screenshot()

            titles_video, canvas_video = switch("video")
            assert "tpc" in titles_video and "dreamer" in titles_video
            titles_motion, canvas_motion = switch("motion")
            assert titles_motion != titles_video, "the 2D plot did not change with the background"
            assert canvas_motion != canvas_video, "the Viser canvas did not change with the background"

            # ---- a second visitor gets a token of its own and none of the first one's scenes
            other = browser.new_page(viewport={"width": 1300, "height": 1200})
            other.goto(url)
            other.get_by_role("tab", name="Latents").click()
            other.frame_locator("#viser-frame").locator("canvas").first.wait_for(timeout=60_000)
            wait_until(lambda: len(viewer._clients) == 2, what="the second visitor's Viser iframe")
            tokens = {c.token for c in viewer._clients.values()}
            assert len(tokens) == 2 and viewer.draws.get((tokens - {token}).pop(), 0) == 0
        finally:
            browser.close()
    outside = [u for u in requests if not u.startswith(("http://127.0.0.1", "ws://127.0.0.1", "data:", "blob:"))]
    assert not outside, f"requests left the machine: {outside[:5]}"
