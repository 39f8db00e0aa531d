"""Analysis CLI: ``python -m tpc_core.analyze CHECKPOINT [CHECKPOINT ...] --background random --out DIR``.

For every checkpoint: rollouts, a probe decoder, latent PCA and background sensitivity, open-loop
imagination and returns (see :mod:`tpc_core.analysis.report`); then the figures and ``analysis.json`` in
``--out``. Results are cached, so running the same command again only redraws the figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from .analysis import AnalysisSettings, ProbeSettings, analyze_checkpoint, shared_open_loop, shared_trajectory
from .analysis.figures import image_grid, open_loop_figure, pca_figure, reconstruction_figure, returns_figure
from .checkpoint import CheckpointError
from .cli_config import background_setting
from .precision import PRECISIONS

FIGURES = ("reconstruction.png", "pca.png", "open_loop.png", "open_loop_frames.png", "returns.png")


def build_parser() -> argparse.ArgumentParser:
    d, p = AnalysisSettings(), ProbeSettings()
    ap = argparse.ArgumentParser(
        prog="python -m tpc_core.analyze", formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        description="Probe reconstructions, latent PCA and background sensitivity, open-loop imagination and "
                    "returns of one or more checkpoints, as PNG figures and a JSON of the numbers. Checkpoints "
                    "are compared on the same trajectory (the first checkpoint's first held-out episode); rows "
                    "are labelled by each checkpoint card's method. Results are cached ($TPC_CACHE_DIR/analysis "
                    "or .analysis-cache/ beside the checkpoint; probes as <stem>.probe-<background>.safetensors "
                    "beside it).")
    ap.add_argument("checkpoints", nargs="+", metavar="CHECKPOINT", help="Checkpoint files (.safetensors).")
    ap.add_argument("--out", required=True, help="Folder for the PNG figures and analysis.json.")
    ap.add_argument("--background", default=d.background, type=background_setting,
                    help="Background of the analysed episodes.")
    ap.add_argument("--episodes", type=int, default=d.episodes,
                    help="Episodes collected per checkpoint (probe data, PCA, open loop).")
    ap.add_argument("--policy", default=d.policy, choices=["agent", "random"],
                    help="Who acts in the analysed episodes: the checkpoint's mode policy or uniform random actions.")
    ap.add_argument("--seed", type=int, default=d.seed, help="Seed of the environments and the probe.")
    ap.add_argument("--held-out", type=int, default=d.held_out,
                    help="Episodes kept out of probe fitting, used for its errors, PCA and sensitivity "
                         "(0: episodes // 10, at least 1).")
    ap.add_argument("--eval-episodes", type=int, default=d.eval_episodes,
                    help="Episodes per split (train, test clips) for the returns; 0 skips the evaluation.")
    ap.add_argument("--observe", "-k", type=int, default=d.observe, help="Open loop: observed steps k.")
    ap.add_argument("--horizon", "-H", type=int, default=d.horizon, help="Open loop: imagined steps H.")
    ap.add_argument("--stride", type=int, default=d.stride, help="Open loop: a window every N steps per episode.")
    ap.add_argument("--sample", action="store_true", help="Open loop: imagine with prior samples, not the mean.")
    ap.add_argument("--latent", default=d.latent, choices=["code", "deter", "feat"],
                    help="Latent used by the PCA and the background sensitivity.")
    ap.add_argument("--pca-components", type=int, default=d.pca_components, help="PCA components kept.")
    ap.add_argument("--probe-epochs", type=int, default=p.epochs,
                    help="Probe: at most this many passes over its frames (it stops on a held-out plateau).")
    ap.add_argument("--probe-batch", type=int, default=p.batch, help="Probe: frames per update.")
    ap.add_argument("--probe-lr", type=float, default=p.lr, help="Probe: Adam learning rate.")
    ap.add_argument("--probe-frames", type=int, default=p.max_frames,
                    help="Probe: at most this many training frames (a seeded uniform subsample).")
    ap.add_argument("--probe-depth", type=int, default=p.depth, help="Probe: conv depth (0: the checkpoint's).")
    ap.add_argument("--probe-feature", default=p.feature, choices=["feat", "code", "deter"],
                    help="Probe input: [s, h], the code s or the deterministic state h.")
    ap.add_argument("--probe-precision", default=p.precision, choices=PRECISIONS,
                    help="Probe precision (tpc_core.precision; auto: the checkpoint's world model's, as resolved "
                         "on this machine).")
    ap.add_argument("--columns", type=int, default=10, help="Frames per row in the reconstruction figure.")
    ap.add_argument("--every", type=int, default=4, help="Steps between the reconstruction figure's columns.")
    ap.add_argument("--no-cache", action="store_true", help="Recompute everything (and overwrite the caches).")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch CPU threads (1 is fastest next to a training run on 2 cores; 0: torch default).")
    ap.add_argument("--no-progress", action="store_true", help="No progress bars.")
    return ap


def settings_from(args: argparse.Namespace) -> AnalysisSettings:
    probe = ProbeSettings(epochs=args.probe_epochs, batch=args.probe_batch, lr=args.probe_lr,
                          max_frames=args.probe_frames, depth=args.probe_depth, feature=args.probe_feature,
                          precision=args.probe_precision, seed=args.seed)
    return AnalysisSettings(background=args.background, episodes=args.episodes, policy=args.policy, seed=args.seed,
                            held_out=args.held_out, eval_episodes=args.eval_episodes, observe=args.observe,
                            horizon=args.horizon, stride=args.stride, sample=args.sample,
                            pca_components=args.pca_components, latent=args.latent, probe=probe)


def _unique(labels: list[str]) -> list[str]:
    return [f"{x} #{i + 1}" if labels.count(x) > 1 else x for i, x in enumerate(labels)]


def _clean(value: Any) -> Any:
    """JSON without NaN (written as null)."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.4f}"


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Analyse, draw, write; returns the JSON document."""
    out = Path(args.out)
    settings = settings_from(args)
    progress = not args.no_progress
    started = time.perf_counter()
    analyses = [analyze_checkpoint(c, settings, use_cache=not args.no_cache, progress=progress)
                for c in args.checkpoints]
    labels = _unique([a.label for a in analyses])
    shared = shared_trajectory(analyses)
    figures = {}
    figures["reconstruction"] = reconstruction_figure(
        shared.frames, shared.reconstructions, labels, out / "reconstruction.png", args.columns, args.every,
        title=f"probe reconstructions, {settings.background} background")
    figures["pca"] = pca_figure(
        [a.pca.project(a.reference_latents.features(settings.latent).reshape(-1, a.pca.mean.shape[0]))
         for a in analyses],
        [a.pca.project(a.changed_latents.features(settings.latent).reshape(-1, a.pca.mean.shape[0]))
         for a in analyses],
        labels, [a.sensitivity[settings.latent].ratio for a in analyses],
        [a.pca.explained_variance_ratio for a in analyses], out / "pca.png",
        settings.reference_background, settings.changed_background)
    figures["open_loop"] = open_loop_figure([a.open_loop for a in analyses], labels, out / "open_loop.png")
    steps = len(shared.frames)
    start = max(0, min(steps // 2, steps - settings.observe - settings.horizon))
    windows = shared_open_loop(analyses, shared, start)
    span = np.arange(start, start + settings.observe + settings.horizon)
    figures["open_loop_frames"] = image_grid(
        [shared.frames[span]] + [w[1] for w in windows], ["ground truth", *labels], out / "open_loop_frames.png",
        span, title=f"open loop: {settings.observe} observed, then {settings.horizon} imagined (probe-decoded)")
    if all(a.evaluation for a in analyses):
        figures["returns"] = returns_figure([a.evaluation for a in analyses], labels, out / "returns.png")
    doc = {
        "settings": dataclasses.asdict(settings),
        "checkpoints": [{**a.summary(), "label": lab,
                         "shared_trajectory_errors": dataclasses.asdict(err)}
                        for a, lab, err in zip(analyses, labels, shared.errors, strict=True)],
        "shared_trajectory": {"checkpoint": str(analyses[0].checkpoint), "episode": int(analyses[0].held_out[0]),
                              "open_loop_start": start},
        "figures": {k: str(v) for k, v in figures.items()},
        "seconds": round(time.perf_counter() - started, 2),
    }
    doc = _clean(doc)
    (out / "analysis.json").write_text(json.dumps(doc, indent=2))
    return doc


def main(argv: list[str] | None = None) -> None:
    parser = build_parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    try:
        doc = run(args)
    except CheckpointError as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from e
    except ValueError as e:
        parser.error(str(e))
    for c in doc["checkpoints"]:
        err, sens = c["shared_trajectory_errors"], c["background_sensitivity"][c["settings"]["latent"]]
        ev = c["evaluation"].get("test")
        ret = f", test return {ev['mean']:.1f} +- {ev['std']:.1f}" if ev else ""
        print(f"{c['label']}: probe MSE fg {_fmt(err['foreground'])} bg {_fmt(err['background'])}, "
              f"background sensitivity {_fmt(sens['ratio'])}{ret}")
    print(f"wrote {len(doc['figures'])} figures and analysis.json to {args.out} in {doc['seconds']:.1f} s")


if __name__ == "__main__":
    main()
