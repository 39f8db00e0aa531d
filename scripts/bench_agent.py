"""Speed of one agent update (world model, behaviour) per preset and precision, measured side by side.

    python scripts/bench_agent.py                       # cpu preset: bf16-conv vs fp32, tpc and dreamer
    python scripts/bench_agent.py --methods tpc --precisions bf16-conv fp32 bf16 --repeats 10
    python scripts/bench_agent.py --methods tpc --precisions bf16-conv --shapes 32x32 64x16   # batch shapes
    python scripts/bench_agent.py --methods tpc spc --precisions bf16-conv --negatives step batch  # InfoNCE sets

Prints seconds per update, updates/s, and each row's ratio to the first row of the same method, plus env
steps/s of policy rollouts. Ratios hold on these noisy machines; absolute times do not.
"""

from __future__ import annotations

import argparse
import itertools
import time

import torch

from tpc_core.agent import Agent, frozen
from tpc_core.config import NEGATIVES, make_config


def fake_batch(cfg, action_dim: int) -> dict[str, torch.Tensor]:
    b, t = cfg.train.batch, cfg.train.seq_len
    return {"obs": torch.randint(0, 256, (b, t, cfg.env.image_size, cfg.env.image_size, 3), dtype=torch.uint8),
            "action": torch.rand(b, t, action_dim) * 2 - 1, "reward": torch.rand(b, t)}


def parse_shape(text: str) -> tuple[int, int]:
    """``"64x16"`` -> (64, 16): sequences per batch x steps per sequence."""
    try:
        b, t = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"a batch shape is BxT, e.g. 32x32; got {text!r}") from None
    if b < 2 or t < 2:
        raise argparse.ArgumentTypeError(f"batch and sequence length must be >= 2, got {text!r}")
    return b, t


def time_update(preset: str, method: str, precision: str, repeats: int, device: str,
                shape: tuple[int, int] | None = None, negatives: str | None = None) -> tuple[float, float]:
    """Mean seconds of (world-model update, full update) after 2 warm-up updates (``shape``: batch x length,
    default the preset's; ``negatives``: ``objective.negatives``, default the preset's)."""
    train = {"precision": precision, "device": device}
    if shape is not None:
        train.update(batch=shape[0], seq_len=shape[1])
    objective = {} if negatives is None else {"negatives": negatives}
    cfg = make_config(preset, method, train=train, objective=objective)
    agent = Agent(cfg, 1)
    batch = {k: v.to(agent.device) for k, v in fake_batch(cfg, 1).items()}
    for _ in range(2):
        agent.train_step(batch)
    sync = torch.cuda.synchronize if agent.device.type == "cuda" else (lambda: None)
    wm = full = 0.0
    for _ in range(repeats):
        sync()
        tick = time.perf_counter()
        loss, _, _ = agent.model_loss(batch)
        agent._optimize("model", loss, list(agent.wm.parameters()))
        sync()
        wm += time.perf_counter() - tick
        tick = time.perf_counter()
        agent.train_step(batch)
        sync()
        full += time.perf_counter() - tick
    return wm / repeats, full / repeats


def time_acting(preset: str, method: str, steps: int) -> float:
    """Agent steps/s of the mode policy alone (encoder + RSSM step + actor), batch 1."""
    agent = Agent(make_config(preset, method, train={"device": "cpu"}), 1)
    obs = torch.randint(0, 256, (1, 64, 64, 3), dtype=torch.uint8)
    state = None
    with frozen(agent):
        tick = time.perf_counter()
        for _ in range(steps):
            _, state, _ = agent.act(obs, state, explore=True)
    return steps / (time.perf_counter() - tick)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="cpu")
    p.add_argument("--methods", nargs="+", default=["tpc", "dreamer"])
    p.add_argument("--precisions", nargs="+", default=["bf16-conv", "fp32"])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--device", default="auto")
    p.add_argument("--shapes", nargs="+", type=parse_shape, default=[None],
                   help="Batch shapes BxT to time side by side (default: the preset's, per method).")
    p.add_argument("--negatives", nargs="+", choices=NEGATIVES, default=[None],
                   help="InfoNCE candidate sets (objective.negatives) to time side by side, for the methods "
                        "with InfoNCE terms (default: the preset's).")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    print(f"preset {args.preset}, torch {torch.__version__}, threads {torch.get_num_threads()}, "
          f"cuda {torch.cuda.is_available()}")
    print(f"{'method':10s} {'precision':10s} {'batch':>7s} {'negatives':>9s} {'wm s':>7s} {'full s':>7s} "
          f"{'upd/s':>6s} {'speed-up':>8s}")
    for method in args.methods:
        base, best = None, float("inf")
        cfg = make_config(args.preset, method)
        # the preset's set where none is named; Dreamer and CVRL have no InfoNCE set
        sets = [n or cfg.objective.negatives for n in args.negatives] if cfg.objective.name == "tpc" else [None]
        for precision, shape, negatives in itertools.product(args.precisions, args.shapes, sets):
            wm, full = time_update(args.preset, method, precision, args.repeats, args.device, shape, negatives)
            base = base or full
            best = min(best, full)
            b, t = shape or (cfg.train.batch, cfg.train.seq_len)
            neg = negatives or "-"
            print(f"{method:10s} {precision:10s} {f'{b}x{t}':>7s} {neg:>9s} {wm:7.3f} {full:7.3f} {1 / full:6.2f} "
                  f"{base / full:7.2f}x", flush=True)
        per_episode = cfg.train.updates_per_episode
        hours = (cfg.train.steps / cfg.env.episode_steps) * per_episode * best / 3600
        print(f"{'':10s} -> {per_episode} updates per episode, {cfg.train.steps} env steps: "
              f"~{hours:.2f} h of updates at the fastest row's speed")
    for method in args.methods:
        print(f"acting ({method}): {time_acting(args.preset, method, 200):.0f} agent steps/s (policy only)")


if __name__ == "__main__":
    main()
