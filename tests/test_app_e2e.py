"""The study app in a real headless browser (Debian Chromium driven by Playwright, never a downloaded one):
open the page, run a rollout and see the streamed frames and a playable video, switch the background in the
Latents tab and see the 2D plot and the Viser canvas change, for this visitor only, with no request leaving
127.0.0.1; walk every step of the tour (figure, verdict, and the button that opens the instrument tab with the
step's settings)."""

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
            page.get_by_role("tab", name="Live rollout").click()  # the page opens on the tour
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
            # the 64x64 frames are scaled up by the page, crisp
            assert page.evaluate("getComputedStyle(document.querySelector('#rollout-frame img')).imageRendering"
                                 ) == "pixelated"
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

            titles_motion, canvas_motion = switch("motion")  # the tab opens on video: a change each way
            assert "tpc" in titles_motion and "dreamer" in titles_motion
            titles_video, canvas_video = switch("video")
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


def test_every_tab_opens_on_a_populated_figure(app_server):
    """Each instrument run with the defaults it opens on (no control touched) shows a figure, and no warning."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="the playwright Python package is missing")
    url, _ = app_server
    runs = {  # tab: (run button or None where opening the tab draws, figures that must appear, status)
        "Imagined vs real": ("#imagine-run", ["#imagine-plot .js-plotly-plot", "#imagine-grid img"], "#imagine-status"),
        "Latents": ("#latents-run", ["#latents-plot .js-plotly-plot"], "#latents-status"),
        "Probes": ("#probes-run", ["#probes-grid img"], "#probes-status"),
        "Reward weight": (None, ["#reward-plot .js-plotly-plot"], "#reward-status"),
        "Learning curves": (None, ["#curves-plot .js-plotly-plot", "#theory-plot .js-plotly-plot"],
                            "#curves-status"),
    }
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1300, "height": 2000})
            page.goto(url)
            page.wait_for_selector("#tour-question")
            for tab, (button, figures, status) in runs.items():
                page.get_by_role("tab", name=tab).click()
                if button:
                    page.click(button)
                for selector in figures:
                    page.wait_for_selector(selector, timeout=180_000)
                    # a Plotly figure with at least one drawn trace, or an image with pixels
                    drawn = page.evaluate("""(sel) => { const el = document.querySelector(sel);
                        if (el.tagName === 'IMG') return el.complete && el.naturalWidth > 0;
                        return (el.data || []).length > 0 || el.querySelectorAll('.trace, .point').length > 0; }""",
                                          selector)
                    assert drawn, f"{tab}: {selector} is empty"
                page.wait_for_function("(sel) => document.querySelector(sel)?.innerText.trim().length > 0",
                                       arg=status, timeout=60_000)
                text = page.inner_text(status)
                assert "⚠️" not in text, f"{tab}: {text[:300]}"
                if tab == "Latents":  # the default compares two backgrounds, so that there is a shift to see
                    assert "with background none and video" in text, text[:300]
            # the theory figure draws TPC's InfoNCE term against its bound (Dreamer, which has none, is left out)
            assert "tpc: last value" in page.inner_text("#theory-status")
        finally:
            browser.close()


# ---------------------------------------------------------------------------------------- the tour
@pytest.fixture(scope="module")
def tour_server(tmp_path_factory, debug_checkpoints, debug_random_checkpoints, free_port):
    """Debug TPC, SPC and Dreamer on the standard background and under the random one, so every step has a
    figure to draw."""
    import shutil

    from app.__main__ import create, launch, shutdown

    root = tmp_path_factory.mktemp("e2e-tour")
    folder = root / "checkpoints"
    debug_checkpoints(folder, ("tpc", "spc", "dreamer"))
    for method, path in debug_random_checkpoints.items():
        shutil.copy2(path, folder / f"debug_{method}_random.safetensors")
    demo, ctx = create(folder, root / "runs", viser_port=free_port())
    port = free_port()
    launch(demo, ctx, "127.0.0.1", port)
    yield f"http://127.0.0.1:{port}/", ctx
    shutdown(demo, ctx)


def _checked(page, elem_id: str) -> str:
    """The label of the checked option of a Gradio radio group."""
    return page.evaluate(f"""() => {{ const i = document.querySelector('#{elem_id} input:checked');
        return i ? i.closest('label').innerText.trim() : null; }}""")


def test_tour_walks_every_step_and_opens_each_instrument(tour_server):
    sync_api = pytest.importorskip("playwright.sync_api", reason="the playwright Python package is missing")
    from app import tour

    url, ctx = tour_server
    tabs = {"rollout": "Live rollout", "latents": "Latents", "probes": "Probes", "curves": "Learning curves"}
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1300, "height": 2200})
            tick = time.time()
            page.goto(url)
            page.wait_for_selector("#tour-question")  # the tour is the first tab, shown on arrival
            ready = time.time() - tick
            assert ready < 10, f"the page took {ready:.1f} s to be ready"
            assert page.get_by_role("tab", name="Tour").get_attribute("aria-selected") == "true"
            for step in tour.STEPS:
                title = tour.TITLES[step.key]
                if _checked(page, "tour-step") != title:
                    page.click(f"#tour-step label:has-text('{title}')")
                page.wait_for_function(f"""() => document.querySelector('#tour-question')?.innerText
                    .includes({step.title!r})""", timeout=30_000)
                marks = list(step.claims) or ["InfoNCE term"]  # the theory step's verdict names its term
                page.wait_for_function("""(marks) => { const v = document.querySelector('#tour-verdict')?.innerText;
                    return v && v.includes('Measured') && marks.every(m => v.includes(m)); }""", arg=marks,
                                       timeout=180_000)
                if step.key == "c":  # probe reconstructions: an image
                    page.wait_for_selector("#tour-image img", timeout=180_000)
                else:
                    page.wait_for_selector("#tour-plot .js-plotly-plot", timeout=60_000)
                assert "⚠️" not in page.inner_text("#tour-caption"), f"step {step.key}: no figure"

                # the button opens the instrument tab with the step's settings
                settings = ctx_settings(ctx, step.key)
                page.click("#tour-open")
                tab = page.get_by_role("tab", name=tabs[step.tab])
                page.wait_for_function("""(name) => [...document.querySelectorAll('[role=tab]')].some(
                    t => t.innerText.trim() === name && t.getAttribute('aria-selected') === 'true')""",
                                       arg=tabs[step.tab], timeout=30_000)
                assert tab.get_attribute("aria-selected") == "true"
                for key, value in settings.items():
                    if key.endswith(("-background", "-split", "-color")):
                        page.wait_for_function(f"""(v) => {{ const i = document.querySelector('#{key} input:checked');
                            return i && i.closest('label').innerText.trim() === v; }}""", arg=value, timeout=30_000)
                    elif key.endswith(("-seed", "-steps")):
                        page.wait_for_function(f"""(v) => document.querySelector('#{key} input')?.value == v""",
                                               arg=value, timeout=30_000)
                    else:  # checkpoints: the dropdown shows each chosen checkpoint's label
                        wanted = value if isinstance(value, list) else [value]
                        names = [i.name for i in ctx.catalog.checkpoints() if i.path in wanted]
                        assert names, f"step {step.key}: {key} names no listed checkpoint"
                        for name in names:
                            page.wait_for_function(f"""(n) => document.querySelector('#{key}')?.innerText
                                .includes(n) || [...document.querySelectorAll('#{key} input')].some(
                                i => i.value.includes(n))""", arg=name, timeout=30_000)
                if step.tab == "curves":  # opening the tab draws the curves and the theory figure
                    page.wait_for_selector("#curves-plot .js-plotly-plot", timeout=60_000)
                    page.wait_for_selector("#theory-plot .js-plotly-plot", timeout=60_000)
                page.get_by_role("tab", name="Tour").click()
                page.wait_for_selector("#tour-question")
            # next / previous move through the steps
            page.click("#tour-prev")
            page.wait_for_function(f"""() => document.querySelector('#tour-question')?.innerText
                .includes({tour.STEPS[-2].title!r})""", timeout=30_000)
            page.click("#tour-next")
            page.wait_for_function(f"""() => document.querySelector('#tour-question')?.innerText
                .includes({tour.STEPS[-1].title!r})""", timeout=30_000)
        finally:
            browser.close()


def ctx_settings(ctx, key: str) -> dict:
    """What the step's button should set (the handler the page calls), without the tab."""
    from app import handlers as h

    values = dict(h.tour_settings(ctx, key))
    values.pop("tab")
    values.pop("note", None)
    return values
