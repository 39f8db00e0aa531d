"""The guided tour: one step per claim of the paper, each with its question, a figure computed from the
checkpoints the app lists, the measured verdict of :mod:`tpc_core.results.claims` (n and spread included,
whether or not the claim holds at this scale), and the instrument tab and settings that reproduce it.

Figures and verdicts are computed when a visitor opens a step (never while the page loads) and cached until
the checkpoints on disk change. The verdicts and the return figures read the same numbers: the final
returns :func:`tpc_core.results.claims.final_returns` collects (the many-episode evaluations of
``assets/evaluation.json`` where current, else the card's last evaluation).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import plotly.graph_objects as go

from app.catalog import AppError, Catalog, CheckpointInfo, world_models_cover_more
from app.curves import records_infonce, theory, theory_summary
from app.figures import _style
from tpc_core.results import claims as claims_mod
from tpc_core.results.evaluation import RESULTS, current, load_results

RANDOM_RETURN = 73.0  # cartpole swingup under random actions (claims.py --random-return)
LEARNED = (1 + claims_mod.MARGIN) * RANDOM_RETURN
TOUR_PROBE_STEPS = 200  # agent steps of the probe episode step (c) reconstructs (the Probes tab's 'steps')
PROJECT_CHECKPOINTS = claims_mod.ROOT / "checkpoints"


@dataclass(frozen=True)
class Step:
    """One claim of the paper: what to ask, which claims rows answer it, which tab reproduces it."""

    key: str
    title: str
    question: str
    claims: tuple[str, ...]  # prefixes of the rows of tpc_core.results.claims.claims() shown as the verdict
    tab: str  # the id of the instrument tab the button opens
    button: str


STEPS: tuple[Step, ...] = (
    Step("a", "Standard background",
         "On the plain DeepMind Control background, does TPC, which never reconstructs a pixel, learn as well as "
         "Dreamer, which reconstructs every one? The paper finds them level on the standard tasks.",
         ("(a)",), "rollout", "Watch TPC's policy (Live rollout)"),
    Step("b", "Natural video",
         "When the background plays natural video, reconstruction spends its capacity on the video. Does TPC "
         "stay robust where Dreamer's return falls, on clips it never saw in training?",
         ("(b)",), "latents", "See the latents move when the video starts (Latents)"),
    Step("c", "Random background: what a latent keeps",
         "With a new random background every step, only the agent is predictable in time. A probe decoder "
         "fitted to each frozen latent shows what it kept: TPC the agent, Dreamer the background.",
         ("(c)",), "probes", "Open the probes (Probes)"),
    Step("d", "Ablations",
         "TPC combines a temporal term with static predictive coding (SPC). Does SPC alone learn to act, and "
         "does the latent map collapse without SPC?",
         ("(d)",), "latents", "Compare TPC and SPC latents (Latents)"),
    Step("e", "Random background, trained online; a separate reward",
         "Trained online under the random background, the paper reports that only TPC performs. And only TPC "
         "still learns when its reward head is trained on detached codes, so the codes alone carry the task.",
         ("(e)", "(f)"), "rollout", "Watch the random-background policy (Live rollout)"),
    Step("theory", "Theory: what TPC may discard",
         "TPC maximises a lower bound on the mutual information between consecutive latents given the action. "
         "What an optimal TPC encoder discards is temporally unpredictable, so it cannot help predict future "
         "rewards either (paper sec. 3.2): it is provably irrelevant to the task. A predictable distractor "
         "may be kept: measured along a dial from a smooth video to a random frame per step.",
         (), "curves", "Open the dial's probes, else the learning curves and the bound"),
)
STEP_KEYS = tuple(s.key for s in STEPS)
TITLES = {s.key: f"{s.key}) {s.title}" if s.key != "theory" else s.title for s in STEPS}


def step_of(key: Any) -> Step:
    for s in STEPS:
        if s.key == key:
            return s
    raise AppError(f"tour step must be one of: {', '.join(STEP_KEYS)} (got {key!r})")


def question_markdown(step: Step) -> str:
    return f"### {TITLES[step.key]}\n{step.question}"


# ------------------------------------------------------------------------------------------- the numbers
class TourData:
    """The claims rows and final returns of the listed checkpoints, recomputed when the listing changes.

    ``analysis`` and ``quality`` (the random-background probe studies) describe the project's own
    checkpoints, so they are read only when the app shows that folder; elsewhere claim (c) reads "not measured"
    unless given."""

    def __init__(self, catalog: Catalog, analysis: Path | None = None, quality: Path | None = None,
                 evaluation: Path | None = None):
        own = catalog.checkpoint_dir.resolve() == PROJECT_CHECKPOINTS.resolve()
        missing = Path("/nonexistent/tour")
        self.catalog = catalog
        self.analysis = analysis or (claims_mod.ANALYSIS if own else missing)
        self.quality = quality or (claims_mod.PROBE_QUALITY if own else missing)
        self.dial = claims_mod.dial.PROBES if own else missing  # the dial's probe reports (claim (g))
        self.evaluation = evaluation or RESULTS
        self._lock = threading.Lock()
        self._key: tuple | None = None
        self._value: dict[str, Any] = {}

    def _signature(self) -> tuple:
        infos = self.catalog.checkpoints()
        try:
            stamp = self.evaluation.stat().st_mtime_ns
        except OSError:
            stamp = 0
        return tuple((i.path, i.env_steps, i.eval_returns) for i in infos) + (stamp,)

    def get(self) -> dict[str, Any]:
        """``{"rows": [(claim, numbers, verdict)], "returns": {name: {(method, background): [(ret, n)]}},
        "dial": [DialPoint]}`` (the dial's points: :mod:`tpc_core.results.dial`)."""
        key = self._signature()
        with self._lock:
            if key != self._key:
                folder = self.catalog.checkpoint_dir
                results = load_results(self.evaluation)
                returns = claims_mod.returns_by_setting(folder, results)
                points = claims_mod.dial_points_of(folder, self.dial)
                rows = claims_mod.claims(folder, self.analysis, RANDOM_RETURN, results, self.quality, returns,
                                         self.dial, points)
                # sweeps/ablations.toml: TPC without SPC, beside the ablations the claims leave out
                returns["ablations"] = claims_mod.final_returns(folder / "ablations", results, negatives="batch")
                self._value = {"rows": rows, "returns": returns, "dial": points}
                self._key = key
            return self._value


def verdict_markdown(rows: Sequence[tuple[str, str, str]], prefixes: Sequence[str]) -> str:
    """The claims rows of one step: claim, measured numbers, verdict (from scripts/claims.py)."""
    picked = [r for r in rows if r[0].startswith(tuple(prefixes))]
    if not picked:
        return ""
    lines = [f"- **{v}** · {c}: {t}" for c, t, v in picked]
    return ("**Measured verdict** (`python scripts/claims.py`; final policies' returns, mean ± std over seeds, n "
            "seeds):\n" + "\n".join(lines))


# ------------------------------------------------------------------------------------------- figures
def returns_figure(bars: Sequence[tuple[str, str, list[tuple[float, int]] | None]], title: str,
                   line: tuple[float, str] | None = None) -> go.Figure:
    """Grouped bars of final returns: ``bars`` = ``[(x label, series, runs)]``, each bar the mean over seeds
    with the seeds as dots; runs that do not exist yet are named on the axis as 'not trained'."""
    fig = go.Figure()
    series = list(dict.fromkeys(s for _, s, _ in bars))
    colors = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728"]
    for k, name in enumerate(series):
        items = [(x, runs) for x, s, runs in bars if s == name]
        xs = [x if runs else f"{x} (not trained)" for x, runs in items]
        means = [float(np.mean([r for r, _ in runs])) if runs else 0.0 for _, runs in items]
        stds = [float(np.std([r for r, _ in runs])) if runs and len(runs) > 1 else 0.0 for _, runs in items]
        ns = [len(runs) if runs else 0 for _, runs in items]
        fig.add_trace(go.Bar(x=xs, y=means, name=name, marker_color=colors[k % len(colors)],
                             error_y=dict(type="data", array=stds, visible=True),
                             text=[f"{m:.0f} (n={n})" if n else "" for m, n in zip(means, ns, strict=True)],
                             textposition="outside", offsetgroup=str(k)))
        dots_x = [x for x, (_, runs) in zip(xs, items, strict=True) for _ in (runs or [])]
        dots_y = [r for _, runs in items for r, _ in (runs or [])]
        if dots_x:
            fig.add_trace(go.Scatter(x=dots_x, y=dots_y, mode="markers", name=f"{name}: seeds",
                                     marker=dict(color="black", size=6, symbol="circle-open"), offsetgroup=str(k),
                                     showlegend=False))
    if line is not None:
        fig.add_hline(y=line[0], line=dict(dash="dot", color="gray"), annotation_text=line[1],
                      annotation_position="top left")
    fig.update_layout(title=title, yaxis_title="final return", barmode="group",
                      showlegend=len(series) > 1)
    if not any(runs for _, _, runs in bars):
        fig.add_annotation(text="none of these runs is trained yet", showarrow=False, x=0.5, y=0.5,
                           xref="paper", yref="paper")
    return _style(fig, 400)


def evaluated_return(info: CheckpointInfo, results: dict[str, dict]) -> float:
    """What a checkpoint's policy returns: its final-policy evaluation over many episodes where
    ``assets/evaluation.json`` holds one for this very file (on the card's evaluation split), else the card's last
    evaluation; -inf for a world model trained without behaviour (no policy to watch)."""
    if info.world_model_only:
        return -math.inf
    entry = current(results, Path(info.path))
    if entry is not None:
        return float(entry["mean"])
    return -math.inf if info.last_return is None else float(info.last_return)


def _pick(infos: Sequence[CheckpointInfo], method: str, background: str | None = None, online: bool | None = None,
          task: str | None = None, results: dict[str, dict] | None = None) -> CheckpointInfo | None:
    """The checkpoint a step opens, chosen here alone: among those of ``method`` (on ``background``, in the
    training regime ``online``, of ``task``), the best-evaluated policy (:func:`evaluated_return`; ``results``
    default: ``assets/evaluation.json``), ties to the top level, then the most trained."""
    hits = [i for i in infos if i.method == method and (background is None or i.background == background)
            and (online is None or i.world_model_only != online) and (task is None or i.task == task)]
    results = load_results(RESULTS) if results is None else results
    hits.sort(key=lambda i: (-evaluated_return(i, results), "/" in i.name, -i.env_steps, i.name))
    return hits[0] if hits else None


def _picks(infos: Sequence[CheckpointInfo], methods: Sequence[str], background: str,
           online: bool | None = None) -> list[str]:
    results = load_results(RESULTS)
    first = next((p for m in methods if (p := _pick(infos, m, background, online, results=results)) is not None),
                 None)
    if first is None:
        return []
    found = [_pick(infos, m, background, online, first.task, results) for m in methods]
    return [p.path for p in found if p is not None][:3]


def _random_trio(infos: Sequence[CheckpointInfo]) -> list[str]:
    """TPC, SPC and Dreamer under the random background, all of one regime: the agents trained online, or the
    world models trained on fixed episodes while those cover more of the three (one regime per comparison,
    chosen as the app's Probes tab chooses it)."""
    methods = ("tpc", "spc", "dreamer")
    random = [i for i in infos if i.background == "random"]
    trio = _picks(random, methods, "random", online=not world_models_cover_more(random, methods))
    if not trio:
        raise AppError("no checkpoint trained under the random background is listed")
    return trio


@dataclass
class Shown:
    """What a step shows: a Plotly figure, an image or both (the dial), a status line under it, the verdict."""

    figure: go.Figure | None
    image: np.ndarray | None
    caption: str
    verdict: str


def _figure_a(data: dict, infos: Sequence[CheckpointInfo], probes: Callable) -> Shown:
    r = data["returns"]
    bars = [(label, series, r[key].get((m, "none"))) for key, series in
            (("main", "the paper's InfoNCE candidates (eq. 4)"), ("batch", "candidates from the batch (cpu preset)"))
            for m, label in (("tpc", "TPC"), ("spc", "SPC"), ("dreamer", "Dreamer"))]
    return Shown(returns_figure(bars, "standard background: final return per method",
                                (RANDOM_RETURN, f"random actions ~{RANDOM_RETURN:g}")), None,
                 "Bars: mean over seeds, whiskers: std; circles: each seed. Dreamer has no InfoNCE term: the same "
                 "runs in both series.", "")


def _figure_b(data: dict, infos: Sequence[CheckpointInfo], probes: Callable) -> Shown:
    r = data["returns"]
    main, paper, corpus, corpus_r = r["main"], r["paper_video"], r["corpus"], r["corpus_r1000"]
    bars = []
    for label, none, video in (("TPC λ4=1", main.get(("tpc", "none")), main.get(("tpc", "video"))),
                               ("TPC λ4=1000", None, paper.get(("tpc", "video"))),
                               ("Dreamer", main.get(("dreamer", "none")), main.get(("dreamer", "video")))):
        if none is not None or label != "TPC λ4=1000":
            bars.append((label, "standard background", none))
        bars.append((label, "natural video, test clips (15 legacy clips)", video))
    for label, video in (("TPC λ4=1000", corpus_r.get(("tpc", "video"))),
                         ("Dreamer λ4=1000", corpus_r.get(("dreamer", "video"))),  # the paper's protocol: one weight
                         ("TPC λ4=1", corpus.get(("tpc", "video"))), ("Dreamer", corpus.get(("dreamer", "video")))):
        bars.append((label, "natural video, source-disjoint corpus", video))
    return Shown(returns_figure(bars, "returns under a background switch: standard vs natural video",
                                (RANDOM_RETURN, f"random actions ~{RANDOM_RETURN:g}")), None,
                 "Each policy scored on the held-out test clips of its video setting.", "")


def _figure_c(data: dict, infos: Sequence[CheckpointInfo], probes: Callable) -> Shown:
    trio = _random_trio(infos)
    picture, status = probes(trio)
    return Shown(None, picture, status, "")


def _figure_d(data: dict, infos: Sequence[CheckpointInfo], probes: Callable) -> Shown:
    r = data["returns"]
    standard = "standard background (candidates from the batch: the cpu preset)"
    video = "natural video (the paper's candidates, legacy clips)"
    corpus = "natural video, source-disjoint corpus, λ4=1000 (test clips)"
    bars = [("TPC", standard, r["batch"].get(("tpc", "none"))), ("SPC only", standard, r["batch"].get(("spc", "none"))),
            ("TPC without SPC", standard, r["ablations"].get(("unstable_tpc", "none"))),
            ("TPC", video, r["main"].get(("tpc", "video"))), ("SPC only", video, r["main"].get(("spc", "video"))),
            ("TPC", corpus, r["corpus_r1000"].get(("tpc", "video"))),
            ("SPC only", corpus, r["corpus_r1000"].get(("spc", "video")))]
    return Shown(returns_figure(bars, "ablations: TPC against its parts",
                                (LEARNED, f"learning: {LEARNED:.0f} (random actions x {1 + claims_mod.MARGIN:g})")),
                 None, "Each series compares runs with the same InfoNCE candidates. TPC without SPC (`--method "
                 "unstable_tpc`) trains through `python -m tpc_core.sweep sweeps/ablations.toml --loopback`.", "")


def _figure_e(data: dict, infos: Sequence[CheckpointInfo], probes: Callable) -> Shown:
    online = data["returns"]["corpus"]
    bars = [(label, "random background, trained online", online.get((m, "random")))
            for m, label in (("tpc", "TPC"), ("spc", "SPC"), ("dreamer", "Dreamer"),
                             ("tpc_separate_reward", "TPC, reward on detached codes"))]
    return Shown(returns_figure(bars, "random background: final returns of agents trained online",
                                (LEARNED, f"learning: {LEARNED:.0f} (random actions x {1 + claims_mod.MARGIN:g})")),
                 None, "These runs train through `python -m tpc_core.sweep sweeps/random_online.toml --loopback`.", "")


def theory_paths(infos: Sequence[CheckpointInfo], catalog: Catalog) -> list[str]:
    """TPC-family checkpoints of one task whose cards recorded their InfoNCE terms over training (up to 3)."""
    picked: list[CheckpointInfo] = []
    for info in sorted(infos, key=lambda i: ("/" in i.name, i.method != "tpc", -i.env_steps, i.name)):
        if picked and info.task != picked[0].task:
            continue
        try:
            card = catalog.card(info.path)
        except AppError:
            continue
        if records_infonce(card):
            picked.append(info)
        if len(picked) == 3:
            break
    return [i.path for i in picked]


def dial_figure(points: Sequence[Any]) -> go.Figure:
    """Along the dial: each method's probe background error over the mean frame's, and its shift, against p."""
    from plotly.subplots import make_subplots

    fig = make_subplots(rows=1, cols=2, subplot_titles=("probe background error / mean frame's",
                                                        "latent shift under another draw of the dial"))
    for method in dict.fromkeys(pt.method for pt in points):
        mine = sorted((pt for pt in points if pt.method == method), key=lambda pt: pt.p)
        fig.add_trace(go.Scatter(x=[pt.p for pt in mine], y=[pt.bg_ratio for pt in mine], name=method,
                                 mode="lines+markers", legendgroup=method,
                                 text=[f"n={pt.n}" for pt in mine]), row=1, col=1)
        shifted = [pt for pt in mine if pt.shift is not None]
        if shifted:
            fig.add_trace(go.Scatter(x=[pt.p for pt in shifted], y=[pt.shift for pt in shifted], name=method,
                                     mode="lines+markers", legendgroup=method, showlegend=False), row=1, col=2)
    dial = claims_mod.dial
    fig.add_hline(y=dial.KEEPS, line_dash="dot", row=1, col=1, annotation_text=f"kept (<= {dial.KEEPS:g})")
    fig.add_hline(y=dial.DROPS, line_dash="dot", row=1, col=1, annotation_text=f"dropped (>= {dial.DROPS:g})")
    fig.update_xaxes(title_text="jump probability p (0: a smooth video, 1: a random frame each step)")
    fig.update_layout(title="the predictability dial: what each latent keeps of the background")
    return _style(fig, 420)


def _dial_paths(infos: Sequence[CheckpointInfo], p: float = 0.0) -> list[str]:
    """The dial's world models at jump probability ``p`` (``checkpoints/dial/``), TPC, SPC, Dreamer first."""
    name = claims_mod.dial.label(p)
    order = {"tpc": 0, "spc": 1, "dreamer": 2}
    picked = [i for i in infos if i.name.startswith("dial/") and f"_{name}_" in i.name]
    return [i.path for i in sorted(picked, key=lambda i: (not i.world_model_only, order.get(i.method, 3), i.name))][:3]


def dial_rows(infos: Sequence[CheckpointInfo], probes: Callable) -> np.ndarray | None:
    """The Probes tab's grid (truth, then each method's reconstruction) of the dial's models at each p, under
    their own ``dial@p``, stacked from p = 0 down; None where no dial model is listed."""
    grids = [probes(paths, f"dial@{p:g}")[0] for p in claims_mod.dial.DIAL_PS if (paths := _dial_paths(infos, p))]
    if not grids:
        return None
    width = max(g.shape[1] for g in grids)
    gap = np.full((6, width, 3), 255, np.uint8)
    padded = [np.pad(g, ((0, 0), (0, width - g.shape[1]), (0, 0)), constant_values=255) for g in grids]
    return np.concatenate([x for g in padded for x in (g, gap)][:-1])


def _figure_theory(data: dict, infos: Sequence[CheckpointInfo], probes: Callable, catalog: Catalog) -> Shown:
    points = data.get("dial") or []
    if any(pt.method == "tpc" for pt in points):  # the theory itself, measured: the predictability dial
        return Shown(dial_figure(points), dial_rows(infos, probes),
                     "A background that advances smoothly (p = 0) is as predictable as the agent: TPC may keep it. "
                     "One that jumps to a random frame every step (p = 1) it must drop (paper sec. 3.2). World "
                     "models trained model-only on one shared set of episodes re-rendered at each p "
                     "(`sweeps/dial.toml`); the probes of `scripts/fit_probes.py --loss balanced`. Below the "
                     "figure, from the top: p = " + ", ".join(f"{p:g}" for p in claims_mod.dial.DIAL_PS
                                                             if _dial_paths(infos, p)) +
                     ", each a row of truth and each method's probe reconstruction.",
                     verdict_markdown(data["rows"], ("(g)",)))
    paths = theory_paths(infos, catalog)
    if not paths:
        raise AppError("no listed TPC checkpoint recorded its InfoNCE terms over training (cards before version "
                       "3 did not): train one, or re-export a run folder with scripts/export_checkpoint.py")
    fig, status = theory(catalog, paths)
    cards = {i.name: catalog.card(i.path) for i in infos if i.path in paths}
    s = theory_summary(cards, "tpc")
    verdict = ""
    if s:
        verdict = ("**Measured** (what the runs recorded, n = {n}): the temporal InfoNCE term ends training at "
                   "{m:.2f}{sd} nats, {f:.0%} of its bound log K = {b:.2f}. In expectation it is a lower bound on "
                   "the information the latent carries about the next step (paper eq. 4); the theory says what "
                   "the encoder drops beyond that is unpredictable in time.").format(
            n=s["n"], m=s["final_mean"], sd=f" ± {s['final_std']:.2f}" if s["n"] > 1 else "", f=s["fraction"],
            b=s["bound"])
    return Shown(fig, None, status, verdict)


FIGURES: dict[str, Callable[..., Shown]] = {"a": _figure_a, "b": _figure_b, "c": _figure_c, "d": _figure_d,
                                            "e": _figure_e}


def show(catalog: Catalog, data: TourData, key: Any, probes: Callable[[list[str]], tuple[Any, str]]) -> Shown:
    """Figure, caption and verdict of the tour step ``key``; ``probes(paths)`` draws the Probes tab's grid."""
    step = step_of(key)
    infos = catalog.checkpoints()
    if not infos:
        raise AppError(catalog.missing_message() or "no checkpoints")
    numbers = data.get()
    verdict = verdict_markdown(numbers["rows"], step.claims)
    try:
        if step.key == "theory":
            return _figure_theory(numbers, infos, probes, catalog)
        shown = FIGURES[step.key](numbers, infos, probes)
    except AppError as e:  # nothing listed can draw this figure: say why, and still give the verdict
        return Shown(None, None, f"⚠️ No figure: {e}.", verdict or "**Measured**: nothing to measure yet.")
    shown.verdict = verdict
    return shown


# ------------------------------------------------------------------------------------------- the button
def settings(catalog: Catalog, key: Any) -> dict[str, Any]:
    """The instrument tab a step opens and the values of its controls that reproduce the step's figure:
    ``{"tab": id, <control>: value, ...}`` with controls named ``<tab>-<field>`` as the page's elem_ids, and a
    ``"note"`` where what it opens is a stand-in (e.g. no online random-background agent trained yet)."""
    step = step_of(key)
    infos = catalog.checkpoints()
    if not infos:
        raise AppError(catalog.missing_message() or "no checkpoints")
    out: dict[str, Any] = {"tab": step.tab}
    if step.key == "a":
        pick = _pick(infos, "tpc", "none") or _pick(infos, "dreamer", "none")
        if pick is None:
            raise AppError("no checkpoint trained on the standard background is listed")
        out.update({"rollout-checkpoint": pick.path, "rollout-background": "none", "rollout-split": "train"})
    elif step.key == "b":
        trio = _picks(infos, ("tpc", "dreamer"), "video") or _picks(infos, ("tpc", "dreamer"), "none")
        out.update({"latents-checkpoints": trio, "latents-background": "video", "latents-split": "test",
                    "latents-color": "time"})
    elif step.key == "c":
        out.update({"probes-checkpoints": _random_trio(infos), "probes-background": "random", "probes-seed": 0,
                    "probes-steps": TOUR_PROBE_STEPS})
    elif step.key == "d":
        trio = _picks(infos, ("tpc", "spc", "unstable_tpc"), "none") or _picks(infos, ("tpc", "spc"), "video")
        out.update({"latents-checkpoints": trio, "latents-background": "video", "latents-split": "test",
                    "latents-color": "time"})
    elif step.key == "e":
        pick = (_pick(infos, "tpc", "random", online=True) or _pick(infos, "tpc", "random")
                or _pick(infos, "tpc", "none"))
        if pick is None:
            raise AppError("no TPC checkpoint is listed")
        out.update({"rollout-checkpoint": pick.path, "rollout-background": "random", "rollout-split": "test"})
        if pick.world_model_only or pick.background != "random":
            out["note"] = (f"No TPC agent trained online under the random background is listed yet: this opens "
                           f"`{pick.name}`, " + ("a world model trained on given episodes, whose actor never "
                                                 "trained." if pick.world_model_only else "trained on another "
                                                 "background."))
    elif _dial_paths(infos):  # the dial's models at p = 0, in the Probes tab under that background
        out.update({"tab": "probes", "probes-checkpoints": _dial_paths(infos), "probes-background": "dial@0",
                    "probes-seed": 0, "probes-steps": TOUR_PROBE_STEPS})
    else:
        paths = theory_paths(infos, catalog)
        if not paths:
            raise AppError("no listed TPC checkpoint recorded its InfoNCE terms over training")
        out["curves-checkpoints"] = paths
    return out

