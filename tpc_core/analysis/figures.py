"""PNG figures of the analyses (matplotlib's object API with the Agg canvas: no pyplot, no global state).

Every function takes arrays and labels, writes one PNG and returns its path.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..evaluation import EvalResult
from .imagination import OpenLoop


def _save(fig: Figure, path: str | os.PathLike) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=100)
    return path


def frame_columns(steps: int, columns: int = 10, every: int = 4) -> np.ndarray:
    """Time steps shown as columns: ``columns`` steps ``every`` apart from the middle of the episode,
    evenly spread over the episode when it is too short."""
    columns = min(columns, steps)
    span = (columns - 1) * every
    if span < steps:
        start = (steps - 1 - span) // 2
        return start + every * np.arange(columns)
    return np.linspace(0, steps - 1, columns).round().astype(int)


def image_grid(rows: Sequence[np.ndarray], labels: Sequence[str], path: str | os.PathLike,
               steps: Sequence[int] | None = None, title: str = "") -> Path:
    """Rows of uint8 frames ``(C, H, W, 3)`` (same C), one label per row; ``steps`` annotate the columns."""
    n_rows, n_cols = len(rows), len(rows[0])
    head = 0.3 + (0.35 if title else 0.0)  # inches above the grid: column titles, then the title
    width, height = 1.1 * n_cols + 1.4, 1.1 * n_rows + head + 0.05
    fig = Figure(figsize=(width, height))
    for r, (row, label) in enumerate(zip(rows, labels, strict=True)):
        for c in range(n_cols):
            ax = fig.add_subplot(n_rows, n_cols, r * n_cols + c + 1)
            ax.imshow(row[c], interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if c == 0:
                ax.set_ylabel(label, rotation=0, ha="right", va="center", fontsize=9)
            if r == 0 and steps is not None:
                ax.set_title(f"t={int(steps[c])}", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10, y=1 - 0.05 / height, va="top")
    fig.subplots_adjust(left=1.3 / width, right=0.99, bottom=0.05 / height, top=1 - head / height,
                        wspace=0.05, hspace=0.08)
    return _save(fig, path)


def reconstruction_figure(truth: np.ndarray, reconstructions: Sequence[np.ndarray], labels: Sequence[str],
                          path: str | os.PathLike, columns: int = 10, every: int = 4, title: str = "") -> Path:
    """Paper fig. 6a / appendix figure: row 1 ground truth, then each checkpoint's probe reconstruction of
    the same trajectory ``(T, H, W, 3)``."""
    steps = frame_columns(len(truth), columns, every)
    rows = [truth[steps]] + [r[steps] for r in reconstructions]
    return image_grid(rows, ["ground truth", *labels], path, steps, title)


def pca_figure(reference: Sequence[np.ndarray], changed: Sequence[np.ndarray], labels: Sequence[str],
               ratios: Sequence[float], explained: Sequence[np.ndarray], path: str | os.PathLike,
               reference_name: str = "none", changed_name: str = "random") -> Path:
    """One panel per checkpoint: the first two PCA coordinates ``(M, >=2)`` of the same states under the
    reference background (the PCA's fit data) and the changed one, with grey lines joining pairs."""
    n = len(labels)
    fig = Figure(figsize=(4.0 * n, 4.0))
    for i in range(n):
        ax = fig.add_subplot(1, n, i + 1)
        ref, chg = reference[i], changed[i]
        if ref.shape[-1] < 2:
            ref, chg = np.pad(ref, ((0, 0), (0, 1))), np.pad(chg, ((0, 0), (0, 1)))
        step = max(1, len(ref) // 300)
        for a, b in zip(ref[::step], chg[::step], strict=True):
            ax.plot([a[0], b[0]], [a[1], b[1]], color="0.8", lw=0.5, zorder=1)
        ax.scatter(ref[:, 0], ref[:, 1], s=5, c="tab:blue", label=f"{reference_name} (fit)", zorder=2)
        ax.scatter(chg[:, 0], chg[:, 1], s=5, c="tab:orange", label=changed_name, zorder=3)
        evr = explained[i]
        ax.set_xlabel(f"PC1 ({100 * evr[0]:.0f}% var)")
        ax.set_ylabel(f"PC2 ({100 * evr[1]:.0f}% var)" if len(evr) > 1 else "PC2")
        ax.set_title(f"{labels[i]}: background sensitivity {ratios[i]:.2f}", fontsize=10)
        ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    return _save(fig, path)


def open_loop_figure(results: Sequence[OpenLoop], labels: Sequence[str], path: str | os.PathLike) -> Path:
    """Open-loop error against the horizon: normalised latent MSE and reward error, one line per checkpoint."""
    fig = Figure(figsize=(10.0, 3.8))
    ax1, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    for res, label in zip(results, labels, strict=True):
        h = np.arange(1, res.horizon + 1)
        ax1.plot(h, res.latent_nmse, marker="o", ms=3, label=label)
        ax2.plot(h, res.reward_mae, marker="o", ms=3, label=label)
    mode = "prior samples" if results and results[0].sample else "prior mean"
    k = results[0].observe if results else 0
    ax1.set(xlabel="imagined step", ylabel="latent MSE / code variance",
            title=f"imagined vs encoded code ({mode}, k={k})")
    ax2.set(xlabel="imagined step", ylabel="|imagined - real| reward", title="reward prediction")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def returns_figure(evaluations: Sequence[dict[str, EvalResult]], labels: Sequence[str],
                   path: str | os.PathLike) -> Path:
    """Mean +- std of the return per checkpoint on the train and test splits."""
    fig = Figure(figsize=(1.6 * len(labels) + 2.5, 3.5))
    ax = fig.add_subplot(1, 1, 1)
    x = np.arange(len(labels))
    for j, split in enumerate(("train", "test")):
        means = [e[split].mean if split in e else np.nan for e in evaluations]
        stds = [e[split].std if split in e else 0.0 for e in evaluations]
        ax.bar(x + (j - 0.5) * 0.38, means, 0.38, yerr=stds, capsize=3, label=f"{split} split")
    ax.set_xticks(x, labels)
    ax.set_ylabel("return (mean +- std)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)
