"""The training card: what a run was, what it cost and what it returned, stored in every checkpoint.

A versioned dataclass with a JSON round trip (:meth:`TrainingCard.to_json` / :meth:`TrainingCard.from_json`).
Version 1 cards (plain dicts, before this class) read as the current version: ``world_model_only`` is then
derived from their ``replay_provenance`` (a run trained only on episodes given in advance, with no behaviour
learning). Version 3 adds ``history``: the objective's terms and their bounds over training (cards before it have
none; since 2026-12-18 also the actor's saturation diagnostics). Version 4 adds ``machines``: the CPU (or
device), threads and precision of each (re)start of the run. Versions 5 and 6 rename presets
(``RENAMED_PRESETS``).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

CARD_VERSION = 6
#: Presets renamed since a card version, applied in order: cards before version 5 called the first cpu preset
#: ``cpu`` (issue 41 gave that name to the competent preset and the old one the name ``cpu_v1``); cards of
#: version 5 called the competent preset's second version ``cpu`` (now ``cpu_v2``; the screen's third stage
#: changed ``cpu`` again).
RENAMED_PRESETS = {5: {"cpu": "cpu_v1"}, 6: {"cpu": "cpu_v2"}}
#: What a card keeps of a run's ``metrics.jsonl`` (:func:`history_from_metrics`): every logged key with one of
#: these prefixes (the objective's terms ``term/*`` beside their bounds ``bound/*``, and the actor's saturation
#: diagnostics ``actor/*``, so that a policy stuck at the squash's ends shows in a shipped card) and these keys.
HISTORY_PREFIXES = ("term/", "bound/", "actor/")
HISTORY_KEYS = ("train/return", "eval/return")


@dataclass
class Evaluation:
    """One evaluation of the mode policy during training."""

    env_steps: int
    return_mean: float
    return_std: float = 0.0
    returns: list[float] = field(default_factory=list)  # one per episode


@dataclass
class TrainingCard:
    """Preset, task, background, seed, env steps, wall time, precision and evaluation returns of one run, with
    its full config and the command that produced it."""

    preset: str
    method: str
    objective: str
    task: str
    background: str
    seed: int
    eval_split: str
    config: dict[str, Any]
    eval: list[Evaluation] = field(default_factory=list)
    command: str = ""
    precision: str | None = None  # the resolved precision it trained in (tpc_core.precision)
    env_steps: int = 0
    updates: int = 0
    wall_time_s: float = 0.0
    skipped_updates: int = 0
    peak_rss_gib: float | None = None
    library_versions: dict[str, str] = field(default_factory=dict)
    world_model_only: bool = False  # no behaviour learning: its evaluation returns are of an untrained actor
    replay_provenance: dict[str, Any] | None = None  # where given-in-advance episodes came from
    exported_from: str | None = None
    #: ``{"env_steps": [...], "term/tpc": [...], "bound/tpc": [...], ...}``, one entry per logged episode
    #: (None where a row lacks the key); what the app's theory figure draws. None on cards before version 3.
    history: dict[str, list[float | None]] | None = None
    #: Where the run trained: one entry per (re)start, ``{"env_steps", "device", "cpu", "threads", "precision"}``,
    #: from the ``start`` events of its ``metrics.jsonl`` (:func:`machines_from_metrics`); None before version 4.
    machines: list[dict[str, Any]] | None = None
    version: int = CARD_VERSION

    @property
    def last_eval(self) -> Evaluation | None:
        return self.eval[-1] if self.eval else None

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types (fields that are None are left out)."""
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainingCard:
        """Read a card of any version; unknown keys are a ``ValueError`` naming them."""
        data = dict(data)
        version = int(data.pop("version", 1))
        if version > CARD_VERSION:
            raise ValueError(f"training card version {version} is newer than this code's {CARD_VERSION}")
        if version == 1:  # the marker of a world-model-only run was its replay provenance
            data.setdefault("world_model_only", bool(data.get("replay_provenance")))
        for since, names in RENAMED_PRESETS.items():
            if version < since and data.get("preset") in names:
                data["preset"] = names[data["preset"]]
                if isinstance(data.get("config"), dict) and "preset" in data["config"]:
                    data["config"] = {**data["config"], "preset": data["preset"]}
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ValueError(f"unknown training card fields: {sorted(unknown)}")
        data["eval"] = [e if isinstance(e, Evaluation) else Evaluation(**e) for e in data.get("eval", [])]
        return cls(**data, version=CARD_VERSION)

    @classmethod
    def for_config(cls, cfg: Any, **fields: Any) -> TrainingCard:
        """A new card for a run of ``cfg`` (a :class:`tpc_core.config.Config`), ``fields`` set on top."""
        from .config import eval_split, to_dict

        base = {"preset": cfg.preset, "method": cfg.method, "objective": cfg.objective.name, "task": cfg.env.task,
                "background": cfg.env.background, "seed": cfg.train.seed,
                "eval_split": eval_split(cfg), "config": to_dict(cfg)}
        fields.setdefault("world_model_only", bool(fields.get("replay_provenance")))
        return cls.from_dict({**base, **fields, "version": CARD_VERSION})

    @classmethod
    def from_json(cls, text: str) -> TrainingCard:
        return cls.from_dict(json.loads(text))


MACHINE_KEYS = ("env_steps", "device", "cpu", "threads", "precision")


def _metric_rows(path: str | Path) -> list[dict[str, Any]]:
    """The rows of a run's ``metrics.jsonl`` that parse as JSON objects (a line cut by a crash mid-write is
    skipped); none when the file is missing."""
    path = Path(path)
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict):
            rows.append(row)
    return rows


def from_metrics(path: str | Path) -> tuple[dict[str, list[float | None]] | None, list[dict[str, Any]] | None]:
    """The card's ``history`` and ``machines`` from one read of a run's ``metrics.jsonl``
    (:func:`history_from_metrics`, :func:`machines_from_metrics`)."""
    rows = _metric_rows(path)
    return _history(rows), _machines(rows)


def machines_from_metrics(path: str | Path) -> list[dict[str, Any]] | None:
    """The card's ``machines``: the ``start`` events of a run's ``metrics.jsonl`` (written at every start and
    resume, :func:`tpc_core.train.train`), each kept as :data:`MACHINE_KEYS`; ``None`` when there are none."""
    return _machines(_metric_rows(path))


def _machines(rows: list[dict[str, Any]]) -> list[dict[str, Any]] | None:
    out = [{k: row[k] for k in MACHINE_KEYS if k in row} for row in rows if row.get("event") == "start"]
    return out or None


def machine_summary(card: TrainingCard, flags: bool = False) -> str:
    """The card's machines in a few words (the CPU model and its threads; each distinct one once), or "-".
    ``flags`` keeps what the CPU's name carries in parentheses (its cores and vector extensions, e.g. "avx2")."""
    seen: list[str] = []
    for m in card.machines or []:
        cpu = str(m.get("cpu") or m.get("device") or "?").replace("(R)", "").replace("(TM)", "")
        cpu = cpu if flags else cpu.split(" (")[0]
        text = f"{cpu}, {m['threads']} thr." if m.get("threads") else cpu
        if text not in seen:
            seen.append(text)
    return "; ".join(seen) or "-"


def history_from_metrics(path: str | Path) -> dict[str, list[float | None]] | None:
    """The card's ``history`` from a run's ``metrics.jsonl``: the rows that carry any :data:`HISTORY_PREFIXES` or
    :data:`HISTORY_KEYS` key, one per env step (the last logged wins: a resumed run logs some steps twice), as
    columns; ``None`` when the file is missing or has no such row. Unreadable lines (a crash mid-write) are
    skipped."""
    return _history(_metric_rows(path))


def _history(rows_in: list[dict[str, Any]]) -> dict[str, list[float | None]] | None:
    rows: dict[int, dict[str, float]] = {}
    for row in rows_in:
        if "event" in row or not isinstance(row.get("env_steps"), int):
            continue
        kept = {k: float(v) for k, v in row.items() if isinstance(v, int | float) and not isinstance(v, bool)
                and (k.startswith(HISTORY_PREFIXES) or k in HISTORY_KEYS)}
        if kept:
            rows[row["env_steps"]] = kept
    if not rows:
        return None
    steps = sorted(rows)
    keys = sorted({k for r in rows.values() for k in r})
    out: dict[str, list[float | None]] = {"env_steps": [float(s) for s in steps]}
    for k in keys:
        out[k] = [v if (v := rows[s].get(k)) is not None and math.isfinite(v) else None for s in steps]
    return out
