"""The training loop and its CLI: ``python -m tpc_core.train --preset cpu --task cartpole_swingup --out runs/x``.

Prefill random episodes; then repeat: ``updates_per_episode`` updates, collect one episode with exploration
noise; evaluate every ``eval_every`` env steps (on the ``test`` clips for the video background). Everything a
resume needs (replay episodes, weights, optimiser moments, counters, RNG states) is on disk under ``--out``:
running the same command again continues where the run stopped.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from . import checkpoint
from .agent import Agent
from .card import Evaluation, TrainingCard, from_metrics
from .cli_config import add_config_flags, flatten, merge_dict_overrides, overrides_from
from .config import METHODS, PRESETS, Config, eval_split, make_config, setting, to_dict
from .precision import cpu_info
from .replay import Replay
from .rollout import env_from_config, run_episode

CHECKPOINT = "checkpoint.safetensors"


def env_for(cfg: Config, seed: int, split: str = "train"):
    return env_from_config(cfg.env, split=split, seed=seed)


def to_torch(batch: dict[str, np.ndarray], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: torch.as_tensor(v, device=device) for k, v in batch.items()}


def evaluate(agent: Agent, cfg: Config, episodes: int, seed: int, split: str | None = None) -> list[float]:
    """Returns of ``episodes`` noise-free episodes of the agent's mode policy."""
    from .evaluation import evaluate_returns

    return evaluate_returns(agent, cfg.env, episodes, split=split or eval_split(cfg), seed=seed).returns.tolist()


def peak_rss_gib() -> float:
    """This process's peak resident memory so far (``getrusage`` max RSS), in GiB."""
    kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    return kib / 2**20


def _same_run(stored: dict[str, Any], wanted: dict[str, Any]) -> bool:
    """Whether a stored run's config matches the wanted one but for steps, device and threads (fields added
    since the run was started count as their defaults; :func:`~tpc_core.config.setting`)."""
    return setting(stored) == setting(wanted)


def _differences(stored: dict[str, Any], wanted: dict[str, Any]) -> list[tuple[str, Any, Any]]:
    """``(dotted field, wanted value, stored value)`` of each setting in which two configs differ."""
    a, b = flatten(setting(wanted)), flatten(setting(stored))
    return [(k, a.get(k), b.get(k)) for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]


class Logger:
    """Metrics to ``metrics.jsonl`` and TensorBoard (``tb/``)."""

    def __init__(self, out: Path, tensorboard: bool = True):
        self.file = open(out / "metrics.jsonl", "a")
        self.tb = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.tb = SummaryWriter(str(out / "tb"))

    def event(self, step: int, name: str, **fields: Any) -> None:
        """A non-numeric record (JSONL only), e.g. ``start`` with the resolved precision and the machine."""
        self.file.write(json.dumps({"env_steps": step, "event": name, **fields}) + "\n")
        self.file.flush()

    def log(self, step: int, metrics: dict[str, float]) -> None:
        self.file.write(json.dumps({"env_steps": step, **metrics}) + "\n")
        self.file.flush()
        if self.tb is not None:
            for k, v in metrics.items():
                self.tb.add_scalar(k, v, step)

    def close(self) -> None:
        self.file.close()
        if self.tb is not None:
            self.tb.close()


def train(cfg: Config, out: str | Path, progress: bool = True, tensorboard: bool = True,
          command: str | None = None) -> TrainingCard:
    """Train (or resume) a run in ``out``; returns the final training card."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t = cfg.train
    if t.threads:
        torch.set_num_threads(t.threads)
    ckpt = out / CHECKPOINT
    replay = Replay(out / "replay")
    if ckpt.exists():
        # a resumed run keeps the precision it started with unless this config names one
        told = None if cfg.train.precision == "auto" else cfg.train.precision
        agent, card, counters, rng = checkpoint.load(ckpt, resume=True, precision=told)
        if not _same_run(card.config, to_dict(cfg)):
            diff = ", ".join(f"--{k} {a!r} (the run's: {b!r})" for k, a, b in _differences(card.config, to_dict(cfg)))
            raise SystemExit(f"{out} holds a run with another config: {diff}. Use a new --out or the run's own "
                             f"values (only --train.steps may change on resume)")
        agent.cfg = cfg
        card.config = to_dict(cfg)
        # episodes written after the last checkpoint are kept: they are real experience
    else:
        torch.manual_seed(t.seed)
        rng = np.random.default_rng(t.seed)
        env_probe = env_for(cfg, t.seed)
        agent = checkpoint.build(cfg, env_probe.action_dim)
        env_probe.close()
        if t.frozen_model:  # a diagnosis: the behaviour learner on a given, fixed world model
            checkpoint.load_frozen_model(agent, t.frozen_model)
        counters = {"env_steps": 0, "updates": 0, "episodes": 0, "wall_time": 0.0, "next_eval": t.eval_every}
        card = TrainingCard.for_config(cfg)
        provenance = replay.directory / "provenance.json"  # episodes given in advance (world-model-only runs)
        if provenance.exists():
            card.replay_provenance = json.loads(provenance.read_text())
            card.world_model_only = True
    card.precision = agent.precision.name
    counters["episodes"] = len(replay)
    counters["env_steps"] = len(replay) * cfg.env.episode_steps
    card.command = command or card.command
    # a fresh env seed per (re)start keeps episodes reproducible from any resume point
    env = env_for(cfg, t.seed * 100_003 + counters["episodes"])
    logger = Logger(out, tensorboard)
    cpu = cpu_info().describe() if agent.device.type == "cpu" else torch.cuda.get_device_name(agent.device)
    logger.event(counters["env_steps"], "start", precision=agent.precision.name,
                 precision_config=cfg.train.precision, device=str(agent.device), cpu=cpu,
                 threads=torch.get_num_threads())
    print(f"precision {agent.precision.name} (train.precision = {cfg.train.precision}) on {cpu}, "
          f"{torch.get_num_threads()} threads", file=sys.stderr, flush=True)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=t.steps, initial=min(counters["env_steps"], t.steps), unit="env step",
                   dynamic_ncols=True, desc=f"{cfg.method} {cfg.env.task}")
    started = time.time() - counters["wall_time"]
    last_return = float("nan")
    try:
        while counters["env_steps"] < t.steps:
            metrics: dict[str, float] = {}
            upd_time = 0.0
            if len(replay) >= t.prefill_episodes:
                n = t.updates_per_episode
                behave = counters["updates"] >= t.pretrain_updates
                if not behave:  # authors' model-only warm-up, done at once after prefill
                    n = t.pretrain_updates
                tick = time.time()
                sums: dict[str, float] = {}
                agent.train()
                for _ in range(n):
                    batch = to_torch(replay.sample(t.batch, t.seq_len, rng), agent.device)
                    for k, v in agent.train_step(batch, behave=behave).items():
                        sums[k] = sums.get(k, 0.0) + v
                counters["updates"] = agent.updates
                upd_time = time.time() - tick
                metrics.update({k: v / max(n, 1) for k, v in sums.items()})
                metrics["speed/updates_per_s"] = n / max(upd_time, 1e-9)
            tick = time.time()
            policy = agent if len(replay) >= t.prefill_episodes else None
            agent.eval()
            episode, last_return = run_episode(env, policy, explore=True, rng=rng)
            replay.add(episode)
            steps = cfg.env.episode_steps
            metrics["speed/env_fps"] = (len(episode["reward"]) - 1) / max(time.time() - tick, 1e-9)
            counters["env_steps"] += steps
            counters["episodes"] = len(replay)
            metrics["train/return"] = last_return
            if counters["env_steps"] >= counters["next_eval"] or counters["env_steps"] >= t.steps:
                returns = evaluate(agent, cfg, t.eval_episodes, seed=t.seed + 10_000 + counters["episodes"])
                card.eval.append(Evaluation(counters["env_steps"], float(np.mean(returns)), float(np.std(returns)),
                                            returns))
                metrics["eval/return"] = float(np.mean(returns))
                while counters["next_eval"] <= counters["env_steps"]:
                    counters["next_eval"] += t.eval_every
            every = cfg.behavior.reset_every
            # after the evaluation, and never at the run's end (its checkpoint keeps the trained learner)
            if every and counters["env_steps"] < t.steps and counters["env_steps"] // every > counters.get("resets", 0):
                agent.reset_behavior()
                counters["resets"] = counters["env_steps"] // every
                metrics["behavior/resets"] = float(counters["resets"])
                logger.event(counters["env_steps"], "reset_behavior", resets=counters["resets"])
            counters["wall_time"] = time.time() - started
            counters["skipped_updates"] = agent.skipped_updates
            # the peak over every (re)start of the run: each process starts its own count
            counters["peak_rss_gib"] = max(counters.get("peak_rss_gib", 0.0), peak_rss_gib())
            metrics["sys/peak_rss_gib"] = counters["peak_rss_gib"]
            logger.log(counters["env_steps"], metrics)
            if counters["episodes"] % t.checkpoint_every == 0 or counters["env_steps"] >= t.steps:
                _write(ckpt, agent, card, counters, rng)
            if bar is not None:
                bar.update(min(steps, t.steps - bar.n))
                bar.set_postfix({"upd/s": f"{metrics.get('speed/updates_per_s', 0):.2f}",
                                 "fps": f"{metrics['speed/env_fps']:.0f}", "return": f"{last_return:.1f}",
                                 **({"eval": f"{metrics['eval/return']:.1f}"} if "eval/return" in metrics else {})})
    finally:
        env.close()
        logger.close()
        if bar is not None:
            bar.close()
    return _card(card, counters, out)


def _card(card: TrainingCard, counters: dict[str, Any], out: Path) -> TrainingCard:
    """The card with the counters so far and the history of the run's ``metrics.jsonl`` in ``out``."""
    peak = counters.get("peak_rss_gib")
    history, machines = from_metrics(out / "metrics.jsonl")
    return dataclasses.replace(card, env_steps=counters["env_steps"], updates=counters["updates"],
                               history=history or card.history, machines=machines or card.machines,
                               wall_time_s=round(counters["wall_time"], 1),
                               skipped_updates=counters.get("skipped_updates", 0),
                               peak_rss_gib=round(peak, 2) if peak is not None else card.peak_rss_gib,
                               library_versions=checkpoint.library_versions())


def _write(path: Path, agent: Agent, card: TrainingCard, counters: dict[str, Any], rng) -> None:
    try:
        checkpoint.save(path, agent, _card(card, counters, path.parent), counters, rng)
    except ValueError as e:  # non-finite weights: keep the previous checkpoint
        print(f"warning: checkpoint not written: {e}", file=sys.stderr)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m tpc_core.train", formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        description="Train a TPC (or baseline) agent from pixels. Re-running the same command resumes.")
    p.add_argument("--preset", default="cpu", choices=sorted(PRESETS), help="Starting values of the config.")
    p.add_argument("--method", "--objective", dest="method", default="tpc", choices=sorted(METHODS),
                   help="Representation objective or ablation.")
    p.add_argument("--task", help="Shortcut for --env.task.")
    p.add_argument("--background", help="Shortcut for --env.background.")
    p.add_argument("--seed", type=int, help="Shortcut for --train.seed.")
    p.add_argument("--steps", type=int, help="Shortcut for --train.steps (env steps).")
    p.add_argument("--out", help="Run directory (checkpoint, replay, metrics, tb/); needed unless --print-config.")
    p.add_argument("--no-progress", action="store_true", help="No progress bar.")
    p.add_argument("--no-tensorboard", action="store_true", help="Metrics to JSONL only.")
    p.add_argument("--print-config", action="store_true", help="Print the resolved config as JSON and exit.")
    add_config_flags(p)
    return p


def config_from_args(args: argparse.Namespace, extra: list[str]) -> Config:
    changes = overrides_from(args, extra)
    for short, (section, field) in {"task": ("env", "task"), "background": ("env", "background"),
                                    "seed": ("train", "seed"), "steps": ("train", "steps")}.items():
        if getattr(args, short) is not None:
            changes.setdefault(section, {})[field] = getattr(args, short)
    base = make_config(args.preset, args.method)
    return make_config(args.preset, args.method, **merge_dict_overrides(base, changes))


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    try:
        cfg = config_from_args(args, extra)
    except (ValueError, TypeError) as e:
        parser.error(str(e))
    if args.print_config:
        print(json.dumps(to_dict(cfg), indent=2))
        return
    if not args.out:
        parser.error("the following arguments are required: --out")
    command = "python -m tpc_core.train " + shlex.join(argv)
    card = train(cfg, args.out, progress=not args.no_progress, tensorboard=not args.no_tensorboard,
                 command=command)
    last = card.last_eval
    summary = f", eval return {last.return_mean:.1f}" if last else ""
    print(f"done: {card.env_steps} env steps, {card.updates} updates, {card.wall_time_s:.0f} s"
          f"{summary}; checkpoint {Path(args.out) / CHECKPOINT}")


if __name__ == "__main__":
    main()
