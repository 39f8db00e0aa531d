"""Collect one shared set of episodes for world-model-only training, seen under another background.

    python -m tpc_core.shared_episodes checkpoints/tpc_cartpole_none_s0.safetensors --background random \\
        --episodes 30 --random-episodes 5 --out runs/shipped/shared/cartpole_random

The checkpoint's policy acts (with its exploration noise) on its own background, so the episodes cover the
states a trained agent visits (the swing-up, not only a hanging pole); the physics state of every step is
recorded and re-rendered under ``--background``, with a different background draw for every episode.
``--random-episodes`` adds uniform-random-action episodes. The folder is a replay (``episode_*.npz``) plus
``provenance.json``; a sweep run with a ``replay`` table (:mod:`tpc_core.sweep`) trains a world model on it
(paper section 5.4: the probe demonstration), every method on the same episodes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .analysis.rollouts import rerender
from .checkpoint import load_agent
from .envs import BACKGROUNDS
from .envs.backgrounds import parse_setting
from .replay import Replay
from .rollout import env_from_config, run_episode

PROVENANCE = "provenance.json"


def collect(checkpoint: Path, background: str, episodes: int, random_episodes: int, out: Path,
            seed: int = 0) -> dict:
    """Write the episodes into ``out`` (a replay folder) and return the provenance record."""
    try:
        parse_setting(background)  # a name, or dial@p
    except ValueError as e:
        raise SystemExit(str(e)) from None
    if episodes < 0 or random_episodes < 0 or episodes + random_episodes < 1:
        raise SystemExit("need at least one episode (--episodes and --random-episodes are counts >= 0)")
    replay = Replay(out)
    if len(replay):
        raise SystemExit(f"{out} already holds {len(replay)} episodes; use a new --out")
    agent = load_agent(checkpoint)
    env_cfg = agent.cfg.env
    rng = np.random.default_rng(seed)
    env = env_from_config(env_cfg, split="train", seed=seed)
    returns = []
    try:
        for i in tqdm(range(episodes + random_episodes), desc=f"episodes -> {background}", unit="episode"):
            policy = agent if i < episodes else None
            episode, ret = run_episode(env, policy, explore=True, rng=rng, physics=True)
            # a new background draw per episode: the seed of the re-rendering env differs every time
            frames, masks = rerender(env_cfg, episode.pop("physics")[None], background, seed=seed * 100_003 + i)
            episode["obs"], episode["mask"] = frames[0], masks[0]
            replay.add(episode)
            returns.append(ret)
    finally:
        env.close()
    record = {"checkpoint": str(checkpoint), "policy_card": {k: getattr(agent.card, k) for k in
                                                             ("method", "task", "background", "seed", "env_steps")},
              "acted_on": env_cfg.background, "rendered_with": background, "policy_episodes": episodes,
              "random_episodes": random_episodes, "seed": seed, "returns": returns}
    (out / PROVENANCE).write_text(json.dumps(record, indent=1))
    return record


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", type=Path, help="The acting policy (e.g. the shipped TPC standard run).")
    p.add_argument("--background", default="random",
                   help=f"Rendered background: {', '.join(BACKGROUNDS)}, or dial@p (the dial at jump probability p).")
    p.add_argument("--episodes", type=int, default=30, help="Policy episodes (with exploration noise).")
    p.add_argument("--random-episodes", type=int, default=5, help="Uniform-random-action episodes.")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True, help="New folder for the episodes.")
    args = p.parse_args()
    if not args.checkpoint.exists():
        raise SystemExit(f"not found: {args.checkpoint}")
    rec = collect(args.checkpoint, args.background, args.episodes, args.random_episodes, args.out, args.seed)
    print(f"wrote {len(rec['returns'])} episodes to {args.out} (acted on {rec['acted_on']}, rendered with "
          f"{rec['rendered_with']}; policy returns mean {np.mean(rec['returns'][:args.episodes] or [0]):.1f})")


if __name__ == "__main__":
    main()
