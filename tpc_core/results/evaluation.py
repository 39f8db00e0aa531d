"""Evaluate shipped checkpoints over many episodes (a training run evaluates one episode per 10k env steps).

    python scripts/evaluate_checkpoints.py                     # the runs scripts/claims.py compares
    python scripts/evaluate_checkpoints.py checkpoints/x.safetensors --episodes 20

The mode policy's undiscounted return over ``--episodes`` seeded episodes, on the split the run's card was
evaluated on during training (the held-out test clips for natural video and random backgrounds); ``--splits
train test`` also evaluates on the other clip split (``entry["splits"]``), e.g. to compare a video policy's
return on the clips it trained on with the held-out ones (backgrounds without clips have one split). Results go to
``assets/evaluation.json``, keyed by the checkpoint's path and stamped with its sha256: an entry whose file
has changed, or that used other settings, is recomputed; the others are kept.

The conv nets run in the precision the run trained in (``--precision run``, the default; recorded in each
entry's ``precision``), so a reported return does not depend on the CPU that evaluates it: with ``auto`` a
bf16-conv run evaluated on a CPU without native bf16 runs in fp32, a slightly different function, and its
episodes part ways with the bf16 ones after a few hundred steps (one of ten returns by ~85, docs/EXPERIMENTS.md).
On such a CPU a bf16-conv run evaluates slower (bf16 is emulated there).
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import json
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import torch

from ..analysis.cache import checkpoint_hash
from ..card import TrainingCard
from ..checkpoint import RUN, load_agent, planned_precision
from ..config import CLIP_BACKGROUNDS
from ..evaluation import evaluate_returns
from ..files import write_text
from ..precision import PRECISIONS

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "assets" / "evaluation.json"
#: Seed of the evaluation environments (far from the training seeds).
SEED = 10_000


#: Sub-folders of checkpoints/ whose runs claims.py compares (besides the top level).
COMPARED = ("seeds", "negbatch", "video_natural", "random_online", "cheetah", "baselines")


def comparable(folder: Path) -> list[Path]:
    """The checkpoints claims.py compares: ``folder/*.safetensors`` and those of its :data:`COMPARED`
    subfolders (``negbatch/``: TPC and SPC with ``--objective.negatives batch``; ``video_natural/`` and
    ``random_online/``: trained on the natural-video corpus; ``cheetah/``: cheetah_run; ``baselines/``: CURL, DBC
    and CVRL, ``sweeps/baselines.toml``)."""
    found = [p for sub in (".", *COMPARED) for p in (folder / sub).glob("*.safetensors")]
    return sorted(p for p in found if ".probe-" not in p.name)


def negatives_of(card: TrainingCard) -> str | None:
    """The InfoNCE candidate set of a TPC-family run (``objective.negatives``; cards from before the option
    hold the paper's ``"step"``), ``None`` for objectives without it (Dreamer, CVRL)."""
    objective = card.config.get("objective", {})
    return objective.get("negatives", "step") if objective.get("name", "tpc") == "tpc" else None


def key_of(path: Path) -> str:
    """The results' key of a checkpoint: its path relative to the repository (absolute outside it)."""
    path = path.resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def load_results(path: Path = RESULTS) -> dict[str, dict]:
    return json.loads(path.read_text()) if path.exists() else {}


def current(results: dict[str, dict], path: Path) -> dict | None:
    """The stored result of ``path`` when it was computed on this very file, else None."""
    entry = results.get(key_of(path))
    return entry if entry and entry.get("sha256") == checkpoint_hash(path) else None


def evaluate(path: Path, episodes: int, seed: int, progress: bool = True, splits: tuple[str, ...] = (),
             precision: str = RUN) -> dict:
    """The card's evaluation split, plus every split of ``splits`` (under ``"splits"``, each with mean, std and
    returns; the card's split is there too), with the conv nets in ``precision`` (default: the run's own)."""
    agent = load_agent(path, precision=precision)
    card = agent.card
    split = card.eval_split
    if card.background not in CLIP_BACKGROUNDS:
        splits = ()  # no clips: every split shows the same frames
    tick = time.perf_counter()
    per = {}
    for name in dict.fromkeys((split, *splits)):
        res = evaluate_returns(agent, agent.cfg.env, episodes, split=name, seed=seed, progress=progress)
        per[name] = {"mean": res.mean, "std": res.std, "returns": res.returns.round(2).tolist()}
    return {"sha256": checkpoint_hash(path), "method": card.method, "background": card.background,
            "split": split, "episodes": episodes, "seed": seed, "precision": agent.precision.name,
            **per[split], "splits": per,
            "seconds": round(time.perf_counter() - tick, 1)}


def evaluate_bytes(data: bytes, episodes: int, seed: int = SEED) -> dict:
    """:func:`evaluate` of a checkpoint held in memory (a sweep's export, before or wherever it is written), on
    both clip splits for the backgrounds that have them. The entry's sha256 is that of ``data``."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "checkpoint.safetensors"
        path.write_bytes(data)
        return evaluate(path, episodes, seed, progress=False, splits=("train", "test"))  # one split without clips


@contextlib.contextmanager
def _locked(out: Path) -> Iterator[dict[str, dict]]:
    """The stored results, read and rewritten under an exclusive lock (two sweeps, or a sweep and this script,
    may record at once), atomically."""
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.with_name(out.name + ".lock").open("w") as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        results = load_results(out)
        yield results
        write_text(out, json.dumps(dict(sorted(results.items())), indent=1) + "\n")


def record(path: Path, entry: dict, out: Path = RESULTS) -> None:
    """Store ``entry`` as the result of checkpoint ``path`` in ``out``, keeping every other entry."""
    with _locked(out) as results:
        results[key_of(path)] = entry


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoints", nargs="*", type=Path, help="Default: the comparable shipped checkpoints.")
    p.add_argument("--episodes", type=int, default=10, help="Evaluation episodes per checkpoint.")
    p.add_argument("--seed", type=int, default=SEED, help="Seed of the evaluation environments.")
    p.add_argument("--out", type=Path, default=RESULTS, help="The results JSON (updated in place).")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads.")
    p.add_argument("--splits", nargs="+", default=[], choices=["train", "test"],
                   help="Also evaluate on these clip splits (default: only the card's evaluation split).")
    p.add_argument("--precision", default=RUN, choices=[RUN, *PRECISIONS],
                   help="Precision of the conv nets: run (the one the run trained in; default), or a "
                        "train.precision (auto: the fastest on this machine).")
    p.add_argument("--again", action="store_true",
                   help="Evaluate even where a current entry with these settings is stored.")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args()
    if args.episodes < 1:
        p.error("--episodes must be >= 1")
    torch.set_num_threads(args.threads)
    paths = args.checkpoints or comparable(ROOT / "checkpoints")
    missing = [str(c) for c in paths if not c.is_file()]
    if missing:
        p.error(f"not found: {', '.join(missing)}")
    results = load_results(args.out)
    for path in paths:
        entry = current(results, path)
        # no clips (an entry's background is known): the card's split stands for every split
        clipless = entry and entry.get("background", CLIP_BACKGROUNDS[0]) not in CLIP_BACKGROUNDS
        wanted = set() if clipless else set(args.splits)
        # entries from before the field existed do not say: they are kept (docs/EXPERIMENTS.md says how they ran)
        same_precision = entry and entry.get("precision") in (None, planned_precision(path, args.precision))
        if (entry and not args.again and entry["episodes"] == args.episodes and entry["seed"] == args.seed
                and same_precision and wanted <= set(entry.get("splits", {entry["split"]: None}))):
            print(f"keep {key_of(path)}: {entry['mean']:.1f} +- {entry['std']:.1f} ({entry['episodes']} episodes, "
                  f"{entry.get('precision', 'precision not recorded')})")
            continue
        entry = evaluate(path, args.episodes, args.seed, progress=not args.no_progress, splits=tuple(args.splits),
                         precision=args.precision)
        record(path, entry, args.out)  # after each: resumable
        others = "".join(f"; {k} split {v['mean']:.1f} +- {v['std']:.1f}" for k, v in entry["splits"].items()
                         if k != entry["split"])
        where = f"{entry['split']} split{others}, " if entry["background"] in CLIP_BACKGROUNDS else ""
        print(f"{key_of(path)}: {entry['mean']:.1f} +- {entry['std']:.1f} over {args.episodes} episodes "
              f"({where}{entry['precision']}, {entry['seconds']:.0f} s)")


if __name__ == "__main__":
    main()
