"""Regenerate the results table (docs/RESULTS.md) from the training cards of the checkpoints in checkpoints/.

    python scripts/results_table.py            # rewrite the table between the markers in docs/RESULTS.md
    python scripts/results_table.py --print    # print it only

Every number comes from a card (written by the training run itself) or, in the "final policy" column, from
``scripts/evaluate_checkpoints.py``'s many-episode evaluation of that very file (``assets/evaluation.json``;
"-" when it has none); nothing is typed in by hand. World-model-only runs (trained on a shared episode set)
have no trained actor, so their cards' returns are not shown.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..card import machine_summary
from ..checkpoint import CheckpointError, read_card
from ..config import CLIP_BACKGROUNDS
from .blocks import rewrite_block
from .evaluation import RESULTS, current, load_results, negatives_of

ROOT = Path(__file__).resolve().parents[2]


def row(path: Path, name: str, results: dict[str, dict]) -> str:
    card = read_card(path)
    wm_only = card.world_model_only  # no trained actor: its returns mean nothing
    evals = [] if wm_only else card.eval
    last = evals[-1] if evals else None
    best = max(evals, key=lambda e: e.return_mean) if evals else None
    scales = card.config.get("objective", {}).get("scales", {})
    last_text = (f"world model only ({card.updates} updates)" if wm_only
                 else f"{last.return_mean:.1f}" if last else "-")
    best_text = f"{best.return_mean:.1f} @ {best.env_steps // 1000}k" if best else "-"
    many = current(results, path) if evals else None
    many_text = f"{many['mean']:.1f} ± {many['std']:.1f} ({many['episodes']} ep.)" if many else "-"
    env = card.config.get("env", {})
    clips = ("" if card.background not in CLIP_BACKGROUNDS else " (own clips)" if env.get("video_dir")
             else f" ({env.get('clips', 'legacy')})")
    return (f"| `{name}` | {card.method} | {card.task} | {card.background} | "
            f"{scales.get('reward', '-')} | {negatives_of(card) or '-'} | {card.seed} | {card.preset} | "
            f"{card.env_steps} | "
            f"{card.wall_time_s / 60:.0f} min | {machine_summary(card)} | {card.eval_split}{clips} | {last_text} | "
            f"{best_text} | {many_text} |")


def table(folder: Path, results: dict[str, dict] | None = None) -> str:
    results = load_results(RESULTS) if results is None else results
    head = ("| checkpoint | method | task | background | lambda4 | negatives | seed | preset | env steps | wall time | "
            "trained on | eval clips | final eval (1 ep.) | best eval (1 ep.) | final policy |\n|" + "---|" * 15)
    rows = []
    for path in sorted([*folder.glob("*.safetensors"), *folder.glob("*/*.safetensors")]):
        if ".probe-" in path.name:
            continue
        try:
            rows.append(row(path, str(path.relative_to(folder)), results))
        except CheckpointError as e:
            rows.append(f"| `{path.relative_to(folder)}` | unreadable: {e} |" + " |" * 14)
    return head + "\n" + ("\n".join(rows) if rows else "| (no checkpoints yet) |" + " |" * 14)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoints", type=Path, default=ROOT / "checkpoints")
    p.add_argument("--readme", type=Path, default=ROOT / "docs" / "RESULTS.md",
                   help="The markdown file whose results block is rewritten.")
    p.add_argument("--evaluation", type=Path, default=RESULTS,
                   help="The final policies' evaluations (scripts/evaluate_checkpoints.py).")
    p.add_argument("--print", action="store_true", help="Print the table instead of rewriting README.")
    args = p.parse_args()
    text = table(args.checkpoints, load_results(args.evaluation))
    if args.print:
        print(text)
        return
    rewrite_block(args.readme, "results", text)
    print(f"wrote {len(text.splitlines()) - 2} rows to {args.readme}")


if __name__ == "__main__":
    main()
