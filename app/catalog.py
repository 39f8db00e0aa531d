"""The checkpoints the app can show: found on disk, described by their training cards, loaded on demand.

No UI imports. Everything a visitor sends is checked here against what is on disk (:func:`check_choice`,
:func:`check_int`), because the page can be bypassed through the API. Problems are raised as
:class:`AppError` with a message meant for the page.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tpc_core.card import TrainingCard

CHECKPOINT_GLOBS = ("*.safetensors", "*/*.safetensors")


class AppError(Exception):
    """A problem to show to the visitor as it is (bad input, missing or unreadable checkpoint)."""


def check_choice(value: Any, choices: Iterable[str], what: str) -> str:
    """``value`` if it is one of ``choices``, else an :class:`AppError` naming the valid ones."""
    choices = list(choices)
    if not isinstance(value, str) or value not in choices:
        shown = ", ".join(choices[:8]) + (" ..." if len(choices) > 8 else "")
        raise AppError(f"{what} must be one of: {shown} (got {value!r})")
    return value


def as_list(paths: Any) -> list[Any]:
    """A visitor's checkpoint selection as a list: one value (a single-choice dropdown) becomes a list of one."""
    return list(paths) if isinstance(paths, list | tuple) else [paths]


def check_int(value: Any, lo: int, hi: int, what: str) -> int:
    """``value`` as an int in ``[lo, hi]`` (floats with an integral value are accepted)."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) \
            or value != int(value):
        raise AppError(f"{what} must be a whole number between {lo} and {hi} (got {value!r})")
    if not lo <= int(value) <= hi:
        raise AppError(f"{what} must be between {lo} and {hi} (got {int(value)})")
    return int(value)


def check_float(value: Any, lo: float, hi: float, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) \
            or not lo <= value <= hi:
        raise AppError(f"{what} must be a number between {lo:g} and {hi:g} (got {value!r})")
    return float(value)


@dataclass(frozen=True)
class CheckpointInfo:
    """What a training card says about one checkpoint file."""

    path: str
    name: str
    method: str
    task: str
    background: str
    preset: str
    reward_scale: float
    env_steps: int
    eval_returns: tuple[tuple[int, float], ...]  # (env steps, mean return) of each evaluation
    world_model_only: bool = False  # trained on saved episodes without behaviour learning: no policy to score

    @property
    def label(self) -> str:
        steps = f"{self.env_steps / 1000:g}k" if self.env_steps >= 1000 else str(self.env_steps)
        return (f"{self.method} · {self.task} · bg {self.background} · λ4={self.reward_scale:g} · "
                f"{steps} steps · {self.name}")

    @property
    def last_return(self) -> float | None:
        """The last evaluation's return; ``None`` before any, and for world-model-only runs (their actor was
        never trained, so its return says nothing about the method)."""
        return self.eval_returns[-1][1] if self.eval_returns and not self.world_model_only else None


def world_models_cover_more(infos: Iterable[CheckpointInfo], methods: Iterable[str]) -> bool:
    """The training regime a comparison of ``methods`` keeps: True (world models trained on fixed episodes) when
    those cover more of the methods than the agents trained online, else False (ties: online)."""
    infos, methods = list(infos), set(methods)
    return max((False, True), key=lambda wm: (len({i.method for i in infos if i.world_model_only == wm
                                                   and i.method in methods}), not wm))


def info_from_card(path: Path, card: TrainingCard, name: str) -> CheckpointInfo:
    cfg = card.config
    scales = cfg.get("objective", {}).get("scales", {})
    evals = tuple((int(e.env_steps), float(e.return_mean)) for e in card.eval)
    return CheckpointInfo(str(path), name, card.method, card.task, card.background, card.preset,
                          float(scales.get("reward", math.nan)), int(card.env_steps), evals,
                          world_model_only=card.world_model_only)


class Catalog:
    """Checkpoints under ``checkpoint_dir`` (``*.safetensors`` and ``*/*.safetensors``) and finished app
    runs under ``runs_dir`` (``*/checkpoint.safetensors``); agents loaded lazily, a few kept in memory.

    Shared by every visitor: its caches only ever hold values read from disk (keyed by path and mtime),
    and loaded agents are used for inference only.
    """

    def __init__(self, checkpoint_dir: str | Path, runs_dir: str | Path | None = None, max_agents: int = 6):
        self.checkpoint_dir = Path(checkpoint_dir)
        self.runs_dir = Path(runs_dir) if runs_dir is not None else None
        self.max_agents = max_agents
        self.hidden_dirs: set[Path] = set()  # run folders still being written by a training job
        self._cards: dict[tuple[str, int, int], CheckpointInfo | str] = {}
        self._agents: OrderedDict[tuple[str, int], Any] = OrderedDict()
        self._lock = threading.Lock()

    # ---------------------------------------------------------------------------------- listing
    def _files(self) -> list[tuple[Path, str]]:
        found: list[tuple[Path, str]] = []
        if self.checkpoint_dir.is_dir():
            for pattern in CHECKPOINT_GLOBS:
                for f in sorted(self.checkpoint_dir.glob(pattern)):
                    if ".probe-" in f.name:  # probe decoders saved beside their checkpoint
                        continue
                    found.append((f, str(f.relative_to(self.checkpoint_dir).with_suffix(""))))
        if self.runs_dir is not None and self.runs_dir.is_dir():
            for f in sorted(self.runs_dir.glob("*/checkpoint.safetensors")):
                if f.parent.resolve() not in self.hidden_dirs:
                    found.append((f, f.parent.name))
        return found

    def scan(self) -> tuple[list[CheckpointInfo], list[str]]:
        """Readable checkpoints and one message per file skipped, with the reason (each file checked whole,
        metadata and every tensor, once per mtime and size: :func:`tpc_core.checkpoint.verify`)."""
        from tpc_core.checkpoint import CheckpointError, verify

        infos: list[CheckpointInfo] = []
        problems: list[str] = []
        for path, name in self._files():
            try:
                stat = path.stat()
            except OSError:
                continue  # removed while listing
            key = (str(path), stat.st_mtime_ns, stat.st_size)
            entry = self._cards.get(key)
            if entry is None:
                try:
                    entry = info_from_card(path, verify(path), name)
                except CheckpointError as e:
                    entry = f"{name}: {e}".replace(str(path) + ": ", "")
                except (KeyError, ValueError, TypeError) as e:
                    entry = f"{name}: the training card is unreadable ({e})"
                self._cards[key] = entry
            if isinstance(entry, str):
                problems.append(entry)
            else:
                infos.append(entry)
        return infos, problems

    def checkpoints(self) -> list[CheckpointInfo]:
        """Readable checkpoints, grouped by method and task, most trained first."""
        return sorted(self.scan()[0], key=lambda i: (i.method, i.task, -i.env_steps, i.name))

    def missing_message(self) -> str | None:
        """Why there is nothing to show, or None when at least one checkpoint is readable."""
        infos, problems = self.scan()
        if infos:
            return None
        if not self.checkpoint_dir.is_dir():
            where = f"The checkpoint folder `{self.checkpoint_dir}` does not exist."
        else:
            where = f"No readable checkpoint in `{self.checkpoint_dir}`."
        extra = (" Unreadable: " + "; ".join(problems) + ".") if problems else ""
        return where + extra + " Train a `debug` checkpoint (seconds) with the button below."

    def info(self, path: Any) -> CheckpointInfo:
        """The listed checkpoint with this path; anything else (typo, stale page, crafted request) is refused."""
        infos = self.checkpoints()
        for info in infos:
            if info.path == path:
                return info
        if not infos:
            raise AppError(self.missing_message() or "no checkpoints")
        raise AppError(f"unknown checkpoint {path!r}: pick one from the list (press ↻ to refresh it)")

    def infos(self, paths: Sequence[Any], lo: int = 1, hi: int = 3) -> list[CheckpointInfo]:
        if not isinstance(paths, list | tuple) or not lo <= len(paths) <= hi:
            raise AppError(f"choose between {lo} and {hi} checkpoints")
        infos = [self.info(p) for p in paths]
        twice = sorted({i.name for i in infos if sum(j.path == i.path for j in infos) > 1})
        if twice:  # one run sent twice would count as two seeds
            raise AppError(f"each checkpoint may be chosen once: {', '.join(twice)} was chosen more than once")
        return infos

    def card(self, path: Any) -> TrainingCard:
        """The training card of a listed checkpoint (read from the file's header, no weights loaded)."""
        from tpc_core.checkpoint import CheckpointError, read_card

        info = self.info(path)
        try:
            return read_card(info.path)
        except (CheckpointError, KeyError, ValueError, TypeError) as e:
            raise AppError(f"{info.name}: the training card is unreadable ({e})") from e

    # ---------------------------------------------------------------------------------- loading
    def agent(self, path: str) -> Any:
        """The loaded :class:`tpc_core.agent.Agent` of a listed checkpoint (LRU cache, eval mode)."""
        from tpc_core.checkpoint import CheckpointError, load_agent

        info = self.info(path)
        try:
            key = (info.path, Path(info.path).stat().st_mtime_ns)
        except OSError as e:
            raise AppError(f"{info.name}: cannot read the file ({e})") from e
        with self._lock:
            if key in self._agents:
                self._agents.move_to_end(key)
                return self._agents[key]
            try:
                agent = load_agent(info.path, device="cpu")
            except CheckpointError as e:
                raise AppError(f"{info.name}: {e}".replace(info.path + ": ", "")) from e
            except (RuntimeError, ValueError, KeyError, TypeError) as e:
                raise AppError(f"{info.name}: incompatible checkpoint ({e})") from e
            if agent.cfg.env.obs == "state":
                raise AppError(f"{info.name}: trained on the task's state vector (env.obs = state, a diagnosis "
                               "of the behaviour learner), not on frames: the app shows agents that see pixels")
            for p in agent.parameters():
                p.requires_grad_(False)
            self._agents[key] = agent
            while len(self._agents) > self.max_agents:
                self._agents.popitem(last=False)
            return agent
