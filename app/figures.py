"""Plotly figures of the studies (pure: dataclasses in, ``go.Figure`` out)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from app.analysis_api import Imagination, LatentStudy
from app.catalog import CheckpointInfo

MOVED = "rgb(245,130,30)"
REFERENCE = "rgba(150,150,160,0.55)"
METHOD_COLORS = {"tpc": "#1f77b4", "spc": "#2ca02c", "dreamer": "#d62728", "cvrl": "#9467bd"}
BACKGROUND_SYMBOLS = {"none": "circle", "video": "diamond", "random": "square", "motion": "triangle-up"}


def _style(fig: go.Figure, height: int) -> go.Figure:
    fig.update_layout(height=height, margin=dict(l=40, r=20, t=50, b=40), template="plotly_white",
                      legend=dict(orientation="h", y=-0.15))
    return fig


def imagination_figure(runs: Imagination | Sequence[Imagination]) -> go.Figure:
    """Normalised latent error per imagined step, and imagined vs real rewards, one line per checkpoint."""
    runs = [runs] if isinstance(runs, Imagination) else list(runs)
    first = runs[0]
    steps = np.arange(first.first, first.first + len(first.real))
    fig = make_subplots(rows=1, cols=2, subplot_titles=("latent error (squared, / code variance)",
                                                        "reward: real vs imagined"))
    for im in runs:
        name = im.method or "latent"
        fig.add_trace(go.Scatter(x=steps, y=im.latent_nmse, mode="lines+markers", name=f"{name} latent error"),
                      1, 1)
    fig.add_trace(go.Scatter(x=[steps[0], steps[-1]], y=[1.0, 1.0], mode="lines",
                             line=dict(dash="dot", color="gray"), name="no better than the mean code"), 1, 1)
    fig.add_trace(go.Scatter(x=steps, y=first.real_reward, mode="lines+markers", name="real reward",
                             line=dict(color="black")), 1, 2)
    for im in runs:
        fig.add_trace(go.Scatter(x=steps, y=im.imagined_reward, mode="lines+markers",
                                 name=f"{im.method or 'imagined'} reward"), 1, 2)
    fig.update_xaxes(title_text="agent step")
    return _style(fig, 360)


def _marker_color(study: LatentStudy, mode: str) -> dict:
    t = np.arange(study.steps)
    if mode == "time":
        return dict(color=t, colorscale="Viridis", cmin=0, cmax=max(study.steps - 1, 1))
    if mode == "reward":
        return dict(color=study.reward, colorscale="Viridis")
    return dict(color=MOVED)


def latent_figure(study: LatentStudy, color: str = "time") -> go.Figure:
    """One panel per method: the first two PCA axes of the codes, reference (grey) and moved trajectory."""
    n = len(study.methods)
    titles = [f"{m.method}: shift {m.sensitivity:.2f} (PC1+2 {100 * float(m.explained[:2].sum()):.0f}%)"
              for m in study.methods]
    fig = make_subplots(rows=1, cols=n, subplot_titles=titles, horizontal_spacing=0.06)
    for i, m in enumerate(study.methods, start=1):
        if study.background != "none":
            fig.add_trace(go.Scatter(x=m.reference[:, 0], y=m.reference[:, 1], mode="markers",
                                     marker=dict(size=5, color=REFERENCE), name="background none",
                                     legendgroup="ref", showlegend=i == 1), 1, i)
        marker = dict(size=6, **_marker_color(study, color))
        if color != "background" and i == n:
            marker["colorbar"] = dict(title=color, thickness=12)
        fig.add_trace(go.Scatter(x=m.moved[:, 0], y=m.moved[:, 1], mode="lines+markers", marker=marker,
                                 line=dict(color="rgba(80,80,80,0.35)", width=1),
                                 name=f"background {study.background}", legendgroup="moved",
                                 showlegend=i == 1, text=[f"t={t}" for t in range(study.steps)]), 1, i)
    fig.update_xaxes(title_text="PC1")
    fig.update_yaxes(title_text="PC2", col=1)
    return _style(fig, 420)


def reward_figure(infos: Sequence[CheckpointInfo], selected: float | None = None) -> go.Figure:
    """Last evaluation return against the reward weight: one series per method, task and background (a weight
    is only comparable on one background), a marker per checkpoint and, where a series has several weights, a
    line through the mean return at each weight."""
    fig = go.Figure()
    groups: dict[tuple[str, str, str], list[CheckpointInfo]] = {}
    for info in infos:
        if info.last_return is not None and math.isfinite(info.reward_scale) and info.reward_scale > 0:
            groups.setdefault((info.method, info.task, info.background), []).append(info)
    for (method, task, background), items in sorted(groups.items()):
        items.sort(key=lambda i: i.reward_scale)
        color = METHOD_COLORS.get(method)
        name = f"{method} · {task} · bg {background}"
        fig.add_trace(go.Scatter(x=[i.reward_scale for i in items], y=[i.last_return for i in items],
                                 mode="markers", name=name, legendgroup=name,
                                 marker=dict(size=9, color=color, symbol=BACKGROUND_SYMBOLS.get(background, "x")),
                                 text=[i.name for i in items]))
        scales = sorted({i.reward_scale for i in items})
        if len(scales) > 1:
            means = [float(np.mean([i.last_return for i in items if i.reward_scale == s])) for s in scales]
            fig.add_trace(go.Scatter(x=scales, y=means, mode="lines", name=f"{name} (mean)", legendgroup=name,
                                     showlegend=False, line=dict(color=color)))
    if selected is not None:
        fig.add_vline(x=selected, line=dict(dash="dot", color="gray"))
    fig.update_layout(title="last evaluation return vs reward weight λ4", yaxis_title="return",
                      xaxis=dict(title="λ4 (objective.scales.reward)", type="log"))
    if not groups:
        fig.add_annotation(text="no evaluated checkpoints yet", showarrow=False, x=0.5, y=0.5, xref="paper",
                           yref="paper")
    return _style(fig, 440).update_layout(legend=dict(y=-0.25), margin=dict(b=60))
