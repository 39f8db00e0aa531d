"""Train the shipped checkpoint set one run after another, resumably, and export each into checkpoints/.

    python scripts/train_shipped.py                 # every run of the set (cpu preset, 100k env steps each)
    python scripts/train_shipped.py --only tpc_cartpole_none_s0 dreamer_cartpole_none_s0
    python scripts/train_shipped.py --list          # the set and what is done
    python scripts/train_shipped.py --jobs 2        # two runs at once (1 torch thread each)

Each run trains under ``runs/shipped/<name>/`` (re-running resumes it) and, when finished, is exported as a
compact act-only file ``checkpoints/<name>.safetensors`` carrying its training card. Finished exports are
skipped. Progress goes to ``runs/shipped/progress.log``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from tpc_core.config import make_config  # noqa: E402


@dataclass(frozen=True)
class Run:
    name: str
    method: str
    background: str
    seed: int = 0
    reward_scale: float | None = None  # lambda4; None = the method's default
    task: str = "cartpole_swingup"
    shared: str | None = None  # world model only: train on this shared episode set (no env interaction)
    wm_updates: int = 0  # world-model updates of a shared-set run
    # InfoNCE candidates (objective.negatives); the set was trained with the paper's "step", before the cpu
    # preset took "batch", and keeps it so that this script reproduces the shipped files (cards: full config)
    negatives: str | None = "step"

    def args(self, preset: str, steps: int, out: Path, shared_episodes: int = 0) -> list[str]:
        if self.shared is not None:
            # the copied episodes count as prefill; the model-only updates run at once, then one episode is
            # collected and evaluated (the actor was never trained: the card's eval is a random-ish policy)
            steps = (shared_episodes + 1) * make_config(preset, self.method).env.episode_steps
        a = ["--preset", preset, "--method", self.method, "--task", self.task, "--background", self.background,
             "--seed", str(self.seed), "--steps", str(steps), "--out", str(out), "--no-progress"]
        if self.reward_scale is not None:
            a += ["--objective.scales.reward", str(self.reward_scale)]
        if self.negatives is not None:
            a += ["--objective.negatives", self.negatives]
        if self.shared is not None:
            a += ["--train.prefill_episodes", str(shared_episodes), "--train.pretrain_updates", str(self.wm_updates)]
        return a


#: The policy whose episodes (re-rendered under the random background) the random-background world models share.
SHARED_POLICY = "tpc_cartpole_none_s0"


def shipped_set(wm_updates: int = 3000) -> list[Run]:
    """cartpole_swingup x {TPC, SPC, Dreamer} x {standard, natural video}; TPC on video with lambda4 in
    {1, 1000}; world models of the three methods for the random background (the probe demonstration),
    trained only on one shared episode set (``scripts/shared_episodes.py``)."""
    runs = []
    for bg in ("none", "video"):
        for method in ("tpc", "spc", "dreamer"):
            runs.append(Run(f"{method}_cartpole_{bg}_s0", method, bg))
    runs.append(Run("tpc_cartpole_video_r1000_s0", "tpc", "video", reward_scale=1000.0))
    for method in ("tpc", "spc", "dreamer"):
        runs.append(Run(f"{method}_cartpole_random_wm_s0", method, "random", shared="cartpole_random",
                        wm_updates=wm_updates))
    return runs


def prepare_shared(run: Run, out: Path, runs_dir: Path, checkpoints: Path, progress: Path,
                   episodes: int = 30, random_episodes: int = 5) -> int:
    """Make the shared episode set if needed and link it into the run's replay; returns its episode count."""
    shared = runs_dir / "shared" / run.shared
    if not (shared / "provenance.json").exists():
        policy = checkpoints / f"{SHARED_POLICY}.safetensors"
        if not policy.exists():
            raise SystemExit(f"{run.name} needs {policy} (its policy collects the shared episodes): train it first")
        log(progress, f"collect shared episodes {shared} with {policy}")
        if shared.exists():
            shutil.rmtree(shared)  # a collection killed half-way
        cmd = [sys.executable, str(ROOT / "scripts" / "shared_episodes.py"), str(policy), "--background",
               run.background, "--episodes", str(episodes), "--random-episodes", str(random_episodes),
               "--out", str(shared)]
        subprocess.check_call(cmd, cwd=ROOT)
    files = sorted(shared.glob("episode_*.npz"))
    replay = out / "replay"
    if not (out / "checkpoint.safetensors").exists():
        replay.mkdir(parents=True, exist_ok=True)
        for f in [*files, shared / "provenance.json"]:
            if not (replay / f.name).exists():
                shutil.copy2(f, replay / f.name)
    return len(files)


def log(path: Path, text: str) -> None:
    line = f"{time.strftime('%Y-%m-%d %H:%M:%S')} {text}"
    print(line, flush=True)
    with path.open("a") as f:
        f.write(line + "\n")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="cpu")
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--only", nargs="+", help="Names of the runs to do (default: all).")
    p.add_argument("--runs-dir", type=Path, default=ROOT / "runs" / "shipped")
    p.add_argument("--checkpoints", type=Path, default=ROOT / "checkpoints")
    p.add_argument("--list", action="store_true", help="Print the set and exit.")
    p.add_argument("--wm-updates", type=int, default=3000, help="Updates of the world-model-only runs.")
    p.add_argument("--shared-episodes", type=int, default=30, help="Policy episodes of the shared set.")
    p.add_argument("--shared-random-episodes", type=int, default=5, help="Random-action episodes of the shared set.")
    p.add_argument("--jobs", type=int, default=1, help="Runs trained at once (each with cpu_count // jobs "
                   "torch threads; wall times in the cards then include the sharing).")
    p.add_argument("--threads", type=int, default=None,
                   help="Torch threads of each run (default: the preset's with --jobs 1, else cpu_count // jobs); "
                   "e.g. 1 while another run trains beside this script.")
    args = p.parse_args()
    if args.jobs < 1:
        p.error("--jobs must be at least 1")
    if args.threads is not None and args.threads < 1:
        p.error("--threads must be at least 1")
    runs = shipped_set(args.wm_updates)
    names = {r.name for r in runs}
    if args.only:
        unknown = set(args.only) - names
        if unknown:
            p.error(f"unknown runs {sorted(unknown)}; valid: {', '.join(sorted(names))}")
        runs = [r for r in runs if r.name in args.only]
    if args.list:
        for r in runs:
            done = (args.checkpoints / f"{r.name}.safetensors").exists()
            print(f"{'done ' if done else 'todo '} {r.name}: {r.method} {r.task} {r.background} seed {r.seed}"
                  + (f" lambda4={r.reward_scale:g}" if r.reward_scale is not None else "")
                  + (f" (world model only: {r.wm_updates} updates on the shared set {r.shared})" if r.shared else ""))
        return 0
    args.runs_dir.mkdir(parents=True, exist_ok=True)
    progress = args.runs_dir / "progress.log"
    todo = []
    for r in runs:
        target = args.checkpoints / f"{r.name}.safetensors"
        if target.exists():
            log(progress, f"skip {r.name}: {target} exists")
        else:
            todo.append(r)
    # N runs at once, one torch thread each: on 2 cores two 1-thread runs finish ~1.3x sooner than one after
    # the other with 2 threads each (measured: 0.69 s per update each, against 0.40 s alone)
    threads = args.threads or (max(1, (os.cpu_count() or 1) // args.jobs) if args.jobs > 1 else None)
    running: list[tuple[Run, subprocess.Popen, Path]] = []
    failed = 0
    while todo or running:
        busy = {r.name for r in todo} | {item[0].name for item in running}
        # a world-model-only run waits for the policy that collects its shared episodes
        ready = [r for r in todo if r.shared is None or SHARED_POLICY not in busy]
        while ready and len(running) < args.jobs:
            r = ready.pop(0)
            todo.remove(r)
            out = args.runs_dir / r.name
            log(progress, f"start {r.name} ({'resume' if (out / 'checkpoint.safetensors').exists() else 'new'})")
            n_shared = (prepare_shared(r, out, args.runs_dir, args.checkpoints, progress, args.shared_episodes,
                                       args.shared_random_episodes) if r.shared is not None else 0)
            # relative to the repository (the run's cwd), so the card's command reruns from any clone
            rel = out.resolve().relative_to(ROOT) if out.resolve().is_relative_to(ROOT) else out
            cmd = [sys.executable, "-m", "tpc_core.train", *r.args(args.preset, args.steps, rel, n_shared)]
            if threads is not None:
                cmd += ["--train.threads", str(threads)]
            with (args.runs_dir / f"{r.name}.log").open("a") as f:
                running.append((r, subprocess.Popen(cmd, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT), out))
        time.sleep(5)
        for item in list(running):
            r, proc, out = item
            rc = proc.poll()
            if rc is None:
                continue
            running.remove(item)
            if rc != 0:
                log(progress, f"FAILED {r.name} (exit {rc}); see {args.runs_dir / (r.name + '.log')}")
                failed = rc
                continue
            target = args.checkpoints / f"{r.name}.safetensors"
            subprocess.check_call([sys.executable, str(ROOT / "scripts" / "export_checkpoint.py"),
                                   str(out / "checkpoint.safetensors"), str(target)], cwd=ROOT)
            log(progress, f"done {r.name} -> {target}")
    return failed

if __name__ == "__main__":
    sys.exit(main())
