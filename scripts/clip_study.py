"""Per clip: the policy's return, how far the clip moves the latent, and whether the latent still holds the state.

    python scripts/clip_study.py checkpoints/tpc_cartpole_video_r1000_s0.safetensors \\
        checkpoints/dreamer_cartpole_video_s0.safetensors --split test --clips natural

One row per clip of the split (``--clips natural|legacy`` bundled set, or ``--video-dir``): the return of one
episode of each checkpoint's own policy with only that clip behind it, the latent shift ratio and the state
probe's R^2 (``tpc_core/analysis/clip_study.py``). Prints the rows sorted by return, the rank correlation of the
return with the shift and the R^2, and means per clip kind; ``--out`` writes JSON.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from tpc_core.analysis.clip_study import clip_study, study_clips
from tpc_core.checkpoint import load_agent
from tpc_core.envs.corpus import CLIPS
from tpc_core.files import write_text


def spearman(a: list[float], b: list[float]) -> float:
    """Rank correlation (no tie correction; nan for fewer than 3 pairs)."""
    if len(a) < 3:
        return float("nan")
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1])


def kind(name: str) -> str:
    """A natural-corpus clip's recipe (footage, orbit, pan, handheld, parallax, clouds, foliage)."""
    spec = {f"natural:{c.name}": c for c in CLIPS}.get(name)
    return spec.recipe if spec is not None else "other"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoints", nargs="+", type=Path)
    p.add_argument("--split", default="test", choices=["train", "test"])
    p.add_argument("--clips", default="natural", choices=["natural", "legacy"])
    p.add_argument("--video-dir", default=None, help="Study a folder of your own clips instead.")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    report = {"split": args.split, "clips": args.video_dir or args.clips, "seed": args.seed, "checkpoints": {}}
    for path in args.checkpoints:
        agent = load_agent(path)
        env_cfg = agent.cfg.env
        clips = study_clips(env_cfg, args.split, args.clips, args.video_dir)
        train = study_clips(env_cfg, "train", env_cfg.clips, env_cfg.video_dir)  # what it trained on
        start = time.perf_counter()
        rows = clip_study(agent, env_cfg, clips, train, seed=args.seed)
        seconds = time.perf_counter() - start
        ret, shift, r2 = ([getattr(r, k) for r in rows] for k in ("ret", "shift", "state_r2"))
        kinds: dict[str, list[float]] = {}
        for r in rows:
            kinds.setdefault(kind(r.clip), []).append(r.ret)
        summary = {"return_mean": float(np.mean(ret)), "return_std": float(np.std(ret)),
                   "spearman_return_shift": spearman(ret, shift), "spearman_return_r2": spearman(ret, r2),
                   "return_by_kind": {k: round(float(np.mean(v)), 1) for k, v in sorted(kinds.items())},
                   "trained_on": env_cfg.video_dir or env_cfg.clips, "seconds": round(seconds, 1)}
        report["checkpoints"][path.name] = {"summary": summary, "rows": [r.__dict__ for r in rows]}
        print(f"\n{path.name} (trained on {summary['trained_on']}), {args.split} clips of {report['clips']}, "
              f"{seconds:.0f} s")
        print(f"{'clip':40s} {'return':>7s} {'shift':>6s} {'state R2':>8s}")
        for r in sorted(rows, key=lambda r: r.ret):
            print(f"{r.clip:40s} {r.ret:7.1f} {r.shift:6.2f} {r.state_r2:8.2f}")
        print(f"return {summary['return_mean']:.1f} +- {summary['return_std']:.1f}; rank correlation of the "
              f"return with the shift {summary['spearman_return_shift']:+.2f}, with the state R2 "
              f"{summary['spearman_return_r2']:+.2f}")
        print("mean return by clip kind:", summary["return_by_kind"])
    if args.out:
        write_text(args.out, json.dumps(report, indent=1) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
