"""Short training runs started from the page: ``python -m tpc_core.train`` in a background subprocess.

Progress is read from the run's ``metrics.jsonl``; while a run is going its folder is hidden from the
checkpoint lists, and when it ends well its checkpoint appears there. At most ``max_running`` runs at once
(a 2-core machine) and ``max_total`` per server (each leaves a folder); the server stops its runs when it exits.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from app.catalog import AppError, Catalog, check_choice, check_float, check_int

PRESET_STEPS = {"debug": (40, 2_000, 120), "cpu": (1_000, 20_000, 5_000)}  # env steps: min, max, default
METHODS = ("tpc", "spc", "dreamer")
REWARD_SCALES = (0.0, 10_000.0)


@dataclass(frozen=True)
class JobStatus:
    job_id: str
    state: str  # running | done | failed
    env_steps: int
    total_steps: int
    last_return: float | None
    message: str
    checkpoint: str | None

    @property
    def fraction(self) -> float:
        return min(1.0, self.env_steps / max(self.total_steps, 1))


@dataclass
class _Job:
    job_id: str
    out: Path
    total: int
    process: subprocess.Popen
    started: float
    log: Path


class TrainJobs:
    """Training subprocesses, shared by every visitor (each visitor polls the ids it started)."""

    def __init__(self, runs_dir: str | Path, catalog: Catalog, max_running: int = 1, max_total: int = 20):
        self.runs_dir = Path(runs_dir)
        self.catalog = catalog
        self.max_running = max_running
        self.max_total = max_total
        self._jobs: dict[str, _Job] = {}
        self._lock = threading.Lock()

    def running(self) -> int:
        with self._lock:
            return sum(j.process.poll() is None for j in self._jobs.values())

    def start(self, preset: object, method: object, background: object, reward_scale: object, steps: object,
              seed: object) -> str:
        """Validate and launch one run; returns its id."""
        from tpc_core.envs import BACKGROUNDS

        preset = check_choice(preset, PRESET_STEPS, "preset")
        method = check_choice(method, METHODS, "method")
        background = check_choice(background, BACKGROUNDS, "background")
        scale = check_float(reward_scale, *REWARD_SCALES, "reward weight λ4")
        lo, hi, _ = PRESET_STEPS[preset]
        steps = check_int(steps, lo, hi, f"env steps for the {preset} preset")
        seed = check_int(seed, 0, 1_000_000, "seed")
        with self._lock:
            if sum(j.process.poll() is None for j in self._jobs.values()) >= self.max_running:
                raise AppError("a training run is already going; wait for it to finish")
            if len(self._jobs) >= self.max_total:
                raise AppError(f"this server has started its {self.max_total} training runs; restart it to start "
                               f"more (their folders are under `{self.runs_dir}`)")
            job_id = uuid.uuid4().hex[:8]
            name = f"{method}_{preset}_{background}_r{scale:g}_s{seed}_{job_id}"
            out = self.runs_dir / name
            log = out / "train.log"
            cmd = [sys.executable, "-m", "tpc_core.train", "--preset", preset, "--method", method,
                   "--background", background, "--steps", str(steps), "--seed", str(seed),
                   "--objective.scales.reward", repr(scale), "--train.threads", "1", "--out", str(out),
                   "--no-progress", "--no-tensorboard"]
            try:
                out.mkdir(parents=True, exist_ok=False)
                self.catalog.hidden_dirs.add(out.resolve())
                with open(log, "w") as f:
                    process = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                               start_new_session=True, cwd=os.getcwd())
            except OSError as e:  # a full disk, a read-only folder: say so, and list nothing half-made
                self.catalog.hidden_dirs.discard(out.resolve())
                raise AppError(f"could not start the training run in `{out}`: {e.strerror or e}") from None
            self._jobs[job_id] = _Job(job_id, out, steps, process, time.time(), log)
        return job_id

    def status(self, job_id: object) -> JobStatus:
        with self._lock:
            job = self._jobs.get(job_id) if isinstance(job_id, str) else None
        if job is None:
            raise AppError(f"no training run with id {job_id!r}")
        env_steps, last_return = _progress(job.out / "metrics.jsonl")
        code = job.process.poll()
        if code is None:
            return JobStatus(job_id, "running", env_steps, job.total, last_return,
                             f"training `{job.out.name}`: {env_steps}/{job.total} env steps, "
                             f"{time.time() - job.started:.0f} s", None)
        self.catalog.hidden_dirs.discard(job.out.resolve())
        ckpt = job.out / "checkpoint.safetensors"
        if code == 0 and ckpt.is_file():
            return JobStatus(job_id, "done", env_steps, job.total, last_return,
                             f"done: `{job.out.name}` ({env_steps} env steps); it is now in the checkpoint lists",
                             str(ckpt))
        tail = job.log.read_text(errors="replace").strip().splitlines()[-3:] if job.log.is_file() else []
        return JobStatus(job_id, "failed", env_steps, job.total, last_return,
                         f"training failed (exit {code}): " + " / ".join(tail), None)

    def stop_all(self) -> None:
        """Terminate every running subprocess (their whole process group)."""
        with self._lock:
            jobs = list(self._jobs.values())
        for job in jobs:
            if job.process.poll() is None:
                try:
                    os.killpg(job.process.pid, signal.SIGTERM)
                    job.process.wait(timeout=5)
                except (ProcessLookupError, subprocess.TimeoutExpired, PermissionError):
                    job.process.kill()


def _progress(metrics: Path) -> tuple[int, float | None]:
    """Env steps and last training return from the last complete line of ``metrics.jsonl``."""
    if not metrics.is_file():
        return 0, None
    lines = metrics.read_text(errors="replace").splitlines()
    for line in reversed(lines):
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line being written
        if not isinstance(row, dict) or not isinstance(row.get("env_steps"), int | float):
            continue  # not a metrics row
        ret = row.get("train/return")
        return int(row["env_steps"]), float(ret) if isinstance(ret, int | float) else None
    return 0, None
