"""State probes (tpc_core/analysis/state_probe.py): R^2 against a direct computation, on synthetic latents
with a known relation to the state, and the task's state observation of real rollouts."""

from __future__ import annotations

import numpy as np
import pytest

from tpc_core.analysis.state_probe import fit_state_probe, r2_scores, state_probe_r2, state_targets
from tpc_core.config import make_config


def _synthetic(seed: int = 0):
    """Features holding state dimension 0 linearly and dimension 1 only through its square; dimension 2 is
    independent of them."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(8, 50, 3))
    feats = np.concatenate([2.0 * x[..., :1] + 1.0, x[..., 1:2], rng.normal(size=(8, 50, 4))], -1)
    targets = np.stack([x[..., 0], x[..., 1] ** 2, x[..., 2]], -1)
    return feats, targets


def test_r2_matches_its_definition() -> None:
    rng = np.random.default_rng(1)
    from sklearn.metrics import r2_score

    y, pred = rng.normal(size=(40, 2)), rng.normal(size=(40, 2))
    np.testing.assert_allclose(r2_scores(pred, y), r2_score(y, pred, multioutput="raw_values"))
    # known values: residuals (0, 0, 1) against a total of 2; predicting the mean explains nothing
    np.testing.assert_allclose(r2_scores(np.array([[1.0], [2.0], [4.0]]), np.array([[1.0], [2.0], [3.0]])), 0.5)
    np.testing.assert_allclose(r2_scores(np.full((3, 1), 2.0), np.array([[1.0], [2.0], [3.0]])), 0.0)
    np.testing.assert_allclose(r2_scores(y, y), 1.0)
    assert np.isnan(r2_scores(y, np.ones_like(y))).all()  # a constant target has no R^2


@pytest.mark.parametrize("kind", ["linear", "mlp"])
def test_probe_recovers_what_the_features_hold(kind: str) -> None:
    feats, targets = _synthetic()
    r2 = state_probe_r2(feats, targets, np.arange(6), np.arange(6, 8), kind=kind, epochs=400)
    assert r2[0] > 0.95  # linear in the features
    assert r2[2] < 0.1  # independent of the features
    if kind == "mlp":
        assert r2[1] > 0.8  # a square of a feature: a nonlinear probe gets it
    else:
        assert r2[1] < 0.2  # ... a linear one cannot (x^2 is uncorrelated with a symmetric x)
    probe = fit_state_probe(feats[:6], targets[:6], kind, epochs=400)
    assert probe.predict(feats[6:]).shape == targets[6:].shape


def test_probe_rejects_bad_inputs() -> None:
    feats, targets = _synthetic()
    with pytest.raises(ValueError, match="disjoint"):
        state_probe_r2(feats, targets, np.arange(6), np.arange(5, 8))
    with pytest.raises(ValueError, match="kind"):
        fit_state_probe(feats, targets, "tree")
    with pytest.raises(ValueError, match="differ"):
        state_probe_r2(feats[:, :10], targets, np.arange(6), np.arange(6, 8))


def test_state_targets_are_the_task_observation() -> None:
    from tpc_core.rollout import env_from_config

    env_cfg = make_config("debug", "tpc").env
    env = env_from_config(env_cfg, "none", "train", 0)
    env.reset()
    states, want = [], []
    for _ in range(4):
        env.step(np.full(env.action_dim, 0.7))
        states.append(env.physics_state())
        want.append(np.concatenate([np.ravel(v) for v in env._dm.task.get_observation(env.physics).values()]))
    env.close()
    got = state_targets(env_cfg, np.stack(states)[None])
    assert got.names == ("position[0]", "position[1]", "position[2]", "velocity[0]", "velocity[1]")
    np.testing.assert_allclose(got.values[0], np.stack(want))
