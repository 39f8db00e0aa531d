"""Probe decoders (paper sec. 5.4 and appendix "Reconstructions in the natural background setting"):
a :class:`~tpc_core.nets.ConvDecoder` fitted *after* training on frozen, detached latent features to
reconstruct the observation. A probe is not part of the world model: it only ever sees numpy features, so
no gradient can reach the model. What it can reconstruct shows what the representation kept; the error is
reported separately on foreground (agent) and background pixels using the exact masks.

Probes are saved beside the checkpoint as ``<stem>.probe-<background>.safetensors`` (safetensors + JSON
metadata, no pickle) and reused when their ``key`` (checkpoint hash + data + settings) matches.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import save_file
from torch import nn

from ..files import CheckpointError, atomic_path, read_safetensors
from ..nets import ConvDecoder, preprocess
from ..precision import Precision, resolve

PROBE_FORMAT = "tpc-probe"
PROBE_VERSION = 1  # the file layout; the fit's settings and curves are in its metadata
PROBE_LOSSES = ("mse", "balanced")  # ProbeSettings.loss


@dataclass(frozen=True)
class ProbeSettings:
    """How a probe is fitted: Adam on pixel MSE until the held-out error stops improving.

    ``held_out`` of the fitting data is kept out of the gradient steps (whole episodes when the features come as
    ``(episodes, steps, F)`` with at least 2 episodes, else the last frames); after every epoch the held-out MSE
    is measured, and the fit stops once it has not improved by ``min_delta`` (relative) for ``patience`` epochs
    or after ``epochs``; the weights of the best held-out epoch are kept. ``max_frames`` subsamples the training
    frames (uniformly, seeded). ``depth`` 0 = the checkpoint's model depth, the size of Dreamer's own decoder.
    ``loss`` "balanced" fits (and stops on) the mean of the agent's and the background's pixel MSE instead of
    the whole frame's (see :func:`fit_probe`).
    """

    epochs: int = 100
    batch: int = 64
    lr: float = 1e-3
    max_frames: int = 20_000
    depth: int = 0  # conv depth of the decoder; 0: the checkpoint's model depth
    feature: str = "feat"  # latent features decoded: feat ([s, h]) | code (s) | deter (h)
    precision: str = "auto"  # auto (the checkpoint's, resolved on this machine) | tpc_core.precision.PRECISIONS
    seed: int = 0
    held_out: float = 0.125
    patience: int = 4
    min_delta: float = 0.01
    with_prior: bool = True  # also fit on the one-step prior's features of every frame (see probe_training_data)
    loss: str = "mse"  # mse: every pixel alike | balanced: the agent's and the background's MSE alike (needs masks)


@dataclass(frozen=True)
class ProbeErrors:
    """Pixel MSE in the model's input scale (pixel / 255, i.e. [-0.5, 0.5]), averaged over every pixel and
    channel of the region across all frames: ``mse`` over whole frames, ``foreground``/``background`` over
    the mask's agent/background pixels (nan when a region is empty)."""

    mse: float
    foreground: float
    background: float
    foreground_fraction: float
    frames: int


MAX_FEAT_DIM = 1024 + 4096  # the largest code + deterministic state a checkpoint's config allows
MAX_DEPTH = 256  # as model.depth


class Probe(nn.Module):
    """A ConvDecoder on standardised features (mean/std of the training features are buffers)."""

    def __init__(self, feat_dim: int, depth: int, precision: str = "fp32"):
        """``precision``: a resolved precision of :mod:`tpc_core.precision` (layout and autocast)."""
        super().__init__()
        self.feat_dim, self.depth = feat_dim, depth
        self.decoder = ConvDecoder(feat_dim, depth)
        self.register_buffer("feat_mean", torch.zeros(feat_dim))
        self.register_buffer("feat_std", torch.ones(feat_dim))
        self.precision = Precision(precision)
        self.channels_last = self.precision.channels_last
        self.decoder.channels_last = self.channels_last
        if self.channels_last:
            self.to(memory_format=torch.channels_last)

    def autocast(self) -> contextlib.AbstractContextManager:
        """bf16 autocast where the precision is bf16-conv, as the world model's conv nets."""
        return self.precision.autocast(self.feat_mean.device.type)

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        """(M, F) features -> (M, 3, 64, 64) image in [-0.5, 0.5] scale (unclamped)."""
        with self.autocast():
            return self.decoder((feat - self.feat_mean) / self.feat_std).float()

    @torch.no_grad()
    def decode(self, features: np.ndarray, chunk: int = 512) -> np.ndarray:
        """Features ``(..., F)`` -> uint8 frames ``(..., 64, 64, 3)``."""
        flat = torch.as_tensor(features.reshape(-1, features.shape[-1]), dtype=torch.float32)
        device = self.feat_mean.device
        out = [self(flat[i:i + chunk].to(device)).clamp(-0.5, 0.5).cpu() for i in range(0, len(flat), chunk)]
        image = torch.cat(out) if out else torch.zeros(0, 3, 64, 64)
        image = ((image + 0.5) * 255.0).round().to(torch.uint8).permute(0, 2, 3, 1).numpy()
        return image.reshape(*features.shape[:-1], *image.shape[1:])


def _flat(features: np.ndarray, frames: np.ndarray, masks: np.ndarray | None = None):
    f = features.reshape(-1, features.shape[-1])
    x = frames.reshape(-1, *frames.shape[-3:])
    if len(f) != len(x):
        raise ValueError(f"{len(f)} feature vectors but {len(x)} frames")
    if x.dtype != np.uint8:
        raise ValueError(f"frames must be uint8, got {x.dtype}")
    m = None if masks is None else masks.reshape(-1, *masks.shape[-2:])
    return f, x, m


def probe_training_data(latents: Any, frames: np.ndarray, settings: ProbeSettings) -> tuple[np.ndarray, np.ndarray]:
    """What a probe fits on: ``features (N, T', F)`` and ``frames (N, T', H, W, 3)`` of filtered episodes.

    The posterior's features (``settings.feature`` of ``latents``), and with ``settings.with_prior`` also the
    one-step prior's for the same frames (``[prior mean of s_t given h_t, h_t]``), appended along time so that a
    held-out episode holds both. Imagination decodes prior means: a probe fitted on posterior codes only decodes
    them badly even where the two differ little (TPC's shipped cartpole: foreground error 0.036 on posterior
    features, 0.163 on one-step prior features, against 0.127 for the mean frame).
    """
    feats = latents.features(settings.feature)
    if not _pairs_prior(settings):
        return feats, frames
    prior = latents.prior_mean if settings.feature == "code" else np.concatenate(
        [latents.prior_mean, latents.deter], -1)
    return np.concatenate([feats, prior], 1), paired_like(frames, settings)


def _pairs_prior(settings: ProbeSettings) -> bool:
    return settings.with_prior and settings.feature != "deter"


def paired_like(per_frame: np.ndarray, settings: ProbeSettings) -> np.ndarray:
    """A per-frame array ``(N, T, ...)`` (frames, agent masks) laid out as :func:`probe_training_data` lays out
    its features: twice along time where the prior's features are appended."""
    return np.concatenate([per_frame, per_frame], 1) if _pairs_prior(settings) else per_frame


def held_out_split(features: np.ndarray, share: float) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices (fit, held) of ``features (..., F)``: the last whole episodes when there are >= 2 of
    ``(N, T, F)``, else the last frames; ``share`` 0 holds out nothing."""
    n = int(np.prod(features.shape[:-1]))
    if share <= 0:
        return np.arange(n), np.arange(0)
    if features.ndim == 3 and features.shape[0] >= 2:
        episodes, steps = features.shape[:2]
        held_eps = min(episodes - 1, max(1, round(episodes * share)))
        cut = (episodes - held_eps) * steps
    else:
        cut = n - max(1, round(n * share))
    return np.arange(cut), np.arange(cut, n)


def _region_sums(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """``[sum, count]`` of squared errors per region: one row (every pixel) without ``mask``, else the agent's
    row (``mask`` True) and the background's; each pixel's error is its mean over the channels."""
    err = (pred - target).square().mean(1)  # (M, H, W)
    if mask is None:
        return torch.stack([err.sum(), torch.tensor(float(err.numel()))])[None]
    fg = mask.to(err.dtype)
    n_fg = fg.sum()
    return torch.stack([torch.stack([(err * fg).sum(), n_fg]),
                        torch.stack([(err * (1 - fg)).sum(), fg.numel() - n_fg])])


def _loss(sums: torch.Tensor) -> torch.Tensor:
    """The fit's loss from :func:`_region_sums`: the mean of the regions' MSEs (regions without pixels left
    out), i.e. plain pixel MSE without a mask and the balanced loss with one."""
    present = sums[:, 1] > 0
    return (sums[present, 0] / sums[present, 1]).mean()


def _held_loss(probe: Probe, feats: torch.Tensor, frames: torch.Tensor, masks: torch.Tensor | None,
               channels_last: bool, chunk: int = 256) -> float:
    """The fit's loss over all held-out frames (region sums accumulated over chunks)."""
    total = torch.zeros(1 if masks is None else 2, 2, dtype=torch.float64)
    with torch.no_grad():
        for i in range(0, len(feats), chunk):
            target = preprocess(frames[i:i + chunk])
            if channels_last:
                target = target.contiguous(memory_format=torch.channels_last)
            total += _region_sums(probe(feats[i:i + chunk]), target,
                                  None if masks is None else masks[i:i + chunk]).double()
    return float(_loss(total)) if len(feats) else 0.0


def fit_probe(features: np.ndarray, frames: np.ndarray, settings: ProbeSettings = ProbeSettings(),
              default_depth: int = 16, default_precision: str = "fp32", progress: bool = False,
              masks: np.ndarray | None = None) -> tuple[Probe, dict[str, Any]]:
    """Fit a probe to reconstruct ``frames (..., 64, 64, 3)`` from detached ``features (..., F)`` by MSE
    (the Gaussian log-likelihood of Dreamer's decoder up to constants), stopping on a held-out plateau
    (:class:`ProbeSettings`). Returns the probe and fit info: per-epoch ``train_mse`` and ``held_mse`` (the
    fit's loss), the ``best_epoch`` kept and why the fit ``stopped``.

    ``settings.loss = "balanced"`` needs the agent ``masks (..., 64, 64)`` of the frames and weighs the agent's
    pixel MSE and the background's alike. Where the background is a new natural image every step it covers
    ~99% of the pixels, so whole-frame MSE (and its held-out plateau) is set by the background alone and a
    probe stops before it draws the cart, whatever the latent holds about it.

    ``default_depth``/``default_precision`` (the checkpoint's) apply where the settings say 0/auto; ``auto``
    is resolved on this machine as training resolves it (:func:`tpc_core.precision.resolve`).
    """
    if settings.loss not in PROBE_LOSSES:
        raise ValueError(f"probe loss must be one of {PROBE_LOSSES}, got {settings.loss!r}")
    if settings.loss == "balanced" and masks is None:
        raise ValueError("the balanced probe loss needs the frames' agent masks")
    fit_idx, held_idx = held_out_split(features, settings.held_out)
    f, x, m = _flat(features, frames, masks if settings.loss == "balanced" else None)
    if m is not None and m.shape != x.shape[:3]:
        raise ValueError(f"masks {masks.shape} do not match the frames {frames.shape}")
    precision = resolve(default_precision if settings.precision == "auto" else settings.precision)
    channels_last = Precision(precision).channels_last
    if len(fit_idx) < 2:
        raise ValueError("a probe needs at least 2 frames to fit")
    if settings.epochs < 1 or settings.batch < 1 or settings.max_frames < 2 or settings.patience < 1:
        raise ValueError(f"probe settings out of range: {settings}")
    if not 0 <= settings.held_out < 1:
        raise ValueError(f"held_out must be in [0, 1), got {settings.held_out}")
    if not 0 <= settings.depth <= MAX_DEPTH:  # load_probe refuses larger ones
        raise ValueError(f"probe depth must be from 0 (the checkpoint's) to {MAX_DEPTH}, got {settings.depth}")
    rng = np.random.default_rng(settings.seed)
    if len(fit_idx) > settings.max_frames:
        fit_idx = np.sort(rng.choice(fit_idx, settings.max_frames, replace=False))
    if len(held_idx) > 2048:
        held_idx = np.sort(rng.choice(held_idx, 2048, replace=False))
    gen = torch.Generator().manual_seed(settings.seed)
    with torch.random.fork_rng():
        torch.manual_seed(settings.seed)
        probe = Probe(f.shape[-1], settings.depth or default_depth, precision)
    feats = torch.as_tensor(f[fit_idx], dtype=torch.float32)
    held_feats = torch.as_tensor(f[held_idx], dtype=torch.float32)
    probe.feat_mean.copy_(feats.mean(0))
    probe.feat_std.copy_(feats.std(0).clamp_min(1e-6) if len(feats) > 1 else torch.ones(f.shape[-1]))
    opt = torch.optim.Adam(probe.parameters(), lr=settings.lr)
    frames_t, held_frames = torch.as_tensor(x[fit_idx]), torch.as_tensor(x[held_idx])
    masks_t, held_masks = (None, None) if m is None else (torch.as_tensor(m[fit_idx]), torch.as_tensor(m[held_idx]))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=settings.epochs, desc="fitting probe (stops on a held-out plateau)", unit="epoch")
    losses: list[float] = []
    held: list[float] = []
    best, best_epoch, best_state, stopped = float("inf"), 0, None, "epochs"
    reference, improved = float("inf"), 0
    tick = time.time()
    try:
        for epoch in range(settings.epochs):
            probe.train()
            order = torch.randperm(len(feats), generator=gen)
            total = 0.0
            for i in range(0, len(feats), settings.batch):
                idx = order[i:i + settings.batch]
                target = preprocess(frames_t[idx])
                if channels_last:
                    target = target.contiguous(memory_format=torch.channels_last)
                loss = _loss(_region_sums(probe(feats[idx]), target, None if masks_t is None else masks_t[idx]))
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                total += float(loss.detach()) * len(idx)
            losses.append(total / len(feats))
            if not len(held_idx):
                continue
            probe.eval()
            held.append(_held_loss(probe, held_feats, held_frames, held_masks, channels_last))
            if bar is not None:
                bar.update(1)
                bar.set_postfix(train=f"{losses[-1]:.4f}", held=f"{held[-1]:.4f}")
            if held[-1] < best:  # the weights kept: the lowest held-out error
                best, best_epoch = held[-1], epoch + 1
                best_state = {k: v.detach().clone() for k, v in probe.state_dict().items()}
            if held[-1] < reference * (1 - settings.min_delta):  # progress that resets the patience
                reference, improved = held[-1], epoch + 1
            elif epoch + 1 - improved >= settings.patience:
                stopped = "plateau"
                break
    finally:
        if bar is not None:
            bar.close()
    if best_state is not None:
        probe.load_state_dict(best_state)
    probe.eval()
    info = {"frames": int(len(feats)), "held_frames": int(len(held_idx)), "epochs": len(losses),
            "best_epoch": best_epoch or len(losses), "stopped": stopped, "train_mse": losses, "held_mse": held,
            "precision": precision, "seconds": round(time.time() - tick, 2)}
    return probe, info


def region_errors(recon: np.ndarray, frames: np.ndarray, masks: np.ndarray) -> ProbeErrors:
    """Foreground/background MSE of reconstructions (0..255, broadcastable to the frames) against uint8
    frames (see :class:`ProbeErrors`)."""
    err = ((np.asarray(recon, np.float32) - frames.astype(np.float32)) / 255.0) ** 2  # (M, H, W, 3)
    err = err.sum(-1)
    fg = masks.astype(bool)
    n_fg, n_all = int(fg.sum()), fg.size
    fg_sum, all_sum = float(err[fg].sum()), float(err.sum())
    nan = float("nan")
    return ProbeErrors(mse=all_sum / (3 * n_all),
                       foreground=fg_sum / (3 * n_fg) if n_fg else nan,
                       background=(all_sum - fg_sum) / (3 * (n_all - n_fg)) if n_all > n_fg else nan,
                       foreground_fraction=n_fg / n_all, frames=int(len(frames)))


def probe_errors(probe: Probe, features: np.ndarray, frames: np.ndarray, masks: np.ndarray) -> ProbeErrors:
    """Reconstruction error of ``probe`` on foreground and background pixels (masks True = agent)."""
    f, x, m = _flat(features, frames, masks)
    return region_errors(probe.decode(f), x, m)


def mean_frame_errors(train_frames: np.ndarray, frames: np.ndarray, masks: np.ndarray) -> ProbeErrors:
    """Errors of the no-information baseline that predicts the mean training frame everywhere: a probe
    whose region error is near this one has found nothing about that region in the latents."""
    mean = train_frames.reshape(-1, *train_frames.shape[-3:]).mean(0, dtype=np.float64)
    x = frames.reshape(-1, *frames.shape[-3:])
    return region_errors(mean[None], x, masks.reshape(-1, *masks.shape[-2:]))


# ------------------------------------------------------------------------------------------ files
def probe_path(checkpoint: str | os.PathLike, background: str) -> Path:
    """``<checkpoint dir>/<checkpoint stem>.probe-<background>.safetensors``."""
    checkpoint = Path(checkpoint)
    return checkpoint.with_name(f"{checkpoint.stem}.probe-{background}.safetensors")


def save_probe(path: str | os.PathLike, probe: Probe, meta: dict[str, Any]) -> Path:
    """Write the probe weights and ``meta`` (JSON-able) atomically."""
    path = Path(path)
    tensors = {k: v.detach().float().contiguous() for k, v in probe.state_dict().items()}
    strings = {"format": PROBE_FORMAT, "version": str(PROBE_VERSION), "feat_dim": str(probe.feat_dim),
               "depth": str(probe.depth), "channels_last": str(int(probe.channels_last)),
               "precision": probe.precision.name, "meta": json.dumps(meta)}
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata=strings)
    return path


def load_probe(path: str | os.PathLike, precision: str = "auto") -> tuple[Probe, dict[str, Any]]:
    """Read a probe file; a missing, corrupt or foreign file raises :class:`CheckpointError`. The probe decodes
    in ``precision`` (default ``auto``: the fastest on this machine; the fitted one is in ``meta["fit"]``)."""
    strings, tensors = read_safetensors(path, PROBE_FORMAT, str(PROBE_VERSION), kind="probe")
    try:
        feat_dim, depth = int(strings["feat_dim"]), int(strings["depth"])
        meta = json.loads(strings["meta"])
        # checked before the decoder is built: a crafted size must not take the machine's memory
        if not (1 <= feat_dim <= MAX_FEAT_DIM and 1 <= depth <= MAX_DEPTH):
            raise ValueError(f"feat_dim {feat_dim} (1 to {MAX_FEAT_DIM}) or depth {depth} (1 to {MAX_DEPTH}) "
                             "out of range")
        if not isinstance(meta, dict):
            raise ValueError(f"meta must be a JSON object, got {type(meta).__name__}")
        probe = Probe(feat_dim, depth, resolve(precision))
        probe.load_state_dict(tensors, strict=True)
    except (RuntimeError, ValueError, KeyError) as e:
        raise CheckpointError(f"{path}: not a readable probe file: {e}") from e
    return probe.eval(), meta


def settings_dict(settings: ProbeSettings) -> dict[str, Any]:
    return asdict(settings)
