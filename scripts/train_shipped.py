"""Train the shipped checkpoint set one run after another, resumably, and export each into checkpoints/.

    python scripts/train_shipped.py                 # every run of the set (cpu preset, 100k env steps each)
    python scripts/train_shipped.py --only tpc_cartpole_none_s0 dreamer_cartpole_none_s0
    python scripts/train_shipped.py --list          # the set and what is done

Each run trains under ``runs/shipped/<name>/`` (re-running resumes it) and, when finished, is exported as a
compact act-only file ``checkpoints/<name>.safetensors`` carrying its training card. Finished exports are
skipped. Progress goes to ``runs/shipped/progress.log``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Run:
    name: str
    method: str
    background: str
    seed: int = 0
    reward_scale: float | None = None  # lambda4; None = the method's default
    task: str = "cartpole_swingup"

    def args(self, preset: str, steps: int, out: Path) -> list[str]:
        a = ["--preset", preset, "--method", self.method, "--task", self.task, "--background", self.background,
             "--seed", str(self.seed), "--steps", str(steps), "--out", str(out), "--no-progress"]
        if self.reward_scale is not None:
            a += ["--objective.scales.reward", str(self.reward_scale)]
        return a


def shipped_set() -> list[Run]:
    """cartpole_swingup x {TPC, SPC, Dreamer} x {standard, natural video}; TPC on video with lambda4 in
    {1, 1000}; the three methods on the random background (the probe demonstration)."""
    runs = []
    for bg in ("none", "video"):
        for method in ("tpc", "spc", "dreamer"):
            runs.append(Run(f"{method}_cartpole_{bg}_s0", method, bg))
    runs.append(Run("tpc_cartpole_video_r1000_s0", "tpc", "video", reward_scale=1000.0))
    for method in ("tpc", "spc", "dreamer"):
        runs.append(Run(f"{method}_cartpole_random_s0", method, "random"))
    return runs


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
    args = p.parse_args()
    runs = shipped_set()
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
                  + (f" lambda4={r.reward_scale:g}" if r.reward_scale is not None else ""))
        return 0
    args.runs_dir.mkdir(parents=True, exist_ok=True)
    progress = args.runs_dir / "progress.log"
    for r in runs:
        target = args.checkpoints / f"{r.name}.safetensors"
        if target.exists():
            log(progress, f"skip {r.name}: {target} exists")
            continue
        out = args.runs_dir / r.name
        log(progress, f"start {r.name} ({'resume' if (out / 'checkpoint.safetensors').exists() else 'new'})")
        cmd = [sys.executable, "-m", "tpc_core.train", *r.args(args.preset, args.steps, out)]
        with (args.runs_dir / f"{r.name}.log").open("a") as f:
            rc = subprocess.call(cmd, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT)
        if rc != 0:
            log(progress, f"FAILED {r.name} (exit {rc}); see {args.runs_dir / (r.name + '.log')}")
            return rc
        subprocess.check_call([sys.executable, str(ROOT / "scripts" / "export_checkpoint.py"),
                               str(out / "checkpoint.safetensors"), str(target)], cwd=ROOT)
        log(progress, f"done {r.name} -> {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
