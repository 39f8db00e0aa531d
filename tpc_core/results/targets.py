"""Issue 41's targets for a competent ``cpu`` preset, read from the confirmation runs' cards and their
many-episode evaluations (``assets/evaluation.json``), beside the old preset's runs.

    python -m tpc_core.results.targets                    # checkpoints/study (the new preset) against checkpoints/
    python -m tpc_core.results.targets --new checkpoints/study --old checkpoints --readme docs/RESULTS.md

The runs are ``sweeps/competent_confirm.toml``'s (``checkpoints/study``), evaluated over 10 episodes by the sweep
(or ``scripts/evaluate_checkpoints.py``). Targets: cartpole_swingup, standard background, 100k env steps, the final
policies' 10-episode means, per method (TPC, Dreamer): a mean >= :data:`TARGET` over 3 seeds with no seed below
:data:`FLOOR`; stretch >= :data:`STRETCH`. Beside them the two checks that the new learner keeps what the old one
had: TPC on cheetah_run (standard) and TPC at lambda4 = 1000 on the natural-video corpus (test clips), each next
to the old preset's run of the same setting. Each new run's wall time is given with the CPU it trained on; the
ratio to the old preset on one CPU is ``scripts/bench_revisions.py``'s (cards of runs on different machines, or
with pauses, do not compare).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..card import machine_summary
from ..checkpoint import CheckpointError, read_card
from ..config import make_config
from .blocks import publish
from .claims import CORPUS, PAPER_VIDEO_REWARD, _stat, final_returns
from .evaluation import RESULTS, comparable, load_results

ROOT = Path(__file__).resolve().parents[2]
#: The preset whose runs the targets read: a run of ``new`` trained with an earlier version of it (a card naming
#: ``cpu_v2``, say) is left out.
PRESET = "cpu"
TARGET, FLOOR, STRETCH, SEEDS = 450.0, 300.0, 600.0, 3
#: Episodes an evaluation needs before its mean counts towards a target (the card's 5-episode ones do not).
EPISODES = 10
STUDY = ROOT / "checkpoints" / "study"
#: The settings of the two checks, as :func:`~tpc_core.results.claims.final_returns` arguments and the
#: (method, background) they read.
CHECKS: dict[str, tuple[dict, tuple[str, str]]] = {
    "cheetah_run, standard background: TPC": ({"task": "cheetah_run", **CORPUS}, ("tpc", "none")),
    f"natural-video corpus, test clips: TPC at lambda4 = {PAPER_VIDEO_REWARD:g}":
        ({"reward_scale": PAPER_VIDEO_REWARD, "split": "test", **CORPUS}, ("tpc", "video")),
}


@dataclass(frozen=True)
class Target:
    """One method's seeds on cartpole_swingup (standard background) and what they meet."""

    method: str
    returns: list[float]  # per seed, the evaluations of at least EPISODES episodes
    short: int  # seeds whose evaluation had fewer episodes (left out)

    @property
    def verdict(self) -> str:
        n = len(self.returns)
        if n < SEEDS:
            missing = f"{n} of {SEEDS} seeds evaluated over >= {EPISODES} episodes"
            return f"n/a ({missing}" + (f"; {self.short} with fewer: evaluate them)" if self.short else ")")
        mean, low = float(np.mean(self.returns)), min(self.returns)
        if mean >= TARGET and low >= FLOOR:
            return "met" + ("; stretch met" if mean >= STRETCH else f"; stretch (>= {STRETCH:g}) not met")
        why = [f"mean {mean:.1f} < {TARGET:g}"] * (mean < TARGET) + [f"a seed at {low:.1f} < {FLOOR:g}"] * (low < FLOOR)
        return "not met (" + ", ".join(why) + ")"

    def numbers(self) -> str:
        if not self.returns:
            return "not trained yet"
        per = ", ".join(f"{r:.1f}" for r in self.returns)
        spread = f" +- {np.std(self.returns):.1f}" if len(self.returns) > 1 else ""
        return f"{np.mean(self.returns):.1f}{spread} (n={len(self.returns)}; seeds {per}; min {min(self.returns):.1f})"


def targets(new: Path, results: dict[str, dict]) -> list[Target]:
    """TPC's and Dreamer's target rows from the runs of ``new`` on cartpole_swingup, standard background (TPC's
    with the ``cpu`` preset's InfoNCE candidates; runs of :data:`PRESET` only)."""
    runs = final_returns(new, results, negatives=make_config(PRESET, "tpc").objective.negatives, preset=PRESET)
    out = []
    for method in ("tpc", "dreamer"):
        seeds = runs.get((method, "none"), [])
        out.append(Target(method, [r for r, n in seeds if n >= EPISODES], sum(n < EPISODES for _, n in seeds)))
    return out


def checks(new: Path, old: Path, results: dict[str, dict]) -> list[tuple[str, str, str]]:
    """``[(setting, new preset's return, old preset's return)]`` for each of :data:`CHECKS` (the new one from the
    runs of :data:`PRESET` in ``new``)."""
    rows = []
    for label, (kw, key) in CHECKS.items():
        got = [_stat(final_returns(folder, results, preset=preset, **kw).get(key))
               for folder, preset in ((new, PRESET), (old, None))]
        rows.append((label, *got))
    return rows


def wall_times(new: Path) -> list[tuple[str, float, int, str]]:
    """``[(run, wall time h, env steps, CPU)]`` of every run of :data:`PRESET` in ``new`` (its card's wall time,
    the machine(s) it trained on)."""
    out = []
    for path in comparable(new):
        try:
            card = read_card(path)
        except CheckpointError:
            continue
        if card.preset != PRESET:
            continue
        out.append((path.stem, card.wall_time_s / 3600, card.env_steps, machine_summary(card)))
    return out


def markdown(new: Path, old: Path, results: dict[str, dict]) -> str:
    rows = [f"| target (cartpole_swingup, standard, 100k env steps, final policy over >= {EPISODES} episodes) | "
            "measured (mean +- std over seeds) | verdict |", "|---|---|---|"]
    for t in targets(new, results):
        rows.append(f"| {t.method}: mean >= {TARGET:g} over {SEEDS} seeds, none below {FLOOR:g} | {t.numbers()} | "
                    f"{t.verdict} |")
    rows += ["", "| check | new preset | old preset |", "|---|---|---|"]
    rows += [f"| {label} | {a} | {b} |" for label, a, b in checks(new, old, results)]
    rows += ["", "| run (new preset) | wall time | env steps | trained on |", "|---|---|---|---|"]
    rows += [f"| {name} | {h:.2f} h | {steps} | {cpu} |" for name, h, steps, cpu in wall_times(new)] or \
        ["| (none yet) | - | - | - |"]
    return "\n".join(rows)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--new", type=Path, default=STUDY, help="The new preset's runs (sweeps/competent_confirm.toml).")
    p.add_argument("--old", type=Path, default=ROOT / "checkpoints", help="The old preset's shipped runs.")
    p.add_argument("--evaluation", type=Path, default=RESULTS, help="Many-episode returns (used where current).")
    p.add_argument("--readme", type=Path, default=None, help="Also rewrite the targets block of this file.")
    args = p.parse_args()
    publish(markdown(args.new, args.old, load_results(args.evaluation)), args.readme, "targets")


if __name__ == "__main__":
    main()
