"""One call that runs every analysis of a checkpoint, with caching: :func:`analyze_checkpoint`.

Stages (each cached, see :mod:`tpc_core.analysis.cache`; the probe is saved beside the checkpoint):

1. rollouts: ``episodes`` episodes under ``background`` (policy or random actions) + posterior latents;
2. probe: fitted on the latents of all but the last ``held_out`` episodes; its foreground/background
   errors are measured on the held-out episodes;
3. pairs: the held-out episodes' physical states seen under the standard background (``none``, the
   reference) and under the analysed one (``video`` when that is ``none``); the missing render is made with
   ``env.render_state`` and filtered with the same actions; PCA fitted on the reference latents; the
   background sensitivity of the ``latent`` kind (and of ``feat``) between the two;
4. open-loop imagination on every episode, windows every ``stride`` steps (fast, not cached);
5. evaluation on the train and test splits (train = the rollouts' own returns when the policy is the agent).
"""

from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..agent import Agent
from ..card import TrainingCard
from ..checkpoint import CheckpointError, load_agent
from ..config import CLIP_BACKGROUNDS
from ..evaluation import EvalResult, evaluate_returns
from . import cache
from .imagination import OpenLoop, open_loop, window_starts
from .latents import PCA, BackgroundSensitivity, background_sensitivity, latent_shift
from .probes import (
    Probe,
    ProbeErrors,
    ProbeSettings,
    fit_probe,
    load_probe,
    mean_frame_errors,
    probe_errors,
    probe_path,
    probe_training_data,
    save_probe,
)
from .rollouts import POLICIES, Latents, Rollout, collect_rollouts, filter_frames, rerender

CACHE_VERSION = 1
_ROLLOUT_KEYS = ("frames", "masks", "actions", "rewards", "physics", "returns")


@dataclass(frozen=True)
class AnalysisSettings:
    """What :func:`analyze_checkpoint` measures (every field is a CLI flag of ``python -m tpc_core.analyze``)."""

    background: str = "random"  # background of the analysed episodes
    episodes: int = 20  # episodes collected (probe data, open loop, train-split returns)
    policy: str = "agent"  # agent (noise-free mode policy) | random
    seed: int = 0
    held_out: int = 0  # episodes kept out of probe fitting for its errors, PCA and sensitivity (0: episodes // 10)
    eval_episodes: int = 20  # episodes per split for the returns (0: no evaluation)
    observe: int = 5  # open loop: observed steps k
    horizon: int = 15  # open loop: imagined steps H
    stride: int = 50  # open loop: a window every `stride` steps of every episode
    sample: bool = False  # open loop: prior samples instead of the prior mean
    pca_components: int = 3
    latent: str = "code"  # latent for PCA and sensitivity: code (s_t) | deter (h_t) | feat ([s_t, h_t])
    probe: ProbeSettings = field(default_factory=ProbeSettings)

    @property
    def n_held_out(self) -> int:
        return self.held_out or max(1, self.episodes // 10)

    @property
    def reference_background(self) -> str:
        """Background of the PCA's fit data and of the random-pair spread: the standard one."""
        return "none"

    @property
    def changed_background(self) -> str:
        """The background compared with the reference: the analysed one (``video`` when that is ``none``)."""
        return "video" if self.background == "none" else self.background

    def validate(self) -> None:
        """ValueError naming the first out-of-range field (an unknown background fails in make_env)."""
        if self.policy not in POLICIES:
            raise ValueError(f"policy must be one of {POLICIES}, got {self.policy!r}")
        if self.episodes < 2:
            raise ValueError(f"episodes must be >= 2 (at least one is held out of probe fitting), got {self.episodes}")
        if not 1 <= self.n_held_out < self.episodes:
            raise ValueError(f"held_out must be in [1, episodes - 1] = [1, {self.episodes - 1}], got {self.held_out}")
        if self.eval_episodes < 0:
            raise ValueError(f"eval_episodes must be >= 0, got {self.eval_episodes}")
        if self.latent not in ("code", "deter", "feat"):
            raise ValueError(f"latent must be code, deter or feat, got {self.latent!r}")
        if self.pca_components < 1:
            raise ValueError(f"pca_components must be >= 1, got {self.pca_components}")
        if self.observe < 1 or self.horizon < 1 or self.stride < 1:
            raise ValueError(f"observe, horizon and stride must be >= 1, got {self.observe}, {self.horizon}, "
                             f"{self.stride}")


@dataclass(frozen=True, eq=False)
class CheckpointAnalysis:
    """Everything measured on one checkpoint (arrays for a UI; :meth:`summary` for JSON)."""

    checkpoint: Path
    sha256: str
    card: TrainingCard | None
    settings: AnalysisSettings
    agent: Agent
    rollout: Rollout  # with .latents
    held_out: np.ndarray  # episode indices kept out of probe fitting
    probe: Probe
    probe_meta: dict[str, Any]
    probe_errors: ProbeErrors  # on the held-out episodes
    baseline_errors: ProbeErrors  # of the mean training frame on the same episodes (no information)
    rendered_frames: np.ndarray  # (n_held_out, T, H, W, 3) the held-out states re-rendered (see rendered_background)
    reference_latents: Latents  # held-out states under the reference background (none)
    changed_latents: Latents  # the same states under settings.changed_background
    pca: PCA  # fitted on reference latents of kind settings.latent
    sensitivity: dict[str, BackgroundSensitivity]  # latent kind -> measure
    open_loop: OpenLoop
    evaluation: dict[str, EvalResult]  # split -> result (empty when eval_episodes == 0)
    timings: dict[str, float]
    cached: dict[str, bool]

    @property
    def label(self) -> str:
        return str(getattr(self.card, "method", None) or self.checkpoint.stem)

    @property
    def latents(self) -> Latents:
        return self.rollout.latents

    @property
    def rendered_background(self) -> str:
        """The background of ``rendered_frames`` (the one the rollouts were not collected under)."""
        s = self.settings
        return s.changed_background if s.background == s.reference_background else s.reference_background

    def summary(self) -> dict[str, Any]:
        return {
            "checkpoint": str(self.checkpoint), "sha256": self.sha256, "method": self.label,
            "card": {k: getattr(self.card, k, None) for k in ("preset", "method", "task", "background", "seed",
                                                               "env_steps")},
            "settings": dataclasses.asdict(self.settings),
            "probe": {"file": self.probe_meta.get("file"), "fit": self.probe_meta.get("fit"),
                      "held_out_errors": dataclasses.asdict(self.probe_errors),
                      "mean_frame_errors": dataclasses.asdict(self.baseline_errors)},
            "pca": {"latent": self.settings.latent, "fit_on": self.settings.reference_background,
                    "explained_variance_ratio": self.pca.explained_variance_ratio.tolist()},
            "background_sensitivity": {"reference": self.settings.reference_background,
                                       "changed": self.settings.changed_background,
                                       **{k: dataclasses.asdict(v) for k, v in self.sensitivity.items()}},
            "open_loop": self.open_loop.summary(),
            "evaluation": {k: v.summary() for k, v in self.evaluation.items()},
            "rollout_returns": {"mean": float(self.rollout.returns.mean()), "std": float(self.rollout.returns.std())},
            "timings_s": self.timings, "cached": self.cached,
        }


def _key(sha: str, **settings: Any) -> str:
    return cache.settings_key(sha, {"version": CACHE_VERSION, **settings})


def _rollouts(path: Path, sha: str, agent: Agent, s: AnalysisSettings, use_cache: bool, progress: bool
              ) -> tuple[Rollout, bool]:
    key = _key(sha, stage="rollout", background=s.background, episodes=s.episodes, policy=s.policy, seed=s.seed)
    file = cache.cache_path(path, "rollout", key)
    hit = cache.load_arrays(file) if use_cache else None
    if hit is not None:
        arrays, meta = hit
        lat = Latents(**{k[4:]: v for k, v in arrays.items() if k.startswith("lat_")})
        return Rollout(**{k: arrays[k] for k in _ROLLOUT_KEYS}, **meta, latents=lat), True
    r = collect_rollouts(agent, agent.cfg.env, s.episodes, background=s.background, policy=s.policy, seed=s.seed,
                         progress=progress)
    meta = {"task": r.task, "background": r.background, "split": r.split, "policy": r.policy, "seed": r.seed}
    cache.save_arrays(file, {**{k: getattr(r, k) for k in _ROLLOUT_KEYS},
                          **{f"lat_{k}": v for k, v in r.latents.arrays().items()}}, meta)
    return r, False


def fitted_probe(checkpoint: str | os.PathLike, agent: Agent, rollout: Rollout, fit_episodes: np.ndarray,
                 test_episodes: np.ndarray, settings: ProbeSettings | None = None, key: str = "",
                 use_cache: bool = True, progress: bool = False) -> tuple[Probe, dict[str, Any], bool]:
    """The probe of ``checkpoint`` for ``rollout.background``: loaded from its file when the stored ``key``
    matches, else fitted on ``fit_episodes`` and saved. ``meta["errors"]``: errors on ``test_episodes``;
    ``meta["baseline"]``: those of the mean fitting frame (:func:`mean_frame_errors`)."""
    settings = settings or ProbeSettings()
    file = probe_path(checkpoint, rollout.background)
    if use_cache and file.is_file():
        try:
            probe, meta = load_probe(file)
            if meta.get("key") == key:
                return probe, {**meta, "file": str(file.resolve())}, True
        except CheckpointError:
            pass  # unreadable: refit and overwrite
    lat = rollout.latents
    feats = lat.features(settings.feature)
    fit_feats, fit_frames = probe_training_data(lat.episodes(fit_episodes), rollout.frames[fit_episodes], settings)
    probe, info = fit_probe(fit_feats, fit_frames, settings,
                            default_depth=agent.cfg.model.depth, default_precision=agent.precision.name,
                            progress=progress)
    test = rollout.frames[test_episodes], rollout.masks[test_episodes]
    errors = probe_errors(probe, feats[test_episodes], *test)
    baseline = mean_frame_errors(rollout.frames[fit_episodes], *test)
    meta = {"key": key, "checkpoint": str(Path(checkpoint).resolve()), "background": rollout.background,
            "settings": dataclasses.asdict(settings), "fit": info, "errors": dataclasses.asdict(errors),
            "baseline": dataclasses.asdict(baseline)}
    try:
        save_probe(file, probe, meta)
    except OSError:  # read-only checkpoint folder: keep it in the cache folder instead
        file = cache.cache_dir(checkpoint) / file.name
        file.parent.mkdir(parents=True, exist_ok=True)
        save_probe(file, probe, meta)
    return probe, {**meta, "file": str(file.resolve())}, False


def _pairs(path: Path, sha: str, agent: Agent, rollout: Rollout, held: np.ndarray, s: AnalysisSettings,
           use_cache: bool) -> tuple[np.ndarray, Latents, Latents, PCA, dict[str, BackgroundSensitivity], bool]:
    """Re-rendered frames, reference and changed latents, PCA, sensitivities (see the module docstring)."""
    key = _key(sha, stage="pairs", background=s.background, episodes=s.episodes, policy=s.policy,
               seed=s.seed, held=held.tolist(), latent=s.latent, pca=s.pca_components)
    file = cache.cache_path(path, "pairs", key)
    own = rollout.latents.episodes(held)
    reference_is_own = s.background == s.reference_background
    hit = cache.load_arrays(file) if use_cache else None
    if hit is not None:
        a, meta = hit
        other = Latents(**{k[4:]: v for k, v in a.items() if k.startswith("lat_")})
        pca = PCA(a["pca_mean"], a["pca_components"], a["pca_var"], a["pca_ratio"])
        sens = {k: BackgroundSensitivity(**v) for k, v in meta["sensitivity"].items()}
        ref, chg = (own, other) if reference_is_own else (other, own)
        return a["frames"], ref, chg, pca, sens, True
    rendered = s.changed_background if reference_is_own else s.reference_background
    frames, _ = rerender(agent.cfg.env, rollout.physics[held], rendered, seed=s.seed)
    other = filter_frames(agent, frames, rollout.actions[held])
    ref, chg = (own, other) if reference_is_own else (other, own)
    shift = latent_shift(ref.features(s.latent), chg.features(s.latent), s.pca_components, seed=s.seed)
    pca, sens = shift.pca, {s.latent: shift.sensitivity}
    if s.latent != "feat":
        sens["feat"] = background_sensitivity(ref.features("feat"), chg.features("feat"), seed=s.seed)
    cache.save_arrays(file, {"frames": frames, **{f"lat_{k}": v for k, v in other.arrays().items()},
                             "pca_mean": pca.mean, "pca_components": pca.components,
                             "pca_var": pca.explained_variance, "pca_ratio": pca.explained_variance_ratio},
                      {"sensitivity": {k: dataclasses.asdict(v) for k, v in sens.items()}})
    return frames, ref, chg, pca, sens, False


def _evaluation(path: Path, sha: str, agent: Agent, rollout: Rollout, s: AnalysisSettings, use_cache: bool,
                progress: bool) -> tuple[dict[str, EvalResult], bool]:
    if s.eval_episodes == 0:
        return {}, True
    key = _key(sha, stage="eval", background=s.background, episodes=s.eval_episodes, seed=s.seed)
    file = cache.cache_path(path, "eval", key)
    hit = cache.load_arrays(file) if use_cache else None
    if hit is not None:
        return {k: EvalResult.of(s.background, k, np.array(v)) for k, v in hit[0].items()}, True
    out: dict[str, EvalResult] = {}
    if s.policy == "agent" and s.eval_episodes <= s.episodes:  # the analysed episodes are train-split evaluations
        out["train"] = EvalResult.of(s.background, "train", rollout.returns[:s.eval_episodes])
    else:
        out["train"] = evaluate_returns(agent, agent.cfg.env, s.eval_episodes, s.background, "train", s.seed, progress)
    if s.background in CLIP_BACKGROUNDS:
        out["test"] = evaluate_returns(agent, agent.cfg.env, s.eval_episodes, s.background, "test", s.seed, progress)
    else:  # no clip sets: the test split is the same environment
        out["test"] = EvalResult.of(s.background, "test", out["train"].returns)
    cache.save_arrays(file, {k: v.returns for k, v in out.items()})
    return out, False


def analyze_checkpoint(checkpoint: str | os.PathLike, settings: AnalysisSettings = AnalysisSettings(),
                       agent: Agent | None = None, use_cache: bool = True, progress: bool = False
                       ) -> CheckpointAnalysis:
    """Run (or load from the caches) every analysis of one checkpoint; see the module docstring.

    Raises CheckpointError for a missing or corrupt checkpoint and ValueError for out-of-range settings.
    """
    path = Path(checkpoint)
    sha = cache.checkpoint_hash(path)
    settings.validate()
    timings: dict[str, float] = {}
    cached: dict[str, bool] = {}
    tick = time.perf_counter()

    def lap(name: str, hit: bool) -> None:
        nonlocal tick
        now = time.perf_counter()
        timings[name], cached[name] = round(now - tick, 3), hit
        tick = now

    agent = agent if agent is not None else load_agent(path)
    if not hasattr(agent, "wm"):
        raise ValueError(f"{path}: a model-free agent ({agent.cfg.method}) has no world model to imagine with, and "
                         "this analysis runs open loops; the app's Latents and Probes tabs show its encoder features")
    card = getattr(agent, "card", None)
    s = settings
    steps = agent.cfg.env.episode_steps // agent.cfg.env.action_repeat + 1  # frames per episode
    starts = window_starts(steps, s.observe, s.horizon, s.stride)  # range check before any work
    lap("load", True)
    rollout, hit = _rollouts(path, sha, agent, s, use_cache, progress)
    lap("rollouts", hit)
    held = np.arange(s.episodes - s.n_held_out, s.episodes)
    fit_eps = np.arange(s.episodes - s.n_held_out)
    pkey = _key(sha, stage="probe", background=s.background, episodes=s.episodes, policy=s.policy, seed=s.seed,
                held=held.tolist(), probe=dataclasses.asdict(s.probe))
    probe, meta, hit = fitted_probe(path, agent, rollout, fit_eps, held, s.probe, pkey, use_cache, progress)
    errors, baseline = ProbeErrors(**meta["errors"]), ProbeErrors(**meta["baseline"])
    lap("probe", hit)
    rendered, ref_lat, chg_lat, pca, sens, hit = _pairs(path, sha, agent, rollout, held, s, use_cache)
    lap("pca", hit)
    ol = open_loop(agent, rollout.latents, rollout.actions, rollout.rewards, s.observe, s.horizon, starts,
                   s.sample, s.seed)
    lap("open_loop", False)
    evaluation, hit = _evaluation(path, sha, agent, rollout, s, use_cache, progress)
    lap("evaluation", hit)
    return CheckpointAnalysis(path, sha, card, s, agent, rollout, held, probe, meta, errors, baseline, rendered,
                              ref_lat, chg_lat, pca, sens, ol, evaluation, timings, cached)


@dataclass(frozen=True, eq=False)
class SharedTrajectory:
    """One trajectory (same physical states and frames) reconstructed through several checkpoints' probes."""

    frames: np.ndarray  # (T, H, W, 3) ground truth
    masks: np.ndarray  # (T, H, W)
    actions: np.ndarray  # (T, A)
    rewards: np.ndarray  # (T,)
    labels: list[str]
    latents: list[Latents]  # per checkpoint, (1, T, ...)
    reconstructions: list[np.ndarray]  # per checkpoint (T, H, W, 3)
    errors: list[ProbeErrors]


def shared_trajectory(analyses: list[CheckpointAnalysis], episode: int | None = None) -> SharedTrajectory:
    """Filter the first analysis's held-out ``episode`` (default: its first held-out one) through every
    checkpoint's world model and decode it with that checkpoint's probe (paper fig. 6a, appendix fig.)."""
    if not analyses:
        raise ValueError("shared_trajectory needs at least one analysis")
    base = analyses[0]
    ep = int(base.held_out[0]) if episode is None else episode
    if not 0 <= ep < base.rollout.shape[0]:
        raise ValueError(f"episode must be in [0, {base.rollout.shape[0] - 1}], got {episode}")
    frames, masks, actions = base.rollout.frames[ep], base.rollout.masks[ep], base.rollout.actions[ep]
    recons, errors, lats = [], [], []
    for a in analyses:
        if a.rollout.task != base.rollout.task or a.agent.action_dim != base.agent.action_dim:
            raise ValueError(f"{a.checkpoint} is a {a.rollout.task} agent; the comparison needs one task "
                             f"({base.rollout.task})")
        lat = a.latents.episodes([ep]) if a is base else filter_frames(a.agent, frames, actions)
        feats = lat.features(a.settings.probe.feature)[0]
        recon = a.probe.decode(feats)
        recons.append(recon)
        lats.append(lat)
        errors.append(probe_errors(a.probe, feats, frames, masks))
    return SharedTrajectory(frames, masks, actions, base.rollout.rewards[ep], [a.label for a in analyses], lats,
                            recons, errors)


def shared_open_loop(analyses: list[CheckpointAnalysis], shared: SharedTrajectory, start: int
                     ) -> list[tuple[OpenLoop, np.ndarray]]:
    """Per checkpoint: the open loop of one window of the shared trajectory and its probe-decoded frames
    ``(k + H, H, W, 3)`` (k observed, then H imagined)."""
    out = []
    for a, lat in zip(analyses, shared.latents, strict=True):
        s = a.settings
        ol = open_loop(a.agent, lat, shared.actions[None], shared.rewards[None], s.observe, s.horizon, [start],
                       s.sample, s.seed)
        feats = np.concatenate([ol.context_feat[0], ol.imagined_feat[0]])
        if s.probe.feature != "feat":
            code_dim = a.agent.wm.rssm.code_dim
            feats = feats[:, :code_dim] if s.probe.feature == "code" else feats[:, code_dim:]
        out.append((ol, a.probe.decode(feats)))
    return out
