"""How much of the true physical state each checkpoint's latent holds, on the same episodes.

    python scripts/diagnose_state.py checkpoints/tpc_cartpole_none_s0.safetensors \\
        checkpoints/spc_cartpole_none_s0.safetensors checkpoints/dreamer_cartpole_none_s0.safetensors

One set of episodes is collected (the mode policy of ``--policy-from``, by default the first checkpoint, or
random actions) and filtered through every checkpoint's world model; probes from the latent features
(``[s_t, h_t]`` by default) to the task's state observation are fitted on the first episodes and scored on
the last ``--held`` ones. Prints held-out R^2 per state dimension and probe kind (linear ridge, 2-layer MLP);
``--out`` also writes them as JSON. See ``tpc_core/analysis/state_probe.py``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from tpc_core.analysis.imagination import open_loop, window_starts
from tpc_core.analysis.latents import fit_pca
from tpc_core.analysis.rollouts import collect_rollouts, filter_frames
from tpc_core.analysis.state_probe import PROBE_KINDS, fit_state_probe, r2_scores, state_probe_r2, state_targets
from tpc_core.checkpoint import load_agent


def live_directions(code: np.ndarray, share: float = 0.99) -> int:
    """How many principal directions of the codes ``(..., C)`` hold ``share`` of their variance."""
    ratio = fit_pca(code, n_components=code.shape[-1]).explained_variance_ratio.astype(np.float64)
    return int(np.searchsorted(np.cumsum(ratio) / ratio.sum(), share) + 1)


def imagined_r2(agent, path, latents, rollout, targets, fit, held, cut, args) -> dict:
    """Open loop from the posterior at strided steps, ``--horizon`` steps with the recorded actions: per
    imagined step j, a state probe is fitted on the imagined ``[s, h]`` of the fit episodes' windows and scored
    on the held-out ones (``refit``: what the imagined state still holds of the true one, whatever its
    coordinates), and the probe fitted on posterior states is scored on the imagined states (``transfer``:
    whether imagination stays on the posterior's manifold, where the heads were trained). Also the reward
    head's mean absolute error per step on the held-out windows."""
    kind = args.kinds[-1]
    posterior_probe = fit_state_probe(latents.feat()[fit][:, cut], targets.values[fit][:, cut], kind, seed=args.seed)
    starts = [s for s in window_starts(rollout.shape[1], 1, args.horizon, args.stride) if s >= args.burn_in]
    ol = open_loop(agent, latents, rollout.actions, rollout.rewards, observe=1, horizon=args.horizon,
                   starts=starts, context="episode")
    idx = ol.start[:, None] + 1 + np.arange(args.horizon)  # (W, H) time of each imagined step
    truth = targets.values[ol.episode[:, None], idx]  # (W, H, D)
    w_fit, w_held = np.isin(ol.episode, fit), np.isin(ol.episode, held)
    refit, transfer = [], []
    for j in range(args.horizon):
        probe = fit_state_probe(ol.imagined_feat[w_fit, j], truth[w_fit, j], kind, seed=args.seed)
        refit.append(r2_scores(probe.predict(ol.imagined_feat[w_held, j]), truth[w_held, j]))
        transfer.append(r2_scores(posterior_probe.predict(ol.imagined_feat[w_held, j]), truth[w_held, j]))
    refit, transfer = np.stack(refit), np.stack(transfer)  # (H, D)
    reward_mae = np.abs(ol.imagined_reward - ol.real_reward)[w_held].mean(0)
    for j in sorted({0, min(4, args.horizon - 1), min(9, args.horizon - 1), args.horizon - 1}):
        for name, r2 in (("refit", refit), ("transfer", transfer)):
            print(f"{f'  imagined step {j + 1} ({name})':48s} {kind:6s} " + " ".join(f"{v:12.3f}" for v in r2[j])
                  + (f"   reward MAE {reward_mae[j]:.3f}" if name == "refit" else ""))
    return {"checkpoint": str(path), "method": agent.cfg.method, "probe": kind, "open_loop_windows": len(ol.start),
            "imagined_r2_refit": {n: refit[:, i].tolist() for i, n in enumerate(targets.names)},
            "imagined_r2_transfer": {n: transfer[:, i].tolist() for i, n in enumerate(targets.names)},
            "imagined_reward_mae": reward_mae.tolist()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoints", nargs="+", help="Checkpoints of one task.")
    p.add_argument("--policy-from", default=None, help="Checkpoint whose mode policy acts (default: the first).")
    p.add_argument("--policy", choices=("agent", "random"), default="agent", help="'random': uniform actions.")
    p.add_argument("--background", default="none", help="Background of the shared episodes.")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--held", type=int, default=3, help="Episodes held out for scoring.")
    p.add_argument("--latent", choices=("feat", "code", "deter"), default="feat",
                   help="feat = [s_t, h_t] (what the reward, actor and value heads read); code = s_t; deter = h_t.")
    p.add_argument("--kinds", nargs="+", choices=PROBE_KINDS, default=list(PROBE_KINDS))
    p.add_argument("--burn-in", type=int, default=5, help="First steps of each episode left out (h_t warms up).")
    p.add_argument("--horizon", type=int, default=15,
                   help="Open-loop check: imagine this many steps with the recorded actions from the posterior "
                        "of held-out steps and score the MLP probe on the imagined states (0: skip).")
    p.add_argument("--stride", type=int, default=10, help="Steps between open-loop windows.")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="Torch threads (1 keeps it light beside training).")
    p.add_argument("--out", type=Path, default=None, help="Write the results as JSON here.")
    args = p.parse_args()
    if not 1 <= args.held < args.episodes:
        p.error("--held must be at least 1 and below --episodes")
    torch.set_num_threads(args.threads)
    agents = {path: load_agent(path) for path in args.checkpoints}
    tasks = {a.cfg.env.task for a in agents.values()}
    if len(tasks) > 1:
        p.error(f"the checkpoints are of different tasks: {sorted(tasks)}")
    actor = load_agent(args.policy_from) if args.policy_from else next(iter(agents.values()))
    tick = time.time()
    rollout = collect_rollouts(actor, actor.cfg.env, args.episodes, background=args.background,
                               policy=args.policy, seed=args.seed, progress=True)
    targets = state_targets(actor.cfg.env, rollout.physics)
    fit, held = np.arange(args.episodes - args.held), np.arange(args.episodes - args.held, args.episodes)
    cut = slice(args.burn_in, None)
    print(f"{args.episodes} episodes ({args.policy} policy of {args.policy_from or args.checkpoints[0]}, "
          f"background {args.background}), return {rollout.returns.mean():.1f} +- {rollout.returns.std():.1f}; "
          f"probes fitted on {len(fit)}, R^2 on {len(held)} held out; latent {args.latent}")
    header = f"{'checkpoint':48s} {'probe':6s} " + " ".join(f"{n:>12s}" for n in targets.names)
    print(header)
    results = []
    for path, agent in agents.items():
        latents = filter_frames(agent, rollout.frames, rollout.actions)
        feats = latents.features(args.latent)
        share = live_directions(latents.code[:, cut])
        print(f"{Path(path).name[:48]:48s} code s_t: {share} of {latents.code.shape[-1]} principal directions "
              f"hold 99% of its variance")
        results.append({"checkpoint": str(path), "method": agent.cfg.method, "code_directions_99": share,
                        "code_dims": int(latents.code.shape[-1])})
        for kind in args.kinds:
            r2 = state_probe_r2(feats[:, cut], targets.values[:, cut], fit, held, kind=kind, seed=args.seed)
            print(f"{Path(path).name[:48]:48s} {kind:6s} " + " ".join(f"{v:12.3f}" for v in r2))
            results.append({"checkpoint": str(path), "method": agent.cfg.method, "probe": kind,
                            "r2": dict(zip(targets.names, map(float, r2), strict=True))})
        if args.horizon:
            results.append(imagined_r2(agent, path, latents, rollout, targets, fit, held, cut, args))
    print(f"({time.time() - tick:.0f} s)")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"settings": {k: (str(v) if isinstance(v, Path) else v)
                                                      for k, v in vars(args).items()},
                                        "episode_returns": rollout.returns.tolist(), "results": results}, indent=1))


if __name__ == "__main__":
    main()
