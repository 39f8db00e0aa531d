"""Analysis toolkit: probes on synthetic scenes, PCA, open loop with perfect dynamics, every public function
on debug checkpoints trained once per session, and the CLI as a subprocess."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from tpc_core import load_agent
from tpc_core.analysis import (
    AnalysisSettings,
    Latents,
    ProbeSettings,
    analyze_checkpoint,
    background_sensitivity,
    collect_rollouts,
    evaluate_returns,
    evaluate_splits,
    filter_frames,
    filter_inputs,
    fit_pca,
    fit_probe,
    fitted_probe,
    load_probe,
    mean_frame_errors,
    open_loop,
    probe_errors,
    probe_path,
    project,
    rerender,
    save_probe,
    shared_open_loop,
    shared_trajectory,
    window_starts,
)
from tpc_core.analysis.figures import open_loop_figure, pca_figure, reconstruction_figure, returns_figure
from tpc_core.analyze import FIGURES, build_parser, main
from tpc_core.checkpoint import CheckpointError
from tpc_core.precision import resolve
from tpc_core.rssm import Latent

pytestmark = pytest.mark.slow
FAST = AnalysisSettings(background="random", episodes=3, held_out=1, eval_episodes=2, observe=3, horizon=4,
                        stride=5, probe=ProbeSettings(epochs=2, batch=16))


@pytest.fixture(autouse=True)
def _one_thread_and_cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch):
    """Small per-step ops are far faster on one thread when the cores are busy; caches go to a temp dir."""
    monkeypatch.setenv("TPC_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "tpc-cache"))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def checkpoints(tmp_path_factory: pytest.TempPathFactory, debug_checkpoints) -> dict[str, Path]:
    """Debug-preset TPC and Dreamer checkpoints (this module's own copies)."""
    return debug_checkpoints(tmp_path_factory.mktemp("analysis"), ("tpc", "dreamer"))


# ------------------------------------------------------------------------------------ synthetic probes
def blob_scene(pos: np.ndarray, background: np.ndarray, radius: int = 9) -> tuple[np.ndarray, np.ndarray]:
    """A red disc (the 'agent') at ``pos`` in [0, 1]^2 over ``background (N, 64, 64, 3)``."""
    yy, xx = np.mgrid[:64, :64]
    cy, cx = 8 + 48 * pos[:, 0], 8 + 48 * pos[:, 1]
    masks = (yy - cy[:, None, None]) ** 2 + (xx - cx[:, None, None]) ** 2 <= radius**2
    frames = np.where(masks[..., None], np.array([230, 40, 40], np.uint8), background)
    return frames.astype(np.uint8), masks


@pytest.mark.parametrize("encodes", ["agent", "background"])
def test_probe_reconstructs_only_what_the_latent_encodes(encodes: str) -> None:
    rng = np.random.default_rng(0)
    n = 400
    pos = rng.uniform(size=(n, 2))
    if encodes == "agent":  # latent = agent position; background is fresh noise every frame
        frames, masks = blob_scene(pos, rng.integers(0, 256, (n, 64, 64, 3), dtype=np.uint8))
        feats = pos
    else:  # latent = background colour; the agent is anywhere
        colour = rng.uniform(0, 255, (n, 3))
        frames, masks = blob_scene(rng.uniform(size=(n, 2)),
                                   np.broadcast_to(colour[:, None, None].astype(np.uint8), (n, 64, 64, 3)))
        feats = colour / 255.0
    feats = feats.astype(np.float32)
    probe, info = fit_probe(feats[:300], frames[:300], ProbeSettings(epochs=10, batch=32, lr=3e-3, depth=8,
                                                                     held_out=0))
    assert info["frames"] == 300 and len(info["train_mse"]) == 10 and info["stopped"] == "epochs"
    err = probe_errors(probe, feats[300:], frames[300:], masks[300:])
    base = mean_frame_errors(frames[:300], frames[300:], masks[300:])
    assert err.frames == 100 and 0 < err.foreground_fraction < 0.2
    if encodes == "agent":
        assert err.foreground < 0.3 * err.background and err.foreground < 0.3 * base.foreground
        assert err.background > 0.9 * base.background  # noise cannot be predicted
    else:
        assert err.background < 0.2 * err.foreground and err.background < 0.2 * base.background
        assert err.foreground > 0.8 * base.foreground


def test_probe_fit_stops_on_a_held_out_plateau() -> None:
    """Latent = the true agent position over a noise background: the fit reaches a low foreground error on
    held-out episodes, the stop rule ends it long before its epoch budget, and the best epoch is what is kept."""
    rng = np.random.default_rng(1)
    episodes, steps = 8, 60
    pos = rng.uniform(size=(episodes * steps, 2))
    frames, masks = blob_scene(pos, rng.integers(0, 256, (episodes * steps, 64, 64, 3), dtype=np.uint8))
    feats = pos.astype(np.float32).reshape(episodes, steps, 2)
    frames, masks = frames.reshape(episodes, steps, 64, 64, 3), masks.reshape(episodes, steps, 64, 64)
    settings = ProbeSettings(epochs=200, batch=32, lr=3e-3, depth=8, patience=3, held_out=0.25)
    probe, info = fit_probe(feats[:7], frames[:7], settings)
    assert info["stopped"] == "plateau" and info["epochs"] < 200
    assert info["held_frames"] == 2 * steps and info["frames"] == 5 * steps  # 2 of the 7 episodes held out
    assert len(info["held_mse"]) == len(info["train_mse"]) == info["epochs"]
    best = min(info["held_mse"])
    assert info["held_mse"][info["best_epoch"] - 1] == best
    # the kept weights are the best epoch's: their held-out error is the recorded best
    held = probe_errors(probe, feats[5:7], frames[5:7], masks[5:7])
    assert held.mse == pytest.approx(best, rel=0.05)
    err = probe_errors(probe, feats[7:], frames[7:], masks[7:])  # an episode the fit never saw
    base = mean_frame_errors(frames[:7], frames[7:], masks[7:])
    assert err.foreground < 0.3 * base.foreground


def test_balanced_probe_loss_weighs_the_agent_as_the_background() -> None:
    """The balanced loss is the mean of the two regions' pixel MSEs (as :func:`region_errors` measures them); a
    small agent over a background the latent also encodes is drawn by a balanced fit, not by a whole-frame one
    of the same budget; it needs the masks."""
    from tpc_core.analysis.probes import _loss, _region_sums, region_errors
    from tpc_core.nets import preprocess

    rng = np.random.default_rng(3)
    n = 400
    pos, colour = rng.uniform(size=(n, 2)), rng.uniform(0, 255, (n, 3))
    noise = rng.normal(0, 40, (n, 64, 64, 3))
    background = np.clip(colour[:, None, None] + noise, 0, 255).astype(np.uint8)
    frames, masks = blob_scene(pos, background, radius=4)  # the agent: ~1% of the pixels
    feats = np.concatenate([pos, colour / 255.0], 1).astype(np.float32)
    recon = rng.integers(0, 256, frames[:4].shape).astype(np.uint8)
    sums = _region_sums(preprocess(torch.as_tensor(recon)), preprocess(torch.as_tensor(frames[:4])),
                        torch.as_tensor(masks[:4]))
    want = region_errors(recon, frames[:4], masks[:4])
    assert float(_loss(sums)) == pytest.approx((want.foreground + want.background) / 2, rel=1e-4)
    assert float(_loss(sums[1:])) == pytest.approx(want.background, rel=1e-4)
    fg = {}
    for loss in ("mse", "balanced"):
        settings = ProbeSettings(epochs=8, batch=32, lr=3e-3, depth=8, held_out=0, loss=loss)
        probe, _ = fit_probe(feats[:300], frames[:300], settings, masks=masks[:300])
        fg[loss] = probe_errors(probe, feats[300:], frames[300:], masks[300:]).foreground
    base = mean_frame_errors(frames[:300], frames[300:], masks[300:])
    assert fg["balanced"] < 0.3 * base.foreground and fg["balanced"] < 0.3 * fg["mse"], (fg, base.foreground)
    with pytest.raises(ValueError, match="needs the frames' agent masks"):
        fit_probe(feats[:8], frames[:8], ProbeSettings(epochs=1, loss="balanced"))
    with pytest.raises(ValueError, match="do not match the frames"):
        fit_probe(feats[:8], frames[:8], ProbeSettings(epochs=1, loss="balanced"), masks=masks[:8, :32])
    with pytest.raises(ValueError, match="probe loss must be one of"):
        fit_probe(feats[:8], frames[:8], ProbeSettings(epochs=1, loss="l1"))


def test_probe_file_round_trip_and_bad_files(tmp_path: Path) -> None:
    probe, _ = fit_probe(np.random.rand(8, 5).astype(np.float32), np.zeros((8, 64, 64, 3), np.uint8),
                         ProbeSettings(epochs=1, batch=4, depth=4, precision="bf16-conv"))
    path = save_probe(tmp_path / "x.probe-none.safetensors", probe, {"key": "abc"})
    again, meta = load_probe(path, precision="bf16-conv")
    assert meta == {"key": "abc"} and again.channels_last and again.precision.bf16
    feats = np.random.rand(3, 5).astype(np.float32)
    assert np.array_equal(probe.decode(feats), again.decode(feats))
    # by default it decodes in this machine's precision: the same image up to bf16 rounding
    here, _ = load_probe(path)
    assert here.precision.name == resolve("auto")
    assert np.abs(here.decode(feats).astype(int) - probe.decode(feats).astype(int)).max() <= 3
    assert probe.decode(feats).shape == (3, 64, 64, 3) and probe.decode(feats).dtype == np.uint8
    # sizes and metadata are checked before a decoder is built
    from safetensors import safe_open
    from safetensors.torch import save_file

    with safe_open(str(path), framework="pt") as f:
        strings, tensors = f.metadata(), {k: f.get_tensor(k) for k in f.keys()}
    for change, message in (({"depth": str(10**6)}, "out of range"), ({"meta": "[1, 2]"}, "meta must be a JSON")):
        crafted = tmp_path / "crafted.probe-none.safetensors"
        save_file(tensors, str(crafted), metadata={**strings, **change})
        with pytest.raises(CheckpointError, match=message):
            load_probe(crafted)
    from tpc_core.analysis.probes import MAX_DEPTH

    with pytest.raises(ValueError, match=f"probe depth must be from 0 .* to {MAX_DEPTH}"):  # never one it cannot load
        fit_probe(np.random.rand(8, 5).astype(np.float32), np.zeros((8, 64, 64, 3), np.uint8),
                  ProbeSettings(epochs=1, batch=4, depth=MAX_DEPTH + 1))
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(CheckpointError):
        load_probe(path)
    with pytest.raises(CheckpointError):
        load_probe(tmp_path / "missing.safetensors")
    assert probe_path("/a/b/ckpt.safetensors", "random") == Path("/a/b/ckpt.probe-random.safetensors")


# ------------------------------------------------------------------------------------ latents
def test_pca_fit_project_and_explained_variance() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(5, 40, 6)) * np.array([5.0, 3.0, 2.0, 1.0, 0.5, 0.1])
    pca = fit_pca(x, 3)
    assert pca.components.shape == (3, 6) and pca.mean.shape == (6,)
    evr = pca.explained_variance_ratio
    assert evr.shape == (3,) and np.all(np.diff(evr) <= 0) and 0 < evr.sum() <= 1 + 1e-6
    eig = np.linalg.eigvalsh(np.cov(x.reshape(-1, 6).T))[::-1]
    np.testing.assert_allclose(evr, eig[:3] / eig.sum(), rtol=1e-4)
    assert pca.project(x).shape == (5, 40, 3) and project(pca, x[0, :7]).shape == (7, 3)
    np.testing.assert_allclose(fit_pca(x, 6).explained_variance_ratio.sum(), 1.0, rtol=1e-5)
    with pytest.raises(ValueError, match="n_components"):
        fit_pca(x, 7)
    with pytest.raises(ValueError, match="dims"):
        pca.project(np.zeros((2, 5)))


def test_background_sensitivity_scale() -> None:
    z = np.random.default_rng(2).normal(size=(500, 4))
    assert background_sensitivity(z, z).ratio == 0.0
    shuffled = background_sensitivity(z, z[np.random.default_rng(3).permutation(500)])
    assert 0.9 < shuffled.ratio < 1.1  # as far as a random other state
    small = background_sensitivity(z, z + 0.01)
    assert small.ratio < 0.02 and small.states == 500
    assert background_sensitivity(10 * z, 10 * z + 0.1).ratio == pytest.approx(small.ratio, rel=1e-6)
    with pytest.raises(ValueError):
        background_sensitivity(z, z[:10])


# ------------------------------------------------------------------------------------ open loop
def test_open_loop_error_is_zero_for_perfect_dynamics(checkpoints) -> None:
    """Codes generated by the model's own prior mean, then fed back as the encoder's codes through the real
    filter: imagining with the recorded actions must land exactly on the encoded codes."""
    agent = load_agent(checkpoints["tpc"])
    rssm, k, h, n = agent.wm.rssm, 3, 6, 4
    gen = torch.Generator().manual_seed(0)
    actions = torch.rand(n, k + h, agent.action_dim, generator=gen) * 2 - 1
    codes = []
    with torch.no_grad():
        state = rssm.initial(n, "cpu")
        for t in range(k + h):
            if t < k:
                code = torch.randn(n, rssm.code_dim, generator=gen)
                state = rssm.obs_step(state, actions[:, t], code, sample=False, smooth=False)
            else:
                deter, mean, std = rssm.img_step(state, actions[:, t])
                code = mean
                state = Latent(deter, code, code, mean, std)
            codes.append(code)
    codes = torch.stack(codes, 1).numpy()
    lat = filter_inputs(agent, codes, actions.numpy())
    assert np.array_equal(lat.code, codes)
    with torch.no_grad():
        rewards = agent.wm.reward_mean(torch.as_tensor(lat.feat())).numpy()
    ol = open_loop(agent, lat, actions.numpy(), rewards, observe=k, horizon=h)
    assert ol.latent_mse.shape == ol.reward_mae.shape == (h,) and ol.imagined_code.shape == (n, h, rssm.code_dim)
    np.testing.assert_allclose(ol.latent_mse, 0.0, atol=1e-10)
    np.testing.assert_allclose(ol.reward_mae, 0.0, atol=1e-5)
    from_episode = open_loop(agent, lat, actions.numpy(), rewards, observe=k, horizon=h, context="episode")
    np.testing.assert_allclose(from_episode.latent_mse, 0.0, atol=1e-10)  # the same state when start = 0
    np.testing.assert_allclose(from_episode.context_feat, ol.context_feat, atol=1e-6)
    # the same check fails with the wrong actions, with prior samples, or one step off
    wrong = open_loop(agent, lat, actions.numpy()[::-1].copy(), rewards, observe=k, horizon=h)
    assert wrong.latent_mse.min() > 1e-6
    assert open_loop(agent, lat, actions.numpy(), rewards, k, h, sample=True).latent_mse.min() > 1e-6
    assert open_loop(agent, lat, actions.numpy(), rewards, k - 1, h).latent_mse.max() > 1e-6
    with pytest.raises(ValueError, match="exceeds"):
        open_loop(agent, lat, actions.numpy(), rewards, observe=k, horizon=h + 1)
    for bad in ({"observe": 0}, {"horizon": 0}, {"starts": [-1]}, {"starts": [1]}, {"context": "all"}):
        with pytest.raises(ValueError):
            open_loop(agent, lat, actions.numpy(), rewards, **{"observe": k, "horizon": h, **bad})
    assert window_starts(21, 3, 4, 5) == [0, 5, 10]


# ------------------------------------------------------------------------------------ on debug checkpoints
def test_rollouts_rerender_filter_and_evaluate(checkpoints) -> None:
    agent = load_agent(checkpoints["tpc"])
    env_cfg = agent.cfg.env
    r = collect_rollouts(agent, env_cfg, 2, background="none", seed=4)
    n, t = r.shape
    assert (n, t) == (2, env_cfg.episode_steps // env_cfg.action_repeat + 1)
    assert r.frames.shape == (n, t, 64, 64, 3) and r.masks.shape == (n, t, 64, 64) and r.masks.any()
    assert r.actions.shape == (n, t, agent.action_dim) and np.all(r.actions[:, 0] == 0)
    assert r.latents.code.shape == (n, t, agent.cfg.model.code_dim) and r.latents.embed is not None
    frames, masks = rerender(env_cfg, r.physics, "none")  # physics states reproduce the frames exactly
    assert np.array_equal(frames, r.frames) and np.array_equal(masks, r.masks)
    other, other_masks = rerender(env_cfg, r.physics, "random")
    assert np.array_equal(other_masks, r.masks) and not np.array_equal(other, r.frames)
    np.testing.assert_array_equal(np.where(masks[..., None], other, 0), np.where(masks[..., None], r.frames, 0))
    # filtering arbitrary frames matches what the policy saw while acting
    state, codes = None, []
    for f in r.frames[0]:
        _, state, latent = agent.act(torch.as_tensor(f[None]), state)
        codes.append(latent.code[0].numpy())
    np.testing.assert_allclose(filter_frames(agent, r.frames[0], r.actions[0]).code[0], np.stack(codes), atol=1e-4)
    assert r.latents.features("feat").shape[-1] == agent.wm.rssm.feat_dim
    rand = collect_rollouts(None, env_cfg, 1, policy="random", seed=1)
    assert rand.latents is None and np.abs(rand.actions).max() <= 1
    ev = evaluate_returns(agent, env_cfg, 2, background="none", split="train", seed=4)
    np.testing.assert_allclose(ev.returns, r.returns, rtol=1e-6)  # same seeded episodes, same policy
    assert ev.mean == pytest.approx(r.returns.mean()) and ev.std >= 0
    splits = evaluate_splits(agent, env_cfg, 1, background="random", seed=0)
    assert set(splits) == {"train", "test"} and splits["test"].split == "test"
    with pytest.raises(ValueError, match="episodes"):
        collect_rollouts(agent, env_cfg, 0)
    with pytest.raises(ValueError, match="needs an agent"):
        collect_rollouts(None, env_cfg, 1)


def test_fitted_probe_is_saved_reused_and_never_touches_the_model(checkpoints, tmp_path) -> None:
    ckpt = tmp_path / "c.safetensors"
    ckpt.write_bytes(checkpoints["dreamer"].read_bytes())
    agent = load_agent(ckpt)
    before = {k: v.clone() for k, v in agent.state_dict().items()}
    r = collect_rollouts(agent, agent.cfg.env, 2, background="random", seed=0)
    settings = ProbeSettings(epochs=1, batch=16)
    probe, meta, hit = fitted_probe(ckpt, agent, r, np.array([0]), np.array([1]), settings, key="k1")
    assert not hit and Path(meta["file"]) == probe_path(ckpt, "random").resolve() and Path(meta["file"]).is_file()
    assert meta["errors"]["frames"] == r.shape[1] and meta["baseline"]["frames"] == r.shape[1]
    assert all(p.grad is None for p in agent.parameters())
    assert all(torch.equal(before[k], v) for k, v in agent.state_dict().items())
    assert not any(p is q for p in probe.parameters() for q in agent.parameters())
    again, _, hit = fitted_probe(ckpt, agent, r, np.array([0]), np.array([1]), settings, key="k1")
    assert hit and all(torch.equal(a, b) for a, b in zip(probe.state_dict().values(), again.state_dict().values(),
                                                         strict=True))
    assert not fitted_probe(ckpt, agent, r, np.array([0]), np.array([1]), settings, key="k2")[2]


def test_analyze_checkpoint_caches_and_compares(checkpoints, tmp_path) -> None:
    analyses = [analyze_checkpoint(checkpoints[m], FAST) for m in ("tpc", "dreamer")]
    a = analyses[0]
    assert a.label == "tpc" and analyses[1].label == "dreamer"
    assert a.rollout.shape == (3, 21) and list(a.held_out) == [2]
    assert np.isfinite(a.probe_errors.mse) and a.rendered_frames.shape == (1, 21, 64, 64, 3)
    assert a.rendered_background == "none" and a.changed_latents.code.shape == a.reference_latents.code.shape
    assert a.pca.explained_variance_ratio.shape == (3,) and set(a.sensitivity) == {"code", "feat"}
    assert a.open_loop.latent_mse.shape == (4,) and len(a.open_loop.start) == 3 * 3
    assert set(a.evaluation) == {"train", "test"} and len(a.evaluation["test"].returns) == 2
    json.dumps(a.summary())
    tick = time.perf_counter()
    again = analyze_checkpoint(checkpoints["tpc"], FAST)
    assert time.perf_counter() - tick < 1.0, again.timings
    assert all(again.cached[k] for k in ("rollouts", "probe", "pca", "evaluation")), again.cached
    np.testing.assert_array_equal(again.latents.code, a.latents.code)
    assert again.sensitivity == a.sensitivity
    shared = shared_trajectory(analyses)
    assert shared.labels == ["tpc", "dreamer"] and len(shared.reconstructions) == 2
    assert shared.reconstructions[1].shape == shared.frames.shape and shared.errors[0] == a.probe_errors
    windows = shared_open_loop(analyses, shared, start=2)
    assert windows[0][1].shape == (3 + 4, 64, 64, 3)
    paths = [reconstruction_figure(shared.frames, shared.reconstructions, shared.labels, tmp_path / "r.png"),
             pca_figure([a.pca.project(a.reference_latents.code[0])], [a.pca.project(a.changed_latents.code[0])],
                        ["tpc"], [a.sensitivity["code"].ratio], [a.pca.explained_variance_ratio], tmp_path / "p.png"),
             open_loop_figure([x.open_loop for x in analyses], shared.labels, tmp_path / "o.png"),
             returns_figure([x.evaluation for x in analyses], shared.labels, tmp_path / "e.png")]
    assert all(p.stat().st_size > 1000 for p in paths)
    # standard-background episodes: the pairs are re-rendered under video, the PCA is still fitted on 'none'
    std = analyze_checkpoint(checkpoints["tpc"], dataclasses.replace(FAST, background="none", episodes=2,
                                                                      eval_episodes=0))
    assert std.rendered_background == "video" and std.settings.changed_background == "video"
    np.testing.assert_array_equal(std.reference_latents.code, std.latents.code[std.held_out])
    assert std.sensitivity["code"].ratio > 0 and std.evaluation == {}


def test_bad_inputs_raise_clear_errors(checkpoints, tmp_path) -> None:
    with pytest.raises(CheckpointError, match="no such"):
        analyze_checkpoint(tmp_path / "missing.safetensors", FAST)
    corrupt = tmp_path / "corrupt.safetensors"
    corrupt.write_bytes(checkpoints["tpc"].read_bytes()[:1000])
    with pytest.raises(CheckpointError):
        analyze_checkpoint(corrupt, FAST)
    for change, match in (({"episodes": 1}, "episodes"), ({"observe": 0}, "observe"), ({"horizon": 30}, "exceeds"),
                          ({"held_out": 3}, "held_out"), ({"background": "sky"}, "background")):
        with pytest.raises(ValueError, match=match):
            analyze_checkpoint(checkpoints["tpc"], dataclasses.replace(FAST, **change))
    with pytest.raises(ValueError):
        Latents(*(np.zeros((1, 2, 3)),) * 5).features("bogus")


def test_cli_writes_figures_and_json(checkpoints, tmp_path, capsys) -> None:
    out = tmp_path / "report"
    cmd = [sys.executable, "-m", "tpc_core.analyze", str(checkpoints["tpc"]), str(checkpoints["dreamer"]),
           "--background", "random", "--episodes", "3", "--held-out", "1", "--eval-episodes", "2", "--observe", "3",
           "--horizon", "4", "--stride", "5", "--probe-epochs", "2", "--probe-batch", "16", "--out", str(out),
           "--no-progress"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "tpc: probe MSE fg" in res.stdout and "dreamer: probe MSE fg" in res.stdout
    for name in FIGURES:
        assert (out / name).stat().st_size > 1000, name
    doc = json.loads((out / "analysis.json").read_text())
    assert [c["label"] for c in doc["checkpoints"]] == ["tpc", "dreamer"]
    c = doc["checkpoints"][0]
    for key in ("probe", "pca", "background_sensitivity", "open_loop", "evaluation", "shared_trajectory_errors"):
        assert key in c, key
    assert len(c["open_loop"]["latent_nmse"]) == 4 and c["evaluation"]["test"]["episodes"] == 2
    with pytest.raises(SystemExit) as bad:
        main([str(tmp_path / "nope.safetensors"), "--out", str(out)])
    assert bad.value.code == 2 and "no such checkpoint" in capsys.readouterr().err


def test_cli_help_lists_every_flag() -> None:
    text = build_parser().format_help()
    for flag in ("--background", "--episodes", "--out", "--policy", "--observe", "--horizon", "--probe-epochs",
                 "--probe-frames", "--eval-episodes", "--no-cache", "--threads", "--latent"):
        assert flag in text, flag


def test_the_app_and_the_cli_measure_the_same_pca_and_shift_ratio(checkpoints) -> None:
    """One number means one thing: the app's Latents tab and ``python -m tpc_core.analyze`` on the same checkpoint
    and episode (the CLI's held-out episode under the random background and its re-rendering without)."""
    from app import analysis_api as api

    a = analyze_checkpoint(checkpoints["tpc"], FAST)
    held = int(a.held_out[0])
    study = api.latent_study(["tpc"], ["tpc"], [a.agent], a.rendered_frames[0], a.rollout.frames[held],
                             a.rollout.actions[held], a.rollout.rewards[held], "random")
    m = study.methods[0]
    np.testing.assert_allclose(m.sensitivity, a.sensitivity["code"].ratio, rtol=1e-4)
    np.testing.assert_allclose(m.explained, a.pca.explained_variance_ratio, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(np.abs(m.reference), np.abs(a.pca.project(a.reference_latents.code[0])),
                               rtol=1e-3, atol=1e-4)  # principal axes are defined up to sign
    np.testing.assert_allclose(np.abs(m.moved), np.abs(a.pca.project(a.changed_latents.code[0])), rtol=1e-3,
                               atol=1e-4)


def test_clip_study_rows_per_clip(checkpoints) -> None:
    """One row per clip: a finite return, a shift that is small for a clip rebuilt from the standard render's own
    background and larger for every natural clip, and R^2 scores."""
    from tpc_core.analysis.clip_study import clip_study, study_clips
    from tpc_core.envs.video import Clip

    agent = load_agent(checkpoints["tpc"])
    test = study_clips(agent.cfg.env, "test")[:2]
    train = study_clips(agent.cfg.env, "train")
    rows = clip_study(agent, agent.cfg.env, test, train, probe_clips=2, progress=False)
    assert [r.clip for r in rows] == [c.name for c in test]
    for r in rows:
        assert np.isfinite(r.ret) and r.shift > 0 and np.isfinite(r.state_r2)
        assert r.frames == len(test[[c.name for c in test].index(r.clip)].frames)
    # a clip of the standard render's own sky: the latent does not move
    plain = collect_rollouts(None, agent.cfg.env, 1, background="none", policy="random", seed=0)
    sky = np.where(plain.masks[0, ..., None], 0, plain.frames[0]).max(0, keepdims=True).astype(np.uint8)
    same = clip_study(agent, agent.cfg.env, [Clip("sky", sky)], train, probe_clips=1, progress=False)
    # (not exactly 0: the sky is rebuilt from the agent-free pixels of the frames; measured 0.76 against the
    # natural clips' 8.3 and 2.2 on this checkpoint)
    assert same[0].shift < 0.5 * min(r.shift for r in rows)


def test_shipped_probes_share_frames_and_compare_with_dreamer_s_decoder(checkpoints, tmp_path) -> None:
    """Every checkpoint's probe is fitted on the same frames (one policy's episodes), saved where the app looks,
    and scored against the mean frame; Dreamer's also against its own decoder on the same frames."""
    from tpc_core.analysis.probe_quality import fit_shipped_probes, markdown, merge_reports

    copies = []
    for method in ("tpc", "dreamer"):
        copies.append(tmp_path / f"{method}.safetensors")
        copies[-1].write_bytes(checkpoints[method].read_bytes())
    before = {k: v.clone() for k, v in load_agent(copies[1]).state_dict().items()}
    report = fit_shipped_probes(copies, "motion", copies[0], episodes=4, test_episodes=1, seed=3,
                                settings=ProbeSettings(epochs=3, batch=16, patience=2, loss="balanced"),
                                progress=False)
    assert report["background"] == "motion" and 0 <= report["test_frames_in_view"] <= 1
    tpc, dreamer = report["checkpoints"]["tpc.safetensors"], report["checkpoints"]["dreamer.safetensors"]
    assert tpc["own_decoder"] is None and "probe_vs_own_decoder" not in tpc
    assert dreamer["own_decoder"]["frames"] == tpc["errors"]["frames"] == 21  # the same held-out frames
    assert dreamer["probe_vs_own_decoder"] == pytest.approx(dreamer["errors"]["mse"] / dreamer["own_decoder"]["mse"])
    assert tpc["baseline"] == dreamer["baseline"]
    # the region errors also over only the scored frames that show the agent
    shown = round(report["test_frames_in_view"] * 21)
    in_view = report["baseline_in_view"] or {}
    assert (tpc["errors_in_view"] or {}).get("frames", 0) == shown == in_view.get("frames", 0)
    # a state probe on the same latents: held-out R^2 per state dimension, by both probe kinds
    assert set(tpc["state_r2"]) == {"linear", "mlp"} and list(tpc["state_r2"]["mlp"])[0] == "position[0]"
    assert all(v is None or v <= 1 for r in tpc["state_r2"].values() for v in r.values())
    for path in copies:
        probe, meta = load_probe(probe_path(path, "motion"))
        assert meta["policy"] == "tpc.safetensors" and meta["fit"]["epochs"] <= 3
        assert meta["settings"]["loss"] == "balanced"
    assert "`--loss balanced`" in markdown(report) and "| probe bg | mean frame bg |" in markdown(report)
    after = load_agent(copies[1]).state_dict()
    assert all(torch.equal(before[k], v) for k, v in after.items())
    with pytest.raises(ValueError, match="more episodes"):
        fit_shipped_probes(copies, "none", copies[0], episodes=2, test_episodes=2)
    # a further checkpoint's rows join a stored report only when fitted on the same frames with the same settings
    first, second = ({**report, "checkpoints": {k: v}} for k, v in report["checkpoints"].items())
    assert merge_reports(first, second) == report
    with pytest.raises(ValueError, match="other seed"):
        merge_reports(first, {**second, "seed": 4})
    with pytest.raises(ValueError, match="other settings"):
        merge_reports(first, {**second, "settings": {**second["settings"], "loss": "mse"}})
    moved = {**dreamer, "baseline": {**dreamer["baseline"], "foreground": dreamer["baseline"]["foreground"] * 1.1}}
    with pytest.raises(ValueError, match="frames differ"):
        merge_reports(first, {**second, "checkpoints": {"dreamer.safetensors": moved}})


def test_probe_training_data_pairs_each_frame_with_posterior_and_prior_features() -> None:
    from tpc_core.analysis.probes import probe_training_data

    rng = np.random.default_rng(0)
    n, t, c, d = 2, 5, 3, 4
    lat = Latents(deter=rng.normal(size=(n, t, d)), code=rng.normal(size=(n, t, c)), feed=None,
                  prior_mean=rng.normal(size=(n, t, c)), prior_std=np.ones((n, t, c)))
    lat = Latents(**{**lat.arrays(), "feed": lat.code})
    frames = rng.integers(0, 256, (n, t, 64, 64, 3), dtype=np.uint8)
    feats, x = probe_training_data(lat, frames, ProbeSettings())
    assert feats.shape == (n, 2 * t, c + d) and x.shape == (n, 2 * t, 64, 64, 3)
    np.testing.assert_array_equal(feats[:, :t], lat.feat())
    np.testing.assert_array_equal(feats[:, t:], np.concatenate([lat.prior_mean, lat.deter], -1))
    np.testing.assert_array_equal(x[:, t:], frames)
    code, _ = probe_training_data(lat, frames, ProbeSettings(feature="code"))
    np.testing.assert_array_equal(code[:, t:], lat.prior_mean)
    for settings in (ProbeSettings(with_prior=False), ProbeSettings(feature="deter")):
        alone, y = probe_training_data(lat, frames, settings)
        assert alone.shape[1] == t and y is frames


# ---------------------------------------------------------------------------- what the reward weight does
def test_weight_effects_match_a_direct_computation(checkpoints) -> None:
    """The three measures of :mod:`tpc_core.analysis.weight_effects`, recomputed from the same episodes: the
    reward head's R^2 over every step, the held-out state probe, and the shift against another draw of the
    background; deterministic; a model-free agent and too few episodes are refused."""
    from tpc_core.analysis.latents import background_sensitivity
    from tpc_core.analysis.rollouts import collect_rollouts, filter_frames, rerender
    from tpc_core.analysis.state_probe import state_probe_r2, state_targets
    from tpc_core.analysis.weight_effects import HELD, SEED, weight_effects

    agent = load_agent(checkpoints["tpc"])
    env_cfg = dataclasses.replace(agent.cfg.env, background="random")
    got = weight_effects(agent, env_cfg, episodes=3)
    assert (got.background, got.compared_with, got.split, got.episodes) == ("random", "random", "test", 3)
    assert got == weight_effects(agent, env_cfg, episodes=3)

    rollout = collect_rollouts(agent, env_cfg, 3, split="test", seed=SEED)
    feat = rollout.latents.feat()
    with torch.no_grad():
        reward = agent.wm.reward_mean(torch.as_tensor(feat, dtype=torch.float32)).numpy().reshape(-1)
    truth = rollout.rewards.reshape(-1)
    r2 = 1 - ((truth - reward) ** 2).sum() / ((truth - truth.mean()) ** 2).sum()
    assert got.reward_r2 == pytest.approx(r2, rel=1e-4, abs=1e-6)
    targets = state_targets(env_cfg, rollout.physics).values
    assert got.state_r2 == pytest.approx(np.nanmean(state_probe_r2(feat, targets, np.arange(3 - HELD),
                                                                   np.arange(3 - HELD, 3))))
    frames, _ = rerender(env_cfg, rollout.physics, "random", "test", SEED + 1)
    switched = filter_frames(agent, frames, rollout.actions).feat()
    assert not np.array_equal(frames, rollout.frames)  # another draw of the background, the same states
    assert got.shift == pytest.approx(background_sensitivity(feat, switched, seed=SEED).ratio) and got.shift > 0
    with pytest.raises(ValueError, match="episodes must be"):
        weight_effects(agent, env_cfg, episodes=HELD)
    with pytest.raises(ValueError, match="model-free"):
        weight_effects(torch.nn.Linear(1, 1), env_cfg)
