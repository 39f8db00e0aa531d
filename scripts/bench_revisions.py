"""Update time of this checkout against another git revision of the project, alternated in one run.

    python scripts/bench_revisions.py ebc81ad                    # TPC: this checkout's auto vs ebc81ad's fp32
    python scripts/bench_revisions.py ebc81ad --methods tpc dreamer --rounds 3 --updates 4
    python scripts/bench_revisions.py HEAD~3 --precision auto --against-precision auto

``ebc81ad`` is the last commit before issue 16 (its ``cpu`` preset hard-coded bf16-conv; plain fp32 was its
fastest path on a CPU without native bf16). The other revision is checked out into a temporary git worktree
(removed at the end). Each round times, per method, one fresh process of the other revision and one of this
checkout, one after the other (2 warm-up updates, then ``--updates`` timed ones, on the same fake batch shape),
and prints their mean and fastest update, the ratio, and what the updates of a 100k-env-step run take at
that mean (each revision's own preset: its updates per episode, prefill and warm-up) with their ratio: a
preset that changes its replay ratio is compared per run, not only per update. Rounds alternate the two, so a
machine that slows down for a while slows both; the ratios hold on these noisy machines, absolute times do not.
Pause anything else that runs (``kill -STOP``) for figures worth reporting.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: Runs in a child process inside one tree; uses only what every revision of the project has had
#: (make_config, Agent(cfg, action_dim), train_step) and prints one JSON line.
CHILD = r"""
import json, sys, time, torch
method, precision, preset, updates, threads = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5])
torch.set_num_threads(threads)
import tpc_core
from tpc_core.agent import Agent
from tpc_core.config import make_config
cfg = make_config(preset, method, train={"precision": precision, "device": "cpu"})
torch.manual_seed(0)
agent = Agent(cfg, 1)
b, t, size = cfg.train.batch, cfg.train.seq_len, cfg.env.image_size
batch = {"obs": torch.randint(0, 256, (b, t, size, size, 3), dtype=torch.uint8),
         "action": torch.rand(b, t, 1) * 2 - 1, "reward": torch.rand(b, t)}
for _ in range(2):
    agent.train_step(batch)
times = []
for _ in range(updates):
    tick = time.perf_counter()
    agent.train_step(batch)
    times.append(time.perf_counter() - tick)
resolved = getattr(getattr(agent, "precision", precision), "name", precision)
tr = cfg.train  # the updates of a 100k-env-step run: after each episode past prefill, plus any warm-up
run_updates = ((100_000 // cfg.env.episode_steps - tr.prefill_episodes) * tr.updates_per_episode
               + getattr(tr, "pretrain_updates", 0))
print(json.dumps({"mean": sum(times) / len(times), "min": min(times), "precision": resolved,
                  "run_updates": run_updates, "package": tpc_core.__file__}))
"""


def git(*args: str) -> str:
    """Run git in this checkout; a failure is a SystemExit naming the command and git's message."""
    proc = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True)
    if proc.returncode:
        raise SystemExit(f"git {' '.join(args)} failed: {proc.stderr.strip() or proc.stdout.strip()}")
    return proc.stdout.strip()


def time_tree(tree: Path, method: str, precision: str, preset: str, updates: int, threads: int) -> dict:
    """Seconds per update of ``method`` in the project at ``tree``, measured in a fresh process."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    proc = subprocess.run([sys.executable, "-c", CHILD, method, precision, preset, str(updates), str(threads)],
                          cwd=tree, env=env, capture_output=True, text=True)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    if proc.returncode or not lines:
        raise SystemExit(f"timing {method} ({precision}) in {tree} failed:\n{proc.stderr[-2000:]}")
    out = json.loads(lines[-1])
    if not Path(out["package"]).resolve().is_relative_to(tree.resolve()):
        raise SystemExit(f"the child imported {out['package']}, not the tree at {tree}")
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("revision", help="the git revision to compare against (a commit, tag or branch)")
    p.add_argument("--methods", nargs="+", default=["tpc"])
    p.add_argument("--preset", default="cpu")
    p.add_argument("--precision", default="auto", help="train.precision of this checkout (default: auto)")
    p.add_argument("--against-precision", default="fp32", help="train.precision of the other revision")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--updates", type=int, default=4, help="timed updates per process, after 2 warm-up ones")
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    if args.rounds < 1 or args.updates < 1 or args.threads < 1:
        p.error("--rounds, --updates and --threads must be >= 1")
    try:
        commit = git("rev-parse", "--verify", "--quiet", f"{args.revision}^{{commit}}")
    except SystemExit:
        raise SystemExit(f"{args.revision!r} is not a commit of the repository at {ROOT}") from None
    here = git("rev-parse", "--short", "HEAD") + (" + uncommitted changes" if git("status", "--porcelain") else "")
    print(f"this checkout: {here} ({args.precision}); against: {commit[:7]} ({args.against_precision}); "
          f"preset {args.preset}, {args.threads} threads, {args.updates} timed updates per process")
    with tempfile.TemporaryDirectory(prefix="bench_rev_") as tmp:
        other = Path(tmp) / "tree"
        git("worktree", "add", "--detach", str(other), commit)
        try:
            print(f"{'round':>5s} {'method':8s} {'tree':9s} {'precision':10s} {'mean s':>7s} {'min s':>7s} "
                  f"{'speed-up':>8s} {'upd/100k':>8s} {'h/100k':>6s} {'run':>6s}")
            for r in range(1, args.rounds + 1):
                for method in args.methods:
                    old = time_tree(other, method, args.against_precision, args.preset, args.updates, args.threads)
                    new = time_tree(ROOT, method, args.precision, args.preset, args.updates, args.threads)
                    for name, row in ((commit[:7], old), ("this", new)):
                        hours = {k: v["mean"] * v["run_updates"] / 3600 for k, v in (("old", old), ("row", row))}
                        print(f"{r:5d} {method:8s} {name:9s} {row['precision']:10s} {row['mean']:7.3f} "
                              f"{row['min']:7.3f} {old['mean'] / row['mean']:7.2f}x {row['run_updates']:8d} "
                              f"{hours['row']:6.2f} {hours['row'] / hours['old']:5.2f}x", flush=True)
        finally:
            git("worktree", "remove", "--force", str(other))


if __name__ == "__main__":
    main()
