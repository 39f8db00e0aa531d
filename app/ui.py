"""The Gradio page: the tour and six instrument tabs wired to :mod:`app.handlers`. Per-visitor values live in
``gr.State``.

Components carry ``elem_id`` s (``rollout-run``, ``latents-plot`` ...) for the browser tests.
"""

from __future__ import annotations

import re
import uuid
from typing import Any

import gradio as gr

from app import handlers as h
from app import tour
from app.catalog import AppError
from app.handlers import AppContext
from app.jobs import METHODS, PRESET_STEPS
from app.session import MAX_HORIZON, MAX_STEPS, OBSERVE, SPLITS, backgrounds
from app.viewer3d import COLOR_MODES

INTRO = """# TPC study app
Study agents trained with **Temporal Predictive Coding** (Nguyen et al., ICML 2021) and its baselines:
watch a policy act, compare imagination with reality, look at the latent space (2D here, 3D in the Viser
view) and at what probe decoders can reconstruct from it, and see how the reward weight λ4 matters. New here? The
**Tour** walks through the paper's claims, one figure and one measured verdict at a time."""

PROGRESS = gr.Progress()  # gradio fills in a per-request tracker for handlers declaring this default
# Every visitor shares the machine's cores: the analysis handlers (imagine, latents, probes, tour figures) take
# two slots between them, and live rollouts (which stream for as long as the episode lasts) two of their own.
HEAVY = {"concurrency_id": "analysis", "concurrency_limit": 2}
STREAMS = {"concurrency_id": "rollout", "concurrency_limit": 2}
#: The live frames arrive at their 64x64 size and are scaled up in the browser, crisp (scripts/bench_stream.py).
PAGE_CSS = "#rollout-frame img, #row-frame img { image-rendering: pixelated; }"
_HOST = re.compile(r"^[A-Za-z0-9.\-]+$")


def hostname(request: gr.Request | None) -> str:
    """The host name the visitor used for the page (for the Viser iframe), 127.0.0.1 if unusable."""
    host = (request.headers.get("host", "") if request is not None else "") or "127.0.0.1"
    name = host.rsplit(":", 1)[0] if host.count(":") == 1 else host
    return name if _HOST.match(name) else "127.0.0.1"


def _common(prefix: str, split: bool = True, background: str = "none") -> list[Any]:
    """Background, split, seed and steps controls of one tab."""
    out = [gr.Radio(list(backgrounds()), value=background, label="background", elem_id=f"{prefix}-background")]
    if split:
        out.append(gr.Radio(list(SPLITS), value="train", label="clip split", elem_id=f"{prefix}-split"))
    out.append(gr.Number(0, label="seed", precision=0, minimum=0, elem_id=f"{prefix}-seed"))
    out.append(gr.Number(0, label=f"steps (0 = whole episode, max {MAX_STEPS})", precision=0, minimum=0,
                         maximum=MAX_STEPS, elem_id=f"{prefix}-steps"))
    return out


def build(ctx: AppContext) -> gr.Blocks:
    """The page. Heavy work happens only when a visitor asks for it."""
    opts = h.choices(ctx)
    first = h.default_single(ctx.catalog.checkpoints())
    trio = h.default_trio(ctx.catalog.checkpoints())
    probe_trio = h.default_trio(ctx.catalog.checkpoints(), background=h.PROBE_BACKGROUND)
    scales = h.reward_scales(ctx)
    banner_text, banner_button = h.banner(ctx)
    with gr.Blocks(title="TPC study app", analytics_enabled=False) as demo:
        state = gr.State({})  # this visitor's token (Viser scenes) and training run id
        gr.Markdown(INTRO)
        with gr.Row():
            banner = gr.Markdown(banner_text, elem_id="banner")
            train_debug = gr.Button("Train a debug checkpoint (seconds)", variant="primary", scale=0,
                                    size="sm", min_width=260, visible=banner_button["visible"], elem_id="train-debug")
            refresh = gr.Button("↻ Refresh checkpoints", scale=0, size="sm", min_width=200, elem_id="refresh")
        with gr.Tabs(selected="tour") as tabs:
            with gr.Tab("Tour", id="tour", elem_id="tab-tour"):
                first_step = tour.STEPS[0]
                with gr.Row():
                    g_step = gr.Radio([(tour.TITLES[k], k) for k in tour.STEP_KEYS], value=first_step.key,
                                      label="step", elem_id="tour-step", scale=4)
                    g_prev = gr.Button("◀ previous", size="sm", scale=0, min_width=110, elem_id="tour-prev")
                    g_next = gr.Button("next ▶", size="sm", scale=0, min_width=110, elem_id="tour-next")
                g_question = gr.Markdown(tour.question_markdown(first_step), elem_id="tour-question")
                g_plot = gr.Plot(elem_id="tour-plot")
                g_image = gr.Image(label="truth, then each method's probe reconstruction", format="png",
                                   interactive=False, visible=False, elem_id="tour-image")
                g_caption = gr.Markdown(elem_id="tour-caption")
                g_verdict = gr.Markdown(elem_id="tour-verdict")
                g_open = gr.Button(first_step.button, variant="primary", elem_id="tour-open")
                g_status = gr.Markdown(elem_id="tour-status")
            with gr.Tab("Live rollout", id="rollout", elem_id="tab-rollout"):
                with gr.Row():
                    r_ckpt = gr.Dropdown(opts, value=first, label="checkpoint", elem_id="rollout-checkpoint",
                                         scale=3, allow_custom_value=True)
                    r_fps = gr.Slider(1, h.MAX_FPS, value=30, step=1, label="frames/s", elem_id="rollout-fps")
                with gr.Row():
                    r_common = _common("rollout")
                r_run = gr.Button("Run the policy", variant="primary", elem_id="rollout-run")
                r_status = gr.Markdown(elem_id="rollout-status")
                with gr.Row():
                    r_frame = gr.Image(label="live", format="png", height=300, width=300, interactive=False,
                                       elem_id="rollout-frame")
                    r_video = gr.Video(label="whole episode (H.264)", format="mp4", height=300, autoplay=True,
                                       loop=True, interactive=False, elem_id="rollout-video")
                gr.Markdown("### Side by side\nUp to 3 checkpoints of one task act on the same seed, background "
                            "and clip (the settings above), each as a single run of it would: e.g. TPC and Dreamer "
                            "under a natural video.")
                with gr.Row():
                    r_row = gr.Dropdown(opts, value=trio, multiselect=True, max_choices=h.MAX_ROW,
                                        allow_custom_value=True, label="checkpoints (1 to 3, one task)", scale=3,
                                        elem_id="row-checkpoints")
                    r_row_run = gr.Button("Run them side by side", elem_id="row-run")
                r_row_status = gr.Markdown(elem_id="row-status")
                with gr.Row():
                    r_row_frame = gr.Image(label="live, side by side", format="png", height=300,
                                           interactive=False, elem_id="row-frame")
                    r_row_video = gr.Video(label="the row (H.264)", format="mp4", height=300, autoplay=True,
                                           loop=True, interactive=False, elem_id="row-video")
            with gr.Tab("Imagined vs real", id="imagine", elem_id="tab-imagine"):
                i_ckpt = gr.Dropdown(opts, value=trio, multiselect=True, max_choices=3, allow_custom_value=True,
                                     label="checkpoints (up to 3, one task; the first one's policy acts)",
                                     elem_id="imagine-checkpoint")
                with gr.Row():
                    i_common = _common("imagine")
                with gr.Row():
                    i_start = gr.Slider(0, MAX_STEPS - OBSERVE, value=0, step=1, elem_id="imagine-start",
                                        label=f"start step (observes {OBSERVE} frames from here, then imagines)")
                    i_horizon = gr.Slider(1, MAX_HORIZON, value=10, step=1, label="horizon",
                                          elem_id="imagine-horizon")
                i_run = gr.Button("Imagine", variant="primary", elem_id="imagine-run")
                i_status = gr.Markdown(elem_id="imagine-status")
                i_grid = gr.Image(label="real, then per checkpoint: imagined through its probe (Dreamer: and "
                                  "its own decoder) | error", format="png",
                                  interactive=False, elem_id="imagine-grid")
                i_plot = gr.Plot(elem_id="imagine-plot")
            with gr.Tab("Latents", id="latents", elem_id="tab-latents"):
                l_ckpts = gr.Dropdown(opts, value=trio, multiselect=True, max_choices=3, allow_custom_value=True,
                                      label="checkpoints (up to 3, one task)", elem_id="latents-checkpoints")
                with gr.Row():
                    l_common = _common("latents", background="video")  # a shift to show
                    l_color = gr.Radio(list(COLOR_MODES), value="time", label="colour by",
                                       elem_id="latents-color")
                l_run = gr.Button("Show latents", variant="primary", elem_id="latents-run")
                l_status = gr.Markdown(elem_id="latents-status")
                l_plot = gr.Plot(elem_id="latents-plot")
                l_viser = gr.HTML(h.viewer_html(ctx, "pending"), elem_id="latents-viser")
            with gr.Tab("Probes", id="probes", elem_id="tab-probes"):
                p_ckpts = gr.Dropdown(opts, value=probe_trio, multiselect=True, max_choices=3,
                                      allow_custom_value=True, label="checkpoints (up to 3, one task)",
                                      elem_id="probes-checkpoints")
                with gr.Row():
                    p_common = _common("probes", split=False, background=h.PROBE_BACKGROUND)
                p_run = gr.Button("Reconstruct", variant="primary", elem_id="probes-run")
                p_status = gr.Markdown(elem_id="probes-status")
                p_grid = gr.Image(label="ground truth and probe reconstructions", format="png",
                                  interactive=False, elem_id="probes-grid")
            with gr.Tab("Reward weight", id="reward", elem_id="tab-reward"):
                w_scale = gr.Dropdown(scales, value=scales[0] if scales else None, label="reward weight λ4",
                                      allow_custom_value=True, elem_id="reward-scale")
                w_status = gr.Markdown(elem_id="reward-status")
                w_plot = gr.Plot(elem_id="reward-plot")
                gr.Markdown("### Train a short run\nA background `python -m tpc_core.train` run; its "
                            "checkpoint joins the lists when it is done.")
                with gr.Row():
                    t_preset = gr.Radio(list(PRESET_STEPS), value="debug", label="preset", elem_id="train-preset")
                    t_method = gr.Radio(list(METHODS), value="tpc", label="method", elem_id="train-method")
                    t_bg = gr.Radio(list(backgrounds()), value="none", label="background",
                                    elem_id="train-background")
                with gr.Row():
                    t_scale = gr.Number(1.0, label="λ4 (objective.scales.reward)", minimum=0,
                                        elem_id="train-scale")
                    t_steps = gr.Number(PRESET_STEPS["debug"][2], label="env steps", precision=0,
                                        elem_id="train-steps")
                    t_seed = gr.Number(0, label="seed", precision=0, minimum=0, elem_id="train-seed")
                t_run = gr.Button("Start training", variant="primary", elem_id="train-start")
                t_status = gr.Markdown(elem_id="train-status")
                timer = gr.Timer(1.0, active=False)
            with gr.Tab("Learning curves", id="curves", elem_id="tab-curves") as c_tab:
                c_ckpts = gr.Dropdown(opts, value=h.default_curves(ctx.catalog.checkpoints()), multiselect=True,
                                      max_choices=h.curves.MAX_CURVES, allow_custom_value=True,
                                      label=f"checkpoints (up to {h.curves.MAX_CURVES}, one task; seeds of one "
                                      "setting are averaged)", elem_id="curves-checkpoints")
                c_run = gr.Button("Plot", variant="primary", elem_id="curves-run")
                c_status = gr.Markdown(elem_id="curves-status")
                c_plot = gr.Plot(elem_id="curves-plot")
                gr.Markdown("### Theory: the InfoNCE terms against their bound log K\nWhat each run recorded over "
                            "training (cards of runs trained since the project kept this history).")
                c_theory_status = gr.Markdown(elem_id="theory-status")
                c_theory = gr.Plot(elem_id="theory-plot")

        lists = [r_ckpt, i_ckpt, l_ckpts, p_ckpts, w_scale, banner, train_debug, c_ckpts, r_row]  # h.REFRESHED's
        # ------------------------------------------------------------------ events
        def on_load(st: dict, request: gr.Request) -> tuple[dict, str]:
            st = dict(st or {})
            st.setdefault("token", uuid.uuid4().hex)
            return st, h.viewer_html(ctx, st["token"], hostname(request))

        demo.load(on_load, [state], [state, l_viser], api_visibility="private")
        demo.load(lambda: h.refresh(ctx), None, lists, api_visibility="private")  # what is on disk now
        refresh.click(lambda: h.refresh(ctx), None, lists, api_name="refresh")

        def rollout(checkpoint, background, split, seed, steps, fps):
            yield from h.rollout(ctx, checkpoint, background, split, seed, steps, fps)

        def rollout_row(checkpoints, background, split, seed, steps, fps):
            yield from h.rollout_row(ctx, checkpoints, background, split, seed, steps, fps)

        r_row_run.click(rollout_row, [r_row, *r_common, r_fps], [r_row_frame, r_row_status, r_row_video],
                        api_name="rollout_row", **STREAMS)
        r_run.click(rollout, [r_ckpt, *r_common, r_fps], [r_frame, r_status, r_video], api_name="rollout",
                    **STREAMS)

        def imagine(checkpoint, background, split, seed, steps, start, horizon, progress=PROGRESS):
            return h.imagine(ctx, checkpoint, background, split, seed, steps, start, horizon, progress)

        i_run.click(imagine, [i_ckpt, *i_common, i_start, i_horizon],
                    [i_grid, i_plot, i_status], api_name="imagine", **HEAVY)
        l_inputs = [state, l_ckpts, *l_common, l_color]

        def latents(st, checkpoints, background, split, seed, steps, color, progress=PROGRESS):
            return h.latents(ctx, (st or {}).get("token"), checkpoints, background, split, seed, steps, color,
                             progress)

        l_run.click(latents, l_inputs, [l_plot, l_status], api_name="latents", **HEAVY)
        for trigger in (l_common[0].change, l_color.change):  # switching the background or colour redraws
            trigger(latents, l_inputs, [l_plot, l_status], api_visibility="private", **HEAVY,
                    trigger_mode="always_last")

        def probes(checkpoints, background, seed, steps, progress=PROGRESS):
            return h.probes(ctx, checkpoints, background, seed, steps, progress)

        p_run.click(probes, [p_ckpts, *p_common], [p_grid, p_status], api_name="probes", **HEAVY)
        def reward_weight(scale):
            return h.reward_weight(ctx, scale)

        w_scale.change(reward_weight, [w_scale], [w_plot, w_status], api_name="reward_weight")
        demo.load(lambda s: h.reward_weight(ctx, s) if s else (gr.skip(), ""), [w_scale], [w_plot, w_status],
                  api_visibility="private")

        # ---- learning curves and theory: cheap (cards only), drawn when the tab opens or the selection changes
        def learning_curves(checkpoints):
            return h.learning_curves(ctx, checkpoints)

        def theory(checkpoints):
            return h.theory(ctx, checkpoints)

        c_run.click(learning_curves, [c_ckpts], [c_plot, c_status], api_name="curves")
        c_run.click(theory, [c_ckpts], [c_theory, c_theory_status], api_name="theory")
        for trigger in (c_tab.select, c_ckpts.change):
            trigger(learning_curves, [c_ckpts], [c_plot, c_status], api_visibility="private",
                    trigger_mode="always_last")
            trigger(theory, [c_ckpts], [c_theory, c_theory_status], api_visibility="private",
                    trigger_mode="always_last")

        # ---- tour: the figure of a step is computed when it is shown; its button opens the instrument tab
        controls = {"rollout-checkpoint": r_ckpt, "rollout-background": r_common[0], "rollout-split": r_common[1],
                    "latents-checkpoints": l_ckpts, "latents-background": l_common[0], "latents-split": l_common[1],
                    "latents-color": l_color, "probes-checkpoints": p_ckpts, "probes-background": p_common[0],
                    "probes-seed": p_common[1], "probes-steps": p_common[2], "curves-checkpoints": c_ckpts}

        def tour_step(key, progress=PROGRESS):
            return h.tour_step(ctx, key, progress)

        def tour_text(key):
            try:
                step = tour.step_of(key)
            except AppError as e:
                return h.warn(str(e)), gr.skip()
            return tour.question_markdown(step), gr.update(value=step.button)

        def tour_move(key, by):
            keys = tour.STEP_KEYS
            i = keys.index(key) if key in keys else 0
            return keys[min(max(i + by, 0), len(keys) - 1)]

        def tour_open(key):
            try:
                values = h.tour_settings(ctx, key)
            except AppError as e:
                return (gr.skip(),) * (1 + len(controls)) + (h.warn(str(e)),)
            tab, note = values.pop("tab"), values.pop("note", "")
            return (gr.Tabs(selected=tab), *[values.get(k, gr.skip()) for k in controls],
                    f"Opened the **{tab}** tab with this step's settings. {note}".strip())

        tour_outputs = [g_plot, g_image, g_caption, g_verdict, g_status]
        g_step.change(tour_text, [g_step], [g_question, g_open], api_visibility="private")
        g_step.change(tour_step, [g_step], tour_outputs, api_name="tour_step", **HEAVY,
                      trigger_mode="always_last")
        demo.load(tour_step, [g_step], tour_outputs, api_visibility="private", **HEAVY)
        g_prev.click(lambda k: tour_move(k, -1), [g_step], [g_step], api_visibility="private")
        g_next.click(lambda k: tour_move(k, 1), [g_step], [g_step], api_visibility="private")
        g_open.click(tour_open, [g_step], [tabs, *controls.values(), g_status], api_name="tour_open")

        def train(st, preset, method, background, reward_scale, steps, seed):
            return h.start_training(ctx, st, preset, method, background, reward_scale, steps, seed)

        t_run.click(train, [state, t_preset, t_method, t_bg, t_scale, t_steps, t_seed], [state, t_status, timer],
                    api_name="train")
        train_debug.click(lambda st: h.start_training(ctx, st, "debug", "tpc", "none", 1.0,
                                                      PRESET_STEPS["debug"][2], 0),
                          [state], [state, banner, timer], api_visibility="private")
        timer.tick(lambda st: h.poll_training(ctx, st), [state], [t_status, timer, *lists],
                   api_name="train_status")
        t_preset.change(lambda p: PRESET_STEPS.get(p, PRESET_STEPS["debug"])[2], [t_preset], [t_steps],
                        api_visibility="private")
    return demo
