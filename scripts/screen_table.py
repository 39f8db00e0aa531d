"""The table of a screening sweep: each candidate against the baseline, per method, seed by seed.

    python scripts/screen_table.py sweeps/competent_screen.toml
    python scripts/screen_table.py sweeps/competent_screen.toml --out assets/screens/competent.json
    python scripts/screen_table.py sweeps/competent_screen_v3.toml \
        --add final_tpc_s0=checkpoints/study/tpc_cartpole_none_s0.safetensors

Runs are named ``<candidate>_<method>_s<seed>``; the candidate called ``base`` (``--base``) is the baseline. A
run's screen score is the mean of its evaluations from ``--from-steps`` env steps on (default 40k: at 5 episodes
per 10k env steps, the 10 episodes of the 40k and 50k evaluations). Read from each run's card (the export if it
exists, else the run's own checkpoint, marked "running"). The verdict follows docs/EXPERIMENTS.md's protocol: a
candidate helps a method where its lowest seed beats the baseline's highest; hurts where its highest is below
the baseline's lowest; else it is within the seed spread (which one seed between the two already decides).
``--out`` writes every run's curve and score as JSON (what is committed: the runs themselves stay in runs/). A
run whose folder is not on this machine (runs/ stays with the machine it trained on) keeps its record from the
JSON named by ``--stored`` (default: the ``--out`` file, when it exists), so a sweep carried on elsewhere adds to
the table instead of dropping what it had. Each record names the precision the run trained in and its machines,
since runs of one screen may come from different CPUs. ``--add NAME=CHECKPOINT`` adds a run trained outside the
sweep (a longer run of the same settings, say) under a screen name: its curve is cut at ``--until-steps``
(default: the sweep's longest run), since nothing in a run depends on its total steps.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from tpc_core.card import machine_summary  # noqa: E402
from tpc_core.checkpoint import CheckpointError, read_card  # noqa: E402
from tpc_core.files import write_text  # noqa: E402
from tpc_core.sweep_file import load_sweep  # noqa: E402

NAME = re.compile(r"^(?P<candidate>.+)_(?P<method>[a-z_]+?)_s(?P<seed>\d+)$")


def run_records(sweep_path: str | Path, from_steps: int, stored: dict[str, dict] | None = None) -> list[dict]:
    """One record per run of the sweep that has a card: candidate, method, seed, curve, score, state, precision and
    machines. A run with no card here takes its record from ``stored`` (run name -> record), if it is there."""
    sweep = load_sweep(sweep_path)
    out = []
    for run in sweep.runs:
        m = NAME.match(run.name)
        if not m:
            continue
        state, card = "exported", None
        for path, st in ((ROOT / run.export, "exported"), (ROOT / run.out / "checkpoint.safetensors", "running")):
            try:
                card, state = read_card(path), st
                break
            except CheckpointError:
                continue
        if card is None:
            if stored and run.name in stored:  # a run stopped part-way elsewhere is not running here
                rec = stored[run.name]
                out.append({**rec, "state": "stopped elsewhere" if rec.get("state") == "running" else rec["state"],
                            "elsewhere": True})
            continue
        out.append(card_record(run.name, card, state, from_steps))
    return out


def card_record(name: str, card, state: str, from_steps: int, until_steps: int | None = None) -> dict:
    """The record of one run from its card; evaluations after ``until_steps`` (when given) are left out."""
    m = NAME.match(name)
    if not m:
        raise ValueError(f"{name!r} is not a screen run's name (<candidate>_<method>_s<seed>)")
    curve = [(e.env_steps, e.return_mean, len(e.returns) or 1) for e in card.eval
             if until_steps is None or e.env_steps <= until_steps]
    late = [(r, n) for s, r, n in curve if s >= from_steps]
    score = sum(r * n for r, n in late) / sum(n for _, n in late) if late else None
    return {"run": name, "candidate": m["candidate"], "method": m["method"], "seed": int(m["seed"]),
            "state": state, "env_steps": card.env_steps if until_steps is None else min(card.env_steps, until_steps),
            "wall_time_s": round(card.wall_time_s, 1), "precision": card.precision,
            "machines": machine_summary(card, flags=True),
            "curve": [{"env_steps": s, "return": round(r, 1), "episodes": n} for s, r, n in curve],
            "score": None if score is None else round(score, 1)}


def added_records(specs: list[str], from_steps: int, until_steps: int) -> list[dict]:
    """Records of runs trained outside the sweep, from ``NAME=CHECKPOINT`` specs, cut at ``until_steps``. The
    checkpoint's card must name the method and seed that NAME does (a clear error otherwise)."""
    out = []
    for spec in specs:
        name, sep, path = spec.partition("=")
        m = NAME.match(name)
        if not sep or not path or not m:
            raise ValueError(f"--add {spec!r}: expected <candidate>_<method>_s<seed>=CHECKPOINT")
        card = read_card(ROOT / path)
        if card.method != m["method"] or card.seed != int(m["seed"]):
            raise ValueError(f"--add {spec!r}: the checkpoint is {card.method} seed {card.seed}, not "
                             f"{m['method']} seed {m['seed']}")
        if card.env_steps < until_steps:
            raise ValueError(f"--add {spec!r}: the checkpoint has {card.env_steps} env steps, fewer than the "
                             f"screen's {until_steps}")
        rec = card_record(name, card, f"added from {path}, cut at {until_steps} env steps", from_steps, until_steps)
        out.append({**rec, "added": path})
    return out


def _state_note(record: dict) -> str:
    """`` (running)`` or `` (stopped elsewhere)`` after a score whose run has not finished; nothing once exported."""
    return "" if record["state"] == "exported" or record.get("added") else f" ({record['state']})"


def verdict(cand: list[float], base: list[float]) -> str:
    """The protocol's verdict on one method. With one seed of the candidate (and two of the baseline) it says
    what a second seed can still change: "helps" needs every seed above the baseline's highest, "hurts" every
    seed below its lowest, so a first seed between the two decides "within the seed spread" alone."""
    if not cand or not base:
        return "-"
    if len(base) < 2:
        return "n=1: no verdict"
    if min(cand) > max(base):
        return "helps (beyond the spread)" if len(cand) > 1 else "n=1: may help (a second seed decides)"
    if max(cand) < min(base):
        return "hurts (beyond the spread)" if len(cand) > 1 else "n=1: may hurt (a second seed decides)"
    return "within the seed spread" + ("" if len(cand) > 1 else " (n=1: no second seed can change it)")


def table(records: list[dict], base: str = "base") -> str:
    """Markdown: per method and candidate, the scores per seed, their mean, the ratio to the baseline's mean."""
    rows = ["| method | candidate | scores by seed | mean | vs base | verdict |", "|---|---|---|---|---|---|"]
    methods = sorted({r["method"] for r in records})
    for method in methods:
        cands = list(dict.fromkeys(r["candidate"] for r in records if r["method"] == method))
        scores = {c: {r["seed"]: r for r in records if r["method"] == method and r["candidate"] == c} for c in cands}
        base_scores = [r["score"] for r in scores.get(base, {}).values() if r["score"] is not None]
        base_mean = sum(base_scores) / len(base_scores) if base_scores else None
        for c in cands:
            got = [r["score"] for r in scores[c].values() if r["score"] is not None]
            seeds = ", ".join(f"s{s}: {'-' if r['score'] is None else r['score']}{_state_note(r)}"
                              for s, r in sorted(scores[c].items()))
            mean = sum(got) / len(got) if got else None
            ratio = f"{mean / base_mean:.2f}x" if mean is not None and base_mean and c != base else "-"
            rows.append(f"| {method} | {c} | {seeds} | {'-' if mean is None else f'{mean:.1f}'} | {ratio} | "
                        f"{'baseline' if c == base else verdict(got, base_scores)} |")
    return "\n".join(rows)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sweep", help="A screening sweep file (runs named <candidate>_<method>_s<seed>).")
    p.add_argument("--from-steps", type=int, default=40_000, help="Evaluations from this many env steps count.")
    p.add_argument("--base", default="base", help="The baseline's candidate name.")
    p.add_argument("--add", action="append", default=[], metavar="NAME=CHECKPOINT",
                   help="A run trained outside the sweep, under a screen name (repeatable).")
    p.add_argument("--until-steps", type=int, help="Evaluations after this many env steps of an --add run are left "
                                                   "out (default: the sweep's longest run).")
    p.add_argument("--out", help="Write every run's curve and score to this JSON file.")
    p.add_argument("--stored", help="A JSON written by --out whose records stand for runs not on this machine "
                                    "(default: the --out file, when it exists).")
    args = p.parse_args()
    stored_path = args.stored or (args.out if args.out and Path(args.out).exists() else None)
    stored = {}
    if stored_path:
        try:
            stored = {r["run"]: r for r in json.loads(Path(stored_path).read_text())["runs"]}
        except (OSError, ValueError, KeyError, TypeError) as e:
            sys.exit(f"{stored_path}: not a screen table's JSON ({e})")
    records = run_records(args.sweep, args.from_steps, stored)
    if args.add:
        until = args.until_steps or max(r.config.train.steps for r in load_sweep(args.sweep).runs)
        try:
            added = added_records(args.add, args.from_steps, until)
        except (ValueError, CheckpointError) as e:
            sys.exit(str(e))
        names = {r["run"] for r in added}
        records = [r for r in records if r["run"] not in names] + added
    kept = [r["run"] for r in records if r.get("elsewhere")]
    if kept:
        print(f"kept from {stored_path} ({len(kept)} runs not on this machine): {', '.join(kept)}")
    if not records:
        sys.exit(f"no run of {args.sweep} has a checkpoint yet")
    print(table(records, args.base))
    if args.out:
        write_text(args.out, json.dumps({"sweep": str(args.sweep), "from_steps": args.from_steps,
                                         "runs": records}, indent=1))
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
