"""Sweep files: the runs of a sweep from one TOML file, each resolved to a checked config and the command line
of ``python -m tpc_core.train`` (:func:`load_sweep`); :mod:`tpc_core.sweep` runs them on Ray.

A sweep file::

    [sweep]
    runs_dir = "runs/shipped"      # run folders: <runs_dir>/<name>/ (relative to the project root)
    export_dir = "checkpoints"     # finished runs: <export_dir>/<name>.safetensors (compact, act-only)
    threads = 1                    # torch threads of one run = the Ray CPUs it takes
    results = "docs/RESULTS.md"    # optional: regenerate the results table and claims there as runs land
    evaluate = 10                  # optional: evaluate each final policy over 10 episodes (each clip split)
    evaluations = "assets/evaluation.json"  # where those evaluations go (the default)

    [defaults]                     # every run starts from these
    preset = "cpu"
    steps = 100000
    "objective.negatives" = "step" # any config field, dotted (or as a nested table)

    [[run]]                        # one run
    name = "tpc_cartpole_video_r1000_s0"
    method = "tpc"
    background = "video"
    "objective.scales.reward" = 1000.0

    [[grid]]                       # the product of every list
    name = "{method}_cartpole_{background}_s{seed}"
    method = ["tpc", "spc", "dreamer"]
    background = ["none", "video"]
    seed = [0, 1, 2]

Run fields: ``preset``, ``method``, ``task``, ``background``, ``seed``, ``steps``, ``threads``, any config field
(``model.depth``, ``objective.scales.reward``, ...), and ``replay`` (a world model trained only on episodes that
a finished policy collected, re-rendered under another background; :mod:`tpc_core.shared_episodes`)::

    replay = { policy = "tpc_cartpole_none_s0", episodes = 30, random_episodes = 5, updates = 3000 }

The runs start in this order, as many at a time as the CPUs allow: every ``[[run]]`` in file order, then each
``[[grid]]``'s product (its first list varies slowest). Every run is checked (field names, methods, tasks,
backgrounds, values: the config's own validation) before any run starts; a bad file is a :class:`SweepError`
naming the file, the run and the field.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .cli_config import flatten, merge_dict_overrides, put
from .config import BACKGROUND_NAMES, METHODS, PRESETS, TASKS, Config, make_config

ROOT = Path(__file__).resolve().parent.parent
#: Run fields that are not config paths.
RUN_KEYS = ("name", "preset", "method", "task", "background", "seed", "steps", "threads", "replay")
#: Shortcuts of ``python -m tpc_core.train`` for config fields.
SHORTCUTS = {"task": "env.task", "background": "env.background", "seed": "train.seed", "steps": "train.steps"}
REPLAY_KEYS = {"policy", "background", "episodes", "random_episodes", "updates", "seed"}
SWEEP_KEYS = {"name", "runs_dir", "export_dir", "threads", "results", "evaluate", "evaluations"}


class SweepError(ValueError):
    """A sweep file that cannot run: the message names the file, the run and the field."""


@dataclass(frozen=True)
class Replay:
    """World model only, on episodes collected by the finished ``policy`` (a run of the sweep or a file)."""

    policy: str
    background: str
    episodes: int = 30
    random_episodes: int = 5
    updates: int = 3000
    seed: int = 0


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep, resolved: its config, the train CLI arguments, and where it lives."""

    name: str
    config: Config
    args: tuple[str, ...]  # of python -m tpc_core.train, --out and threads included
    out: str  # run folder, relative to the project root
    export: str  # compact checkpoint, relative to the project root
    threads: int
    replay: Replay | None = None
    after: tuple[str, ...] = ()  # runs of this sweep that must finish first


@dataclass
class Sweep:
    path: Path
    name: str
    runs_dir: str
    export_dir: str
    results: str | None
    runs: list[RunSpec] = field(default_factory=list)
    #: episodes of each final policy's evaluation once exported (0: none), into ``evaluations``
    evaluate: int = 0
    evaluations: str = "assets/evaluation.json"


def _config_paths() -> dict[str, Any]:
    """Every leaf field of :class:`Config` by dotted path, with its default (dict fields stay whole)."""
    out: dict[str, Any] = {}

    def walk(obj: Any, prefix: str) -> None:
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if dataclasses.is_dataclass(value):
                walk(value, f"{prefix}{f.name}.")
            else:
                out[f"{prefix}{f.name}"] = value

    walk(Config(), "")
    return out


def _flatten(values: dict[str, Any]) -> dict[str, Any]:
    """A sweep table's nested tables to dotted keys; ``replay`` (a dict-valued field) stays one value."""
    return flatten(values, keep=("replay",))


def _fill(template: str, values: dict[str, Any], where: str) -> str:
    def sub(m: re.Match) -> str:
        key = m.group(1)
        if key not in values:
            raise SweepError(f"{where}: the name template uses {{{key}}}, which this run does not set")
        value = values[key]
        return f"{value:g}" if isinstance(value, float) else str(value)

    name = re.sub(r"\{([\w.]+)\}", sub, template)
    if not re.fullmatch(r"[A-Za-z0-9_.=-]+", name):
        raise SweepError(f"{where}: run name {name!r} may hold only letters, digits and _ . = -")
    return name


def _cli_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, dict):
        return json.dumps(value)
    return str(value)


def _resolve_run(values: dict[str, Any], sweep: Sweep, threads: int, where: str,
                 export_names: set[str]) -> RunSpec:
    """Check one run's fields and build its config (the config's own validation) and train arguments."""
    paths = _config_paths()
    known_dicts = {p for p, v in paths.items() if isinstance(v, dict)}
    for key in values:
        if key in RUN_KEYS or key in paths or key.rsplit(".", 1)[0] in known_dicts:
            continue
        hint = [p for p in paths if p.endswith("." + key)]
        raise SweepError(f"{where}: unknown field {key!r}" + (f" (did you mean {hint[0]!r}?)" if hint else "")
                         + f"; run fields: {', '.join(RUN_KEYS)} or a config field such as model.depth")
    if "name" not in values:
        raise SweepError(f"{where}: every run needs a name")
    name = str(values["name"])
    where = f"{where} ({name})"
    preset, method = values.get("preset", "cpu"), values.get("method", "tpc")
    if preset not in PRESETS:
        raise SweepError(f"{where}: unknown preset {preset!r}; valid: {', '.join(PRESETS)}")
    if method not in METHODS:
        raise SweepError(f"{where}: unknown method {method!r}; valid: {', '.join(METHODS)}")
    base = make_config(preset, method)
    task = values.get("task")
    if task is not None and task not in TASKS:
        raise SweepError(f"{where}: unknown task {task!r}; valid: {', '.join(TASKS)}")
    background = values.get("background")
    if background is not None and background not in BACKGROUND_NAMES:
        raise SweepError(f"{where}: unknown background {background!r}; valid: {', '.join(BACKGROUND_NAMES)}")
    run_threads = values.get("threads", threads)
    if not isinstance(run_threads, int) or not 1 <= run_threads <= 256:
        raise SweepError(f"{where}: threads must be an integer from 1 to 256, got {run_threads!r}")
    replay = None
    if "replay" in values:
        spec = values["replay"]
        if not isinstance(spec, dict) or "policy" not in spec:
            raise SweepError(f"{where}: replay must be a table with at least a policy")
        unknown = set(spec) - REPLAY_KEYS
        if unknown:
            raise SweepError(f"{where}: unknown replay fields {sorted(unknown)}; valid: {sorted(REPLAY_KEYS)}")
        replay = Replay(**{"background": background or "none", **spec})
        if replay.episodes < 0 or replay.random_episodes < 0 or replay.episodes + replay.random_episodes < 1:
            raise SweepError(f"{where}: replay needs at least one episode")

    changes: dict[str, Any] = {}
    flags: list[str] = []
    fields = {k: v for k, v in values.items() if k not in ("name", "preset", "method", "threads", "replay")}
    if replay is not None:  # the copied episodes are the prefill; the model-only updates run at once
        episodes = replay.episodes + replay.random_episodes
        fields.update({"train.prefill_episodes": episodes, "train.pretrain_updates": replay.updates,
                       "steps": (episodes + 1) * base.env.episode_steps})
    for key, value in fields.items():
        path = SHORTCUTS.get(key, key)
        put(changes, path, value)
        flags += [f"--{path}", _cli_value(value)]
    out = f"{sweep.runs_dir}/{name}"
    flags += ["--train.threads", str(run_threads)]
    changes.setdefault("train", {})["threads"] = run_threads
    for key, value in _flatten(changes).items():
        default = paths.get(key)
        if default is None or isinstance(default, dict):
            continue  # a dict entry (objective.scales.reward) or a field whose default is None
        ok = isinstance(value, type(default)) or (isinstance(default, float) and isinstance(value, int))
        if not ok or (isinstance(value, bool) and not isinstance(default, bool)):
            raise SweepError(f"{where}: {key} must be a {type(default).__name__}, got {value!r}")
    try:
        cfg = make_config(preset, method, **merge_dict_overrides(base, changes))
    except (ValueError, TypeError, SystemExit) as e:
        raise SweepError(f"{where}: {e}") from None
    args = ("--preset", preset, "--method", method, *flags, "--out", out, "--no-progress")
    after = (replay.policy,) if replay is not None and replay.policy in export_names else ()
    return RunSpec(name, cfg, args, out, f"{sweep.export_dir}/{name}.safetensors", run_threads, replay, after)


def load_sweep(path: str | os.PathLike, threads: int | None = None) -> Sweep:
    """Parse and check a sweep file; :class:`SweepError` names the first problem (nothing has run).
    ``threads`` replaces the file's threads of every run (``--threads``)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise SweepError(f"{path}: no such sweep file") from None
    except tomllib.TOMLDecodeError as e:
        raise SweepError(f"{path}: not valid TOML: {e}") from None
    unknown = set(data) - {"sweep", "defaults", "run", "grid"}
    if unknown:
        raise SweepError(f"{path}: unknown tables {sorted(unknown)}; valid: sweep, defaults, run, grid")
    head = data.get("sweep", {})
    bad = set(head) - SWEEP_KEYS
    if bad:
        raise SweepError(f"{path}: unknown [sweep] fields {sorted(bad)}; valid: {sorted(SWEEP_KEYS)}")
    sweep = Sweep(path, head.get("name", path.stem), head.get("runs_dir", f"runs/{path.stem}"),
                  head.get("export_dir", f"checkpoints/{path.stem}"), head.get("results"),
                  evaluate=head.get("evaluate", 0), evaluations=head.get("evaluations", "assets/evaluation.json"))
    if not isinstance(sweep.evaluate, int) or isinstance(sweep.evaluate, bool) or sweep.evaluate < 0:
        raise SweepError(f"{path}: [sweep] evaluate must be a whole number of episodes >= 0 (0: no evaluation), "
                         f"got {sweep.evaluate!r}")
    file_threads = head.get("threads", 1)
    defaults = _flatten(data.get("defaults", {}))
    entries: list[tuple[str, dict[str, Any]]] = []
    for i, run in enumerate(data.get("run", [])):
        entries.append((f"{path}: [[run]] {i + 1}", {**defaults, **_flatten(run)}))
    for i, grid in enumerate(data.get("grid", [])):
        where = f"{path}: [[grid]] {i + 1}"
        grid = _flatten(grid)
        if "name" not in grid:
            raise SweepError(f"{where}: a grid needs a name template such as \"{{method}}_{{task}}_s{{seed}}\"")
        axes = {k: v for k, v in grid.items() if isinstance(v, list)}
        fixed = {k: v for k, v in grid.items() if not isinstance(v, list)}
        for combo in itertools.product(*axes.values()):
            values = {**defaults, **fixed, **dict(zip(axes, combo, strict=True))}
            values["name"] = _fill(str(grid["name"]), values, where)
            entries.append((where, values))
    if not entries:
        raise SweepError(f"{path}: no runs (add [[run]] or [[grid]] tables)")
    names = [values.get("name") for _, values in entries]
    dupes = sorted({n for n in names if names.count(n) > 1 and n is not None})
    if dupes:
        raise SweepError(f"{path}: run names used twice: {', '.join(map(str, dupes))}")
    export_names = {str(n) for n in names}
    if threads is not None:
        entries = [(f"--threads ({where})", {**values, "threads": threads}) for where, values in entries]
    sweep.runs = [_resolve_run(values, sweep, file_threads, where, export_names) for where, values in entries]
    by_name = {r.name: r for r in sweep.runs}
    for r in sweep.runs:
        if r.replay is not None and r.replay.policy in by_name and by_name[r.replay.policy].replay is not None:
            raise SweepError(f"{path} ({r.name}): replay.policy {r.replay.policy!r} is itself a world-model-only run")
    return sweep
