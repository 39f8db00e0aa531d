"""The app's view of ``tpc_core.analysis``: one function per study, returning frozen dataclasses of numpy
arrays that the UI draws. Each function takes loaded agents and recorded arrays (no UI).

Filtering, probe decoders, open-loop imagination, PCA and background sensitivity are
``tpc_core.analysis``'s; this module picks one window / one episode for the page and fits a quick probe
when no probe file was saved beside the checkpoint (``python -m tpc_core.analyze`` saves one).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tpc_core.config import DIAL_SETTINGS

# A quick probe for the page: fitted in seconds on the episodes the app collects, for checkpoints shipped without
# one (scripts/fit_probes.py fits the shipped ones to a held-out plateau, minutes each on a CPU).
PROBE_EPOCHS = 3
PROBE_MAX_FRAMES = 1_500
#: Backgrounds whose probes fit the balanced loss (the agent's and the background's pixels alike), as the shipped
#: ones (``scripts/fit_probes.py --loss balanced``): a new natural image every step fills ~99% of a frame.
BALANCED_PROBE_BACKGROUNDS = ("random", "dial", *DIAL_SETTINGS)  # the frame is background


@dataclass(frozen=True, eq=False)
class Imagination:
    """One open-loop window: frames ``start .. start+observe-1`` observed, then ``horizon`` imagined."""

    start: int  # first observed step
    observe: int
    real: np.ndarray  # (H, 64, 64, 3) uint8, steps start+observe ..
    imagined: np.ndarray  # (H, 64, 64, 3) uint8, imagined features decoded through the probe
    latent_error: np.ndarray  # (H,) ||imagined code - encoded code||
    latent_nmse: np.ndarray  # (H,) squared code error / code variance (1: no better than the mean code)
    real_reward: np.ndarray  # (H,)
    imagined_reward: np.ndarray  # (H,) reward head on the imagined states
    decoded: np.ndarray | None = None  # (H, 64, 64, 3) Dreamer's own decoder on the imagined features
    method: str = ""
    label: str = ""

    @property
    def first(self) -> int:
        """The first imagined step."""
        return self.start + self.observe


@dataclass(frozen=True, eq=False)
class MethodLatents:
    method: str
    label: str
    reference: np.ndarray  # (T, 3) PCA of codes under the background 'none'
    moved: np.ndarray  # (T, 3) the same states under the chosen background, same PCA
    explained: np.ndarray  # (3,) variance ratio of the axes
    sensitivity: float  # background_sensitivity(...).ratio: 0 = ignores the background


@dataclass(frozen=True, eq=False)
class LatentStudy:
    background: str
    methods: tuple[MethodLatents, ...]
    reward: np.ndarray  # (T,)

    @property
    def steps(self) -> int:
        return len(self.reward)


@dataclass(frozen=True, eq=False)
class ProbeRow:
    method: str
    label: str
    recon: np.ndarray  # (N, 64, 64, 3) uint8
    mse: float
    foreground: float
    background: float


@dataclass(frozen=True, eq=False)
class ProbeStudy:
    steps: np.ndarray  # (N,) time steps shown
    truth: np.ndarray  # (N, 64, 64, 3) uint8
    rows: tuple[ProbeRow, ...]
    foreground_fraction: float
    driver: str = ""  # the label of the checkpoint whose policy ran the episode
    rerendered: bool = False  # recorded on the standard background and rendered again under the one studied


def features(agent: Any, obs: np.ndarray, action: np.ndarray) -> Any:
    """Posterior latents (:class:`tpc_core.analysis.rollouts.Latents`, one episode) of frames (T, H, W, 3)."""
    from tpc_core.analysis.rollouts import filter_frames

    return filter_frames(agent, obs, action).episodes(0)


@dataclass(frozen=True, eq=False)
class FeatureProbe:
    """A probe that reads one kind of feature; ``decode`` takes the full features ``[s, h]`` (..., F)."""

    probe: Any
    kind: str  # feat | code | deter
    code_dim: int
    policy: str | None = None  # a shipped probe's: the checkpoint file whose episodes it was fitted on

    def decode(self, feat: np.ndarray) -> np.ndarray:
        if self.kind == "code":
            feat = feat[..., :self.code_dim]
        elif self.kind == "deter":
            feat = feat[..., self.code_dim:]
        return self.probe.decode(np.ascontiguousarray(feat))


def load_saved_probe(checkpoint: str | Path, background: str, agent: Any) -> FeatureProbe | None:
    """The probe saved beside the checkpoint (``<stem>.probe-<background>.safetensors``), if it fits."""
    from tpc_core.analysis.probes import load_probe, probe_path
    from tpc_core.checkpoint import CheckpointError

    path = probe_path(checkpoint, background)
    if not path.is_file():
        return None
    try:
        probe, meta = load_probe(path)
    except CheckpointError:
        return None
    named = meta.get("checkpoint")
    if isinstance(named, str) and Path(named).stem != Path(checkpoint).stem:
        return None  # fitted for another checkpoint (a copied or renamed file): fit anew instead
    settings = meta.get("settings")
    kind = settings.get("feature", "feat") if isinstance(settings, dict) else "feat"
    dims = latent_dims(agent)
    policy = meta.get("policy")
    return (FeatureProbe(probe, kind, dims["code"], policy if isinstance(policy, str) else None)
            if dims.get(kind) == probe.feat_dim else None)


def latent_dims(agent: Any) -> dict[str, int]:
    """Sizes of the latent's parts: ``feat`` = [code, deter]; a model-free agent's features are all code."""
    if not hasattr(agent, "wm"):
        return {"feat": agent.cfg.sac.feature_dim, "code": agent.cfg.sac.feature_dim, "deter": 0}
    rssm = agent.wm.rssm
    return {"feat": rssm.feat_dim, "code": rssm.code_dim, "deter": rssm.deter_dim}


def fit_probe(agent: Any, obs: Sequence[np.ndarray], action: Sequence[np.ndarray],
              masks: Sequence[np.ndarray] | None = None, loss: str = "mse") -> FeatureProbe:
    """A probe decoder from features ``[s, h]`` to frames, fitted on detached latents of these episodes
    (``loss``: :attr:`~tpc_core.analysis.probes.ProbeSettings.loss`; "balanced" needs the episodes' agent
    ``masks``)."""
    import torch

    from tpc_core.analysis.probes import ProbeSettings, paired_like, probe_training_data
    from tpc_core.analysis.probes import fit_probe as fit
    from tpc_core.analysis.rollouts import filter_frames

    settings = ProbeSettings(epochs=PROBE_EPOCHS, max_frames=PROBE_MAX_FRAMES, held_out=0, loss=loss)
    pairs = [probe_training_data(filter_frames(agent, o, a), o[None], settings)
             for o, a in zip(obs, action, strict=True)]
    feats = np.concatenate([f.reshape(-1, f.shape[-1]) for f, _ in pairs])
    frames = np.concatenate([x.reshape(-1, *x.shape[-3:]) for _, x in pairs])
    flat_masks = None if masks is None else np.concatenate(
        [paired_like(m[None], settings).reshape(-1, *m.shape[-2:]) for m in masks])
    with torch.random.fork_rng():
        probe, _ = fit(feats, frames, settings, default_depth=agent.cfg.model.depth,
                       default_precision=agent.precision.name, masks=flat_masks)
    return FeatureProbe(probe, "feat", latent_dims(agent)["code"])


def imagine(agent: Any, probe: Any, obs: np.ndarray, action: np.ndarray, reward: np.ndarray, start: int,
            observe: int, horizon: int, method: str = "", label: str = "") -> Imagination:
    """Open loop of one window of one episode (:func:`tpc_core.analysis.open_loop`, prior means), decoded
    through the probe and, for Dreamer, also through its own decoder."""
    import torch

    from tpc_core.analysis.imagination import open_loop
    from tpc_core.analysis.rollouts import filter_frames

    lat = filter_frames(agent, obs, action)
    ol = open_loop(agent, lat, action[None], reward[None], observe, horizon, [start])
    steps = slice(start + observe, start + observe + horizon)
    decoded = None
    if agent.wm.decoder is not None:
        with torch.no_grad():
            image = agent.wm.decode(torch.as_tensor(ol.imagined_feat[0], dtype=torch.float32)).clamp(-0.5, 0.5)
        decoded = ((image + 0.5) * 255.0).round().to(torch.uint8).permute(0, 2, 3, 1).numpy()
    return Imagination(start, observe, obs[steps], probe.decode(ol.imagined_feat[0]),
                       np.linalg.norm(ol.imagined_code[0] - ol.encoded_code[0], axis=-1), ol.latent_nmse,
                       ol.real_reward[0].astype(np.float64), ol.imagined_reward[0].astype(np.float64), decoded,
                       method, label)


def latent_study(methods: Sequence[str], labels: Sequence[str], agents: Sequence[Any], reference_obs: np.ndarray,
                 moved_obs: np.ndarray, action: np.ndarray, reward: np.ndarray, background: str) -> LatentStudy:
    """Codes of the same states without and with a background, per method: :func:`tpc_core.analysis.latents.
    latent_shift`, the measurement of ``python -m tpc_core.analyze`` (PCA fitted on the reference codes)."""
    from tpc_core.analysis.latents import latent_shift

    out = []
    for method, label, agent in zip(methods, labels, agents, strict=True):
        ref = features(agent, reference_obs, action).code
        mov = features(agent, moved_obs, action).code if moved_obs is not reference_obs else ref
        shift = latent_shift(ref, mov, 3)
        out.append(MethodLatents(method, label, shift.reference, shift.changed,
                                 shift.pca.explained_variance_ratio, float(shift.sensitivity.ratio)))
    return LatentStudy(background, tuple(out), reward.astype(np.float64))


def probe_study(methods: Sequence[str], labels: Sequence[str], agents: Sequence[Any], probes: Sequence[Any],
                obs: np.ndarray, mask: np.ndarray, action: np.ndarray, columns: int) -> ProbeStudy:
    """Each probe's reconstruction of one episode, with foreground/background errors over all its frames."""
    from tpc_core.analysis.probes import region_errors

    shown = np.unique(np.linspace(0, len(obs) - 1, columns).round().astype(int))
    rows = []
    fraction = float(mask.mean())
    for method, label, agent, probe in zip(methods, labels, agents, probes, strict=True):
        recon = probe.decode(features(agent, obs, action).feat())
        err = region_errors(recon, obs, mask)
        rows.append(ProbeRow(method, label, recon[shown], err.mse, err.foreground, err.background))
    return ProbeStudy(shown, obs[shown], tuple(rows), fraction)
