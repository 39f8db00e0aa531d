"""The study app without a browser: handlers as plain functions (good and bad input), the session's caches
under concurrent visitors, the training control, the Viser token routing, the API through gradio_client
against a live server, and the CLI as a subprocess. Debug checkpoints are trained on the fly."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from safetensors import safe_open
from safetensors.torch import save_file

from app import handlers as h
from app.catalog import AppError, Catalog, check_int
from app.handlers import AppContext
from app.jobs import TrainJobs
from app.session import Memo, Session

METHODS = ("tpc", "spc", "dreamer")
pytestmark = pytest.mark.filterwarnings("ignore::Warning:gradio.queueing")  # gradio's own pandas 3 notices


@pytest.fixture(scope="module")
def ckpt_dir(tmp_path_factory, debug_checkpoints) -> Path:
    """Three debug checkpoints (tpc, spc, dreamer), this module's own copies."""
    folder = tmp_path_factory.mktemp("app_ckpts") / "checkpoints"
    debug_checkpoints(folder, METHODS)
    return folder


def make_ctx(folder: Path, runs: Path) -> AppContext:
    catalog = Catalog(folder, runs)
    return AppContext(catalog, Session(catalog), TrainJobs(runs, catalog), viewer=None)


@pytest.fixture(scope="module")
def ctx(ckpt_dir, tmp_path_factory) -> AppContext:
    import torch

    torch.set_num_threads(1)
    return make_ctx(ckpt_dir, tmp_path_factory.mktemp("app_runs"))


def path_of(ctx: AppContext, method: str) -> str:
    return next(i.path for i in ctx.catalog.checkpoints() if i.method == method)


def quiet(fn, *args):
    """Call a handler outside a request (gr.Warning then only warns)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return fn(*args)


# ---------------------------------------------------------------------------------------- catalog
def test_catalog_lists_cards_and_skips_probe_files(ctx, ckpt_dir):
    infos = ctx.catalog.checkpoints()
    assert sorted(i.method for i in infos) == sorted(METHODS)
    tpc = next(i for i in infos if i.method == "tpc")
    assert "tpc · cartpole_balance · bg none · λ4=1" in tpc.label and tpc.reward_scale == 1.0
    (ckpt_dir / "debug_tpc.probe-none.safetensors").write_bytes(b"not a checkpoint")
    try:
        assert len(ctx.catalog.scan()[0]) == 3 and ctx.catalog.scan()[1] == []
    finally:
        (ckpt_dir / "debug_tpc.probe-none.safetensors").unlink()
    assert sorted(Path(p).stem for p in h.default_trio(infos)) == sorted(f"debug_{m}" for m in METHODS)


def test_defaults_prefer_the_top_level_then_tpc(ctx):
    """Seeds and ablations (subfolders) never displace the shipped set; equal budgets open on TPC."""
    import dataclasses

    infos = ctx.catalog.checkpoints()
    tpc = next(i for i in infos if i.method == "tpc")
    ablation = dataclasses.replace(tpc, name="ablations/x", path="ablations/x.safetensors",
                                   env_steps=tpc.env_steps * 10)
    others = [dataclasses.replace(i, env_steps=tpc.env_steps) for i in infos if i.method != "tpc"]
    ranked = sorted([ablation, *others, tpc], key=lambda i: i.method)  # the catalog's order: dreamer first
    assert h.default_single(ranked) == tpc.path
    assert tpc.path in h.default_trio(ranked) and ablation.path not in h.default_trio(ranked)
    assert h.default_single([ablation]) == ablation.path and h.default_single([]) is None
    # the Probes tab prefers world models trained under its background, even with fewer env steps
    random_wms = [dataclasses.replace(i, name=f"{i.method}_random", path=f"{i.method}_random.safetensors",
                                      background=h.PROBE_BACKGROUND, env_steps=1) for i in infos]
    probe_trio = h.default_trio([*ranked, *random_wms], background=h.PROBE_BACKGROUND)
    assert sorted(probe_trio) == sorted(i.path for i in random_wms)
    assert h.default_trio([*ranked, *random_wms]) == h.default_trio(ranked)
    # agents trained online under it come before world-model-only ones, even from a sub-folder
    wm_only = [dataclasses.replace(w, world_model_only=True, env_steps=10**6) for w in random_wms]
    online = [dataclasses.replace(w, name=f"random_online/{w.name}", path=f"random_online/{w.path}")
              for w in random_wms]
    assert sorted(h.default_trio([*wm_only, *online], background=h.PROBE_BACKGROUND)) == sorted(
        o.path for o in online)
    # ... but one regime per view: while only some methods are trained online, the world models stay together
    assert sorted(h.default_trio([*wm_only, online[0]], background=h.PROBE_BACKGROUND)) == sorted(
        w.path for w in wm_only)
    # without a background, the trio keeps the first pick's where it can (no mixed-background comparison)
    mixed = [tpc, *(w for w in random_wms if w.method != "tpc"), *(i for i in others if i.method == "dreamer")]
    trio = h.default_trio(mixed)
    assert trio[0] == tpc.path and any("dreamer" in p and "random" not in p for p in trio)
    assert any(p.startswith("spc_random") for p in trio)  # SPC only has a random one: the fallback


def test_missing_folder_says_so_and_offers_training(tmp_path):
    bad = make_ctx(tmp_path / "nowhere", tmp_path / "runs")
    text, button = h.banner(bad)
    assert "does not exist" in text and "Train a `debug` checkpoint" in text and button["visible"] is True
    status = quiet(h.imagine, bad, "x.safetensors", "none", "train", 0, 0, 0, 3)[-1]
    assert status.startswith("⚠️") and "does not exist" in status


def test_corrupt_and_incompatible_checkpoints_give_clear_messages(ckpt_dir, tmp_path):
    folder = tmp_path / "ckpts"
    folder.mkdir()
    (folder / "broken.safetensors").write_bytes(b"\x00" * 100)
    src = ckpt_dir / "debug_tpc.safetensors"
    with safe_open(str(src), framework="pt") as f:  # a card that parses, weights that do not fit the config
        meta, tensors = f.metadata(), {k: f.get_tensor(k) for k in f.keys()}
    cfg = json.loads(meta["config"])
    cfg["model"]["depth"] = 8
    save_file(tensors, str(folder / "mismatch.safetensors"), metadata={**meta, "config": json.dumps(cfg)})
    (folder / "good.safetensors").write_bytes(src.read_bytes())
    bad = make_ctx(folder, tmp_path / "runs")
    text, _ = h.banner(bad)
    assert "broken: not a readable checkpoint" in text and "Traceback" not in text
    # weights that do not fit the stored config are found while listing: skipped, with the tensor named
    assert re.search(r"mismatch: tensor agent/\S+ has shape \(4,\); the stored architecture gives \(8,\)", text), text
    mismatch = str(folder / "mismatch.safetensors")
    frames = list(quiet(lambda: list(h.rollout(bad, mismatch, "none", "train", 0, 0, 30))))
    assert len(frames) == 1 and frames[0][1].startswith("⚠️ unknown checkpoint")
    status = quiet(h.imagine, bad, str(folder / "broken.safetensors"), "none", "train", 0, 0, 0, 3)[-1]
    assert "unknown checkpoint" in status
    save_file(tensors, str(folder / "counters.safetensors"), metadata={**meta, "counters": "[]"})
    text, _ = h.banner(make_ctx(folder, tmp_path / "runs"))
    assert "counters: " in text and "the stored counters must be an object of numbers" in text


def test_a_checkpoint_chosen_twice_is_refused(ctx):
    p = path_of(ctx, "tpc")
    status = quiet(h.learning_curves, ctx, [p, p])[-1]
    assert status.startswith("⚠️ each checkpoint may be chosen once: ")


# ---------------------------------------------------------------------------------------- rollout
def test_rollout_streams_frames_then_a_browser_video(ctx):
    outs = quiet(lambda: list(h.rollout(ctx, path_of(ctx, "tpc"), "video", "test", 3, 0, 60)))
    assert len(outs) == 22  # reset frame + 20 steps, then the summary
    for frame, status, vid in outs[:-1]:
        assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8 and vid is None  # the page scales it up
        assert status.startswith("step ") and "reward so far" in status
    frame, status, vid = outs[-1]
    assert status.startswith("return **") and "frames/s" in status
    data = Path(vid).read_bytes()
    assert data[4:8] == b"ftyp" and b"avc1" in data[:4096], "H.264 MP4 with the index up front (+faststart)"


def test_side_by_side_rollout_streams_one_frame_per_checkpoint_per_step_as_single_runs_do(ctx, ckpt_dir, tmp_path):
    paths = [path_of(ctx, "tpc"), path_of(ctx, "dreamer")]
    outs = quiet(lambda: list(h.rollout_row(ctx, paths, "video", "test", 4, 0, 60)))
    assert len(outs) == 22  # reset frame + 20 steps, then the summary with the row's video
    size = 1  # frames at their own size: the page scales them up
    for frame, status, vid in outs[:-1]:
        assert frame.shape == (64 * size, (2 * 64 + 4) * size, 3) and vid is None  # two frames and a gap
        assert status.startswith("step ") and status.count("**") == 4  # each one's running return
    frame, status, vid = outs[-1]
    assert status.startswith("returns over 20 steps:") and "rows/s" in status
    assert Path(vid).read_bytes()[4:8] == b"ftyp"
    # the same seed gives each checkpoint the episode a single run of it gives (a fresh session: no cache)
    fresh = make_ctx(ckpt_dir, tmp_path / "runs")
    for k, path in enumerate(paths):
        single = [f for f, _, v in quiet(lambda p=path: list(h.rollout(fresh, p, "video", "test", 4, 0, 60)))][:-1]
        for step, (row, alone) in enumerate(zip(outs[:-1], single, strict=True)):
            half = row[0][:, k * (64 + 4) * size:(k * (64 + 4) + 64) * size]
            assert np.array_equal(half, alone), (path, step)


@pytest.mark.parametrize("pick, message", [
    ((), "choose between 1 and 3 checkpoints"),
    (("tpc", "spc", "dreamer", "tpc"), "choose between 1 and 3 checkpoints"),
    (("tpc", "tpc"), "chosen more than once"),
    (("tpc", "/etc/passwd"), "unknown checkpoint"),
])
def test_side_by_side_rejects_bad_selections(ctx, pick, message):
    paths = [path_of(ctx, m) if m in METHODS else m for m in pick]
    outs = quiet(lambda: list(h.rollout_row(ctx, paths, "none", "train", 0, 5, 30)))
    assert len(outs) == 1 and outs[0][1].startswith("⚠️") and message in outs[0][1], outs[0][1]


def test_side_by_side_needs_one_task(ctx, tmp_path):
    import dataclasses

    tpc = ctx.catalog.info(path_of(ctx, "tpc"))
    other = dataclasses.replace(ctx.catalog.info(path_of(ctx, "dreamer")), task="cheetah_run")
    catalog = ctx.catalog

    class TwoTasks:  # the catalog's own checks, with one entry claiming another task
        def infos(self, paths, lo, hi):
            catalog.infos(paths, lo, hi)
            return [tpc, other]

        def __getattr__(self, name):
            return getattr(catalog, name)

    fake = AppContext(TwoTasks(), ctx.session, ctx.jobs, viewer=None)
    outs = quiet(lambda: list(h.rollout_row(fake, [tpc.path, other.path], "none", "train", 0, 5, 30)))
    assert "must share one task; these are of cartpole_balance, cheetah_run" in outs[0][1]


@pytest.mark.parametrize("args, message", [
    (("tpc", "sky", "train", 0, 0, 30), "background must be one of"),
    (("tpc", "none", "val", 0, 0, 30), "split must be one of"),
    (("tpc", "none", "train", -1, 0, 30), "seed must be between"),
    (("tpc", "none", "train", 0, 10_000, 30), "steps must be between 0 and 500"),
    (("tpc", "none", "train", 0, 2.5, 30), "steps must be a whole number"),
    (("tpc", "none", "train", 0, 0, 0), "fps must be between"),
    (("/etc/passwd", "none", "train", 0, 0, 30), "unknown checkpoint"),
])
def test_rollout_rejects_bad_input(ctx, args, message):
    path = path_of(ctx, args[0]) if args[0] in METHODS else args[0]
    outs = quiet(lambda: list(h.rollout(ctx, path, *args[1:])))
    assert len(outs) == 1 and outs[0][1].startswith("⚠️") and message in outs[0][1], outs[0][1]


@pytest.mark.slow
def test_visitors_do_not_disturb_each_other(ctx):
    """Two rollouts at once (different backgrounds) equal the same rollouts run alone."""
    path = path_of(ctx, "tpc")
    results: dict[str, float] = {}

    def visit(bg: str) -> None:
        for item in ctx.session.stream_rollout(path, bg, "train", 11, 15):
            results[bg] = getattr(item, "ret", None)

    threads = [threading.Thread(target=visit, args=(bg,)) for bg in ("motion", "random")]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    fresh = Session(ctx.catalog)
    for bg in ("motion", "random"):
        assert results[bg] == pytest.approx(fresh.episode(path, bg, "train", 11, 15).ret)


def test_frames_go_out_no_faster_than_asked_on_a_fixed_schedule():
    paced = h.Paced(iter(range(11)), fps=100)
    tick = time.time()
    assert list(paced) == list(range(11))
    assert time.time() - tick >= 0.1 - 1e-3  # 10 intervals of 1/100 s at least
    # frame k leaves no earlier than k / fps after the first (a schedule: a late frame does not delay the rest)
    assert all(t >= paced.times[0] + k / 100 - 1e-4 for k, t in enumerate(paced.times))
    assert re.fullmatch(r"streamed 11 frames in \d+\.\d s \((\d+\.\d) frames/s, asked 100\)", paced.rate(11))
    assert float(re.search(r"\((\S+) frames/s", paced.rate(11)).group(1)) <= 100.5
    assert "nan" in h.Paced(iter([0]), fps=5).rate(1)
    # a frame equal to the one on the page is not sent again (Gradio would rewrite its cache file in place)
    frame = np.zeros((4, 4, 3), np.uint8)
    assert h._unless_repeated(frame, None) is frame and h._unless_repeated(frame, frame + 1) is frame
    assert not isinstance(h._unless_repeated(frame, frame.copy()), np.ndarray)


def test_memo_computes_each_key_once():
    memo, calls = Memo(2), []
    threads = [threading.Thread(target=memo.get, args=("k", lambda: calls.append(1) or time.sleep(0.1)))
               for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(calls) == 1
    with pytest.raises(ZeroDivisionError):  # a failing computation leaves nothing behind and is tried again
        memo.get("bad", lambda: 1 / 0)
    assert "bad" not in memo._pending and memo.get("bad", lambda: "ok") == "ok"
    memo.get("a", lambda: 1), memo.get("b", lambda: 2)
    assert memo.get("k", lambda: "again") == "again"  # evicted (LRU of 2)


def test_check_int_refuses_bools_nan_and_fractions():
    for bad in (True, float("nan"), 1.5, "3", None):
        with pytest.raises(AppError):
            check_int(bad, 0, 10, "x")
    assert check_int(4.0, 0, 10, "x") == 4


# ---------------------------------------------------------------------------------------- studies
def test_imagination_rows_plot_and_range_checks(ctx):
    path = path_of(ctx, "tpc")
    picture, fig, status = quiet(h.imagine, ctx, path, "none", "train", 0, 0, 4, 6)
    assert picture.ndim == 3 and picture.shape[0] == 3 * 2 * 64 + 2 * 2 * 2  # three rows of 2x frames + gaps
    assert len(fig.data) == 4 and "observed steps 4-8, then imagined 6 steps" in status
    for start, horizon, message in ((0, 0, "horizon must be between 1 and 16"), (0, 51, "horizon must be"),
                                    (13, 5, "start step (observing 5 and imagining 5 of 21 frames) must be "
                                            "between 0 and 11")):
        out = quiet(h.imagine, ctx, path, "none", "train", 0, 0, start, horizon)
        assert out[-1].startswith("⚠️") and message in out[-1], out[-1]
    short = quiet(h.imagine, ctx, path, "none", "train", 0, 3, 0, 1)[-1]  # 4 frames: nothing left to imagine
    assert short.startswith("⚠️ the episode needs at least 5 steps"), short


def test_imagination_of_three_checkpoints_on_one_episode(ctx):
    """One block of rows per method on the same episode; Dreamer's also through its own decoder."""
    paths = [path_of(ctx, m) for m in METHODS]
    runs = ctx.session.imagination(paths, "none", "train", 0, 20, 2, 6)
    assert [r.method for r in runs] == list(METHODS)
    for r in runs:
        assert r.real.shape == r.imagined.shape == (6, 64, 64, 3) and r.latent_nmse.shape == (6,)
        assert (r.decoded is not None) == (r.method == "dreamer")
        assert np.array_equal(r.real, runs[0].real)  # the same episode for every method
    dreamer = runs[list(METHODS).index("dreamer")]
    assert dreamer.decoded.shape == (6, 64, 64, 3) and dreamer.decoded.dtype == np.uint8
    picture, fig, status = quiet(h.imagine, ctx, paths, "none", "train", 0, 0, 2, 6)
    rows = 1 + 2 * len(METHODS) + 1  # real, probe and error per method, Dreamer's own decoder
    assert picture.shape[0] == rows * 2 * 64 + (rows - 1) * 2 * 2
    assert len(fig.data) == 2 * len(METHODS) + 2 and all(f"{m}: latent error" in status for m in METHODS)


def test_imagination_errors_are_messages(ctx, ckpt_dir, tmp_path):
    import dataclasses

    from tpc_core import checkpoint
    from tpc_core.checkpoint import load_agent

    paths = [path_of(ctx, m) for m in METHODS]
    too_many = quiet(h.imagine, ctx, paths + paths[:1], "none", "train", 0, 0, 0, 3)[-1]
    assert too_many.startswith("⚠️") and "between 1 and 3 checkpoints" in too_many
    beyond = quiet(h.imagine, ctx, paths, "none", "train", 0, 10, 4, 8)[-1]  # 11 frames: 5 + 8 do not fit
    assert beyond.startswith("⚠️") and "horizon must be between 1 and 6" in beyond
    unknown = quiet(h.imagine, ctx, [paths[0], "unknown.safetensors"], "none", "train", 0, 0, 0, 3)[-1]
    assert unknown.startswith("⚠️") and "unknown checkpoint" in unknown
    # a checkpoint of another task beside one of cartpole_balance
    folder = tmp_path / "checkpoints"
    folder.mkdir()
    (folder / "balance.safetensors").write_bytes(Path(paths[0]).read_bytes())
    agent = load_agent(paths[0])
    agent.cfg = dataclasses.replace(agent.cfg, env=dataclasses.replace(agent.cfg.env, task="cartpole_swingup"))
    checkpoint.save(folder / "swingup.safetensors", agent, {"env_steps": 100}, optimizer=False)
    mixed = make_ctx(folder, tmp_path / "runs")
    both = [i.path for i in mixed.catalog.checkpoints()]
    assert len(both) == 2
    status = quiet(h.imagine, mixed, both, "none", "train", 0, 0, 0, 3)[-1]
    assert status.startswith("⚠️") and "one task" in status


def test_latents_three_methods_and_background_shift(ctx):
    paths = [path_of(ctx, m) for m in METHODS]
    fig, status = quiet(h.latents, ctx, "", paths, "video", "train", 0, 0, "time")
    titles = [a.text for a in fig.layout.annotations]
    assert [t.split(":")[0] for t in titles] == list(METHODS) and "| tpc |" in status
    fig_none, status_none = quiet(h.latents, ctx, "", paths, "none", "train", 0, 0, "background")
    assert "| tpc | 0.000 |" in status_none  # same frames: nothing moves
    assert quiet(h.latents, ctx, "", paths + paths[:1], "none", "train", 0, 0, "time")[-1].startswith(
        "⚠️ choose between 1 and 3")
    assert "colour must be one of" in quiet(h.latents, ctx, "", paths, "none", "train", 0, 0, "pink")[-1]


def test_probes_grid_and_region_errors(ctx):
    paths = [path_of(ctx, m) for m in METHODS]
    picture, status = quiet(h.probes, ctx, paths, "motion", 0, 0)
    assert picture.shape[0] == 4 * 2 * 64 + 3 * 2 * 2  # truth + 3 methods
    assert "foreground MSE" in status and all(f"| {m} |" in status for m in METHODS)
    rows = {line.split("|")[1].strip(): [float(x) for x in line.split("|")[2:5]]
            for line in status.splitlines() if any(line.startswith(f"| {m} |") for m in METHODS)}
    assert set(rows) == set(METHODS)
    for method, (fg, bg, frame) in rows.items():
        assert 0 < fg < 1 and 0 < bg < 1, method
        # the frame's error is the pixel-weighted mean of the two regions' errors, so it lies between them
        assert min(fg, bg) - 1e-4 <= frame <= max(fg, bg) + 1e-4, (method, fg, bg, frame)


def test_probe_fitted_in_the_page_weighs_the_agent_under_the_random_background(ctx, monkeypatch):
    """Without a shipped probe the page fits one on the checkpoint's episodes: with the balanced loss (and the
    episodes' agent masks) under the random background, as the shipped random-background probes; whole-frame
    MSE elsewhere."""
    from app import analysis_api as api

    calls = []
    real = api.fit_probe

    def spy(agent, obs, action, masks=None, loss="mse"):
        calls.append((loss, [m.shape for m in masks], [o.shape[:-1] for o in obs]))
        return real(agent, obs, action, masks, loss)

    monkeypatch.setattr(api, "fit_probe", spy)
    session = Session(ctx.catalog)
    for background in ("random", "motion"):
        assert session.probe(path_of(ctx, "tpc"), background) is not None
    assert [loss for loss, *_ in calls] == ["balanced", "mse"]
    assert all(m == o for _, masks, obs in calls for m, o in zip(masks, obs, strict=True))


@pytest.mark.slow
def test_probes_show_the_episodes_a_shipped_probe_was_fitted_on(debug_checkpoints, tmp_path):
    """Shipped probes (scripts/fit_probes.py) name the policy whose episodes they were fitted on: the Probes tab
    runs that policy on the standard background and renders its states again under the background studied,
    and says so; with probes fitted in the page it runs the first checkpoint's own policy."""
    import torch

    from tpc_core.analysis.probe_quality import fit_shipped_probes
    from tpc_core.analysis.probes import ProbeSettings

    torch.set_num_threads(1)
    made = debug_checkpoints(tmp_path / "checkpoints", ("tpc", "dreamer"))
    fit_shipped_probes([made["tpc"], made["dreamer"]], "motion", made["dreamer"], episodes=3, test_episodes=1,
                       settings=ProbeSettings(epochs=1, batch=16), progress=False)
    ctx = make_ctx(tmp_path / "checkpoints", tmp_path / "runs")
    paths = [str(made["tpc"]), str(made["dreamer"])]
    study = ctx.session.probes(paths, "motion", 2, 12)
    dreamer = ctx.catalog.info(str(made["dreamer"]))
    assert study.rerendered and study.driver == dreamer.label
    episode = ctx.session.episode(dreamer.path, "none", "test", 2, 12)
    assert np.array_equal(study.truth, ctx.session.rendered(episode, dreamer, "motion")[study.steps])
    _, status = quiet(h.probes, ctx, paths, "motion", 2, 12)
    assert f"an episode of {dreamer.label}'s policy recorded on the standard background" in status
    # no shipped probe under this background: the first checkpoint's own policy, under it
    study = ctx.session.probes(paths, "none", 2, 12)
    assert not study.rerendered and study.driver == ctx.catalog.info(str(made["tpc"])).label


def test_reward_weight_view(ctx):
    assert h.reward_scales(ctx) == ["1"]
    fig, status = quiet(h.reward_weight, ctx, "1")
    assert "λ4 = 1" in status and "3 checkpoint(s)" in status and len(fig.data) == 3
    assert "reward weight λ4 must be one of" in quiet(h.reward_weight, ctx, "7")[-1]


def test_reward_figure_compares_weights_on_one_background_only():
    from app.catalog import CheckpointInfo
    from app.figures import reward_figure

    def info(name, background, scale, ret):
        return CheckpointInfo(name, name, "tpc", "cartpole_swingup", background, "cpu", scale, 100_000,
                              ((100_000, ret),))

    fig = reward_figure([info("a", "video", 1.0, 100.0), info("b", "video", 1.0, 140.0),
                         info("c", "video", 1000.0, 200.0), info("d", "none", 1.0, 150.0)], 1000.0)
    series = {d.name: d for d in fig.data}
    assert set(series) == {"tpc · cartpole_swingup · bg video", "tpc · cartpole_swingup · bg video (mean)",
                           "tpc · cartpole_swingup · bg none"}
    mean = series["tpc · cartpole_swingup · bg video (mean)"]
    assert list(mean.x) == [1.0, 1000.0] and list(mean.y) == [120.0, 200.0]
    assert list(series["tpc · cartpole_swingup · bg none"].y) == [150.0]  # no line for one weight
    wm = CheckpointInfo("w", "w", "tpc", "cartpole_swingup", "random", "cpu", 1.0, 36_000, ((36_000, 90.0),),
                        world_model_only=True)
    assert wm.last_return is None and not reward_figure([wm]).data  # an untrained actor's return is not shown


@pytest.mark.slow
def test_training_control_runs_and_adds_the_checkpoint(ctx):
    for args, message in ((("huge", "tpc", "none", 1.0, 40, 0), "preset must be one of"),
                          (("debug", "tpc", "none", -1.0, 40, 0), "reward weight λ4 must be a number"),
                          (("debug", "tpc", "none", 1.0, 10**6, 0), "env steps for the debug preset")):
        assert message in quiet(h.start_training, ctx, {}, *args)[1]
    state, status, _ = quiet(h.start_training, ctx, {}, "debug", "tpc", "motion", 5.0, 40, 1)
    assert status.startswith("started training run") and state["job"]
    before = len(ctx.catalog.checkpoints())
    deadline = time.time() + 120
    while True:
        out = quiet(h.poll_training, ctx, state)
        if not out[0].startswith("`"):
            break
        assert time.time() < deadline, "training run did not finish"
        time.sleep(0.5)
    assert out[0].startswith("done:"), out[0]
    assert len(ctx.catalog.checkpoints()) == before + 1 and "5" in h.reward_scales(ctx)
    assert any("λ4=5" in label for label, _ in out[2]["choices"])


def test_training_control_limits_and_failures_are_messages(ctx, tmp_path):
    from app.jobs import TrainJobs, _progress

    spent = TrainJobs(tmp_path / "runs", ctx.catalog, max_total=0)
    with pytest.raises(AppError, match="has started its 0 training runs"):
        spent.start("debug", "tpc", "none", 1.0, 40, 0)
    (tmp_path / "file").write_text("")  # the runs folder cannot be made: a clear message
    with pytest.raises(AppError, match="could not start the training run"):
        TrainJobs(tmp_path / "file" / "runs", ctx.catalog).start("debug", "tpc", "none", 1.0, 40, 0)
    import subprocess

    def no_process(*args, **kwargs):
        raise OSError(28, "No space left on device")

    with pytest.MonkeyPatch.context() as mp:  # the folder is made, the process cannot start: nothing left hidden
        mp.setattr(subprocess, "Popen", no_process)
        with pytest.raises(AppError, match="No space left on device"):
            TrainJobs(tmp_path / "runs", ctx.catalog).start("debug", "tpc", "none", 1.0, 40, 0)
    made = list((tmp_path / "runs").iterdir())
    assert len(made) == 1 and made[0].resolve() not in ctx.catalog.hidden_dirs
    metrics = tmp_path / "metrics.jsonl"
    metrics.write_text('{"env_steps": 40, "train/return": 3.5}\n[1]\n{"env_steps": null}\n{"env_st')
    assert _progress(metrics) == (40, 3.5)


# ---------------------------------------------------------------------------------------- viser routing
def test_viser_token_comes_from_the_websocket_path(free_port):
    """Each session's iframe connects to /t/<token>; the browser test checks the drawing end to end."""
    from types import SimpleNamespace

    from app.viewer3d import LatentViewer

    viewer = LatentViewer("127.0.0.1", free_port())
    try:
        url = viewer.url("tok123", "localhost")
        assert url == f"http://localhost:{viewer.port}/?websocket=ws://localhost:{viewer.port}/t/tok123"
        live = viewer.server._websock_server._live_connections
        for cid, path, token in ((90, "/t/tok123", "tok123"), (91, "/", ""), (92, "/t/a/b", ""),
                                 (93, "/t/x?y=1", "x")):
            live[cid] = SimpleNamespace(request=SimpleNamespace(path=path))
            assert viewer._token_of(SimpleNamespace(client_id=cid)) == token
        assert viewer._token_of(SimpleNamespace(client_id=12345)) == ""
        # a client without a token (Viser's page opened directly) is shown nobody's scene
        from app.viewer3d import MAX_SCENES, _Client

        study = object()  # no client of these tokens is connected, so nothing is drawn
        viewer.show("t0", study)
        viewer.draws["t0"] = 1
        assert viewer._scene_for(_Client("t0", None)) == (study, "time")
        assert viewer._scene_for(_Client("", None)) is None
        for i in range(1, MAX_SCENES + 1):  # the oldest session's scene and its count go together
            viewer.show(f"t{i}", study)
        assert "t0" not in viewer._scenes and "t0" not in viewer.draws and len(viewer._scenes) == MAX_SCENES
    finally:
        viewer.stop()


# ---------------------------------------------------------------------------------------- API + CLI
@pytest.fixture(scope="module")
def server(ckpt_dir, tmp_path_factory, free_port):
    from app.__main__ import create, launch, shutdown

    demo, app_ctx = create(ckpt_dir, tmp_path_factory.mktemp("api_runs"), viser_port=free_port())
    port = free_port()
    launch(demo, app_ctx, "127.0.0.1", port)
    yield f"http://127.0.0.1:{port}/"
    shutdown(demo, app_ctx)


def test_api_through_gradio_client(server, ckpt_dir):
    from gradio_client import Client

    client = Client(server, verbose=False)
    names = set(client.view_api(return_format="dict", print_info=False)["named_endpoints"])
    assert {"/rollout", "/imagine", "/latents", "/probes", "/reward_weight", "/train"} <= names
    tpc = str(ckpt_dir / "debug_tpc.safetensors")
    jobs = [client.submit(tpc, bg, "train", 5, 12, 60, api_name="/rollout") for bg in ("none", "motion")]
    finals = [job.result() for job in jobs]  # two visitors at once
    for image, status, vid in finals:
        assert Path(image).is_file() and Path(vid).suffix == ".mp4" and status.startswith("return")
    status = client.predict([tpc], "none", "train", 0, 0, 3, 30, api_name="/imagine")[-1]
    assert status.startswith("⚠️ horizon must be between 1 and 16")
    with pytest.raises(Exception, match="greater than maximum value 50"):  # gradio's own slider check
        client.predict([tpc], "none", "train", 0, 0, 3, 99, api_name="/imagine")
    plot, status = client.predict([tpc], "random", "train", 0, 0, "reward", api_name="/latents")
    assert plot["type"] == "plotly" and "| tpc |" in status
    assert "unknown checkpoint" in client.predict(["/etc/passwd"], "none", 0, 0, api_name="/probes")[-1]
    # the page uploads nothing; Gradio's upload route refuses anything but a tiny file
    import requests

    big = requests.post(f"{server}gradio_api/upload", files={"files": ("x.bin", b"0" * 4096)}, timeout=30)
    assert big.status_code == 413, big.text


@pytest.mark.slow
def test_cli_serves_quickly_and_refuses_a_busy_port(tmp_path, free_port):
    port = free_port()
    cmd = [sys.executable, "-m", "app", "serve", "--checkpoints", str(tmp_path / "none"), "--runs",
           str(tmp_path / "runs"), "--port", str(port)]
    tick = time.time()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        line = ""
        while "TPC study app: http://127.0.0.1:" not in line:
            line = proc.stdout.readline()
            assert line or proc.poll() is None, "server exited early"
        ready = time.time() - tick
        assert ready < 30, f"took {ready:.1f} s to serve"
        import urllib.request

        html = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10).read().decode()
        assert "TPC study app" in html
        busy = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        assert busy.returncode == 2 and f"--port {port} is in use" in busy.stderr
    finally:
        proc.terminate()
        proc.wait(timeout=20)


def test_a_crafted_checkpoint_is_named_in_the_listing_and_the_others_still_serve(ckpt_dir, tmp_path):
    """A stored config that would allocate terabytes (or has no valid objective) is refused from its metadata."""
    from tpc_core import checkpoint

    folder = tmp_path / "mixed"
    folder.mkdir()
    good = folder / "good.safetensors"
    good.write_bytes((ckpt_dir / "debug_tpc.safetensors").read_bytes())
    meta, tensors = checkpoint.read(good)
    cfg = json.loads(meta["config"])
    cfg["model"].update(depth=100_000, deter_dim=10**6)
    save_file(tensors, str(folder / "huge.safetensors"), metadata={**meta, "config": json.dumps(cfg)})
    cfg = json.loads(meta["config"])
    cfg["objective"]["name"] = "no_such_objective"
    save_file(tensors, str(folder / "noobj.safetensors"), metadata={**meta, "config": json.dumps(cfg)})
    name = next(k for k, v in tensors.items() if k.startswith("agent/") and v.is_floating_point())
    save_file({**tensors, name: tensors[name] * float("nan")}, str(folder / "nan.safetensors"), metadata=meta)
    save_file(tensors, str(folder / "deep.safetensors"), metadata={**meta, "card": "{" * 5000})
    infos, problems = Catalog(folder, tmp_path / "runs").scan()
    assert [i.name for i in infos] == ["good"]
    assert any(p.startswith("nan:") and f"tensor {name} has non-finite" in p for p in problems), problems
    assert any(p.startswith("deep:") and "'card' nests 5000 deep" in p for p in problems), problems
    assert any("huge" in p and "model.deter_dim" in p for p in problems), problems
    assert any("noobj" in p and "objective.name" in p for p in problems), problems


@pytest.mark.slow
def test_every_view_works_on_cheetah_run(tmp_path):
    """cheetah_run (6 actions, a body that covers far more pixels than the cart): debug TPC and Dreamer runs of
    that task through every view of the app."""
    from tpc_core.config import make_config
    from tpc_core.train import CHECKPOINT, train

    folder = tmp_path / "checkpoints"
    folder.mkdir()
    for method in ("tpc", "dreamer"):
        cfg = make_config("debug", method, env={"task": "cheetah_run"})
        train(cfg, tmp_path / method, progress=False, tensorboard=False)
        (folder / f"{method}_cheetah.safetensors").write_bytes((tmp_path / method / CHECKPOINT).read_bytes())
    cheetah = make_ctx(folder, tmp_path / "runs")
    paths = [i.path for i in cheetah.catalog.checkpoints()]
    assert {i.task for i in cheetah.catalog.checkpoints()} == {"cheetah_run"} and len(paths) == 2
    *_, (image, status, video) = list(h.rollout(cheetah, paths[0], "video", "test", 0, 8, 60))
    assert status.startswith("return") and Path(video).is_file()
    picture, _, status = quiet(h.imagine, cheetah, paths, "none", "train", 0, 0, 2, 4)
    assert picture.ndim == 3 and "imagined 4 steps" in status, status
    _, status = quiet(h.latents, cheetah, "", paths, "video", "test", 0, 0, "time")
    assert "| tpc |" in status and "| dreamer |" in status, status
    picture, status = quiet(h.probes, cheetah, paths, "random", 0, 0)
    assert picture.ndim == 3 and "foreground MSE" in status, status
    _, status = quiet(h.reward_weight, cheetah, "1")
    assert "2 checkpoint(s)" in status
    _, status = h.learning_curves(cheetah, paths)
    assert "**cheetah_run**" in status and "Dreamer as published" in status
    _, status = h.theory(cheetah, paths)
    assert "of its bound log K" in status and "Left out (no InfoNCE history): dreamer_cheetah" in status
