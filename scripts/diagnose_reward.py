"""Where a world model's reward head errs: on episodes of each checkpoint's own mode policy, the head's R^2 and
bias on the steps where the agent is in the frame and on those where it has left it.

    python scripts/diagnose_reward.py checkpoints/study/tpc_cartpole_none_s0.safetensors \\
        checkpoints/study/dreamer_cartpole_none_s0.safetensors --episodes 5 --out assets/diagnosis/reward.json

A step counts as out of frame when the foreground mask holds fewer than ``--visible`` of the pixels it holds at
the episode's first frame (cartpole's thin rails stay in view when the cart has left it; the cart and pole hold
most of the first frame's foreground). The head reads the posterior means (as acting does). A reward head that
is right where the agent is seen and wrong where it is not says the policy takes the agent where the camera
cannot follow; the imagined returns there are what the actor is fooled by. Also printed: the share of steps out
of frame, and (for cartpole) the share with the cart beyond ``--edge`` of its rail's half-length.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from tpc_core.analysis.rollouts import collect_rollouts
from tpc_core.analysis.state_probe import state_targets
from tpc_core.checkpoint import load_agent


def in_frame(masks: np.ndarray, share: float) -> np.ndarray:
    """``masks (N, T, H, W)`` bool -> ``(N, T)`` bool: True where the foreground holds at least ``share`` of the
    pixels it holds at the episode's first frame."""
    if masks.ndim != 4:
        raise ValueError(f"masks must be (episodes, steps, H, W), got shape {masks.shape}")
    if not 0.0 < share < 1.0:
        raise ValueError(f"share must be in (0, 1), got {share}")
    count = masks.reshape(*masks.shape[:2], -1).sum(-1).astype(np.float64)
    return count >= share * np.maximum(count[:, :1], 1.0)


def split_errors(pred: np.ndarray, reward: np.ndarray, groups: dict[str, np.ndarray]) -> dict[str, dict]:
    """Per group (a bool mask over ``pred``'s shape): its share of the steps, R^2 of ``pred`` against ``reward``
    over the group's own variance (None below 2 steps or with constant rewards), mean error (bias) and mean
    absolute error, the mean reward and the mean prediction."""
    out = {}
    for name, m in groups.items():
        p, y = pred[m].astype(np.float64), reward[m].astype(np.float64)
        n = int(m.sum())
        var = float(y.var()) if n > 1 else 0.0
        out[name] = {"share": n / m.size, "steps": n,
                     "r2": None if var <= 1e-12 else float(1.0 - ((p - y) ** 2).mean() / var),
                     "bias": float((p - y).mean()) if n else None, "mae": float(np.abs(p - y).mean()) if n else None,
                     "reward": float(y.mean()) if n else None, "pred": float(p.mean()) if n else None}
    return out


def _fmt(v: float | None, spec: str = ".3f") -> str:
    return "-" if v is None else format(v, spec)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoints", nargs="+", help="Pixel checkpoints (each acts with its own mode policy).")
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--background", default="none")
    p.add_argument("--visible", type=float, default=0.25, help="Foreground share of the first frame's that counts "
                                                               "as in frame.")
    p.add_argument("--edge", type=float, default=0.9, help="cartpole: cart beyond this share of the rail's "
                                                           "half-length (1.8) counts as at the edge.")
    p.add_argument("--burn-in", type=int, default=5, help="First steps of each episode left out (h_t warms up).")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="Torch threads (1 keeps it light beside training).")
    p.add_argument("--out", type=Path, default=None, help="Write the results as JSON here.")
    args = p.parse_args()
    if args.episodes < 1:
        p.error("--episodes must be at least 1")
    torch.set_num_threads(args.threads)
    tick, results = time.time(), []
    print(f"{'checkpoint':44s} {'return':>7s} {'group':9s} {'share':>6s} {'R^2':>7s} {'bias':>7s} {'MAE':>6s} "
          f"{'reward':>7s} {'pred':>6s}")
    for path in args.checkpoints:
        agent = load_agent(path)
        ro = collect_rollouts(agent, agent.cfg.env, args.episodes, background=args.background, seed=args.seed)
        with torch.no_grad():
            feat = torch.as_tensor(ro.latents.feat(), dtype=torch.float32)
            pred = agent.wm.reward_mean(feat).numpy()
        cut = slice(args.burn_in, None)
        seen = in_frame(ro.masks, args.visible)[:, cut]
        groups = {"all": np.ones_like(seen), "in frame": seen, "out": ~seen}
        row = {"checkpoint": str(path), "method": agent.cfg.method, "returns": ro.returns.tolist(),
               "groups": split_errors(pred[:, cut], ro.rewards[:, cut], groups)}
        if agent.cfg.env.task.startswith("cartpole"):
            targets = state_targets(agent.cfg.env, ro.physics)  # cartpole's observation: position[0] is the cart's
            cart_x = targets.values[:, cut, targets.names.index("position[0]")]
            row["cart_at_edge"] = float((np.abs(cart_x) > args.edge * 1.8).mean())
        results.append(row)
        for name, g in row["groups"].items():
            print(f"{Path(path).name[:44]:44s} {ro.returns.mean():7.1f} {name:9s} {g['share']:6.2f} "
                  f"{_fmt(g['r2']):>7s} {_fmt(g['bias']):>7s} {_fmt(g['mae']):>6s} {_fmt(g['reward']):>7s} "
                  f"{_fmt(g['pred']):>6s}")
        if "cart_at_edge" in row:
            print(f"{'':44s} cart beyond {args.edge:.0%} of the rail: {row['cart_at_edge']:.2f} of the steps")
    print(f"({time.time() - tick:.0f} s)")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"settings": {k: (str(v) if isinstance(v, Path) else v)
                                                      for k, v in vars(args).items()}, "results": results}, indent=1))


if __name__ == "__main__":
    main()
