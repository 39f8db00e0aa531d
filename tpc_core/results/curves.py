"""Evaluation curves of several runs (seeds) from their training cards: a table, a target check and a figure.

    python scripts/learning_curves.py runs/shipped/tpc_cartpole_none_s0 runs/seeds/tpc_cartpole_none_s1 \\
        --target 250 --out assets/curves/tpc_cartpole_none.png
    python scripts/learning_curves.py checkpoints/tpc_cartpole_none_s0.safetensors checkpoints/seeds/*.safetensors \\
        --target 250 --out assets/curves/tpc_cartpole_none_cpu.png --readme docs/RESULTS.md --name tpc_cartpole_none

Each argument is a run folder (its ``checkpoint.safetensors``) or a checkpoint file. Every number printed
comes from the cards the training runs wrote; nothing is typed in by hand.
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Iterable
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from ..checkpoint import read_card
from ..config import setting
from .blocks import rewrite_block

ROOT = Path(__file__).resolve().parents[2]
#: Config fields that do not change a run's setting: runs that differ only in these are seeds of one setting
#: (precision is the machine's speed choice, tpc_core.precision; the evaluation episodes only how well a curve is
#: measured: neither is part of the algorithm).
NOT_SETTING = ("steps", "device", "threads", "precision", "seed", "eval_episodes")
#: Dreamer's published evaluation returns (danijar/dreamer ``scores/dreamer.json``, 5 seeds per task, MIT
#: licence; see ``assets/published/README.md``).
PUBLISHED_DREAMER = ROOT / "assets" / "published" / "dreamer_v1_scores.json"


@cache
def _published(path: Path) -> tuple[dict, ...]:
    return tuple(json.loads(path.read_text()))


def setting_key(config: dict[str, Any]) -> str:
    """A stored config's setting without :data:`NOT_SETTING` (seeds, machine, evaluation protocol) as a canonical
    string: runs with equal keys are seeds of one setting."""
    return values_key(setting(config, NOT_SETTING))


def values_key(values: dict[str, Any]) -> str:
    """The canonical string of a setting already taken from its config (what :func:`setting_key` returns)."""
    return json.dumps(values, sort_keys=True)


def seed_curve(runs: Iterable[Iterable[tuple[int, float]]]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(env steps, mean, std, seeds)`` at every evaluated step of ``runs`` (each a run's ``(env steps,
    return)`` evaluations), over the runs evaluated there."""
    by_step: dict[int, list[float]] = {}
    for evals in runs:
        for step, ret in evals:
            by_step.setdefault(int(step), []).append(float(ret))
    steps = sorted(by_step)
    vals = [by_step[s] for s in steps]
    return (np.array(steps, float), np.array([np.mean(v) for v in vals]), np.array([np.std(v) for v in vals]),
            np.array([len(v) for v in vals]))


def published_dreamer(task: str, path: Path = PUBLISHED_DREAMER) -> dict[str, np.ndarray] | None:
    """Dreamer's published curve on ``task`` (this project's name, e.g. ``cartpole_swingup``): ``{"env_steps",
    "mean", "std", "seeds"}`` over the env steps every seed reports, or ``None`` where the file has no such task."""
    runs = [r for r in _published(path) if r.get("task") == f"dmc_{task}"]
    if not runs:
        return None
    n = min(len(r["xs"]) for r in runs)  # seeds stop at different lengths; keep what all of them report
    ys = np.array([r["ys"][:n] for r in runs], dtype=float)
    return {"env_steps": np.asarray(runs[0]["xs"][:n], dtype=float), "mean": ys.mean(0), "std": ys.std(0),
            "seeds": np.array(len(runs))}


def card_of(path: Path) -> dict:
    """A run's training card as plain data (the curves read its evaluations and config)."""
    return read_card(path / "checkpoint.safetensors" if path.is_dir() else path).to_dict()


def curves(paths: list[Path], labels: list[str] | None = None) -> dict[str, dict]:
    """``{label: card}``; default label ``<method> s<seed>`` (suffixed by the file name when labels repeat)."""
    if labels is not None and len(labels) != len(paths):
        raise SystemExit(f"--labels has {len(labels)} names for {len(paths)} runs")
    out: dict[str, dict] = {}
    for i, p in enumerate(paths):
        card = card_of(p)
        label = labels[i] if labels else f"{card.get('method')} s{card.get('seed')}"
        if label in out:
            label = f"{label} ({p.stem if p.is_file() else p.name})"
        out[label] = card
    return out


def _flat(tree: dict, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def differences(settings: list[dict], most: int | None = None) -> list[str]:
    """For each of ``settings`` (:func:`~tpc_core.config.setting` dicts), the fields whose value is not the same
    in all of them, as ``"section.field=value"`` joined by ``", "`` (e.g. ``"behavior.return_norm=percentile"``):
    what tells apart runs whose method, background and preset name agree (a preset before and after a change).
    ``most``: name at most that many fields, then ``"+N more"``."""
    flats = [_flat(s) for s in settings]
    keys = sorted({k for f in flats for k in f})
    varying = [k for k in keys if len({json.dumps(f.get(k), sort_keys=True) for f in flats}) > 1]
    shown = varying if most is None else varying[:most]
    more = f", +{len(varying) - len(shown)} more" if len(shown) < len(varying) else ""
    return [", ".join(f"{k}={f.get(k)}" for k in shown) + more for f in flats]


def one_setting(cards: dict[str, dict]) -> bool:
    """Whether the runs differ only in their seed (cards without a config, e.g. hand-made ones, count as one
    setting), so that a mean over them is a mean over seeds."""
    settings = [setting(c["config"], NOT_SETTING) if "config" in c else None
                for c in cards.values()]
    return all(s == settings[0] for s in settings)


def table(cards: dict[str, dict]) -> str:
    """Evaluation return per env step, one column per run; a mean +- std column when the runs are seeds of one
    setting (a mean over different settings would mean nothing)."""
    steps = sorted({e["env_steps"] for c in cards.values() for e in c.get("eval", [])})
    many = len(cards) > 1 and one_setting(cards)
    head = ("| env steps | " + " | ".join(cards) + (" | mean +- std" if many else "") + " |\n|"
            + "---|" * (len(cards) + 1 + many))
    rows = []
    for s in steps:
        cells, values = [], []
        for c in cards.values():
            hit = [e["return_mean"] for e in c.get("eval", []) if e["env_steps"] == s]
            cells.append(f"{hit[0]:.1f}" if hit else "-")
            values += hit[:1]
        if many:
            cells.append(f"{np.mean(values):.1f} +- {np.std(values):.1f}" if len(values) == len(cards) else "-")
        rows.append(f"| {s // 1000}k | " + " | ".join(cells) + " |")
    walls = " | ".join(f"{c.get('wall_time_s', 0) / 60:.0f} min" for c in cards.values())
    rows.append(f"| wall time | {walls} |" + (" |" if many else ""))
    return "\n".join([head, *rows])


def summary(cards: dict[str, dict], target: float | None) -> str:
    finals = {k: c["eval"][-1] for k, c in cards.items() if c.get("eval")}
    lines = [f"{k}: final eval {e['return_mean']:.1f} at {e['env_steps']} env steps; best "
             f"{max(x['return_mean'] for x in cards[k]['eval']):.1f}" for k, e in finals.items()]
    if target is not None:
        hits = sum(e["return_mean"] >= target for e in finals.values())
        lines.append(f"{hits} of {len(finals)} runs reach a final eval return >= {target:g}")
    return "\n".join(lines)


def figure(cards: dict[str, dict], out: Path, target: float | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=120)
    for label, c in cards.items():
        ev = c.get("eval", [])
        ax.plot([e["env_steps"] / 1000 for e in ev], [e["return_mean"] for e in ev], marker="o", ms=3, label=label)
    if target is not None:
        ax.axhline(target, color="grey", ls="--", lw=1, label=f"target {target:g}")
    first = next(iter(cards.values()))
    ax.set(xlabel="env steps (k)", ylabel="eval return",
           title=f"{first.get('task')} / {first.get('background')} / preset {first.get('preset')}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", type=Path, help="Run folders or checkpoint files.")
    p.add_argument("--labels", nargs="+", default=None, help="One name per run (default: method and seed).")
    p.add_argument("--target", type=float, default=None, help="Return to count the runs reaching it.")
    p.add_argument("--out", type=Path, default=None, help="Write the curves to this PNG.")
    p.add_argument("--readme", type=Path, default=None,
                   help="Also rewrite the block between <!-- curves:NAME:begin/end --> markers of this file.")
    p.add_argument("--name", default="main", help="NAME of the README block (see --readme).")
    args = p.parse_args()
    missing = [str(r) for r in args.runs if not r.exists()]
    if missing:
        raise SystemExit(f"not found: {', '.join(missing)}")
    cards = curves(args.runs, args.labels)
    text = table(cards) + "\n\n" + summary(cards, args.target).replace("\n", "; ") + "."
    print(text)
    if args.out:
        figure(cards, args.out, args.target)
        print(f"wrote {args.out}")
    if args.readme:
        image = f"\n\n![curves]({Path(os.path.relpath(args.out, args.readme.parent)).as_posix()})" if args.out else ""
        rewrite_block(args.readme, f"curves:{args.name}", text + image)
        print(f"rewrote the {args.name} block of {args.readme}")


if __name__ == "__main__":
    main()
