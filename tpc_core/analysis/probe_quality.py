"""Probes fitted once, on the same frames for every method, and measured against what a fair instrument needs.

One set of episodes is collected by a competent policy (the cart stays in view), re-rendered under the
background studied, and filtered through each checkpoint's world model; each checkpoint's probe is fitted to a
held-out plateau (:class:`~tpc_core.analysis.probes.ProbeSettings`) on the first episodes, saved beside the
checkpoint (``<stem>.probe-<background>.safetensors``, what the app loads) and scored on the last ones:

- against the mean-frame baseline (a probe that ignores its input): the probe's foreground error should be at
  most half of it where the latent holds the agent;
- for Dreamer, against Dreamer's own decoder on the same frames: within 1.5x means the probe is not the
  bottleneck, so a probe's failure on another method's latent is the latent's;
- beside it, a state probe on the same latents and episodes (:mod:`~tpc_core.analysis.state_probe`, held-out
  R^2 per state dimension): a latent that holds the agent's state while its pixel probe draws no agent points
  at the pixel probe.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..checkpoint import load_agent
from .probes import (
    ProbeSettings,
    fit_probe,
    mean_frame_errors,
    paired_like,
    probe_errors,
    probe_path,
    probe_training_data,
    region_errors,
    save_probe,
)
from .rollouts import collect_rollouts, filter_frames, rerender
from .state_probe import PROBE_KINDS, state_probe_r2, state_targets

IN_VIEW_PIXELS = 20  # a frame shows the agent when at least this many pixels are foreground


def own_decoder_errors(agent: Any, feats: np.ndarray, frames: np.ndarray, masks: np.ndarray) -> dict | None:
    """Region errors of Dreamer's own decoder (its mean image) on these frames; None without a decoder."""
    if agent.wm.decoder is None:
        return None
    flat = torch.as_tensor(feats.reshape(-1, feats.shape[-1]), dtype=torch.float32)
    with torch.no_grad():
        images = torch.cat([agent.wm.decode(flat[i:i + 256]).clamp(-0.5, 0.5) for i in range(0, len(flat), 256)])
    recon = ((images + 0.5) * 255.0).permute(0, 2, 3, 1).numpy()
    x = frames.reshape(-1, *frames.shape[-3:])
    return dataclasses.asdict(region_errors(recon, x, masks.reshape(-1, *masks.shape[-2:])))


def fit_shipped_probes(checkpoints: list[str | os.PathLike], background: str, policy: str | os.PathLike,
                       episodes: int = 10, test_episodes: int = 2, seed: int = 7_000,
                       settings: ProbeSettings | None = None, save: bool = True, progress: bool = True
                       ) -> dict[str, Any]:
    """Fit, save and score one probe per checkpoint on the same frames (see the module docstring)."""
    settings = settings or ProbeSettings()
    if episodes <= test_episodes or test_episodes < 1:
        raise ValueError(f"need more episodes ({episodes}) than test episodes ({test_episodes}) >= 1")
    driver = load_agent(policy)
    rollout = collect_rollouts(driver, driver.cfg.env, episodes, background="none", seed=seed, progress=progress)
    if background == "none":
        frames, masks = rollout.frames, rollout.masks
    else:
        frames, masks = rerender(driver.cfg.env, rollout.physics, background, "train", seed)
    fit, test = slice(0, episodes - test_episodes), slice(episodes - test_episodes, episodes)
    view = masks[test].reshape(*masks[test].shape[:2], -1).sum(-1) >= IN_VIEW_PIXELS  # (episodes, steps)
    report: dict[str, Any] = {"background": background, "policy": Path(policy).name, "episodes": episodes,
                              "test_episodes": test_episodes, "seed": seed, "test_frames_in_view": float(view.mean()),
                              "settings": dataclasses.asdict(settings), "checkpoints": {}}
    baseline = dataclasses.asdict(mean_frame_errors(frames[fit], frames[test], masks[test]))
    # the same errors over only the scored frames that show the agent (None when none does)
    view_frames, view_masks = frames[test][view], masks[test][view]
    report["baseline_in_view"] = (dataclasses.asdict(mean_frame_errors(frames[fit], view_frames, view_masks))
                                  if view.any() else None)
    targets = state_targets(driver.cfg.env, rollout.physics)
    for path in checkpoints:
        agent = load_agent(path)
        if agent.cfg.env.task != driver.cfg.env.task:
            raise ValueError(f"{path} is a {agent.cfg.env.task} checkpoint; the policy's task is "
                             f"{driver.cfg.env.task}")
        latents = filter_frames(agent, frames, rollout.actions)
        feats = latents.features(settings.feature)
        fit_feats, fit_frames = probe_training_data(latents.episodes(fit), frames[fit], settings)
        probe, info = fit_probe(fit_feats, fit_frames, settings, default_depth=agent.cfg.model.depth,
                                default_precision=agent.precision.name, progress=progress,
                                masks=paired_like(masks[fit], settings))
        errors = dataclasses.asdict(probe_errors(probe, feats[test], frames[test], masks[test]))
        errors_in_view = (dataclasses.asdict(probe_errors(probe, feats[test][view], view_frames, view_masks))
                          if view.any() else None)
        prior_feats, _ = probe_training_data(latents.episodes(test), frames[test],
                                             dataclasses.replace(settings, with_prior=True))
        steps = frames.shape[1]
        prior_errors = dataclasses.asdict(probe_errors(probe, prior_feats[:, steps:], frames[test], masks[test]))
        r2 = {kind: state_probe_r2(feats, targets.values, np.arange(episodes - test_episodes),
                                   np.arange(episodes - test_episodes, episodes), kind=kind) for kind in PROBE_KINDS}
        row = {"method": agent.cfg.method, "fit": info, "errors": errors, "errors_in_view": errors_in_view,
               "prior_errors": prior_errors, "baseline": baseline,
               "state_r2": {kind: {n: None if np.isnan(v) else round(float(v), 4)
                                   for n, v in zip(targets.names, r, strict=True)} for kind, r in r2.items()},
               "foreground_vs_baseline": errors["foreground"] / baseline["foreground"],
               "own_decoder": own_decoder_errors(agent, feats[test], frames[test], masks[test])}
        if row["own_decoder"] is not None:
            row["probe_vs_own_decoder"] = errors["mse"] / row["own_decoder"]["mse"]
        if save:
            meta = {"key": f"shipped:{background}:{Path(policy).name}:{seed}", "checkpoint": str(Path(path).name),
                    "background": background, "settings": dataclasses.asdict(settings), "fit": info,
                    "errors": errors, "baseline": baseline, "policy": Path(policy).name}
            row["file"] = str(save_probe(probe_path(path, background), probe, meta))
        report["checkpoints"][Path(path).name] = row
    return report


#: What two reports must share for their rows to stand in one table: the frames (policy, episodes, seed,
#: background) and the probe settings.
SHARED_KEYS = ("background", "policy", "episodes", "test_episodes", "seed", "settings")


def _close(a: dict | None, b: dict | None) -> bool:
    return (a is None) == (b is None) and (a is None or all(np.isclose(a[k], b[k], rtol=1e-5) for k in a))


def merge_reports(stored: dict[str, Any], added: dict[str, Any]) -> dict[str, Any]:
    """``stored`` with the checkpoints of ``added`` (fitted later, e.g. on a further seed) added to it.

    Both must come from the same frames and settings: the keys of :data:`SHARED_KEYS` must be equal and the
    mean-frame baselines (computed from the frames themselves) must agree, else ValueError. A checkpoint in both
    takes the row of ``added``."""
    differ = [k for k in SHARED_KEYS if stored.get(k) != added.get(k)]
    if differ:
        raise ValueError("the stored report was fitted with other " + ", ".join(
            f"{k} ({stored.get(k)!r}, now {added.get(k)!r})" for k in differ) + "; fit all checkpoints again")
    rows = [*stored["checkpoints"].values(), *added["checkpoints"].values()]
    if not _close(stored.get("baseline_in_view"), added.get("baseline_in_view")) or \
            not all(_close(row["baseline"], rows[0]["baseline"]) for row in rows):
        raise ValueError("the frames differ from the stored report's (their mean-frame errors differ); fit all "
                         "checkpoints again")
    return {**stored, "checkpoints": {**stored["checkpoints"], **added["checkpoints"]}}


def markdown(report: dict[str, Any]) -> str:
    """A report of :func:`fit_shipped_probes` as a table with the two targets' verdicts: region errors over the
    scored frames that show the agent (over all of them in reports from before that was measured)."""
    loss = report.get("settings", {}).get("loss", "mse")
    fitted = ("the mean of the agent's and the background's pixel MSE (`--loss balanced`)" if loss == "balanced"
              else "whole-frame pixel MSE")
    rows = report["checkpoints"]
    in_view, base, scored = scored_errors(report)
    lines = [f"Background `{report['background']}`, episodes of `{report['policy']}`; "
             f"{report['test_frames_in_view']:.0%} of the scored frames show the agent. Probes fitted on {fitted}; "
             "errors are pixel MSE in the model's input scale over the agent's (fg) and the background's (bg) "
             f"pixels of {'the scored frames that show the agent' if in_view else 'all scored frames'} (Dreamer's "
             "own decoder: whole frames).", "",
             "| checkpoint | probe fg | mean frame fg | fg / mean frame (target <= 0.5) | probe bg | mean frame bg | "
             "probe / Dreamer's own decoder (target <= 1.5) | state R^2 (MLP, first dim / mean) | epochs (stop) | "
             "fit time |", "|---|---|---|---|---|---|---|---|---|---|"]
    for name, row in rows.items():
        err = scored[name]
        ratio = err["foreground"] / base["foreground"]
        own = row.get("probe_vs_own_decoder")
        own_text = "-" if own is None else (f"{own:.2f} (own decoder {row['own_decoder']['mse']:.4f}, probe "
                                            f"{row['errors']['mse']:.4f}) {'holds' if own <= 1.5 else 'misses'}")
        lines.append(f"| `{name}` | {err['foreground']:.4f} | {base['foreground']:.4f} | "
                     f"{ratio:.2f} {'holds' if ratio <= 0.5 else 'misses'} | {err['background']:.4f} | "
                     f"{base['background']:.4f} | {own_text} | {_r2_text(row)} | "
                     f"{row['fit']['epochs']} ({row['fit']['stopped']}, best {row['fit']['best_epoch']}) | "
                     f"{row['fit']['seconds'] / 60:.0f} min |")
    return "\n".join(lines)


def scored_errors(report: dict[str, Any]) -> tuple[bool, dict[str, Any] | None, dict[str, dict[str, Any]]]:
    """The region errors a report's verdicts read, ``(in_view, baseline, {checkpoint: errors})``: over the scored
    frames that show the agent where the report kept them for the baseline and every checkpoint, else over all
    scored frames (reports from before; every row shares the one baseline of the same frames)."""
    rows = report["checkpoints"]
    if report.get("baseline_in_view") is not None and all(r.get("errors_in_view") for r in rows.values()):
        return True, report["baseline_in_view"], {name: r["errors_in_view"] for name, r in rows.items()}
    first = next(iter(rows.values()), None)
    return False, first["baseline"] if first else None, {name: r["errors"] for name, r in rows.items()}


def _r2_text(row: dict[str, Any]) -> str:
    """The MLP state probe's held-out R^2 of the first state dimension (cartpole: the cart position) and the
    mean over dimensions; "-" in reports from before it was measured."""
    r2 = row.get("state_r2", {}).get("mlp")
    if not r2:
        return "-"
    known = [v for v in r2.values() if v is not None]
    if not known:
        return "-"
    first, value = next(iter(r2.items()))
    return f"{first} {'-' if value is None else f'{value:.2f}'} / {np.mean(known):.2f}"
