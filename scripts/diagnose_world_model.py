"""World-model-only updates on a run's saved episodes, printing every objective term, the spread of the codes
and the prior's std: the numbers to look at when a world model collapses or does not learn.

    python scripts/diagnose_world_model.py runs/tpc_cpu_s0/replay --episodes 5 --updates 150
    python scripts/diagnose_world_model.py runs/tpc_cpu_s0/replay --set model.init=torch   # PyTorch default init

``--set section.field=value`` (repeatable) changes the config as the training CLI's flags do.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from tpc_core.agent import Agent
from tpc_core.config import make_config
from tpc_core.replay import Replay


def parse_set(items: list[str]) -> dict:
    changes: dict = {}
    for item in items:
        key, _, value = item.partition("=")
        section, field = key.split(".", 1)
        try:
            parsed = json.loads(value)
        except json.JSONDecodeError:
            parsed = value
        changes.setdefault(section, {})[field] = parsed
    return changes


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("replay", help="A run's replay/ folder of episode_*.npz files.")
    p.add_argument("--preset", default="cpu")
    p.add_argument("--method", default="tpc")
    p.add_argument("--episodes", type=int, default=5, help="Use the first N stored episodes.")
    p.add_argument("--updates", type=int, default=150)
    p.add_argument("--every", type=int, default=25, help="Print every N updates.")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE")
    args = p.parse_args()
    replay = Replay(args.replay)
    if len(replay) == 0:
        raise SystemExit(f"{args.replay}: no episodes")
    replay.episodes = replay.episodes[: args.episodes]
    cfg = make_config(args.preset, args.method, **parse_set(args.set))
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    agent = Agent(cfg, replay.episodes[0]["action"].shape[-1], device="cpu")
    for update in range(args.updates):
        batch = {k: torch.as_tensor(v) for k, v in replay.sample(cfg.train.batch, cfg.train.seq_len, rng).items()}
        loss, terms, out = agent.model_loss(batch)
        if update % args.every == 0 or update == args.updates - 1:
            s = out.states.map(torch.Tensor.detach)
            print(f"update {update:5d} " + " ".join(f"{k} {float(v.detach()):8.3f}" for k, v in terms.items())
                  + f"  code_std {float(s.code.std((0, 1)).mean()):.4f}  prior_std {float(s.prior_std.mean()):.3f}",
                  flush=True)
        agent._optimize("model", loss, list(agent.wm.parameters()))
        agent.updates += 1


if __name__ == "__main__":
    main()
