"""One run of a sweep, as a Ray task: train it as ``python -m tpc_core.train`` in its run folder (resuming),
export it compactly, evaluate its final policy, and report progress to the driver's board
(:mod:`tpc_core.sweep` schedules these tasks)."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from .config import CLIP_BACKGROUNDS
from .results import evaluation
from .sweep_file import ROOT, RunSpec


def progress(metrics: Path) -> dict[str, Any]:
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
    shared = (root / Path(spec.out).parent / "shared" /
              f"{Path(r.policy).stem}-{r.background}-{r.episodes}-{r.random_episodes}")
    # a file (relative to the project root), or a run of this sweep by name
    policy = root / r.policy if r.policy.endswith(".safetensors") else root / Path(spec.export).parent / \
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


def evaluate_export(data: bytes, episodes: int, threads: int) -> dict[str, Any]:
    """The final policy's evaluation of an exported checkpoint's bytes (a Ray task where the run is already
    exported; :func:`execute` calls it after training): ``{evaluation}`` or ``{error}``."""
    import torch

    torch.set_num_threads(threads)
    try:
        return {"evaluation": evaluation.evaluate_bytes(data, episodes)}
    except Exception as e:  # reported by the driver; the export stands
        return {"error": f"{type(e).__name__}: {e}"}


def execute(spec: RunSpec, root: str, board: Any = None, poll_s: float = 3.0, evaluate: int = 0) -> dict[str, Any]:
    """Train ``spec`` as ``python -m tpc_core.train`` in its run folder (resuming), export it compactly, evaluate
    the final policy over ``evaluate`` episodes (0: not), and return ``{name, rc, log, node, host, card, export
    (bytes), evaluation}`` (``evaluation_error`` instead where it failed). Progress goes to ``board`` (a Ray
    actor)."""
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
                    report(state="running", **progress(out / "metrics.jsonl"))
            finally:
                if proc.poll() is None:
                    proc.terminate()
                    proc.wait(timeout=30)
            result["rc"] = proc.returncode
            note(f"exit {proc.returncode}")
            if proc.returncode != 0:
                report(state="failed", **progress(out / "metrics.jsonl"))
                return result
            result["card"], result["export"] = _export_bytes(out / "checkpoint.safetensors")
            if evaluate and not result["card"].get("world_model_only"):  # a world model alone has no policy
                report(state="evaluating", **progress(out / "metrics.jsonl"))
                note(f"evaluating the final policy over {evaluate} episodes")
                got = evaluate_export(result["export"], evaluate, spec.threads)
                result["evaluation"] = got.get("evaluation")
                if "error" in got:
                    result["evaluation_error"] = got["error"]
                note(f"evaluation: {evaluation_text(got)}")
            report(state="done", **progress(out / "metrics.jsonl"))
        except Exception as e:  # a failed run is reported, never raised: the other runs go on
            note(f"failed: {type(e).__name__}: {e}")
            result["rc"] = result["rc"] or 1
            result["error"] = f"{type(e).__name__}: {e}"
            report(state="failed")
    return result


def evaluation_text(got: dict[str, Any]) -> str:
    if "error" in got:
        return f"FAILED: {got['error']}"
    e = got["evaluation"]
    clips = e["background"] in CLIP_BACKGROUNDS  # the others have no clip split to name
    return ", ".join(f"{split if clips else 'return'} {v['mean']:.1f} +- {v['std']:.1f}"
                     for split, v in e["splits"].items()) + f" over {e['episodes']} episodes ({e['seconds']:.0f} s)"


def _export_bytes(run_checkpoint: Path) -> tuple[dict[str, Any], bytes]:
    """The compact, act-only export of a run's checkpoint (float16, no optimiser) as bytes, with its card."""
    import tempfile

    from . import checkpoint

    source = str(run_checkpoint.relative_to(ROOT) if run_checkpoint.is_relative_to(ROOT) else run_checkpoint)
    with tempfile.TemporaryDirectory() as tmp:
        path, card = checkpoint.export(run_checkpoint, Path(tmp) / "export.safetensors", exported_from=source)
        return card.to_dict(), path.read_bytes()
