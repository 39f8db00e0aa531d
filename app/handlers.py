"""Gradio event handlers as plain functions of an :class:`AppContext` and the inputs; no layout here.

Every handler validates what it receives (the page can be bypassed through the API), and turns any problem
into a message: a ``gr.Warning`` toast plus a status Markdown starting with ``⚠️``, never a traceback.
"""

from __future__ import annotations

import functools
import sys
import tempfile
import time
import traceback
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gradio as gr
import numpy as np

from app import curves, figures, tour, video
from app.catalog import AppError, Catalog, CheckpointInfo, as_list, check_choice, check_int, world_models_cover_more
from app.jobs import TrainJobs
from app.session import MAX_STEPS, Session
from app.viewer3d import COLOR_MODES, LatentViewer

MAX_FPS = 60
MAX_VIDEOS = 40  # rollout videos kept on disk (oldest removed first)
TRIO = ("tpc", "spc", "dreamer")


@dataclass
class AppContext:
    """What the handlers share; every field is safe to use from many visitors at once."""

    catalog: Catalog
    session: Session
    jobs: TrainJobs
    viewer: LatentViewer | None = None
    video_dir: Path = field(default_factory=lambda: Path(tempfile.mkdtemp(prefix="tpc-app-videos-")))
    tour_data: tour.TourData | None = None  # the claims behind the tour (default: of ``catalog``'s folder)

    def __post_init__(self) -> None:
        if self.tour_data is None:
            self.tour_data = tour.TourData(self.catalog)


def warn(message: str) -> str:
    """Show ``message`` as a toast (when inside a request) and return it as a status line."""
    gr.Warning(message)
    return f"⚠️ {message}"


def friendly(n_outputs: int, status_index: int = -1) -> Callable:
    """Wrap a handler so that an :class:`AppError` (or a bug) becomes a warning in its status output and
    ``gr.skip()`` for the other outputs (they keep what they showed)."""

    def wrap(fn: Callable) -> Callable:
        @functools.wraps(fn)
        def inner(*args: Any, **kwargs: Any) -> Any:
            try:
                return fn(*args, **kwargs)
            except AppError as e:
                message = warn(str(e))
            except Exception as e:  # noqa: BLE001 - a bug must not leave the page hanging
                traceback.print_exc(file=sys.stderr)
                message = warn(f"internal error ({type(e).__name__}: {e}); see the server log")
            out = [gr.skip()] * n_outputs
            out[status_index] = message
            return tuple(out) if n_outputs > 1 else out[0]

        return inner

    return wrap


def reporter(progress: Any) -> Callable[[str], None] | None:
    """Turn a ``gr.Progress`` into the session's progress callback (a bar that fills as stages pass)."""
    if progress is None:
        return None
    done = [0]

    def say(what: str) -> None:
        done[0] += 1
        progress(1 - 0.7 ** done[0], desc=what)

    return say


# ---------------------------------------------------------------------------------------- checkpoints
def choices(ctx: AppContext) -> list[tuple[str, str]]:
    return [(i.label, i.path) for i in ctx.catalog.checkpoints()]


def _trio_rank(method: str) -> int:
    return TRIO.index(method) if method in TRIO else len(TRIO)


def _in_subfolder(info: CheckpointInfo) -> bool:
    """Seeds and ablations live in subfolders; the shipped set is the top level."""
    return "/" in info.name


#: The background the Probes tab opens on (and prefers checkpoints trained under): the probe demonstration.
PROBE_BACKGROUND = "random"


def default_single(infos: list[CheckpointInfo]) -> str | None:
    """The most trained checkpoint of the top level (then of subfolders); ties go to TRIO's order (TPC first),
    then to the first listed."""
    return min(infos, key=lambda i: (_in_subfolder(i), -i.env_steps, _trio_rank(i.method))).path if infos else None


def default_trio(infos: list[CheckpointInfo], background: str | None = None) -> list[str]:
    """One checkpoint per method of TRIO on the task of the first match, trained under the same background where
    one is (``background``, else the first match's), and in one regime where it can: agents trained online, or
    world models trained on fixed episodes, whichever covers more of TRIO there (ties: online); then top level
    before sub-folders, most trained first. The Probes tab asks for ``random``, where the models show what TPC,
    SPC and Dreamer keep of the agent and of the background."""
    ranked = sorted(infos, key=lambda i: (background is not None and i.background != background,
                                          _trio_rank(i.method), i.world_model_only, _in_subfolder(i),
                                          -i.env_steps))
    if not ranked:
        return []
    task, background = ranked[0].task, background or ranked[0].background
    same = [i for i in ranked if i.task == task and i.background == background and i.method in TRIO]
    regime = world_models_cover_more(same, TRIO)
    picked: dict[str, str] = {}
    # stable sorts: keep the ranking within the background, then the regime
    for info in sorted(ranked, key=lambda i: (i.background != background, i.world_model_only != regime)):
        if info.task == task and info.method not in picked:
            picked[info.method] = info.path
    return [picked[m] for m in sorted(picked, key=_trio_rank)][:3]


def banner(ctx: AppContext) -> tuple[str, Any]:
    """The top status line and whether to offer the 'train a debug checkpoint' button."""
    infos, problems = ctx.catalog.scan()
    missing = ctx.catalog.missing_message()
    if missing:
        return f"⚠️ {missing}", gr.update(visible=True)
    text = f"{len(infos)} checkpoint(s) in `{ctx.catalog.checkpoint_dir}`"
    if ctx.catalog.runs_dir is not None:
        text += f" and `{ctx.catalog.runs_dir}`"
    if problems:
        text += ". ⚠️ Skipped: " + "; ".join(problems)
    return text + ".", gr.update(visible=False)


#: What :func:`refresh` returns, in order (the page wires its components in this order).
REFRESHED = ("rollout-checkpoint", "imagine-checkpoint", "latents-checkpoints", "probes-checkpoints", "reward-scale",
             "banner", "train-debug", "curves-checkpoints", "row-checkpoints")


def refresh(ctx: AppContext) -> tuple:
    """New choices for every checkpoint list, the reward weights, and the banner (in :data:`REFRESHED`'s order)."""
    infos = ctx.catalog.checkpoints()
    opts = [(i.label, i.path) for i in infos]
    single = gr.update(choices=opts, value=default_single(infos))
    multi = gr.update(choices=opts, value=default_trio(infos))
    probes = gr.update(choices=opts, value=default_trio(infos, background=PROBE_BACKGROUND))
    scales = reward_scales(ctx)
    return (single, multi, multi, probes, gr.update(choices=scales, value=scales[0] if scales else None),
            *banner(ctx), gr.update(choices=opts, value=default_curves(infos)), multi)


# ---------------------------------------------------------------------------------------- 1. rollout
def _steps(ctx: AppContext, path: str, steps: Any) -> int:
    """0 means the checkpoint's own episode length (capped at MAX_STEPS)."""
    steps = check_int(steps, 0, MAX_STEPS, "steps")
    return steps or ctx.session.episode_steps(path)


def _streaming(fn: Callable[..., Iterator[tuple[Any, str, Any]]]) -> Callable[..., Iterator[tuple[Any, str, Any]]]:
    """A streaming handler whose errors end the stream with one (skip, warning, skip) update: the visitor's
    mistakes as they are, anything else as an internal error (the traceback to the server log)."""

    @functools.wraps(fn)
    def run(*args: Any) -> Iterator[tuple[Any, str, Any]]:
        try:
            yield from fn(*args)
        except AppError as e:
            yield gr.skip(), warn(str(e)), gr.skip()
        except Exception as e:  # noqa: BLE001
            traceback.print_exc(file=sys.stderr)
            yield gr.skip(), warn(f"internal error ({type(e).__name__}: {e}); see the server log"), gr.skip()

    return run


class Paced:
    """``items`` at most ``fps`` per second (the page's frame rate), on a schedule fixed at the first item, so a
    slow frame is caught up and the rate does not drift; :meth:`rate` is the rate the frames went out at."""

    def __init__(self, items: Iterator[Any], fps: int) -> None:
        self.items, self.fps, self.times = items, fps, []

    def __iter__(self) -> Iterator[Any]:
        for k, item in enumerate(self.items):
            if self.times:
                wait = self.times[0] + k / self.fps - time.time()
                if wait > 0:
                    time.sleep(wait)
            self.times.append(time.time())
            yield item

    def rate(self, frames: int, unit: str = "frames") -> str:
        """``streamed N frames in S s (R frames/s, asked F)``, from the first frame out to the last."""
        span = self.times[frames - 1] - self.times[0] if frames > 1 else 0.0
        rate = (frames - 1) / span if span > 0 else float("nan")
        return f"streamed {frames} {unit} in {span:.1f} s ({rate:.1f} {unit}/s, asked {self.fps})"


def _unless_repeated(frame: np.ndarray, previous: np.ndarray | None) -> Any:
    """``frame``, or no update where it equals the one on the page: Gradio writes a repeated image to the same
    cache file again, in place, while the page may still be reading it (a truncated response)."""
    return gr.skip() if previous is not None and np.array_equal(frame, previous) else frame


def _episode_video(ctx: AppContext, frames: np.ndarray, fps: int) -> str:
    """An H.264 video of ``frames`` in the app's video folder (the oldest pruned)."""
    out = ctx.video_dir / f"rollout-{uuid.uuid4().hex[:10]}.mp4"
    video.write_mp4(frames, out, fps=fps)
    _prune(ctx.video_dir)
    return str(out)


@_streaming
def rollout(ctx: AppContext, path: Any, background: Any, split: Any, seed: Any, steps: Any, fps: Any
            ) -> Iterator[tuple[Any, str, Any]]:
    """Stream frames (image, status, None) while the policy acts, then (last frame, summary, video)."""
    ctx.catalog.info(path)
    fps = check_int(fps, 1, MAX_FPS, "fps")
    n = _steps(ctx, path, steps)
    frames: list[np.ndarray] = []
    episode = None
    paced = Paced(ctx.session.stream_rollout(path, background, split, seed, n), fps)
    for item in paced:
        if not hasattr(item, "t"):
            episode = item
            break
        # the 64x64 frame itself: the page scales it up, pixelated (PAGE_CSS); the upscaled 256x256 PNG cost
        # about twice as much to encode (scripts/bench_stream.py)
        shown = _unless_repeated(item.obs, frames[-1] if frames else None)
        frames.append(item.obs)
        yield shown, f"step {item.t}/{n} · reward so far **{item.total:.1f}**", None
    out = _episode_video(ctx, episode.obs, fps)
    yield episode.obs[-1], f"return **{episode.ret:.1f}** over {episode.steps} steps · {paced.rate(len(frames))}", out


MAX_ROW = 3  # checkpoints acting side by side


def side_by_side(frames: Sequence[np.ndarray], gap: int = 4) -> np.ndarray:
    """Frames ``(H, W, 3)`` of one step, one per checkpoint, next to each other with a white gap."""
    h = frames[0].shape[0]
    parts: list[np.ndarray] = []
    for k, f in enumerate(frames):
        if k:
            parts.append(np.full((h, gap, 3), 255, np.uint8))
        parts.append(np.asarray(f))
    return np.concatenate(parts, axis=1)


@_streaming
def rollout_row(ctx: AppContext, paths: Any, background: Any, split: Any, seed: Any, steps: Any, fps: Any
                ) -> Iterator[tuple[Any, str, Any]]:
    """Up to :data:`MAX_ROW` checkpoints of one task acting on the same seed, background and clip, each in its own
    environment (so each one's episode is the one a single run of it gives): their frames side by side as they
    stream, with each one's running return, then one H.264 video of the row."""
    infos = ctx.catalog.infos(paths, 1, MAX_ROW)
    tasks = sorted({i.task for i in infos})
    if len(tasks) > 1:
        raise AppError(f"side by side, the checkpoints must share one task; these are of {', '.join(tasks)}")
    fps = check_int(fps, 1, MAX_FPS, "fps")
    n = _steps(ctx, infos[0].path, steps)
    streams = [ctx.session.stream_rollout(i.path, background, split, seed, n) for i in infos]
    names = [i.name for i in infos]
    frames: list[np.ndarray] = []
    episodes: list[Any] = [None] * len(infos)
    paced = Paced(zip(*streams, strict=True), fps)
    try:
        for items in paced:
            if not hasattr(items[0], "t"):  # every stream ends with its episode, after the same steps
                episodes = list(items)
                break
            row = side_by_side([item.obs for item in items])
            shown = _unless_repeated(row, frames[-1] if frames else None)
            frames.append(row)
            totals = " · ".join(f"{name} **{item.total:.1f}**" for name, item in zip(names, items, strict=True))
            yield shown, f"step {items[0].t}/{n} · reward so far: {totals}", None
    finally:
        for stream in streams:
            stream.close()
    row = np.stack([side_by_side(list(obs)) for obs in zip(*(e.obs for e in episodes), strict=True)])
    out = _episode_video(ctx, row, fps)
    returns = " · ".join(f"{name} **{e.ret:.1f}**" for name, e in zip(names, episodes, strict=True))
    yield row[-1], f"returns over {episodes[0].steps} steps: {returns} · {paced.rate(len(frames), 'rows')}", out


def _prune(folder: Path) -> None:
    files = sorted(folder.glob("rollout-*.mp4"), key=lambda p: p.stat().st_mtime)
    for f in files[:-MAX_VIDEOS]:
        f.unlink(missing_ok=True)


# ---------------------------------------------------------------------------------------- 2. imagination
@friendly(3)
def imagine(ctx: AppContext, paths: Any, background: Any, split: Any, seed: Any, steps: Any, start: Any,
            horizon: Any, progress: Any = None) -> tuple[Any, Any, str]:
    """Rows: real, then one block per checkpoint (imagined through its probe, Dreamer's also through its own
    decoder, and the probe row's error); a figure of latent and reward errors; a status line."""
    infos = ctx.catalog.infos(as_list(paths))
    n = _steps(ctx, infos[0].path, steps)
    runs = ctx.session.imagination([i.path for i in infos], background, split, seed, n, start, horizon,
                                   reporter(progress))
    rows, labels = [runs[0].real], ["real"]
    for im in runs:
        rows.append(im.imagined)
        labels.append(f"{im.method}: probe")
        if im.decoded is not None:
            rows.append(im.decoded)
            labels.append(f"{im.method}: own decoder")
        rows.append(video.error_image(im.real, im.imagined))
        labels.append(f"{im.method}: error")
    picture = video.with_row_labels(video.grid(rows, factor=2), labels)
    first = runs[0]
    per = " · ".join(f"{im.method}: latent error at the last step {im.latent_nmse[-1]:.2f} of the code variance, "
                     f"reward error {np.abs(im.imagined_reward - im.real_reward).mean():.3f}/step" for im in runs)
    status = (f"observed steps {first.start}-{first.first - 1}, then imagined {len(first.real)} steps with the "
              f"recorded actions of {infos[0].method}'s episode · {per}")
    return picture, figures.imagination_figure(runs), status


# ---------------------------------------------------------------------------------------- 3. latents
def viewer_html(ctx: AppContext, token: str, hostname: str = "127.0.0.1") -> str:
    if ctx.viewer is None:
        return "<p>The 3D view is off (no Viser server).</p>"
    url = ctx.viewer.url(token, hostname)
    return (f'<iframe id="viser-frame" src="{url}" title="Latent space (Viser)" '
            'style="width:100%;height:520px;border:1px solid #ddd;border-radius:8px"></iframe>')


@friendly(2)
def latents(ctx: AppContext, token: Any, paths: Any, background: Any, split: Any, seed: Any, steps: Any,
            color: Any, progress: Any = None) -> tuple[Any, str]:
    """2D PCA figure, the 3D scene pushed to this session's Viser clients, and the shift per method."""
    color = check_choice(color, COLOR_MODES, "colour")
    infos = ctx.catalog.infos(as_list(paths))
    n = _steps(ctx, infos[0].path, steps)
    study = ctx.session.latents([i.path for i in infos], background, split, seed, n, reporter(progress))
    if ctx.viewer is not None and isinstance(token, str) and token:
        ctx.viewer.show(token, study, color)
    table = "\n".join(f"| {m.method} | {m.sensitivity:.3f} | {m.label} |" for m in study.methods)
    status = (f"Same {study.steps} states seen with background `none` and `{study.background}` "
              f"(driven by {infos[0].method}'s policy). **Shift ratio**: distance a code moves when only the "
              f"background changes, over the typical distance between two states (0 = ignores it).\n\n"
              f"| method | shift | checkpoint |\n|---|---|---|\n{table}")
    return figures.latent_figure(study, color), status


# ---------------------------------------------------------------------------------------- 4. probes
@friendly(2)
def probes(ctx: AppContext, paths: Any, background: Any, seed: Any, steps: Any, progress: Any = None
           ) -> tuple[Any, str]:
    """Ground truth and each method's probe reconstruction of a held-out episode, with region errors."""
    infos = ctx.catalog.infos(as_list(paths))
    n = _steps(ctx, infos[0].path, steps)
    study = ctx.session.probes([i.path for i in infos], background, seed, n, reporter(progress))
    picture = video.grid([study.truth, *[r.recon for r in study.rows]], factor=2)
    picture = video.with_row_labels(picture, ["truth", *[r.method for r in study.rows]])
    table = "\n".join(f"| {r.method} | {r.foreground:.4f} | {r.background:.4f} | {r.mse:.4f} | {r.label} |"
                      for r in study.rows)
    shown = (f"an episode of {study.driver}'s policy recorded on the standard background and rendered under "
             f"`{background}` (test clips; the kind of frames the shipped probes were fitted on)"
             if study.rerendered else f"a held-out episode of {study.driver}'s policy (test clips)")
    status = (f"Probe decoders fitted after training on detached latents (`{background}` background, train "
              f"clips), shown on {shown}; the agent covers "
              f"{100 * study.foreground_fraction:.0f}% of the pixels. Columns: steps "
              f"{', '.join(map(str, study.steps))}.\n\n| method | foreground MSE | background MSE | "
              f"frame MSE | checkpoint |\n|---|---|---|---|---|\n{table}")
    return picture, status


# ---------------------------------------------------------------------------------------- 5. reward weight
def reward_scales(ctx: AppContext) -> list[str]:
    values = sorted({i.reward_scale for i in ctx.catalog.checkpoints() if np.isfinite(i.reward_scale)})
    return [f"{v:g}" for v in values]


def _return_cell(info: CheckpointInfo) -> str:
    if info.world_model_only:
        return "world model only"
    return "—" if info.last_return is None else f"{info.last_return:.1f}"


@friendly(2)
def reward_weight(ctx: AppContext, scale: Any) -> tuple[Any, str]:
    """The checkpoints trained with reward weight ``scale`` and the return-vs-weight figure."""
    infos = ctx.catalog.checkpoints()
    if not infos:
        raise AppError(ctx.catalog.missing_message() or "no checkpoints")
    value = float(check_choice(scale, reward_scales(ctx), "reward weight λ4"))
    picked = [i for i in infos if i.reward_scale == value]
    rows = "\n".join(f"| {i.method} | {i.task} | {i.background} | {i.env_steps} | "
                     f"{_return_cell(i)} | {i.name} |" for i in picked)
    status = (f"{reward_weight_pairs(ctx)}\n\n**λ4 = {value:g}**: {len(picked)} checkpoint(s)\n\n| method | task | "
              f"background | env steps | last eval return | name |\n|---|---|---|---|---|---|\n{rows}")
    return figures.reward_figure(infos, value), status


def reward_weight_pairs(ctx: AppContext) -> str:
    """The tab's answer: each setting trained at several λ4, side by side (final policies, mean ± std over seeds,
    n, both clip splits) with the measured verdict (:mod:`tpc_core.results.reward_weight`)."""
    from tpc_core.results.evaluation import RESULTS, load_results
    from tpc_core.results.reward_weight import EFFECTS, load_effects, markdown, weight_groups

    groups = weight_groups(ctx.catalog.checkpoint_dir, load_results(RESULTS), load_effects(EFFECTS))
    return ("### What the reward weight does\nThe same setting at each λ4, final policies (many-episode evaluations "
            "where recorded, else the last evaluation of the card):\n\n" + markdown(groups))


def start_training(ctx: AppContext, state: Any, preset: Any, method: Any, background: Any, scale: Any,
                   steps: Any, seed: Any) -> tuple[Any, str, Any]:
    """Launch a run; returns (session state with its id, status, timer update)."""
    state = dict(state) if isinstance(state, dict) else {}
    try:
        job_id = ctx.jobs.start(preset, method, background, scale, steps, seed)
    except AppError as e:
        return state, warn(str(e)), gr.skip()
    state["job"] = job_id
    return state, f"started training run `{job_id}` ({preset}, {method}, background {background}, λ4={scale})", \
        gr.Timer(active=True)


def poll_training(ctx: AppContext, state: Any) -> tuple:
    """Progress of this session's run; when it ends, stop the timer and refresh the checkpoint lists."""
    job_id = state.get("job") if isinstance(state, dict) else None
    skip = (gr.skip(),) * len(REFRESHED)
    if not job_id:
        return ("", gr.Timer(active=False), *skip)
    try:
        st = ctx.jobs.status(job_id)
    except AppError as e:
        return (warn(str(e)), gr.Timer(active=False), *skip)
    if st.state == "running":
        bar = "█" * int(20 * st.fraction) + "░" * (20 - int(20 * st.fraction))
        ret = "" if st.last_return is None else f" · last return {st.last_return:.1f}"
        progress = f"`{bar}` {st.message}{ret}"  # shown in the train tab and in the banner
        banner_at = REFRESHED.index("banner")
        return (progress, gr.Timer(active=True), *skip[:banner_at], progress, *skip[banner_at + 1:])
    message = st.message if st.state == "done" else warn(st.message)
    return (message, gr.Timer(active=False), *refresh(ctx))


# ---------------------------------------------------------------------------------------- 6. learning curves
@friendly(2)
def learning_curves(ctx: AppContext, paths: Any) -> tuple[Any, str]:
    """Evaluation return against env steps of the selected checkpoints (mean and spread over seeds of one
    setting), beside Dreamer's published curve on the task."""
    return curves.learning_curves(ctx.catalog, as_list(paths))


@friendly(2)
def theory(ctx: AppContext, paths: Any) -> tuple[Any, str]:
    """The TPC family's InfoNCE terms over training against their log K bounds. Where none of the selected
    checkpoints recorded them (Dreamer has no such term; older cards no history), the figure shows the listed
    TPC-family checkpoints that did (:func:`tour.theory_paths`) and says so, so the view is never empty while
    the listing can draw it."""
    fig, status = curves.theory(ctx.catalog, as_list(paths))  # checks the selection
    if any(curves.records_infonce(ctx.catalog.card(p)) for p in as_list(paths)):
        return fig, status
    others = [p for p in tour.theory_paths(ctx.catalog.checkpoints(), ctx.catalog) if p not in as_list(paths)]
    if not others:
        return fig, status
    fig, drawn = curves.theory(ctx.catalog, others)
    names = ", ".join(ctx.catalog.info(p).name for p in others)
    return fig, f"{status}\n\nShown instead, the listed checkpoints that recorded them ({names}): {drawn}"


def default_curves(infos: list[CheckpointInfo]) -> list[str]:
    """What the Learning curves tab opens on: the default checkpoint and its seeds (``seeds/``), and the other
    methods of TRIO on the same task and background (top level only: sub-folders hold variants)."""
    if not infos:
        return []
    first = next(i for i in infos if i.path == default_single(infos))
    same = [i for i in infos if i.task == first.task and i.background == first.background
            and not i.world_model_only and i.method in TRIO and i.reward_scale == first.reward_scale
            and (not _in_subfolder(i) or (i.method == first.method and i.name.startswith("seeds/")))]
    same.sort(key=lambda i: (_trio_rank(i.method), i.name))
    return [i.path for i in same][:curves.MAX_CURVES]


# ---------------------------------------------------------------------------------------- 0. tour
@friendly(5, status_index=4)
def tour_step(ctx: AppContext, key: Any, progress: Any = None) -> tuple[Any, Any, str, str, str]:
    """One step of the tour: (plot, image, caption, verdict, status), the plot or the image shown."""
    say = reporter(progress)
    if say is not None:
        say("computing the figure")

    def probe_grid(paths: list[str], background: str = "random") -> tuple[Any, str]:  # the Probes tab's figure
        return probes.__wrapped__(ctx, paths, background, 0, tour.TOUR_PROBE_STEPS, progress)  # AppErrors stay

    shown = tour.show(ctx.catalog, ctx.tour_data, key, probe_grid)
    plot = gr.update(value=shown.figure, visible=True) if shown.figure is not None else gr.update(visible=False)
    image = gr.update(value=shown.image, visible=True) if shown.image is not None else gr.update(visible=False)
    return plot, image, shown.caption, shown.verdict, ""


def tour_settings(ctx: AppContext, key: Any) -> dict[str, Any]:
    """The tab and control values the step's button opens (see :func:`app.tour.settings`); AppError on bad
    input or when nothing listed can reproduce the step."""
    return tour.settings(ctx.catalog, key)

