"""Sweeps: many training runs from one TOML file, scheduled by Ray, here or on a cluster.

    python -m tpc_core.sweep sweeps/shipped.toml                 # the embedded local Ray
    python -m tpc_core.sweep sweeps/shipped.toml --list          # the runs and what is done; nothing runs
    python -m tpc_core.sweep sweeps/shipped.toml --only tpc_cartpole_none_s0
    python -m tpc_core.sweep sweeps/shipped.toml --address 10.0.0.1:6379   # an existing cluster (or RAY_ADDRESS)
    python -m tpc_core.sweep sweeps/shipped.toml --loopback      # local Ray in a loopback-only network namespace

A sweep file::

    [sweep]
    runs_dir = "runs/shipped"      # run folders: <runs_dir>/<name>/ (relative to the project root)
    export_dir = "checkpoints"     # finished runs: <export_dir>/<name>.safetensors (compact, act-only)
    threads = 1                    # torch threads of one run = the Ray CPUs it takes
    results = "docs/RESULTS.md"    # optional: regenerate the results table and claims there at the end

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

Every run is checked (field names, methods, tasks, backgrounds, values: the config's own validation) before
any run starts. Each run is ``python -m tpc_core.train ... --out <runs_dir>/<name>`` in a Ray task: it resumes
from its folder, a finished export is skipped, a failed run is reported with its log and the others go on.
Finished runs come back to the driver as compact checkpoints (so a cluster needs no shared filesystem; every
node needs the project at the same path). A live table shows each run's state, env steps, env fps and last
return.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import itertools
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .cli_config import flatten, merge_dict_overrides, put
from .config import BACKGROUND_NAMES, METHODS, PRESETS, TASKS, Config, make_config
from .files import write_bytes

ROOT = Path(__file__).resolve().parent.parent
#: Run fields that are not config paths.
RUN_KEYS = ("name", "preset", "method", "task", "background", "seed", "steps", "threads", "replay")
#: Shortcuts of ``python -m tpc_core.train`` for config fields.
SHORTCUTS = {"task": "env.task", "background": "env.background", "seed": "train.seed", "steps": "train.steps"}
REPLAY_KEYS = {"policy", "background", "episodes", "random_episodes", "updates", "seed"}
SWEEP_KEYS = {"name", "runs_dir", "export_dir", "threads", "results"}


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


# ------------------------------------------------------------------------------------------ parsing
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
                  head.get("export_dir", f"checkpoints/{path.stem}"), head.get("results"))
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


# ------------------------------------------------------------------------------------------ one run (a Ray task)
def _progress(metrics: Path) -> dict[str, Any]:
    """env steps, env fps and last training return from the end of a run's ``metrics.jsonl``."""
    out: dict[str, Any] = {}
    if not metrics.is_file():
        return out
    for line in reversed(metrics.read_text(errors="replace").splitlines()[-50:]):
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        out.setdefault("env_steps", row.get("env_steps"))
        for key, name in (("speed/env_fps", "fps"), ("train/return", "return"), ("precision", "precision")):
            if key in row:
                out.setdefault(name, row[key])
        if len(out) == 4:
            break
    return out


def _die_with_parent() -> None:
    """Child side of Popen: SIGTERM when the Ray worker that started it dies (Linux), so no orphan trains on."""
    with contextlib.suppress(Exception):
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def _prepare_replay(spec: RunSpec, root: Path, log) -> None:
    """Collect the shared episodes once (per policy, background and counts) and copy them into the run's replay."""
    from .shared_episodes import PROVENANCE, collect

    r = spec.replay
    assert r is not None
    shared = root / Path(spec.out).parent / "shared" / f"{r.policy}-{r.background}-{r.episodes}-{r.random_episodes}"
    policy = Path(r.policy) if r.policy.endswith(".safetensors") else root / Path(spec.export).parent / \
        f"{r.policy}.safetensors"
    lock = shared.with_name(shared.name + ".lock")
    lock.parent.mkdir(parents=True, exist_ok=True)
    import fcntl

    with lock.open("w") as held:
        fcntl.flock(held, fcntl.LOCK_EX)  # two runs sharing one set: one collects, the other waits
        if not (shared / PROVENANCE).exists():
            if not policy.is_file():
                raise FileNotFoundError(f"replay.policy {policy} does not exist (train or export it first)")
            if shared.exists():
                shutil.rmtree(shared)  # a collection killed half-way
            log(f"collecting {r.episodes}+{r.random_episodes} episodes with {policy} -> {shared}")
            collect(policy, r.background, r.episodes, r.random_episodes, shared, seed=r.seed)
    replay = root / spec.out / "replay"
    if not (root / spec.out / "checkpoint.safetensors").exists():
        replay.mkdir(parents=True, exist_ok=True)
        for f in [*sorted(shared.glob("episode_*.npz")), shared / PROVENANCE]:
            if not (replay / f.name).exists():
                shutil.copy2(f, replay / f.name)


def execute(spec: RunSpec, root: str, board: Any = None, poll_s: float = 3.0) -> dict[str, Any]:
    """Train ``spec`` as ``python -m tpc_core.train`` in its run folder (resuming), export it compactly, and
    return ``{name, rc, log, node, host, card, export (bytes)}``. Progress goes to ``board`` (a Ray actor)."""
    import socket

    root_p = Path(root)
    out = root_p / spec.out
    out.mkdir(parents=True, exist_ok=True)
    log_path = out.parent / f"{spec.name}.log"
    node = ""
    with contextlib.suppress(Exception):
        import ray

        node = ray.get_runtime_context().get_node_id()
    result: dict[str, Any] = {"name": spec.name, "rc": 0, "log": str(log_path), "node": node,
                              "host": socket.gethostname(), "card": None, "export": None}

    def report(**fields: Any) -> None:
        if board is not None:
            board.update.remote(spec.name, {**fields, "node": node[:8]})

    with log_path.open("a") as log:
        def note(text: str) -> None:
            log.write(f"[sweep {time.strftime('%H:%M:%S')}] {text}\n")
            log.flush()

        try:
            report(state="preparing" if spec.replay else "running")
            if spec.replay is not None:
                _prepare_replay(spec, root_p, note)
            cmd = [sys.executable, "-m", "tpc_core.train", *spec.args]
            note("$ " + " ".join(cmd))
            env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
            report(state="running")
            proc = subprocess.Popen(cmd, cwd=root_p, stdout=log, stderr=subprocess.STDOUT, env=env,
                                    preexec_fn=_die_with_parent)
            try:
                while proc.poll() is None:
                    time.sleep(poll_s)
                    report(state="running", **_progress(out / "metrics.jsonl"))
            finally:
                if proc.poll() is None:
                    proc.terminate()
                    proc.wait(timeout=30)
            result["rc"] = proc.returncode
            if proc.returncode != 0:
                report(state="failed", **_progress(out / "metrics.jsonl"))
                return result
            result["card"], result["export"] = _export_bytes(out / "checkpoint.safetensors")
            report(state="done", **_progress(out / "metrics.jsonl"))
        except Exception as e:  # a failed run is reported, never raised: the other runs go on
            note(f"failed: {type(e).__name__}: {e}")
            result["rc"] = result["rc"] or 1
            result["error"] = f"{type(e).__name__}: {e}"
            report(state="failed")
    return result


def _export_bytes(run_checkpoint: Path) -> tuple[dict[str, Any], bytes]:
    """The compact, act-only export of a run's checkpoint (float16, no optimiser) as bytes, with its card."""
    import tempfile

    from . import checkpoint

    source = str(run_checkpoint.relative_to(ROOT) if run_checkpoint.is_relative_to(ROOT) else run_checkpoint)
    with tempfile.TemporaryDirectory() as tmp:
        path, card = checkpoint.export(run_checkpoint, Path(tmp) / "export.safetensors", exported_from=source)
        return card.to_dict(), path.read_bytes()


# ------------------------------------------------------------------------------------------ the driver
class Table:
    """The live table: one line per run (state, env steps, env fps, last return, node). Env steps are physics
    steps (``train.steps``); env fps is ``speed/env_fps``: frames rendered per second of collection, one per agent
    action (``env.action_repeat`` physics steps)."""

    def __init__(self, specs: list[RunSpec], stream=sys.stderr):
        self.stream, self.width = stream, max(len(s.name) for s in specs)
        self.rows: dict[str, dict[str, Any]] = {s.name: {"state": "queued", "steps": s.config.train.steps}
                                                for s in specs}
        self.tty = stream.isatty()
        self.last_print, self.lines = 0.0, 0

    def update(self, name: str, fields: dict[str, Any]) -> None:
        self.rows[name].update({k: v for k, v in fields.items() if v is not None})

    def render(self) -> str:
        head = (f"{'run':{self.width}s}  {'state':9s} {'env steps':>15s} {'env fps':>7s} {'return':>7s} "
                f"{'node':8s}")
        out = [head]
        for name, r in self.rows.items():
            steps = f"{r.get('env_steps') or 0}/{r['steps']}"
            fps = f"{r['fps']:.0f}" if isinstance(r.get("fps"), (int, float)) else "-"
            ret = f"{r['return']:.1f}" if isinstance(r.get("return"), (int, float)) else "-"
            out.append(f"{name:{self.width}s}  {r['state']:9s} {steps:>15s} {fps:>7s} {ret:>7s} "
                       f"{r.get('node', ''):8s}")
        return "\n".join(out)

    def show(self, force: bool = False) -> None:
        """Redraw in place on a terminal; elsewhere (a log) print a snapshot every 60 s or when forced."""
        now = time.time()
        if self.tty:
            if self.lines:
                self.stream.write(f"\x1b[{self.lines}F\x1b[J")
            text = self.render()
            self.stream.write(text + "\n")
            self.lines = text.count("\n") + 1
        elif force or now - self.last_print > 60:
            self.stream.write(time.strftime("%H:%M:%S ") + "sweep status\n" + self.render() + "\n")
            self.last_print = now
        self.stream.flush()


def _board_class():
    import ray

    @ray.remote(num_cpus=0)
    class Board:
        """Progress reports of the running tasks (works across nodes)."""

        def __init__(self) -> None:
            self.rows: dict[str, dict[str, Any]] = {}

        def update(self, name: str, fields: dict[str, Any]) -> None:
            self.rows.setdefault(name, {}).update(fields)

        def snapshot(self) -> dict[str, dict[str, Any]]:
            return self.rows

    return Board


def _exported_steps(path: Path) -> int | None:
    """The env steps in an exported checkpoint's card (for the table), or None where it cannot be read."""
    from .checkpoint import read_card
    from .files import CheckpointError

    try:
        return read_card(path).env_steps
    except (CheckpointError, OSError):
        return None


def run_sweep(sweep: Sweep, address: str | None = None, only: list[str] | None = None,
              results: bool = True, stream=sys.stderr) -> tuple[int, int]:
    """Run every unfinished run of ``sweep`` through Ray; returns (runs exported, runs failed)."""
    import ray

    specs = [s for s in sweep.runs if not only or s.name in only]
    todo, done = [], set()
    for s in specs:
        if (ROOT / s.export).exists():
            done.add(s.name)
        else:
            todo.append(s)
    table = Table(specs, stream)
    for s in specs:
        if s.name in done:
            table.update(s.name, {"state": "skipped", "env_steps": _exported_steps(ROOT / s.export)})
    if not todo:
        table.show(force=True)
        stream.write("every run is exported already; nothing to do\n")
        return len(done), 0
    address = address or os.environ.get("RAY_ADDRESS") or None
    ray.init(address=address, include_dashboard=False, log_to_driver=False, configure_logging=False,
             runtime_env={"env_vars": {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}})
    failed = exported = 0
    try:
        board = _board_class().remote()
        task = ray.remote(execute)
        pending = {s.name: s for s in todo}
        futures: dict[Any, RunSpec] = {}
        while pending or futures:
            for name, s in list(pending.items()):
                blocked = [a for a in s.after if a not in done]
                if any(table.rows.get(a, {}).get("state") == "failed" for a in blocked) or \
                        any(a not in table.rows and not (ROOT / f"{sweep.export_dir}/{a}.safetensors").exists()
                            for a in blocked):
                    table.update(name, {"state": "failed"})
                    stream.write(f"FAILED {name}: its replay policy {blocked} did not finish\n")
                    failed += 1
                    del pending[name]
                elif not blocked:
                    futures[task.options(num_cpus=s.threads, max_retries=0).remote(s, str(ROOT), board)] = s
                    table.update(name, {"state": "submitted"})
                    del pending[name]
            ready, _ = ray.wait(list(futures), num_returns=1, timeout=2.0)
            for name, fields in ray.get(board.snapshot.remote()).items():
                if table.rows[name]["state"] not in ("done", "failed"):
                    table.update(name, fields)
            for ref in ready:
                s = futures.pop(ref)
                try:
                    res = ray.get(ref)
                except Exception as e:  # the task itself died (a node lost, out of memory)
                    res = {"rc": 1, "log": f"{sweep.runs_dir}/{s.name}.log", "error": repr(e)}
                if res["rc"] != 0 or res.get("export") is None:
                    failed += 1
                    table.update(s.name, {"state": "failed"})
                    stream.write(f"FAILED {s.name} (exit {res['rc']}{'; ' + res['error'] if 'error' in res else ''})"
                                 f"; log: {res['log']}\n")
                else:
                    write_bytes(ROOT / s.export, res["export"])
                    done.add(s.name)
                    exported += 1
                    table.update(s.name, {"state": "done"})
                    stream.write(f"done {s.name} -> {s.export} (node {res['node'][:8]} on {res['host']})\n")
                table.show(force=True)
            table.show()
    finally:
        ray.shutdown()
    table.show(force=True)
    if results and sweep.results and exported:
        regenerate_results(sweep, stream)
    return len(done), failed


def regenerate_results(sweep: Sweep, stream=sys.stderr) -> None:
    """Rewrite the results table and the claims in ``sweep.results`` from the exported checkpoints' cards."""
    for script in ("table", "claims"):
        cmd = [sys.executable, "-m", f"tpc_core.results.{script}", "--checkpoints", str(ROOT / sweep.export_dir),
               "--readme", str(ROOT / sweep.results)]
        res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        status = "regenerated" if res.returncode == 0 else f"FAILED (exit {res.returncode}): {res.stderr[-500:]}"
        stream.write(f"{script} -> {sweep.results}: {status}\n")


def _reexec_in_loopback_namespace(argv: list[str]) -> None:
    """Re-run this command inside a new network namespace that has only the loopback up (``unshare -n``)."""
    if shutil.which("unshare") is None:
        raise SystemExit("--loopback needs util-linux's unshare")
    inner = [sys.executable, "-m", "tpc_core.sweep", *[a for a in argv if a != "--loopback"], "--_in-namespace"]
    flags = ["-n"] if os.geteuid() == 0 else ["-r", "-n"]  # unprivileged: a user namespace maps us to root
    script = 'ip link set lo up 2>/dev/null || true; exec "$@"'
    os.execvp("unshare", ["unshare", *flags, "--", "sh", "-c", script, "sh", *inner])


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m tpc_core.sweep", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", type=Path, help="A sweep file (TOML), e.g. sweeps/shipped.toml.")
    p.add_argument("--address", default=None, help="An existing Ray cluster (default: RAY_ADDRESS, else a local Ray).")
    p.add_argument("--only", nargs="+", metavar="NAME", help="Only these runs.")
    p.add_argument("--list", action="store_true", help="Print the runs, their commands and what is done; exit.")
    p.add_argument("--no-results", action="store_true", help="Do not regenerate the results at the end.")
    p.add_argument("--threads", type=int, default=None, metavar="N",
                   help="Torch threads (= Ray CPUs) of every run, instead of the file's: e.g. the last unfinished "
                        "run of a sweep on all the cores. A resumed run takes the new value (results do not depend "
                        "on it).")
    p.add_argument("--loopback", action="store_true",
                   help="Start the local Ray inside a network namespace with only the loopback (unshare -n): for "
                        "machines whose only reachable address is the loopback.")
    p.add_argument("--_in-namespace", dest="in_namespace", action="store_true", help=argparse.SUPPRESS)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        sweep = load_sweep(args.file, args.threads)
    except SweepError as e:
        parser.error(str(e))
    names = {r.name for r in sweep.runs}
    if args.only:
        unknown = sorted(set(args.only) - names)
        if unknown:
            parser.error(f"unknown runs {unknown}; this sweep has: {', '.join(sorted(names))}")
    if args.list:
        for r in sweep.runs:
            if args.only and r.name not in args.only:
                continue
            state = "done" if (ROOT / r.export).exists() else "todo"
            print(f"{state}  {r.name}: python -m tpc_core.train {' '.join(r.args)}"
                  + (f"  [replay: {r.replay}]" if r.replay else ""))
        return 0
    if args.loopback and not args.in_namespace:
        _reexec_in_loopback_namespace(argv)
    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)  # so that Ray shuts down (and its runs stop) on a plain kill too
    try:
        done, failed = run_sweep(sweep, args.address, args.only, results=not args.no_results)
    except KeyboardInterrupt:
        print(f"sweep {sweep.name} interrupted; the same command resumes every unfinished run", file=sys.stderr)
        return 130
    total = len(args.only) if args.only else len(sweep.runs)
    print(f"sweep {sweep.name}: {done} of {total} runs exported" + (f", {failed} failed" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
