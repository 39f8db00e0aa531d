"""The final policy's return with the executed "mode" action taken two ways (``behavior.mode``), side by side.

    python scripts/mode_action.py checkpoints/tpc_cartpole_none_s0.safetensors \\
        checkpoints/dreamer_cartpole_none_s0.safetensors --episodes 10

``tanh``: tanh of the actor's pre-squash mean (the median of the squashed Normal; the shipped checkpoints
were evaluated this way); ``samples``: the likeliest of 100 samples, as the authors' and Dreamer's code
approximate the paper's "predicted mode action". The same evaluation episodes (``--seed``) for both; nothing is
written.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
import torch

from tpc_core.checkpoint import load_agent
from tpc_core.evaluation import evaluate_returns

MODES = ("tanh", "samples")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoints", nargs="+", type=Path)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=123, help="Seed of the evaluation environments.")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads.")
    args = p.parse_args()
    if args.episodes < 1:
        p.error("--episodes must be >= 1")
    missing = [str(c) for c in args.checkpoints if not c.is_file()]
    if missing:
        p.error(f"not found: {', '.join(missing)}")
    torch.set_num_threads(args.threads)
    print(f"| checkpoint | {' | '.join(MODES)} |\n|---|{'---|' * len(MODES)}")
    for path in args.checkpoints:
        agent = load_agent(path)
        cells = []
        for mode in MODES:
            agent.cfg = dataclasses.replace(agent.cfg, behavior=dataclasses.replace(agent.cfg.behavior, mode=mode))
            torch.manual_seed(0)  # the samples mode draws; the same draws for every checkpoint
            r = evaluate_returns(agent, agent.cfg.env, args.episodes, split=agent.card.eval_split,
                                 seed=args.seed, progress=False).returns
            cells.append(f"{np.mean(r):.1f} +- {np.std(r):.1f}")
        print(f"| {path.stem} | {' | '.join(cells)} |", flush=True)


if __name__ == "__main__":
    main()
