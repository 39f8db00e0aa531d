"""What the reward weight does (paper appendix A.2 raises lambda4 under natural video): the checkpoints of one
setting that differ only in lambda4 (``objective.scales.reward``), side by side, from their final-policy
evaluations (``assets/evaluation.json``: many episodes, both clip splits) where current, else the card's last
evaluation; and what the weight does to the same checkpoints' latent and reward head
(:mod:`tpc_core.analysis.weight_effects`, stored in ``assets/reward_weight_effects.json`` by ``--measure``).

    python -m tpc_core.results.reward_weight             # the table over checkpoints/
    python -m tpc_core.results.reward_weight --measure   # first measure the checkpoints without a current record
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..checkpoint import CheckpointError, read_card
from ..config import CLIP_BACKGROUNDS, setting
from ..files import write_text
from .curves import NOT_SETTING, values_key
from .evaluation import RESULTS, ROOT, comparable, current, key_of, load_results

#: The latent and reward-head measures of the compared checkpoints (``--measure``), keyed like evaluation.json.
EFFECTS = ROOT / "assets" / "reward_weight_effects.json"
#: The measures of :class:`~tpc_core.analysis.weight_effects.WeightEffects`, with their column titles.
MEASURES = {"shift": "shift (background switch)", "reward_r2": "reward head R²", "state_r2": "state R²"}


@dataclass(frozen=True)
class WeightRow:
    """The runs of one setting at one lambda4: per split, the final return of each seed (and its episodes)."""

    reward_scale: float
    names: tuple[str, ...]
    splits: dict[str, list[tuple[float, int]]]  # split -> [(mean return, episodes) per seed]
    effects: tuple[dict, ...] = ()  # the current weight-effects records of the seeds that have one

    def effect(self, measure: str) -> tuple[float, float, int] | None:
        """(mean over seeds, std over seeds, n) of one of :data:`MEASURES`; None where no seed was measured."""
        values = [e[measure] for e in self.effects if e.get(measure) is not None]
        return (float(np.mean(values)), float(np.std(values)), len(values)) if values else None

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
        text = (f"{self.method} on {self.task}, background {self.where}: lambda4 = {best.reward_scale:g} "
                f"returns {bm:.1f} (n={bn}) on the {self.split} split, " + "; ".join(parts))
        return text + self.effects_sentence()

    def effects_sentence(self) -> str:
        """What raising lambda4 from the lowest to the highest weight did to the latent and the reward head."""
        low, high = self.rows[0], self.rows[-1]
        moves = []
        for measure, title in MEASURES.items():
            a, b = low.effect(measure), high.effect(measure)
            if a is not None and b is not None:
                moves.append(f"{title} {a[0]:.2f} (n={a[2]}) -> {b[0]:.2f} (n={b[2]})")
        if not moves:
            return ""
        return (f". From lambda4 = {low.reward_scale:g} to {high.reward_scale:g}: " + ", ".join(moves))


def _key(config: dict) -> str:
    """The setting of a run (:func:`tpc_core.results.curves.setting_key`'s) without its reward weight."""
    s = setting(config, NOT_SETTING)
    s.get("objective", {}).get("scales", {}).pop("reward", None)
    return values_key(s)


def weight_groups(folder: Path, results: dict[str, dict] | None = None,
                  effects: dict[str, dict] | None = None) -> list[WeightGroup]:
    """Every setting of ``folder``'s compared checkpoints (:func:`tpc_core.results.evaluation.comparable`)
    trained at two or more reward weights, online (world-model-only runs have no policy to score); ``effects``:
    the stored weight-effects records (:data:`EFFECTS`), used where current."""
    by_key: dict[str, dict[float, list[tuple[str, dict[str, tuple[float, int]], dict | None]]]] = {}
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
        by_key.setdefault(key, {}).setdefault(scale, []).append((name, per, current(effects or {}, path)))
        meta[key] = (card.method, card.task, card.background, clips)
    groups = []
    for key, scales in by_key.items():
        if len(scales) < 2:
            continue
        rows = []
        for scale, runs in sorted(scales.items()):
            splits: dict[str, list[tuple[float, int]]] = {}
            for _, per, _ in runs:
                for split, value in per.items():
                    splits.setdefault(split, []).append(value)
            rows.append(WeightRow(scale, tuple(n for n, _, _ in runs), splits,
                                  tuple(e for _, _, e in runs if e is not None)))
        method, task, background, clips = meta[key]
        groups.append(WeightGroup(method, task, background, tuple(rows), clips))
    return sorted(groups, key=lambda g: (g.task, g.background, g.method))


def markdown(groups: list[WeightGroup]) -> str:
    """One table row per setting and weight (mean +- std over seeds, n, both splits), then each verdict."""
    if not groups:
        return "No setting was trained at two reward weights among these checkpoints."
    lines = ["| method | task | background | lambda4 | train split | test split | "
             + " | ".join(MEASURES.values()) + " | runs |", "|---" * (6 + len(MEASURES)) + "|"]
    for g in groups:
        for row in g.rows:
            cells = []
            for split in ("train", "test"):
                s = row.summary(split)
                cells.append("-" if s is None else f"{s[0]:.1f} +- {s[1]:.1f} (n={s[2]})")
            for measure in MEASURES:
                e = row.effect(measure)
                cells.append("-" if e is None else f"{e[0]:.2f} +- {e[1]:.2f} (n={e[2]})")
            lines.append(f"| {g.method} | {g.task} | {g.where} | {row.reward_scale:g} | " + " | ".join(cells)
                         + f" | {', '.join(row.names)} |")
    lines.append("")
    lines += [f"- {g.verdict()}" for g in groups]
    return "\n".join(lines)


def load_effects(path: Path = EFFECTS) -> dict[str, dict]:
    return json.loads(path.read_text()) if path.exists() else {}


def measure_effects(folder: Path, out: Path = EFFECTS, progress: bool = True) -> dict[str, dict]:
    """Measure every checkpoint of ``folder``'s weight groups that has no current record in ``out`` (each
    stamped with its file's sha256, written as it is measured, so a stopped run keeps what it measured)."""
    from ..analysis.cache import checkpoint_hash
    from ..analysis.weight_effects import weight_effects
    from ..checkpoint import RUN, load_agent

    stored = load_effects(out)
    paths = [folder / f"{name}.safetensors" for g in weight_groups(folder) for row in g.rows for name in row.names]
    todo = [p for p in paths if current(stored, p) is None]
    for i, path in enumerate(todo, 1):
        if progress:
            print(f"[{i}/{len(todo)}] {path.name}", flush=True)
        agent = load_agent(path, precision=RUN)  # the run's own precision: a measure independent of the CPU
        record = weight_effects(agent, agent.cfg.env, progress=progress).to_dict()
        stored[key_of(path)] = {**record, "precision": agent.precision.name, "sha256": checkpoint_hash(path)}
        write_text(out, json.dumps(stored, indent=1, sort_keys=True) + "\n")
    return stored


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoints", type=Path, default=ROOT / "checkpoints")
    p.add_argument("--results", type=Path, default=RESULTS, help="The final-policy evaluations.")
    p.add_argument("--effects", type=Path, default=EFFECTS, help="The latent and reward-head measures.")
    p.add_argument("--measure", action="store_true", help="Measure the checkpoints without a current record first.")
    args = p.parse_args()
    effects = measure_effects(args.checkpoints, args.effects) if args.measure else load_effects(args.effects)
    print(markdown(weight_groups(args.checkpoints, load_results(args.results), effects)))


if __name__ == "__main__":
    main()
