"""Latent-space geometry: PCA fitted on one set of latents and applied to others, and how far a latent
moves when only the background changes (the number behind the paper's claim, sec. 5.2-5.4, that TPC
ignores temporally unpredictable or task-irrelevant backgrounds while reconstruction-based Dreamer does not).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class PCA:
    """A fitted PCA as plain arrays (no scikit-learn object), so it can be cached and shipped to a UI."""

    mean: np.ndarray  # (F,)
    components: np.ndarray  # (K, F), rows sorted by explained variance
    explained_variance: np.ndarray  # (K,)
    explained_variance_ratio: np.ndarray  # (K,) fraction of the fit data's total variance; sums to <= 1

    def project(self, x: np.ndarray) -> np.ndarray:
        """``(..., F)`` -> ``(..., K)`` coordinates in the fitted principal axes."""
        if x.shape[-1] != self.mean.shape[0]:
            raise ValueError(f"latents have {x.shape[-1]} dims; this PCA was fitted on {self.mean.shape[0]}")
        return (x - self.mean) @ self.components.T


def fit_pca(x: np.ndarray, n_components: int = 3) -> PCA:
    """Fit a PCA (scikit-learn, full SVD) on latents ``(..., F)``, all leading axes flattened."""
    from sklearn.decomposition import PCA as SkPCA

    flat = np.asarray(x, np.float64).reshape(-1, x.shape[-1])
    limit = min(flat.shape)
    if not 1 <= n_components <= limit:
        raise ValueError(f"n_components must be in [1, {limit}] for {flat.shape[0]} latents of "
                         f"{flat.shape[1]} dims, got {n_components}")
    sk = SkPCA(n_components=n_components, svd_solver="full").fit(flat)
    return PCA(sk.mean_.astype(np.float32), sk.components_.astype(np.float32),
               sk.explained_variance_.astype(np.float32), sk.explained_variance_ratio_.astype(np.float32))


def project(pca: PCA, x: np.ndarray) -> np.ndarray:
    """Functional form of :meth:`PCA.project`."""
    return pca.project(x)


@dataclass(frozen=True)
class BackgroundSensitivity:
    """``ratio = paired / random_pairs``, where

    - ``paired`` = mean over states i of ``|| z_changed(i) - z_reference(i) ||`` (Euclidean): the same physical
      state and actions, seen under the other background and filtered through the model;
    - ``random_pairs`` = mean of ``|| z_reference(i) - z_reference(j) ||`` over random pairs of different
      states i != j under the reference background: the typical spread of the latent between states.

    0 means the latent ignores the background; 1 means changing the background moves the latent as far as
    jumping to a random other state; above 1, the background pushes latents off the region the standard
    states occupy. Scale-free, so methods with different latent scales compare.
    """

    ratio: float
    paired: float
    random_pairs: float
    states: int


def background_sensitivity(reference: np.ndarray, changed: np.ndarray, n_pairs: int = 20_000,
                           seed: int = 0) -> BackgroundSensitivity:
    """Latents ``(..., F)`` of the same states under the reference and a changed background (see above)."""
    if reference.shape != changed.shape:
        raise ValueError(f"paired latents must have the same shape, got {reference.shape} and {changed.shape}")
    ref = np.asarray(reference, np.float64).reshape(-1, reference.shape[-1])
    chg = np.asarray(changed, np.float64).reshape(-1, changed.shape[-1])
    m = len(ref)
    if m < 2:
        raise ValueError("background_sensitivity needs at least 2 states")
    paired = float(np.linalg.norm(chg - ref, axis=-1).mean())
    rng = np.random.default_rng(seed)
    i = rng.integers(m, size=n_pairs)
    j = (i + rng.integers(1, m, size=n_pairs)) % m  # j != i
    spread = float(np.linalg.norm(ref[i] - ref[j], axis=-1).mean())
    ratio = paired / spread if spread > 0 else float("inf") if paired > 0 else 0.0
    return BackgroundSensitivity(ratio, paired, spread, m)


@dataclass(frozen=True, eq=False)
class LatentShift:
    """How the latents of the same states move when only the background changes: the PCA of the reference
    latents, both sets projected into its axes, and :func:`background_sensitivity` of the pairs."""

    pca: PCA
    reference: np.ndarray  # (..., K) reference latents in the PCA's axes
    changed: np.ndarray  # (..., K) the same states under the changed background, same axes
    sensitivity: BackgroundSensitivity


def latent_shift(reference: np.ndarray, changed: np.ndarray, n_components: int = 3, seed: int = 0) -> LatentShift:
    """The one measurement behind the CLI's ``pca.png``/``analysis.json`` and the app's Latents tab: PCA fitted
    on the reference latents only (the changed ones are projected, not fitted), and the sensitivity ratio."""
    pca = fit_pca(reference, n_components)
    return LatentShift(pca, pca.project(reference), pca.project(changed),
                       background_sensitivity(reference, changed, seed=seed))
