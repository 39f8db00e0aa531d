"""Learning curves and the theory figure of selected checkpoints, from their training cards (no weights loaded).

* :func:`learning_curves`: evaluation return against env steps, one line per setting (mean and spread over the
  seeds of that setting), beside Dreamer's published curve on the same task (``assets/published``).
* :func:`theory`: each InfoNCE term of the TPC family (``term/tpc``, ``term/spc``) over training against its
  bound ``log K`` (``bound/*``, paper eq. 4: an InfoNCE estimate never exceeds the log of its candidate count),
  from the history a card keeps of the run's ``metrics.jsonl`` (card version 3; older cards have none).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from app.catalog import AppError, Catalog, CheckpointInfo
from app.figures import METHOD_COLORS, _style
from tpc_core.card import TrainingCard
from tpc_core.results import preset_curves
from tpc_core.results.curves import differences, published_dreamer, seed_curve, setting_key

MAX_CURVES = 8  # checkpoints per request


@dataclass
class Group:
    """The seeds of one setting that recorded evaluations."""

    label: str
    method: str
    infos: list[CheckpointInfo]
    episodes: set[int]  # episodes per evaluation in the seeds' runs (``train.eval_episodes``)
    config: dict | None = None  # the first seed's stored config (what finds the old preset's curve)

    def curve(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(env steps, mean, std, seeds)`` at every evaluated step (the seeds evaluated there)."""
        return seed_curve(info.eval_returns for info in self.infos)


def _one_task(infos: Sequence[CheckpointInfo]) -> str:
    tasks = sorted({i.task for i in infos})
    if len(tasks) > 1:
        raise AppError(f"the selected checkpoints are of {len(tasks)} tasks ({', '.join(tasks)}): a figure "
                       "compares runs of one task, so pick checkpoints of one task")
    return tasks[0]


def _key(card: TrainingCard) -> str:
    try:
        return setting_key(card.config)
    except (KeyError, TypeError, ValueError):  # a hand-made card without a full config: its own setting
        return f"{card.method}/{card.background}/{id(card)}"


def _eval_episodes(card: TrainingCard) -> int:
    """Episodes per evaluation of the card's run (1, the paper's, for a card without the field)."""
    value = card.config.get("train", {}).get("eval_episodes", 1)
    return value if isinstance(value, int) else 1


def groups(catalog: Catalog, infos: Sequence[CheckpointInfo]) -> tuple[list[Group], list[str]]:
    """The checkpoints grouped by setting (seeds together), and the names of those with no evaluation to
    draw (world-model-only runs, whose actor never trained, and runs stopped before their first one)."""
    found: dict[str, Group] = {}
    skipped: list[str] = []
    for info in infos:
        if info.world_model_only or not info.eval_returns:
            skipped.append(info.name)
            continue
        card = catalog.card(info.path)
        key = _key(card)
        if key not in found:
            label = f"{info.method} · bg {info.background} · λ4={info.reward_scale:g} · {info.preset}"
            found[key] = Group(label, info.method, [], set(), card.config)
        found[key].infos.append(info)
        found[key].episodes.add(_eval_episodes(card))
    headlines = [g.label for g in found.values()]
    for headline in set(headlines):  # settings with the same headline: name the fields they differ in
        same = [(k, g) for k, g in found.items() if g.label == headline]
        if len(same) > 1:
            told = differences([json.loads(k) if k.startswith("{") else {} for k, _ in same], most=3)
            for (_, g), diff in zip(same, told, strict=True):
                g.label += f" ({diff or g.infos[0].name})"
    for g in found.values():
        n = len(g.infos)
        g.label += f" (n={n} seed{'s' if n > 1 else ''})"
    return list(found.values()), skipped


def _band(fig: go.Figure, x: np.ndarray, mean: np.ndarray, std: np.ndarray, color: str, name: str,
          dash: str | None = None, text: Sequence[str] | None = None) -> None:
    if np.any(std > 0):
        fig.add_trace(go.Scatter(x=np.concatenate([x, x[::-1]]), y=np.concatenate([mean + std, (mean - std)[::-1]]),
                                 fill="toself", fillcolor=color, opacity=0.15, line=dict(width=0),
                                 hoverinfo="skip", showlegend=False))
    fig.add_trace(go.Scatter(x=x, y=mean, mode="lines+markers", name=name, line=dict(color=color, dash=dash),
                             text=text, hovertemplate="%{x:.0f}k steps: %{y:.1f} %{text}<extra></extra>"))


def _row(label: str, last_step: float, mean: float, std: float, seeds: int, episodes: str, sources: str) -> str:
    """One row of the status table: a curve's last point (mean, ± std over 2 seeds or more) and where it is from."""
    spread = f" ± {std:.1f}" if seeds > 1 else ""
    return f"| {label} | {last_step / 1000:g}k | {mean:.1f}{spread} | {episodes} | {sources} |"


def learning_curves(catalog: Catalog, paths: Sequence[str],
                    stored: dict[str, dict] | None = None) -> tuple[go.Figure, str]:
    """Evaluation return against env steps for the checkpoints ``paths`` (1 to :data:`MAX_CURVES`, one task),
    mean +- std over the seeds of each setting, and Dreamer's published curve up to just past the longest run.
    Beside each setting of the ``cpu`` preset, dotted, the same setting's curve on the old preset ``cpu_v1``
    where one is stored (``stored``: :func:`tpc_core.results.preset_curves.load`, by default its file), so the
    two presets show side by side after the old checkpoints have left."""
    infos = catalog.infos(list(paths), 1, MAX_CURVES)
    task = _one_task(infos)
    found, skipped = groups(catalog, infos)
    stored = preset_curves.load() if stored is None else stored
    if not found:
        raise AppError("none of the selected checkpoints recorded an evaluation (" + ", ".join(skipped)
                       + "): world-model-only runs never trained an actor, and a run evaluates every 10k env steps")
    fig = go.Figure()
    palette = iter(["#17becf", "#bcbd22", "#8c564b", "#e377c2", "#7f7f7f", "#ff7f0e", "#9467bd", "#2ca02c"])
    longest = 0.0
    rows = []
    for g in found:
        x, mean, std, n = g.curve()
        longest = max(longest, x.max())
        color = METHOD_COLORS.get(g.method) if sum(h.method == g.method for h in found) == 1 else None
        _band(fig, x / 1000, mean, std, color or next(palette), g.label, text=[f"(n={k})" for k in n])
        rows.append(_row(g.label, x[-1], mean[-1], std[-1], n[-1], "/".join(map(str, sorted(g.episodes))),
                         ", ".join(i.name for i in g.infos)))
        old = preset_curves.reference(g.config or {}, stored)
        if old is not None:
            ox = np.asarray(old["env_steps"], float)
            longest = max(longest, ox.max())
            label = f"the same on {preset_curves.OLD} (stored curve, n={max(old['seeds'])})"
            _band(fig, ox / 1000, np.asarray(old["mean"]), np.asarray(old["std"]), color or "#7f7f7f",
                  f"{g.method}: {label}", dash="dot", text=[f"(n={k})" for k in old["seeds"]])
            rows.append(_row(f"{g.label}: {label}", ox[-1], old["mean"][-1], old["std"][-1], old["seeds"][-1], "-",
                             f"{', '.join(old['checkpoints'])} (stored in assets/curves)"))
    published = published_dreamer(task)
    note = "no published Dreamer curve for this task"
    if published is not None:
        xs = published["env_steps"]  # up to the first published point at or past the longest run (2 at least)
        past = np.flatnonzero(xs >= longest)
        keep = slice(0, max(int(past[0]) + 1 if len(past) else len(xs), 2))
        x = xs[keep]
        _band(fig, x / 1000, published["mean"][keep], published["std"][keep], "#444444",
              f"Dreamer, published (n={int(published['seeds'])} seeds, full-size model)", dash="dash",
              text=[""] * len(x))
        note = (f"dashed: Dreamer as published (danijar/dreamer scores, {int(published['seeds'])} seeds, "
                "the paper-size model), mean ± std")
    fig.update_layout(title=f"{task}: evaluation return (mean ± std over seeds)")
    fig.update_xaxes(title_text="env steps (k)")
    fig.update_yaxes(title_text="return")
    status = (f"{len(found)} setting(s) of **{task}**; {note}.\n\n| setting | last evaluation | return (mean ± std "
              "over seeds) | episodes per evaluation | checkpoints |\n"
              "|---|---|---|---|---|\n" + "\n".join(rows))
    if skipped:
        status += "\n\nNo evaluation recorded (left out): " + ", ".join(skipped)
    return _style(fig, 420), status


def _series(history: dict, key: str) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(history.get("env_steps", []), float)
    y = np.array([np.nan if v is None else v for v in history.get(key, [None] * len(x))], float)
    ok = np.isfinite(y)
    return x[ok], y[ok]


def theory_summary(cards: dict[str, TrainingCard], term: str = "tpc") -> dict | None:
    """The last recorded ``term/<term>`` of each card against its ``bound/<term>`` (log K): ``{"n", "final_mean",
    "final_std", "bound", "fraction"}``, or ``None`` when no card recorded the pair."""
    finals, bounds = [], []
    for card in cards.values():
        h = card.history or {}
        _, y = _series(h, f"term/{term}")
        _, b = _series(h, f"bound/{term}")
        if len(y) and len(b):
            finals.append(y[-1])
            bounds.append(b[-1])
    if not finals:
        return None
    return {"n": len(finals), "final_mean": float(np.mean(finals)), "final_std": float(np.std(finals)),
            "bound": float(np.mean(bounds)), "fraction": float(np.mean(finals) / max(np.mean(bounds), 1e-9))}


def records_infonce(card: TrainingCard) -> bool:
    """Whether a card kept its InfoNCE terms over training (a TPC-family run trained since card version 3)."""
    return card.objective == "tpc" and bool((card.history or {}).get("term/tpc"))


def theory(catalog: Catalog, paths: Sequence[str]) -> tuple[go.Figure, str]:
    """``term/tpc`` and ``term/spc`` over training against their log K bounds, one colour per checkpoint."""
    infos = catalog.infos(list(paths), 1, MAX_CURVES)
    _one_task(infos)
    cards = {i.name: catalog.card(i.path) for i in infos}
    no_term = [n for n, c in cards.items() if c.objective != "tpc"]
    no_history = [n for n, c in cards.items() if c.objective == "tpc" and not records_infonce(c)]
    drawn = {n: c for n, c in cards.items() if n not in no_term and n not in no_history}
    if not drawn:  # not an error: most shipped cards predate the history; say why, with an empty figure
        parts = []
        if no_term:
            parts.append(f"{', '.join(no_term)}: no InfoNCE term (Dreamer and CVRL learn by reconstruction)")
        if no_history:
            parts.append(f"{', '.join(no_history)}: no training history in the card (trained before runs kept "
                         "it; re-export from its run folder with scripts/export_checkpoint.py, or retrain)")
        fig = go.Figure().add_annotation(text="no InfoNCE history among the selected checkpoints", showarrow=False,
                                         x=0.5, y=0.5, xref="paper", yref="paper")
        return _style(fig, 300), "Nothing to draw: " + "; ".join(parts) + "."
    fig = make_subplots(rows=1, cols=2, subplot_titles=("temporal InfoNCE (term/tpc) vs log K",
                                                        "static InfoNCE (term/spc) vs log K"))
    palette = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf"]
    for i, (name, card) in enumerate(drawn.items()):
        color = palette[i % len(palette)]
        for col, term in ((1, "tpc"), (2, "spc")):
            x, y = _series(card.history, f"term/{term}")
            if not len(x):
                continue
            fig.add_trace(go.Scatter(x=x / 1000, y=y, mode="lines", name=f"{name} {term}", line=dict(color=color),
                                     legendgroup=name, showlegend=col == 1), 1, col)
            bx, by = _series(card.history, f"bound/{term}")
            if len(bx):
                fig.add_trace(go.Scatter(x=bx / 1000, y=by, mode="lines", name=f"log K ({name})",
                                         line=dict(color=color, dash="dot"), legendgroup=name, showlegend=False),
                              1, col)
    fig.update_xaxes(title_text="env steps (k)")
    fig.update_yaxes(title_text="nats", col=1)
    lines = []
    for term in ("tpc", "spc"):
        s = theory_summary(drawn, term)
        if s:
            lines.append(f"**{term}**: last value {s['final_mean']:.2f}" + (f" ± {s['final_std']:.2f}" if s["n"] > 1
                         else "") + f" nats of its bound log K = {s['bound']:.2f} ({s['fraction']:.0%}; n={s['n']})")
    status = ("Dotted: the bound log K (K candidates per positive). An InfoNCE estimate never exceeds it: a "
              "term that reaches its bound has saturated (it cannot certify more than log K nats of mutual "
              "information), a term far below it has room left.\n\n"
              + " · ".join(lines))
    left = [*no_term, *no_history]
    if left:
        status += "\n\nLeft out (no InfoNCE history): " + ", ".join(left)
    return _style(fig, 400), status
