"""Analysis of trained agents as plain functions returning numpy arrays and small frozen dataclasses, for the
CLI (``python -m tpc_core.analyze``) and the app alike (no UI code here).

- :mod:`.rollouts`: episodes with frames, masks, actions, rewards, physics states; re-rendering the same
  states under another background; filtering any frames through a world model (:class:`Latents`).
- :mod:`.probes`: probe decoders fitted post hoc on detached latents; foreground/background errors.
- :mod:`.latents`: PCA (fit on one set, project others) and the background-sensitivity ratio.
- :mod:`.imagination`: open-loop imagination with the recorded actions.
- :mod:`.evaluation`: mean and std of the return on the train and test clip sets.
- :mod:`.report`: :func:`analyze_checkpoint`, every stage at once, cached.
- :mod:`.figures`: the PNG figures.
"""

from ..evaluation import EvalResult, evaluate_returns, evaluate_splits
from .imagination import OpenLoop, open_loop, window_starts
from .latents import PCA, BackgroundSensitivity, background_sensitivity, fit_pca, project
from .probes import (
    Probe,
    ProbeErrors,
    ProbeSettings,
    fit_probe,
    load_probe,
    mean_frame_errors,
    probe_errors,
    probe_path,
    region_errors,
    save_probe,
)
from .report import (
    AnalysisSettings,
    CheckpointAnalysis,
    SharedTrajectory,
    analyze_checkpoint,
    fitted_probe,
    shared_open_loop,
    shared_trajectory,
)
from .rollouts import Latents, Rollout, collect_rollouts, filter_frames, filter_inputs, obs_inputs, rerender

__all__ = [
    "PCA",
    "AnalysisSettings",
    "BackgroundSensitivity",
    "CheckpointAnalysis",
    "EvalResult",
    "Latents",
    "OpenLoop",
    "Probe",
    "ProbeErrors",
    "ProbeSettings",
    "Rollout",
    "SharedTrajectory",
    "analyze_checkpoint",
    "background_sensitivity",
    "collect_rollouts",
    "evaluate_returns",
    "evaluate_splits",
    "filter_frames",
    "filter_inputs",
    "fit_pca",
    "fit_probe",
    "fitted_probe",
    "load_probe",
    "mean_frame_errors",
    "obs_inputs",
    "open_loop",
    "probe_errors",
    "probe_path",
    "region_errors",
    "rerender",
    "save_probe",
    "shared_open_loop",
    "shared_trajectory",
    "project",
    "window_starts",
]
