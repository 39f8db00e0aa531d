"""Sweeps: many training runs from one TOML file, scheduled by Ray, here or on a cluster.

    python -m tpc_core.sweep sweeps/shipped.toml                 # the embedded local Ray
    python -m tpc_core.sweep sweeps/shipped.toml --list          # the runs and what is done; nothing runs
    python -m tpc_core.sweep sweeps/shipped.toml --only tpc_cartpole_none_s0
    python -m tpc_core.sweep sweeps/shipped.toml --cpus 1        # one run at a time, one core left free
    python -m tpc_core.sweep sweeps/shipped.toml --address 10.0.0.1:6379   # an existing cluster (or RAY_ADDRESS)
    python -m tpc_core.sweep sweeps/shipped.toml --loopback      # local Ray in a loopback-only network namespace

The file format: :mod:`tpc_core.sweep_file` (``--help`` prints it). Every run is checked (field names, methods,
tasks, backgrounds, values: the config's own validation) before any run starts. Each run is ``python -m
tpc_core.train ... --out <runs_dir>/<name>`` in a Ray task (:mod:`tpc_core.sweep_task`): it resumes from its
folder, a finished export is skipped, a failed run is reported with its log and the others go on. Finished runs
come back to the driver as compact checkpoints (so a cluster needs no shared filesystem; every node needs the
project at the same path), evaluated where the file says ``evaluate = N``. A live table shows each run's state,
env steps, env fps, last return and time left.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from . import sweep_file
from .config import CLIP_BACKGROUNDS
from .files import write_bytes
from .results import evaluation
from .sweep_file import ROOT, RunSpec, Sweep, SweepError, load_sweep
from .sweep_task import evaluate_export, evaluation_text, execute, progress


class Table:
    """The live table: one line per run (state, env steps, env fps, last return, time left, node). Env steps are
    physics steps (``train.steps``); env fps is ``speed/env_fps``: frames rendered per second of collection, one per
    agent action (``env.action_repeat`` physics steps); the time left extrapolates the env steps per second of wall
    time since this sweep first saw the run progress (collection, updates and evaluations together)."""

    def __init__(self, specs: list[RunSpec], stream=sys.stderr):
        self.stream, self.width = stream, max(len(s.name) for s in specs)
        self.rows: dict[str, dict[str, Any]] = {s.name: {"state": "queued", "steps": s.config.train.steps}
                                                for s in specs}
        self.tty = stream.isatty()
        self.last_print, self.lines = 0.0, 0
        self.first_seen: dict[str, tuple[float, int]] = {}  # (time, env steps) of a run's first progress report

    def update(self, name: str, fields: dict[str, Any], now: float | None = None) -> None:
        row = self.rows[name]
        row.update({k: v for k, v in fields.items() if v is not None})
        steps = fields.get("env_steps")
        if row["state"] == "running" and isinstance(steps, int) and row.get("seen", (0, None))[1] != steps:
            now = time.time() if now is None else now  # when the run's steps last changed
            self.first_seen.setdefault(name, (now, steps))
            row["seen"] = (now, steps)

    def eta(self, name: str) -> str:
        """Time left at the env-step rate seen since this sweep first saw the run progress ("-" before that)."""
        row, first = self.rows[name], self.first_seen.get(name)
        if row["state"] != "running" or first is None or "seen" not in row:
            return "-"
        (t0, s0), (t1, s1) = first, row["seen"]
        if s1 <= s0 or t1 <= t0:
            return "-"
        minutes = round((row["steps"] - s1) / ((s1 - s0) / (t1 - t0)) / 60)
        return f"{minutes // 60}h{minutes % 60:02d}m" if minutes >= 60 else f"{minutes}m"

    def render(self) -> str:
        head = (f"{'run':{self.width}s}  {'state':9s} {'env steps':>15s} {'env fps':>7s} {'return':>7s} "
                f"{'eta':>6s} {'node':8s}")
        out = [head]
        for name, r in self.rows.items():
            steps = f"{r.get('env_steps') or 0}/{r['steps']}"
            fps = f"{r['fps']:.0f}" if isinstance(r.get("fps"), (int, float)) else "-"
            ret = f"{r['return']:.1f}" if isinstance(r.get("return"), (int, float)) else "-"
            out.append(f"{name:{self.width}s}  {r['state']:9s} {steps:>15s} {fps:>7s} {ret:>7s} "
                       f"{self.eta(name):>6s} {r.get('node', ''):8s}")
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
              results: bool = True, stream=sys.stderr, cpus: int | None = None) -> tuple[int, int]:
    """Run every unfinished run of ``sweep`` through Ray; returns (runs exported, runs failed).

    ``cpus`` caps the CPUs of the embedded local Ray (default: every core), so at most ``cpus // threads`` runs
    train at once; it cannot be combined with a cluster's ``address`` (each node there declares its own)."""
    import ray

    specs = [s for s in sweep.runs if not only or s.name in only]
    todo, unevaluated, done = [], [], set()
    table = Table(specs, stream)
    evaluations = ROOT / sweep.evaluations
    stored = evaluation.load_results(evaluations) if sweep.evaluate else {}  # read once, not once per run
    for s in specs:
        if (ROOT / s.export).exists():
            done.add(s.name)
            table.update(s.name, {"state": "skipped", "env_steps": _exported_steps(ROOT / s.export)})
            if sweep.evaluate and not _evaluated(ROOT / s.export, stored, sweep.evaluate):
                unevaluated.append(s)
        else:
            todo.append(s)
    if not todo and not unevaluated:
        table.show(force=True)
        stream.write("every run is exported" + (" and evaluated" if sweep.evaluate else "") +
                     " already; nothing to do\n")
        return len(done), 0
    address = address or os.environ.get("RAY_ADDRESS") or None
    if cpus is not None and address is not None:
        raise SweepError(f"--cpus sizes the local Ray; a cluster ({address}) has the CPUs its nodes declare "
                         "(ray start --num-cpus N on each)")
    if cpus is not None and (wide := max(todo + unevaluated, key=lambda s: s.threads)).threads > cpus:
        raise SweepError(f"run {wide.name} takes {wide.threads} threads (Ray CPUs) but --cpus {cpus} offers "
                         "fewer; it would never start")
    ray.init(address=address, num_cpus=cpus, include_dashboard=False, log_to_driver=False, configure_logging=False,
             runtime_env={"env_vars": {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}})
    failed = exported = 0

    def store(s: RunSpec, got: dict[str, Any]) -> bool:
        """Record a finished evaluation; False (and a message) where it failed."""
        if got.get("evaluation") is None:
            stream.write(f"FAILED evaluation of {s.name}: {got.get('error') or got.get('evaluation_error')}; "
                         f"log: {sweep.runs_dir}/{s.name}.log (the sweep started again evaluates it)\n")
            return False
        evaluation.record(ROOT / s.export, got["evaluation"], evaluations)
        stream.write(f"evaluated {s.name}: {evaluation_text(got)} -> {sweep.evaluations}\n")
        return True

    try:
        board = _board_class().remote()
        task = ray.remote(execute)
        pending = {s.name: s for s in todo}
        futures: dict[Any, RunSpec] = {}
        evaluating: dict[Any, RunSpec] = {}
        for s in unevaluated:  # exported by an earlier sweep, not (or not fully) evaluated
            ref = ray.remote(evaluate_export).options(num_cpus=s.threads, max_retries=0).remote(
                (ROOT / s.export).read_bytes(), sweep.evaluate, s.threads)
            evaluating[ref] = s
            table.update(s.name, {"state": "evaluating"})
        while pending or futures or evaluating:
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
                    futures[task.options(num_cpus=s.threads, max_retries=0).remote(
                        s, str(ROOT), board, evaluate=sweep.evaluate)] = s
                    table.update(name, {"state": "submitted"})
                    del pending[name]
            ready, _ = ray.wait([*futures, *evaluating], num_returns=1, timeout=2.0)
            for name, fields in ray.get(board.snapshot.remote()).items():
                if table.rows[name]["state"] not in ("done", "failed"):
                    table.update(name, fields)
            for ref in [r for r in ready if r in evaluating]:
                s = evaluating.pop(ref)
                try:
                    got = ray.get(ref)
                except Exception as e:  # the task itself died
                    got = {"error": repr(e)}
                ok = store(s, got)
                failed += not ok
                table.update(s.name, {"state": "done" if ok else "failed"})
                if ok and results and sweep.results:
                    regenerate_results(sweep, stream)
                table.show(force=True)
            for ref in [r for r in ready if r in futures]:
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
                    stream.write(f"done {s.name} -> {s.export} (node {res['node'][:8]} on {res['host']})\n")
                    ok = not sweep.evaluate or bool(res["card"].get("world_model_only")) or store(s, res)
                    failed += not ok
                    table.update(s.name, {"state": "done" if ok else "failed"})
                    if results and sweep.results:  # as each run lands: a long sweep's page stays current
                        regenerate_results(sweep, stream)
                table.show(force=True)
            table.show()
    finally:
        ray.shutdown()
    table.show(force=True)
    return len(done), failed


def _evaluated(export: Path, stored: dict[str, dict], episodes: int) -> bool:
    """Whether ``stored`` (the sweep's evaluations file, loaded) holds a current evaluation of ``export`` over at
    least ``episodes`` episodes, on both clip splits for the backgrounds that have them (a world model trained
    alone has no policy: nothing to evaluate)."""
    from .checkpoint import CheckpointError, read_card

    try:
        if read_card(export).world_model_only:
            return True
    except CheckpointError:
        return True  # unreadable: the table says so; evaluating it would fail the same way
    entry = evaluation.current(stored, export)
    if entry is None or entry.get("episodes", 0) < episodes:
        return False
    return entry["background"] not in CLIP_BACKGROUNDS or {"train", "test"} <= set(entry.get("splits", {}))


def results_folder(export_dir: str) -> Path:
    """The folder that the results table and the claims cover: the ``checkpoints/`` folder holding
    ``export_dir`` (a sweep that exports into checkpoints/random_online/ rewrites the whole table, not a table of
    its own runs alone), else ``export_dir`` itself."""
    path = (ROOT / export_dir).resolve()
    return next((f for f in (path, *path.parents) if f.name == "checkpoints"), path)


def regenerate_results(sweep: Sweep, stream=sys.stderr) -> None:
    """Rewrite the results table and the claims in ``sweep.results`` from the checkpoints' cards and the stored
    evaluations (:func:`results_folder`)."""
    for script in ("table", "claims"):
        cmd = [sys.executable, "-m", f"tpc_core.results.{script}",
               "--checkpoints", str(results_folder(sweep.export_dir)), "--readme", str(ROOT / sweep.results),
               "--evaluation", str(ROOT / sweep.evaluations)]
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


def _list_state(spec: RunSpec, sweep: Sweep, stored: dict[str, dict]) -> str:
    """``done`` (exported, and evaluated where the sweep evaluates), ``exported, not evaluated``, ``started N/M``
    (env steps its run folder logged so far) or ``todo``."""
    if (ROOT / spec.export).exists():
        if sweep.evaluate and not _evaluated(ROOT / spec.export, stored, sweep.evaluate):
            return "exported, not evaluated"
        return "done"
    steps = progress(ROOT / spec.out / "metrics.jsonl").get("env_steps")
    return f"started {steps}/{spec.config.train.steps}" if isinstance(steps, int) else "todo"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m tpc_core.sweep", description=__doc__ + "\n" + sweep_file.__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", type=Path, help="A sweep file (TOML), e.g. sweeps/shipped.toml.")
    p.add_argument("--address", default=None, help="An existing Ray cluster (default: RAY_ADDRESS, else a local Ray).")
    p.add_argument("--only", nargs="+", metavar="NAME", help="Only these runs.")
    p.add_argument("--list", action="store_true",
                   help="Print the runs, their commands and how far each is (done, started N/M env steps, todo); "
                        "exit.")
    p.add_argument("--no-results", action="store_true",
                   help="Do not regenerate the results table and claims as runs land.")
    p.add_argument("--threads", type=int, default=None, metavar="N",
                   help="Torch threads (= Ray CPUs) of every run, instead of the file's: e.g. the last unfinished "
                        "run of a sweep on all the cores. A resumed run takes the new value (results do not depend "
                        "on it).")
    p.add_argument("--cpus", type=int, default=None, metavar="N",
                   help="CPUs the local Ray offers (default: every core): at most N / threads runs at once, e.g. "
                        "one run beside other work on this machine. Not with --address.")
    p.add_argument("--loopback", action="store_true",
                   help="Start the local Ray inside a network namespace with only the loopback (unshare -n): for "
                        "machines whose only reachable address is the loopback.")
    p.add_argument("--_in-namespace", dest="in_namespace", action="store_true", help=argparse.SUPPRESS)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.cpus is not None and args.cpus < 1:
        parser.error(f"--cpus must be >= 1, got {args.cpus}")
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
        stored = evaluation.load_results(ROOT / sweep.evaluations)
        for r in sweep.runs:
            if args.only and r.name not in args.only:
                continue
            print(f"{_list_state(r, sweep, stored)}  {r.name}: python -m tpc_core.train {' '.join(r.args)}"
                  + (f"  [replay: {r.replay}]" if r.replay else ""))
        return 0
    if args.loopback and not args.in_namespace:
        _reexec_in_loopback_namespace(argv)
    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)  # so that Ray shuts down (and its runs stop) on a plain kill too
    try:
        done, failed = run_sweep(sweep, args.address, args.only, results=not args.no_results, cpus=args.cpus)
    except SweepError as e:
        parser.error(str(e))
    except KeyboardInterrupt:
        print(f"sweep {sweep.name} interrupted; the same command resumes every unfinished run", file=sys.stderr)
        return 130
    total = len(args.only) if args.only else len(sweep.runs)
    print(f"sweep {sweep.name}: {done} of {total} runs exported" + (f", {failed} failed" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
