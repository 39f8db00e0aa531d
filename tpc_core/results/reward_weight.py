"""What the reward weight does (paper appendix A.2 raises lambda4 under natural video): the checkpoints of one
setting that differ only in lambda4 (``objective.scales.reward``), side by side, from their final-policy
evaluations (``assets/evaluation.json``: many episodes, both clip splits) where current, else the card's last
evaluation.

    python -m tpc_core.results.reward_weight          # the table over checkpoints/
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..checkpoint import CheckpointError, read_card
from ..config import CLIP_BACKGROUNDS, setting
from .evaluation import RESULTS, ROOT, comparable, current, load_results


@dataclass(frozen=True)
class WeightRow:
    """The runs of one setting at one lambda4: per split, the final return of each seed (and its episodes)."""

    reward_scale: float
    names: tuple[str, ...]
    splits: dict[str, list[tuple[float, int]]]  # split -> [(mean return, episodes) per seed]

    def summary(self, split: str) -> tuple[float, float, int] | None:
        """(mean over seeds, std over seeds, n) on ``split``; None where no seed was evaluated there."""
        runs = self.splits.get(split)
        if not runs:
            return None
        values = [r for r, _ in runs]
        return float(np.mean(values)), float(np.std(values)), len(values)


@dataclass(frozen=True)
class WeightGroup:
    """One setting (method, task, background and every other field equal) at two or more reward weights."""

    method: str
    task: str
    background: str
    rows: tuple[WeightRow, ...]  # by reward weight
    clips: str | None = None  # the bundled clip set, where the background shows clips

    @property
    def where(self) -> str:
        """The background, with its clip set where it has one (the corpus and the legacy clips differ)."""
        return self.background if self.clips is None else f"{self.background} ({self.clips} clips)"

    @property
    def split(self) -> str:
        """The split the verdict compares: the held-out test clips where the background shows clips."""
        return "test" if self.background in CLIP_BACKGROUNDS else "train"

    def verdict(self) -> str:
        """A sentence: the best-returning weight against each other, on :attr:`split`, with n and the spread."""
        scored = [(row, row.summary(self.split)) for row in self.rows]
        scored = [(row, s) for row, s in scored if s is not None]
        if len(scored) < 2:
            return "fewer than two weights evaluated"
        best, (bm, bs, bn) = max(scored, key=lambda x: x[1][0])
        parts = []
        for row, (m, s, n) in scored:
            if row is best:
                continue
            ratio = bm / m if m > 0 else float("inf")
            apart = "beyond" if n > 1 and bn > 1 and bm - bs > m + s else "within" if n > 1 and bn > 1 else "n=1:"
            spread = f"{apart} the seed spread" if apart != "n=1:" else "one seed, no spread to judge by"
            parts.append(f"{ratio:.2f}x the return at lambda4 = {row.reward_scale:g} ({m:.1f}, n={n}; {spread})")
        return (f"{self.method} on {self.task}, background {self.where}: lambda4 = {best.reward_scale:g} "
                f"returns {bm:.1f} (n={bn}) on the {self.split} split, " + "; ".join(parts))


def _key(config: dict) -> str:
    """The setting of a run without its seed and its reward weight."""
    s = setting(config, ignore=("steps", "device", "threads", "precision", "seed"))
    s.get("objective", {}).get("scales", {}).pop("reward", None)
    return json.dumps(s, sort_keys=True)


def weight_groups(folder: Path, results: dict[str, dict] | None = None) -> list[WeightGroup]:
    """Every setting of ``folder``'s compared checkpoints (:func:`tpc_core.results.evaluation.comparable`)
    trained at two or more reward weights, online (world-model-only runs have no policy to score)."""
    by_key: dict[str, dict[float, list[tuple[str, dict[str, tuple[float, int]]]]]] = {}
    meta: dict[str, tuple[str, str, str]] = {}
    for path in comparable(folder):
        try:
            card = read_card(path)
        except CheckpointError:
            continue
        if card.world_model_only or not card.eval:
            continue
        scale = float(card.config.get("objective", {}).get("scales", {}).get("reward", 1.0))
        entry = current(results or {}, path)
        if entry:
            per = {k: (float(v["mean"]), len(v["returns"])) for k, v in entry.get("splits", {}).items()}
            per.setdefault(entry["split"], (float(entry["mean"]), int(entry["episodes"])))
        else:
            last = card.eval[-1]
            per = {card.eval_split: (float(last.return_mean), len(last.returns) or 1)}
        key = _key(card.config)
        env = card.config.get("env", {})
        clips = (env.get("clips", "legacy") if card.background in CLIP_BACKGROUNDS and not env.get("video_dir")
                 else None)
        name = str(path.relative_to(folder).with_suffix("")) if path.is_relative_to(folder) else path.stem
        by_key.setdefault(key, {}).setdefault(scale, []).append((name, per))
        meta[key] = (card.method, card.task, card.background, clips)
    groups = []
    for key, scales in by_key.items():
        if len(scales) < 2:
            continue
        rows = []
        for scale, runs in sorted(scales.items()):
            splits: dict[str, list[tuple[float, int]]] = {}
            for _, per in runs:
                for split, value in per.items():
                    splits.setdefault(split, []).append(value)
            rows.append(WeightRow(scale, tuple(n for n, _ in runs), splits))
        method, task, background, clips = meta[key]
        groups.append(WeightGroup(method, task, background, tuple(rows), clips))
    return sorted(groups, key=lambda g: (g.task, g.background, g.method))


def markdown(groups: list[WeightGroup]) -> str:
    """One table row per setting and weight (mean +- std over seeds, n, both splits), then each verdict."""
    if not groups:
        return "No setting was trained at two reward weights among these checkpoints."
    lines = ["| method | task | background | lambda4 | train split | test split | runs |",
             "|---|---|---|---|---|---|---|"]
    for g in groups:
        for row in g.rows:
            cells = []
            for split in ("train", "test"):
                s = row.summary(split)
                cells.append("-" if s is None else f"{s[0]:.1f} +- {s[1]:.1f} (n={s[2]})")
            lines.append(f"| {g.method} | {g.task} | {g.where} | {row.reward_scale:g} | {cells[0]} | "
                         f"{cells[1]} | {', '.join(row.names)} |")
    lines.append("")
    lines += [f"- {g.verdict()}" for g in groups]
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoints", type=Path, default=ROOT / "checkpoints")
    p.add_argument("--results", type=Path, default=RESULTS, help="The final-policy evaluations.")
    args = p.parse_args()
    print(markdown(weight_groups(args.checkpoints, load_results(args.results))))


if __name__ == "__main__":
    main()
